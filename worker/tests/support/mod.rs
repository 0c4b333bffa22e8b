//! What the worker's CLI tests share: a temporary folder, a tiny checkpoint and a way to run the binary.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Output;

use candle_core::Device;
use mdd_common::spec::{Branch, JobSpec};
use mdd_common::train::BranchTrainer;

/// A tiny sup-only job: 64×64 input, encoder width 0.125.
pub const TINY_SPEC: &str = r#"
name = "cli-tiny"
kind = "sup_only"
seed = 5
[dataset]
width = 64
height = 64
[model]
encoder_width = 0.125
decoder_width = 0.25
"#;

/// A folder under the system's temporary directory, removed when dropped.
pub struct TempDir(PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> Self {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let d =
            std::env::temp_dir().join(format!("mdd-worker-{tag}-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&d).expect("temp dir");
        TempDir(d)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Writes the checkpoint of a freshly initialised tiny network and returns its path.
pub fn tiny_checkpoint(dir: &Path) -> PathBuf {
    let spec = JobSpec::from_toml(TINY_SPEC).expect("spec");
    let trainer = BranchTrainer::new(&spec, Branch::Sup, &Device::Cpu).expect("trainer");
    let path = dir.join("tiny.ckpt");
    std::fs::write(&path, trainer.save_checkpoint().expect("checkpoint"))
        .expect("write checkpoint");
    path
}

/// Runs the worker binary with `args`.
pub fn worker(args: &[&str]) -> Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_worker"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("run the worker binary")
}

pub fn text(o: &Output) -> String {
    format!(
        "status {:?}\n--- stdout\n{}\n--- stderr\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}
