//! The `--device` option: `cpu`, or `cuda` / `cuda:N` in a binary built with `--features cuda`.

use anyhow::Context;
use candle_core::Device;

/// Parses and opens a device. A CUDA device in a CPU-only build is an error that says how to build.
pub fn open_device(name: &str) -> anyhow::Result<Device> {
    let ordinal = match name {
        "cpu" => return Ok(Device::Cpu),
        "cuda" => 0,
        other => other
            .strip_prefix("cuda:")
            .and_then(|n| n.parse::<usize>().ok())
            .with_context(|| format!("--device {other:?}: expected cpu, cuda or cuda:N"))?,
    };
    if !cfg!(feature = "cuda") {
        anyhow::bail!(
            "--device {name}: this worker was built without CUDA; rebuild with `cargo build --release -p mdd-worker --features cuda` (see bench/README.md, GPU build)"
        );
    }
    Device::new_cuda(ordinal).with_context(|| format!("opening CUDA device {ordinal}"))
}

/// The name the coordinator sees at registration.
pub fn device_label(dev: &Device) -> String {
    match dev {
        Device::Cpu => "cpu".into(),
        Device::Cuda(_) => "cuda".into(),
        Device::Metal(_) => "metal".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names() {
        assert!(open_device("cpu").unwrap().is_cpu());
        let e = open_device("gpu").unwrap_err().to_string();
        assert!(e.contains("expected cpu, cuda or cuda:N"), "{e}");
        if !cfg!(feature = "cuda") {
            let e = open_device("cuda:0").unwrap_err().to_string();
            assert!(e.contains("--features cuda"), "{e}");
        }
    }
}
