//! Monodepth2's model files both ways: a full-width branch checkpoint exported as `encoder.pth`, `depth.pth`,
//! `uncertainty.pth` (and the pose files), read back with the `.pth` reader and checked entry by entry against
//! Monodepth2's layout and the checkpoint's values; then a job initialised from those files
//! (`model.init_monodepth2`), whose trainer holds the imported weights (and a fresh log σ decoder).

use std::collections::BTreeMap;
use std::path::Path;

use candle_core::{DType, Device};
use mdd_common::checkpoint;
use mdd_common::monodepth2::layout::{self, Source};
use mdd_common::monodepth2::{export_checkpoint, Monodepth2Error};
use mdd_common::spec::{Branch, JobSpec};
use mdd_common::torch_pth::{read_state_dict, write_state_dict, PthValue, StateDict};
use mdd_common::train::{BranchTrainer, TrainError};

/// A full-width job (Monodepth2's shape) with the given kind/mode and seed.
fn spec(kind: &str, seed: u64, extra: &str) -> JobSpec {
    JobSpec::from_toml(&format!(
        "kind = \"{kind}\"\nseed = {seed}\n[dataset]\nwidth = 128\nheight = 64\n{extra}"
    ))
    .expect("spec")
}

/// The checkpoint's `model/` tensors as f32 vectors.
fn model_tensors(bytes: &[u8]) -> BTreeMap<String, Vec<f32>> {
    let ck = checkpoint::decode(bytes).expect("decode");
    ck.group("model/")
        .into_iter()
        .map(|(n, t)| (n.to_string(), t.flatten_all().unwrap().to_vec1().unwrap()))
        .collect()
}

fn values(sd: &StateDict, name: &str) -> Vec<f32> {
    let t = sd.tensor(name).unwrap_or_else(|| panic!("{name} missing"));
    assert_eq!(t.dtype(), DType::F32, "{name}");
    t.flatten_all().unwrap().to_vec1().unwrap()
}

/// Every entry of `file` is the layout's, in its order, with the checkpoint's value.
fn check_file(
    dir: &Path,
    file: &str,
    entries: &[layout::Entry],
    ours: &BTreeMap<String, Vec<f32>>,
    step: i64,
) -> StateDict {
    let sd = read_state_dict(&dir.join(file)).expect("read");
    let names: Vec<&str> = sd
        .entries
        .iter()
        .map(|(n, _)| n.as_str())
        .take(entries.len())
        .collect();
    let want: Vec<&str> = entries.iter().map(|e| e.name.as_str()).collect();
    assert_eq!(names, want, "{file}: Monodepth2's key order");
    for e in entries {
        let t = sd.tensor(&e.name).unwrap();
        assert_eq!(t.dims(), e.shape.as_slice(), "{file}: {}", e.name);
        match &e.source {
            Source::Var(n) => assert_eq!(
                values(&sd, &e.name),
                ours[n.as_str()],
                "{file}: {} = {n}",
                e.name
            ),
            Source::BatchesTracked => {
                assert_eq!(t.dtype(), DType::I64);
                assert_eq!(t.to_scalar::<i64>().unwrap(), step);
            }
            Source::Classifier => assert!(values(&sd, &e.name).iter().all(|v| *v == 0.0)),
        }
    }
    sd
}

#[test]
fn export_writes_monodepth2s_files_and_a_job_starts_from_them() {
    let dev = Device::Cpu;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("weights_0");

    // The unsup branch of an MS job: depth net, σ decoder and the pose network.
    let source = spec("unsup_only", 7, "");
    let trainer = BranchTrainer::new(&source, Branch::Unsup, &dev).expect("trainer");
    let bytes = trainer.save_checkpoint().expect("checkpoint");
    let ours = model_tensors(&bytes);
    let files = export_checkpoint(&bytes, &out).expect("export");
    let names: Vec<String> = files
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names,
        [
            "encoder.pth",
            "depth.pth",
            "uncertainty.pth",
            "pose_encoder.pth",
            "pose.pth"
        ]
    );

    let enc = check_file(
        &out,
        "encoder.pth",
        &layout::encoder("encoder", 1),
        &ours,
        0,
    );
    let tail: Vec<&str> = enc
        .entries
        .iter()
        .map(|(n, _)| n.as_str())
        .skip(layout::encoder("encoder", 1).len())
        .collect();
    assert_eq!(tail, ["height", "width", "use_stereo"]);
    assert!(matches!(enc.get("height"), Some(PthValue::Int(64))));
    assert!(matches!(enc.get("width"), Some(PthValue::Int(128))));
    assert!(
        matches!(enc.get("use_stereo"), Some(PthValue::Bool(true))),
        "MS trains on stereo pairs"
    );
    check_file(&out, "depth.pth", &layout::depth_decoder("depth"), &ours, 0);
    check_file(
        &out,
        "uncertainty.pth",
        &layout::depth_decoder("sigma"),
        &ours,
        0,
    );
    check_file(
        &out,
        "pose_encoder.pth",
        &layout::encoder("pose_encoder", 2),
        &ours,
        0,
    );
    check_file(&out, "pose.pth", &layout::pose_decoder(), &ours, 0);

    // A mutual job of another seed, initialised from those files: both branches hold the exported depth
    // network; the σ decoder is the fresh one of a job without the files; the unsup branch's pose network is
    // the exported one too.
    let dir_str = out.display().to_string();
    let init = spec(
        "mutual",
        3,
        &format!("[model]\ninit_monodepth2 = \"{dir_str}\"\n"),
    );
    init.validate(&[]).expect("valid");
    let plain = spec("mutual", 3, "");
    for branch in [Branch::Sup, Branch::Unsup] {
        let t = BranchTrainer::new(&init, branch, &dev).expect("trainer from Monodepth2 files");
        let got = model_tensors(&t.save_checkpoint().unwrap());
        let fresh = model_tensors(
            &BranchTrainer::new(&plain, branch, &dev)
                .unwrap()
                .save_checkpoint()
                .unwrap(),
        );
        for (name, v) in &got {
            let imported = name.starts_with("encoder.")
                || name.starts_with("depth.")
                || (branch == Branch::Unsup && name.starts_with("pose"));
            if imported {
                assert_eq!(v, &ours[name], "{branch}: {name} is the exported value");
                // (BatchNorm statistics and the heads' biases start at constants in both.)
                if name.ends_with("conv1.weight") || name.ends_with("conv.weight") {
                    assert_ne!(
                        v, &fresh[name],
                        "{branch}: {name} differs from a fresh init"
                    );
                }
            } else {
                assert_eq!(
                    v, &fresh[name],
                    "{branch}: {name} keeps the job's own initialisation"
                );
            }
        }
    }
}

#[test]
fn export_and_import_refuse_other_shapes_by_name() {
    let dev = Device::Cpu;
    let dir = tempfile::tempdir().unwrap();
    // A quarter-width encoder is not Monodepth2's ResNet18.
    let small =
        JobSpec::from_toml("[model]\nencoder_width = 0.25\n[dataset]\nwidth = 128\nheight = 64\n")
            .unwrap();
    let bytes = BranchTrainer::new(&small, Branch::Sup, &dev)
        .unwrap()
        .save_checkpoint()
        .unwrap();
    let err = export_checkpoint(&bytes, &dir.path().join("x")).unwrap_err();
    assert!(
        matches!(
            err,
            Monodepth2Error::Architecture {
                field: "model.encoder_width",
                ..
            }
        ),
        "{err}"
    );
    assert!(!dir.path().join("x").exists(), "nothing written");

    // The spec refuses a folder for a network of another shape, or without its files.
    let folder = dir.path().join("m2");
    std::fs::create_dir_all(&folder).unwrap();
    let toml = |extra: &str| {
        format!(
            "[dataset]\nwidth = 128\nheight = 64\n[model]\ninit_monodepth2 = \"{}\"\n{extra}",
            folder.display()
        )
    };
    let e = JobSpec::from_toml(&toml("decoder_width = 0.5\n"))
        .unwrap()
        .validate(&[])
        .unwrap_err();
    assert_eq!(e.field, "model.init_monodepth2");
    assert!(e.message.contains("model.decoder_width"), "{}", e.message);
    let e = JobSpec::from_toml(&toml(""))
        .unwrap()
        .validate(&[])
        .unwrap_err();
    assert!(e.message.contains("encoder.pth"), "{}", e.message);

    // A depth.pth with a tensor missing and an encoder.pth of another architecture: refused by name.
    let good = JobSpec::from_toml("[dataset]\nwidth = 128\nheight = 64\n").unwrap();
    let bytes = BranchTrainer::new(&good, Branch::Sup, &dev)
        .unwrap()
        .save_checkpoint()
        .unwrap();
    export_checkpoint(&bytes, &folder).unwrap();
    let mut depth = read_state_dict(&folder.join("depth.pth")).unwrap();
    depth.entries.retain(|(n, _)| n != "decoder.12.conv.weight");
    write_state_dict(&folder.join("depth.pth"), &depth).unwrap();
    let spec = JobSpec::from_toml(&toml("")).unwrap();
    spec.validate(&[]).expect("the files exist");
    let err = match BranchTrainer::new(&spec, Branch::Sup, &dev) {
        Err(TrainError::Monodepth2(e)) => e,
        Err(other) => panic!("{other}"),
        Ok(_) => panic!("a depth.pth without dispconv(2) was accepted"),
    };
    assert!(err.to_string().contains("decoder.12.conv.weight"), "{err}");

    let mut enc = read_state_dict(&folder.join("encoder.pth")).unwrap();
    enc.push(
        "encoder.layer5.0.conv1.weight",
        PthValue::Tensor(candle_core::Tensor::zeros(4, DType::F32, &dev).unwrap()),
    );
    write_state_dict(&folder.join("encoder.pth"), &enc).unwrap();
    let err = BranchTrainer::new(&spec, Branch::Sup, &dev)
        .err()
        .expect("refused");
    assert!(
        err.to_string().contains("encoder.layer5.0.conv1.weight"),
        "{err}"
    );
}
