//! The `.pth` reader on files PyTorch itself wrote (`tests/fixtures/make_torch_pth_fixture.py`: the zip layout
//! and the legacy stream, the same dict in both), and the writer read back by that reader: names, order,
//! dtypes, shapes, values and the plain ints and bools.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use mdd_common::torch_pth::{read_state_dict, write_state_dict, PthError, PthValue, StateDict};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests")
        .join("fixtures")
        .join(name)
}

fn f32s(sd: &StateDict, name: &str) -> (Vec<usize>, Vec<f32>) {
    let t = sd
        .tensor(name)
        .unwrap_or_else(|| panic!("{name} is missing"));
    assert_eq!(t.dtype(), DType::F32, "{name}");
    (
        t.dims().to_vec(),
        t.flatten_all().unwrap().to_vec1().unwrap(),
    )
}

/// The dict the fixture script documents.
fn check_fixture_dict(sd: &StateDict) {
    let names: Vec<&str> = sd.entries.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "a.weight",
            "a.num_batches_tracked",
            "b.view",
            "height",
            "width",
            "use_stereo",
            "c.big"
        ]
    );
    let (dims, v) = f32s(sd, "a.weight");
    assert_eq!(dims, [2, 3]);
    assert_eq!(v, [-1.0, -0.5, 0.0, 0.5, 1.0, 1.5]);
    let n = sd.tensor("a.num_batches_tracked").unwrap();
    assert_eq!(n.dtype(), DType::I64);
    assert_eq!(n.dims(), &[] as &[usize]);
    assert_eq!(n.to_scalar::<i64>().unwrap(), 7);
    let (dims, v) = f32s(sd, "b.view");
    assert_eq!(dims, [4]);
    assert_eq!(
        v,
        [0.5, 0.75, 1.0, 1.25],
        "the view starts at storage offset 2"
    );
    assert!(matches!(sd.get("height"), Some(PthValue::Int(192))));
    assert!(matches!(sd.get("width"), Some(PthValue::Int(640))));
    assert!(matches!(sd.get("use_stereo"), Some(PthValue::Bool(false))));
    let (dims, v) = f32s(sd, "c.big");
    assert_eq!(dims, [1, 2, 1, 3]);
    assert_eq!(v, [0.0, -1.0, -2.0, -3.0, -4.0, -5.0]);
}

#[test]
fn reads_the_zip_layout_torch_saves() {
    check_fixture_dict(&read_state_dict(&fixture("torch_zip.pth")).expect("read"));
}

#[test]
fn reads_the_legacy_layout_of_pytorch_before_1_6() {
    check_fixture_dict(&read_state_dict(&fixture("torch_legacy.pth")).expect("read"));
}

#[test]
fn written_files_read_back_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("encoder.pth");
    let dev = Device::Cpu;
    let mut sd = StateDict::new();
    let w = Tensor::from_vec(
        (0..24).map(|i| i as f32 * 0.1 - 1.0).collect::<Vec<_>>(),
        (2, 3, 2, 2),
        &dev,
    )
    .unwrap();
    sd.push("encoder.conv1.weight", PthValue::Tensor(w.clone()));
    sd.push(
        "encoder.bn1.num_batches_tracked",
        PthValue::Tensor(Tensor::new(123_456_789_012i64, &dev).unwrap()),
    );
    sd.push("height", PthValue::Int(192));
    sd.push("big", PthValue::Int(1i64 << 40));
    sd.push("use_stereo", PthValue::Bool(true));
    // More entries than one SETITEMS batch holds.
    for i in 0..1100 {
        sd.push(
            format!("bias.{i}"),
            PthValue::Tensor(Tensor::new(&[i as f32], &dev).unwrap()),
        );
    }
    write_state_dict(&path, &sd).expect("write");
    assert!(!dir.path().join("encoder.pth.partial").exists());

    let back = read_state_dict(&path).expect("read back");
    assert_eq!(back.len(), sd.len());
    for ((n1, _), (n2, _)) in back.entries.iter().zip(&sd.entries) {
        assert_eq!(n1, n2, "key order");
    }
    let (dims, v) = f32s(&back, "encoder.conv1.weight");
    assert_eq!(dims, [2, 3, 2, 2]);
    assert_eq!(v, w.flatten_all().unwrap().to_vec1::<f32>().unwrap());
    let n = back.tensor("encoder.bn1.num_batches_tracked").unwrap();
    assert_eq!(n.to_scalar::<i64>().unwrap(), 123_456_789_012);
    assert!(matches!(back.get("height"), Some(PthValue::Int(192))));
    assert!(matches!(back.get("big"), Some(PthValue::Int(v)) if *v == 1i64 << 40));
    assert!(matches!(back.get("use_stereo"), Some(PthValue::Bool(true))));
    assert_eq!(f32s(&back, "bias.1099").1, [1099.0]);

    // The archive's records, as torch.save names them, data aligned to 64 bytes.
    let mut zip = zip::ZipArchive::new(std::fs::File::open(&path).unwrap()).unwrap();
    let names: Vec<String> = zip.file_names().map(|n| n.unwrap().into_owned()).collect();
    for want in [
        "encoder/data.pkl",
        "encoder/byteorder",
        "encoder/version",
        "encoder/data/0",
        "encoder/data/1101",
    ] {
        assert!(names.iter().any(|n| n == want), "{want} in {names:?}");
    }
    for i in 0..zip.len() {
        let f = zip.by_index(i).unwrap();
        assert_eq!(f.compression(), zip::CompressionMethod::Stored);
        assert_eq!(f.data_start().unwrap() % 64, 0, "{:?}", f.name());
    }
}

#[test]
fn other_files_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let junk = dir.path().join("junk.pth");
    std::fs::write(&junk, b"not a torch file at all").unwrap();
    let err = read_state_dict(&junk).unwrap_err();
    assert!(matches!(err, PthError::NotPth { .. }), "{err}");
    assert!(
        err.to_string().contains("junk.pth") && !err.to_string().contains("at all"),
        "{err}"
    );

    // A legacy file cut inside its storages.
    let legacy = std::fs::read(fixture("torch_legacy.pth")).unwrap();
    let cut = dir.path().join("cut.pth");
    std::fs::write(&cut, &legacy[..legacy.len() - 10]).unwrap();
    let err = read_state_dict(&cut).unwrap_err();
    assert!(matches!(err, PthError::Corrupt { .. }), "{err}");

    // A zip archive without data.pkl.
    let zip_path = dir.path().join("empty.pth");
    let mut z = zip::ZipWriter::new(std::fs::File::create(&zip_path).unwrap());
    z.start_file("x/other", zip::write::SimpleFileOptions::default())
        .unwrap();
    std::io::Write::write_all(&mut z, b"1").unwrap();
    z.finish().unwrap();
    let err = read_state_dict(&zip_path).unwrap_err();
    assert!(err.to_string().contains("data.pkl"), "{err}");
}

/// The writer's file as an independent reader sees it: `tests/tools/read_pth.py`, Python's standard library
/// only (zipfile + a restricted Unpickler that accepts what `torch.load(weights_only=True)` accepts).
#[test]
fn written_files_read_by_an_independent_python_reader() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("depth.pth");
    let dev = Device::Cpu;
    let mut sd = StateDict::new();
    let w: Vec<f32> = (0..30).map(|i| (i as f32 - 7.5) / 3.0).collect();
    sd.push(
        "decoder.0.conv.conv.weight",
        PthValue::Tensor(Tensor::from_vec(w.clone(), (1, 2, 3, 5), &dev).unwrap()),
    );
    sd.push(
        "decoder.0.conv.conv.bias",
        PthValue::Tensor(Tensor::new(&[0.25f32], &dev).unwrap()),
    );
    sd.push(
        "encoder.bn1.num_batches_tracked",
        PthValue::Tensor(Tensor::new(-3i64, &dev).unwrap()),
    );
    sd.push("height", PthValue::Int(192));
    sd.push("width", PthValue::Int(1 << 33));
    sd.push("use_stereo", PthValue::Bool(false));
    write_state_dict(&path, &sd).expect("write");

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/tools/read_pth.py");
    let out = std::process::Command::new("python3")
        .arg(&script)
        .arg(&path)
        .output()
        .expect("python3 runs (CI has it; the reader needs no package)");
    assert!(
        out.status.success(),
        "read_pth.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let want = serde_json::json!([
        ["decoder.0.conv.conv.weight", {"dtype": "float32", "shape": [1, 2, 3, 5], "values": w}],
        ["decoder.0.conv.conv.bias", {"dtype": "float32", "shape": [1], "values": [0.25]}],
        ["encoder.bn1.num_batches_tracked", {"dtype": "int64", "shape": [], "values": [-3]}],
        ["height", 192],
        ["width", 1u64 << 33],
        ["use_stereo", false]
    ]);
    // Values go through Python floats and JSON: compare them as f32.
    let (got, want) = (v.as_array().unwrap(), want.as_array().unwrap());
    assert_eq!(got.len(), want.len(), "{v}");
    for (g, w) in got.iter().zip(want) {
        assert_eq!(g[0], w[0], "names in order");
        match (&g[1]["values"], &w[1]["values"]) {
            (serde_json::Value::Array(gv), serde_json::Value::Array(wv)) => {
                assert_eq!(g[1]["dtype"], w[1]["dtype"], "{}", w[0]);
                assert_eq!(g[1]["shape"], w[1]["shape"], "{}", w[0]);
                let gv: Vec<f32> = gv.iter().map(|x| x.as_f64().unwrap() as f32).collect();
                let wv: Vec<f32> = wv.iter().map(|x| x.as_f64().unwrap() as f32).collect();
                assert_eq!(gv, wv, "{}", w[0]);
            }
            _ => assert_eq!(g[1], w[1], "{}", w[0]),
        }
    }
}
