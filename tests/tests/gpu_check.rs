//! `bench/gpu_check.sh` in its dry mode: the same comparisons and table as on a GPU, run CPU against CPU with
//! the debug binaries at the smallest configuration (no PyTorch: its column stays empty), so that the script
//! CI cannot run on a GPU at least runs to its table here.

use std::process::Command;

#[test]
fn the_gpu_check_script_runs_dry_on_the_cpu_and_prints_its_table() {
    let root = mdd_e2e::deploy::repo_root();
    let script = root.join("bench/gpu_check.sh");
    let syntax = Command::new("bash")
        .arg("-n")
        .arg(&script)
        .status()
        .expect("bash");
    assert!(syntax.success(), "bash -n bench/gpu_check.sh");
    let worker = mdd_e2e::binary("worker").expect("the worker binary");
    let coordinator = mdd_e2e::binary("coordinator").expect("the coordinator binary");
    let out = tempfile::tempdir().expect("temp dir");
    let run = Command::new("bash")
        .arg(&script)
        .env("DEVICE", "cpu")
        .env("ONLY", "default")
        .env("BATCH", "1")
        .env("ITERS", "1")
        .env("PYTHON", "/nonexistent/python3")
        .env("WORKER", &worker)
        .env("COORDINATOR", &coordinator)
        .env("OUT", out.path())
        .env("RAYON_NUM_THREADS", "2")
        .output()
        .expect("running bench/gpu_check.sh");
    let stdout = String::from_utf8_lossy(&run.stdout);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stdout}\n{stderr}");
    let table = std::fs::read_to_string(out.path().join("table.txt")).expect("table.txt");
    let check = std::fs::read_to_string(out.path().join("check.txt")).expect("check.txt");
    // Every op forward and backward, and two steps of each branch, each within its tolerance.
    let rows: Vec<&str> = check.lines().filter(|l| l.ends_with(" ok")).collect();
    assert!(rows.len() >= 2 * 14 + 4, "{check}");
    assert!(!check.contains("FAIL"), "{check}");
    for op in [
        "sample_bilinear",
        "conv2d",
        "batch_norm_train",
        "photometric_error",
    ] {
        assert!(check.contains(op), "{op}: {check}");
    }
    let n = rows.len();
    assert!(
        table.contains("check (cpu vs cpu)") && table.contains(&format!("{n}/{n} ok")),
        "{table}"
    );
    for row in [
        "128x64 b1 e0.25 d0.5 inference",
        "128x64 b1 e0.25 d0.5 sup step",
        "128x64 b1 e0.25 d0.5 unsup step",
        "exchange (loopback, median)",
        "exchange share, 128x64 b1 e0.25 d0.5 sup step",
    ] {
        let line = table
            .lines()
            .find(|l| l.starts_with(row))
            .unwrap_or_else(|| panic!("no {row:?} in\n{table}"));
        let value = line[row.len()..]
            .split_whitespace()
            .next()
            .unwrap_or_else(|| panic!("{line}"));
        let v: f64 = value
            .trim_end_matches('%')
            .parse()
            .unwrap_or_else(|_| panic!("{line}"));
        assert!(v.is_finite() && v > 0.0, "{line}");
    }
    // The copy of the exchanged maps to the host: timed (a few microseconds at this size, so maybe 0.000).
    let copy = table
        .lines()
        .find(|l| l.starts_with("128x64 b1 e0.25 d0.5 exchange copy"))
        .unwrap_or_else(|| panic!("no exchange copy in\n{table}"));
    let ms: f64 = copy
        .split_whitespace()
        .nth(6)
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{copy}"));
    assert!(ms.is_finite() && ms >= 0.0, "{copy}");
}
