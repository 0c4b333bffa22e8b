//! Loading torchvision-named ResNet18 weights into the encoders, from the tiny `.safetensors` and `.pth`
//! fixtures that `tests/fixtures/make_pretrained_fixture.py` writes (4 channels per stage: our encoder at
//! `encoder_width = 0.005`). The expected values are recomputed here from the formula the script documents.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use mdd_common::init::SeededVarMap;
use mdd_common::model::{DepthNet, DepthNetConfig, PoseNet};
use mdd_common::pretrained::{load_pretrained_encoder, read_state_dict, PretrainedError};

const TINY_WIDTH: f64 = 0.005;
/// Tensors of an encoder: conv1 + bn1 (5), 16 block convs and bns (16 + 64), 3 downsample pairs (3 + 12).
const ENCODER_TENSORS: usize = 100;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests")
        .join("fixtures")
        .join(name)
}

/// The script's h(name) = Σ (k + 1)·b_k mod 65521.
fn name_hash(name: &str) -> usize {
    name.bytes()
        .enumerate()
        .map(|(k, b)| (k + 1) * b as usize)
        .sum::<usize>()
        % 65521
}

/// Element i of the fixture's tensor `name`: ((h + 17 i) mod 1024 − 512)/1024, plus 1 for running_var.
fn expected(name: &str, n: usize) -> Vec<f32> {
    let h = name_hash(name);
    (0..n)
        .map(|i| {
            let v = (((h + 17 * i) % 1024) as f32 - 512.0) / 1024.0;
            if name.ends_with("running_var") {
                1.0 + v
            } else {
                v
            }
        })
        .collect()
}

fn depth_net(width: f64) -> (SeededVarMap, DepthNet) {
    let vars = SeededVarMap::new(3);
    let net = DepthNet::new(
        &DepthNetConfig {
            encoder_width: width,
            decoder_width: 0.25,
            num_scales: 4,
        },
        vars.var_builder(DType::F32, &Device::Cpu),
    )
    .expect("network");
    (vars, net)
}

fn values_under(vars: &SeededVarMap, prefix: &str) -> BTreeMap<String, Vec<f32>> {
    let data = vars.varmap().data().lock().expect("lock");
    data.iter()
        .filter_map(|(n, v)| {
            let short = n.strip_prefix(prefix)?;
            let flat: Vec<f32> = v.as_tensor().flatten_all().ok()?.to_vec1().ok()?;
            Some((short.to_string(), flat))
        })
        .collect()
}

fn check_loaded(vars: &SeededVarMap, prefix: &str, input_frames: usize) {
    let loaded = values_under(vars, prefix);
    assert_eq!(loaded.len(), ENCODER_TENSORS, "{prefix} variables");
    for (name, got) in &loaded {
        let want = if name == "conv1.weight" && input_frames > 1 {
            // [4, 3n, 7, 7]: for each output channel, the file's 3·49 values n times, each divided by n.
            let file = expected(name, 4 * 3 * 49);
            let mut w = Vec::new();
            for o in 0..4 {
                for _ in 0..input_frames {
                    w.extend(
                        file[o * 147..(o + 1) * 147]
                            .iter()
                            .map(|v| v / input_frames as f32),
                    );
                }
            }
            w
        } else {
            expected(name, got.len())
        };
        assert_eq!(got, &want, "{prefix}{name}");
    }
}

#[test]
fn safetensors_fixture_lands_in_the_named_parameters() {
    let (vars, _net) = depth_net(TINY_WIDTH);
    let decoders_before = values_under(&vars, "depth.");
    let n = load_pretrained_encoder(&vars, "encoder", &fixture("resnet18_tiny.safetensors"), 1)
        .expect("load");
    assert_eq!(n, ENCODER_TENSORS);
    check_loaded(&vars, "encoder.", 1);
    assert_eq!(
        values_under(&vars, "depth."),
        decoders_before,
        "decoder untouched"
    );
}

#[test]
fn pth_fixture_lands_in_the_named_parameters() {
    let (vars, _net) = depth_net(TINY_WIDTH);
    let n =
        load_pretrained_encoder(&vars, "encoder", &fixture("resnet18_tiny.pth"), 1).expect("load");
    assert_eq!(n, ENCODER_TENSORS);
    check_loaded(&vars, "encoder.", 1);
}

#[test]
fn both_files_hold_the_same_state_dict() {
    let a = read_state_dict(&fixture("resnet18_tiny.safetensors")).expect("safetensors");
    let b = read_state_dict(&fixture("resnet18_tiny.pth")).expect("pth");
    assert_eq!(a.len(), 122);
    assert_eq!(a.len(), b.len());
    for (name, ta) in &a {
        let tb = &b[name];
        assert_eq!(ta.dims(), tb.dims(), "{name}");
        let fa: Vec<f64> = ta
            .to_dtype(DType::F64)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let fb: Vec<f64> = tb
            .to_dtype(DType::F64)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_eq!(fa, fb, "{name}");
    }
    assert_eq!(a["conv1.weight"].dtype(), DType::F16);
    assert_eq!(b["conv1.weight"].dtype(), DType::F32);
    assert_eq!(b["bn1.num_batches_tracked"].dtype(), DType::I64);
}

#[test]
fn pose_encoder_conv1_is_tiled_and_halved() {
    let vars = SeededVarMap::new(5);
    let _pose = PoseNet::new(TINY_WIDTH, 0.25, vars.var_builder(DType::F32, &Device::Cpu))
        .expect("pose net");
    let n = load_pretrained_encoder(&vars, "pose_encoder", &fixture("resnet18_tiny.pth"), 2)
        .expect("load");
    assert_eq!(n, ENCODER_TENSORS);
    check_loaded(&vars, "pose_encoder.", 2);
}

#[test]
fn loaded_encoder_runs_and_is_deterministic() {
    let (vars_a, net_a) = depth_net(TINY_WIDTH);
    let (vars_b, net_b) = {
        let vars = SeededVarMap::new(99);
        let net = DepthNet::new(
            &DepthNetConfig {
                encoder_width: TINY_WIDTH,
                decoder_width: 0.25,
                num_scales: 4,
            },
            vars.var_builder(DType::F32, &Device::Cpu),
        )
        .expect("network");
        (vars, net)
    };
    load_pretrained_encoder(&vars_a, "encoder", &fixture("resnet18_tiny.pth"), 1).expect("load a");
    load_pretrained_encoder(&vars_b, "encoder", &fixture("resnet18_tiny.safetensors"), 1)
        .expect("load b");
    let x = Tensor::rand(0f32, 1f32, (1, 3, 64, 64), &Device::Cpu).expect("input");
    let fa = net_a.encoder.features(&x, false).expect("features a");
    let fb = net_b.encoder.features(&x, false).expect("features b");
    // Different seeds, same pretrained encoder: the features agree.
    for (a, b) in fa.iter().zip(&fb) {
        let d: f32 = (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar()
            .unwrap();
        assert!(d < 1e-5, "feature difference {d}");
    }
}

#[test]
fn full_width_file_into_a_narrow_encoder_names_the_shape_problem() {
    // The fixture is 4 channels wide; an encoder of width 0.0625 has 4/4/8/16/32.
    let (vars, _net) = depth_net(0.0625);
    let before = values_under(&vars, "encoder.");
    let err = load_pretrained_encoder(&vars, "encoder", &fixture("resnet18_tiny.safetensors"), 1)
        .unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, PretrainedError::Shape(_)), "{msg}");
    assert!(
        msg.contains("resnet18_tiny.safetensors") && msg.contains("encoder_width"),
        "{msg}"
    );
    assert_eq!(
        values_under(&vars, "encoder."),
        before,
        "nothing changed on error"
    );
}

#[test]
fn pose_conv1_with_wrong_frame_count_is_refused() {
    let vars = SeededVarMap::new(5);
    let _pose = PoseNet::new(TINY_WIDTH, 0.25, vars.var_builder(DType::F32, &Device::Cpu))
        .expect("pose net");
    let err = load_pretrained_encoder(&vars, "pose_encoder", &fixture("resnet18_tiny.pth"), 1)
        .unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("conv1.weight") && msg.contains("input_frames"),
        "{msg}"
    );
}

fn temp_dir(tag: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(&format!("mdd-pretrained-{tag}-"))
        .tempdir()
        .expect("temp dir")
}

/// Rewrites the safetensors fixture with `edit` applied to its tensors.
fn edited_fixture(
    tag: &str,
    edit: impl FnOnce(&mut BTreeMap<String, Tensor>),
) -> (tempfile::TempDir, PathBuf) {
    let mut tensors: BTreeMap<String, Tensor> =
        read_state_dict(&fixture("resnet18_tiny.safetensors"))
            .expect("fixture")
            .into_iter()
            .collect();
    edit(&mut tensors);
    let dir = temp_dir(tag);
    let path = dir.path().join("edited.safetensors");
    candle_core::safetensors::save(&tensors.into_iter().collect(), &path).expect("save");
    (dir, path)
}

#[test]
fn missing_tensor_is_named() {
    let (_dir, path) = edited_fixture("missing", |t| {
        t.remove("layer4.1.bn2.running_mean");
    });
    let (vars, _net) = depth_net(TINY_WIDTH);
    let err = load_pretrained_encoder(&vars, "encoder", &path, 1).unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(err, PretrainedError::Missing { count: 1, .. }),
        "{msg}"
    );
    assert!(msg.contains("layer4.1.bn2.running_mean"), "{msg}");
}

#[test]
fn tensor_of_another_architecture_is_named() {
    let (_dir, path) = edited_fixture("unexpected", |t| {
        let w = t["layer1.1.conv1.weight"].clone();
        t.insert("layer1.2.conv1.weight".into(), w);
    });
    let (vars, _net) = depth_net(TINY_WIDTH);
    let err = load_pretrained_encoder(&vars, "encoder", &path, 1).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, PretrainedError::Unexpected { .. }), "{msg}");
    assert!(msg.contains("layer1.2.conv1.weight"), "{msg}");
}

#[test]
fn unreadable_and_unknown_files_are_named() {
    let (vars, _net) = depth_net(TINY_WIDTH);
    let tmp = temp_dir("bad");
    let dir = tmp.path();
    let missing = dir.join("nope.pth");
    let err = load_pretrained_encoder(&vars, "encoder", &missing, 1).unwrap_err();
    assert!(err.to_string().contains("nope.pth"), "{err}");

    let corrupt = dir.join("corrupt.pth");
    std::fs::write(&corrupt, b"not a zip archive").expect("write");
    let err = load_pretrained_encoder(&vars, "encoder", &corrupt, 1).unwrap_err();
    assert!(
        matches!(err, PretrainedError::Read { .. }) && err.to_string().contains("corrupt.pth"),
        "{err}"
    );

    let npz = dir.join("weights.npz");
    std::fs::write(&npz, b"x").expect("write");
    let err = load_pretrained_encoder(&vars, "encoder", &npz, 1).unwrap_err();
    assert!(
        matches!(err, PretrainedError::UnknownFormat { .. }),
        "{err}"
    );

    let err = load_pretrained_encoder(&vars, "no_such_net", &fixture("resnet18_tiny.pth"), 1)
        .unwrap_err();
    assert!(matches!(err, PretrainedError::NoVariables { .. }), "{err}");
}

/// The job-spec path: `[encoder] pretrained = FILE` (or `model.pretrained`) initialises the encoder of the
/// branch a worker trains, and the pose network's encoder of an unsup branch (conv1 tiled over two frames).
#[test]
fn job_spec_encoder_pretrained_initialises_the_trainers_encoders() {
    use mdd_common::checkpoint;
    use mdd_common::spec::{Branch, JobSpec};
    use mdd_common::train::BranchTrainer;
    for file in ["resnet18_tiny.safetensors", "resnet18_tiny.pth"] {
        let path = fixture(file);
        let text = format!(
            "name = \"pretrained\"\n[dataset]\nwidth = 64\nheight = 64\n[model]\nencoder_width = {TINY_WIDTH}\n\
             decoder_width = 0.25\n[schedule]\nbatch_size = 1\n[encoder]\npretrained = {:?}\n",
            path.display().to_string()
        );
        let spec = JobSpec::from_toml(&text).expect("spec");
        spec.validate(&[]).expect("valid");
        assert_eq!(spec.model.pretrained.as_deref(), Some(path.as_path()));
        for branch in [Branch::Sup, Branch::Unsup] {
            let trainer = BranchTrainer::new(&spec, branch, &Device::Cpu).expect("trainer");
            let ck = checkpoint::decode(&trainer.save_checkpoint().expect("save")).expect("decode");
            let model = ck.group("model/");
            let mut seen = 0;
            for (name, t) in &model {
                let (frames, short) = if let Some(s) = name.strip_prefix("encoder.") {
                    (1, s)
                } else if let Some(s) = name.strip_prefix("pose_encoder.") {
                    (2, s)
                } else {
                    continue;
                };
                let got: Vec<f32> = t.flatten_all().unwrap().to_vec1().unwrap();
                let want = if short == "conv1.weight" && frames == 2 {
                    let f = expected(short, 4 * 3 * 49);
                    (0..4)
                        .flat_map(|o| {
                            let row: Vec<f32> =
                                f[o * 147..(o + 1) * 147].iter().map(|v| v / 2.0).collect();
                            [row.clone(), row].concat()
                        })
                        .collect()
                } else {
                    expected(short, got.len())
                };
                assert_eq!(got, want, "{file} {branch:?} {name}");
                seen += 1;
            }
            let want_seen = if branch == Branch::Unsup {
                2 * ENCODER_TENSORS
            } else {
                ENCODER_TENSORS
            };
            assert_eq!(
                seen, want_seen,
                "{file} {branch:?}: encoder tensors checked"
            );
        }
    }
}
