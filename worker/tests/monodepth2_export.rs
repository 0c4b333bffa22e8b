//! `worker export --format monodepth2` on a full-width checkpoint, then the exported files in Python: always
//! read by the standard-library reader (`common/tests/tools/read_pth.py`: Monodepth2's key names, in order,
//! with `height`/`width`/`use_stereo`), and, where PyTorch is installed (`MDD_TORCH_PYTHON`, default
//! `python3`), loaded by the PyTorch transcription of Monodepth2's network (`bench/monodepth2_parity.py`),
//! whose disparity must equal `worker predict`'s `_disp.npy` within 1e-4 relative. Without PyTorch that
//! second half prints a notice and is skipped: PyTorch is never on CI's required path.

mod support;

use std::path::{Path, PathBuf};
use std::process::Command;

use candle_core::Device;
use image::{Rgb, RgbImage};
use mdd_common::monodepth2::layout;
use mdd_common::spec::{Branch, JobSpec};
use mdd_common::train::BranchTrainer;
use support::{text, worker, TempDir};

fn repo_file(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

#[test]
fn exported_files_load_in_python_and_match_predict() {
    let tmp = TempDir::new("m2export");
    let spec = JobSpec::from_toml(
        "name = \"m2\"\nkind = \"sup_only\"\nseed = 11\n[dataset]\nwidth = 128\nheight = 64\n",
    )
    .expect("spec");
    let trainer = BranchTrainer::new(&spec, Branch::Sup, &Device::Cpu).expect("trainer");
    let ckpt = tmp.path().join("sup.ckpt");
    std::fs::write(&ckpt, trainer.save_checkpoint().expect("checkpoint")).unwrap();

    let model = tmp.path().join("model");
    let o = worker(&[
        "export",
        "--checkpoint",
        ckpt.to_str().unwrap(),
        "--format",
        "monodepth2",
        "-o",
        model.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    for f in ["encoder.pth", "depth.pth", "uncertainty.pth"] {
        assert!(model.join(f).is_file(), "{f}: {}", text(&o));
    }
    assert!(
        !model.join("pose.pth").exists(),
        "a sup branch has no pose network"
    );

    // The standard-library reader: Monodepth2's names in order, plus the three plain values.
    let read = |file: &str| -> serde_json::Value {
        let o = Command::new("python3")
            .arg(repo_file("common/tests/tools/read_pth.py"))
            .arg("--summary")
            .arg(model.join(file))
            .output()
            .expect("python3 runs");
        assert!(o.status.success(), "{file}: {}", text(&o));
        serde_json::from_slice(&o.stdout).expect("JSON")
    };
    let enc = read("encoder.pth");
    let names: Vec<&str> = enc
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e[0].as_str().unwrap())
        .collect();
    let mut want: Vec<String> = layout::encoder("encoder", 1)
        .into_iter()
        .map(|e| e.name)
        .collect();
    want.extend(["height", "width", "use_stereo"].map(String::from));
    assert_eq!(names, want);
    let last = &enc.as_array().unwrap()[names.len() - 3..];
    assert_eq!(last[0][1], 64);
    assert_eq!(last[1][1], 128);
    assert_eq!(last[2][1], false);
    let depth = read("depth.pth");
    assert_eq!(depth[0][0], "decoder.0.conv.conv.weight");
    assert_eq!(depth[0][1]["shape"], serde_json::json!([256, 512, 3, 3]));
    assert_eq!(depth.as_array().unwrap().len(), 28);

    // worker predict on images at the network's size.
    let images = tmp.path().join("images");
    std::fs::create_dir_all(&images).unwrap();
    let mut paths = Vec::new();
    for i in 0..2u32 {
        let img = RgbImage::from_fn(128, 64, |x, y| {
            Rgb([
                ((x * (3 + i) + y) % 256) as u8,
                ((y * 5 + x / 2) % 256) as u8,
                ((x * y / 9 + 70 * i) % 256) as u8,
            ])
        });
        let p = images.join(format!("img{i}.png"));
        img.save(&p).unwrap();
        paths.push(p);
    }
    let pred = tmp.path().join("pred");
    let o = worker(&[
        "predict",
        "--checkpoint",
        ckpt.to_str().unwrap(),
        images.to_str().unwrap(),
        "--out",
        pred.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));

    let python = std::env::var("MDD_TORCH_PYTHON").unwrap_or_else(|_| "python3".into());
    let has_torch = Command::new(&python)
        .args(["-c", "import torch, numpy, PIL"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !has_torch {
        println!(
            "notice: {python} has no torch/numpy/Pillow; skipping the PyTorch parity half of this test \
             (set MDD_TORCH_PYTHON to a Python with them)"
        );
        return;
    }
    let mut cmd = Command::new(&python);
    cmd.arg(repo_file("bench/monodepth2_parity.py"))
        .arg("--model")
        .arg(&model)
        .arg("--pred")
        .arg(&pred)
        .args(&paths);
    let o = cmd.output().expect("run the parity script");
    println!("{}", String::from_utf8_lossy(&o.stdout));
    assert!(o.status.success(), "PyTorch parity: {}", text(&o));
}
