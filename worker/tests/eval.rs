//! `worker eval` end to end: saved predictions against a gt_depths.npz (table and JSON), a checkpoint over
//! the test list of a synthetic dataset written the way `worker synth` writes it (with `--save-pred`, whose
//! disparities evaluate to the same metrics through `--pred`), and a checkpoint on a Cityscapes tree.

mod support;

use std::collections::BTreeMap;

use mdd_common::data::synthetic::writer::write_dataset;
use mdd_common::data::SyntheticConfig;
use mdd_common::evaluate_saved::evaluate_saved_files;
use mdd_common::metrics::{EvalOptions, EvalSplit, DEPTH_METRIC_NAMES};
use mdd_common::npy::{write_npy, write_npz, NpyArray, NpyData};
use support::{text, tiny_checkpoint, worker, TempDir};

fn json(o: &std::process::Output) -> serde_json::Value {
    assert!(o.status.success(), "{}", text(o));
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("not JSON ({e}):\n{}", text(o)))
}

#[test]
fn saved_predictions_table_and_json() {
    let tmp = TempDir::new("eval-saved");
    let (pred, gt) = (
        tmp.path().join("pred.npy"),
        tmp.path().join("gt_depths.npz"),
    );
    // Two 4×6 disparity maps against two 8×12 ground-truth maps of 2..13 m.
    let disp: Vec<f32> = (0..48).map(|i| 0.05 + 0.01 * (i % 7) as f32).collect();
    write_npy(
        &pred,
        &NpyArray::new("pred", vec![2, 4, 6], NpyData::F32(disp)).unwrap(),
    )
    .unwrap();
    let depth: Vec<f32> = (0..192).map(|i| 2.0 + (i % 12) as f32).collect();
    let mut arrays = BTreeMap::new();
    arrays.insert(
        "data".to_string(),
        NpyArray::new("data", vec![2, 8, 12], NpyData::F32(depth)).unwrap(),
    );
    write_npz(&gt, &arrays).unwrap();

    let (p, g) = (pred.to_str().unwrap(), gt.to_str().unwrap());
    let o = worker(&["eval", "--pred", p, "--gt", g, "--eval-split", "other"]);
    assert!(o.status.success(), "{}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("abs_rel") && out.contains("Scaling ratios"),
        "{out}"
    );

    let v = json(&worker(&[
        "eval",
        "--pred",
        p,
        "--gt",
        g,
        "--eval-split",
        "other",
        "--json",
    ]));
    let want = evaluate_saved_files(&pred, &gt, &EvalOptions::mono(EvalSplit::Other)).unwrap();
    assert_eq!(v["images"], 2);
    assert!(
        (v["depth"]["abs_rel"].as_f64().unwrap() - want.mean.abs_rel).abs() < 1e-12,
        "{v}"
    );
    assert_eq!(v["options"]["median_scaling"], true);

    let v = json(&worker(&[
        "eval",
        "--pred",
        p,
        "--gt",
        g,
        "--eval-split",
        "other",
        "--eval-stereo",
        "--json",
    ]));
    let want = evaluate_saved_files(&pred, &gt, &EvalOptions::stereo(EvalSplit::Other)).unwrap();
    assert!(
        (v["depth"]["rmse"].as_f64().unwrap() - want.mean.rmse).abs() < 1e-12,
        "{v}"
    );
    assert_eq!(v["options"]["scale"], 5.4);

    let o = worker(&[
        "eval",
        "--pred",
        p,
        "--gt",
        tmp.path().join("nope.npz").to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && text(&o).contains("nope.npz"),
        "{}",
        text(&o)
    );
}

#[test]
fn checkpoint_on_a_synthetic_test_list() {
    let tmp = TempDir::new("eval-ckpt");
    let ckpt = tiny_checkpoint(tmp.path());
    let data = tmp.path().join("data");
    let cfg = SyntheticConfig {
        drives: 2,
        frames_per_drive: 5,
        width: 128,
        height: 64,
        seed: 3,
        ..SyntheticConfig::default()
    };
    write_dataset(&cfg, &data, &|_, _| {}).expect("synthetic dataset");
    let (c, d) = (ckpt.to_str().unwrap(), data.to_str().unwrap());

    let v = json(&worker(&[
        "eval",
        "--checkpoint",
        c,
        "--data",
        d,
        "--split",
        "test",
        "--json",
    ]));
    assert_eq!(v["images"], 3, "{v}");
    assert_eq!(v["mode"], "checkpoint");
    for key in DEPTH_METRIC_NAMES {
        assert!(
            v["depth"][key].as_f64().is_some_and(f64::is_finite),
            "{key}: {v}"
        );
    }
    assert!(
        v["uncertainty"]["rmse"]["ause"]
            .as_f64()
            .is_some_and(f64::is_finite),
        "{v}"
    );
    assert_eq!(v["checkpoint"]["branch"], "sup");

    let v = json(&worker(&[
        "eval",
        "--checkpoint",
        c,
        "--data",
        d,
        "--split",
        "val",
        "--limit",
        "1",
        "--post-process",
        "--median-scaling",
        "--json",
    ]));
    assert_eq!(v["images"], 1, "{v}");
    assert_eq!(v["post_process"], true);
    assert_eq!(v["options"]["median_scaling"], true);

    let o = worker(&["eval", "--checkpoint", c, "--data", d, "--split", "test"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("AUSE"),
        "{}",
        text(&o)
    );

    let o = worker(&[
        "eval",
        "--checkpoint",
        c,
        "--data",
        tmp.path().to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && text(&o).contains("splits"),
        "{}",
        text(&o)
    );
}

#[test]
fn save_pred_round_trips_and_cityscapes_evaluates() {
    let tmp = TempDir::new("eval-savepred");
    let ckpt = tiny_checkpoint(tmp.path());
    let data = tmp.path().join("data");
    let cfg = SyntheticConfig {
        drives: 2,
        frames_per_drive: 5,
        width: 128,
        height: 64,
        seed: 4,
        ..SyntheticConfig::default()
    };
    write_dataset(&cfg, &data, &|_, _| {}).expect("synthetic dataset");
    let pred = tmp.path().join("disps.npy");
    let (c, d, p) = (
        ckpt.to_str().unwrap(),
        data.to_str().unwrap(),
        pred.to_str().unwrap(),
    );
    let v = json(&worker(&[
        "eval",
        "--checkpoint",
        c,
        "--data",
        d,
        "--split",
        "test",
        "--eval-split",
        "eigen",
        "--protocol",
        "dense",
        "--scale",
        "1",
        "--save-pred",
        p,
        "--json",
    ]));
    // Monodepth2's --save_pred_disps: float32 N x H x W at the network's 64 x 64, disp_to_depth's range.
    let a = mdd_common::npy::read_npy(&pred).expect("saved disparities");
    assert_eq!(a.shape, vec![3, 64, 64]);
    let disps = a.as_f32().expect("float32");
    assert!(
        disps.iter().all(|x| (0.01..=10.0).contains(x)),
        "scaled disparities"
    );
    // The saved disparities, evaluated as Monodepth2's saved predictions with the same protocol, give the
    // checkpoint's metrics scored on the same dense ground truth (`--protocol dense`; up to its storage: the
    // checkpoint path reads the dense PNGs at 1/256 m steps, gt_depths.npz holds float32).
    let gt = data.join("splits").join("synthetic").join("gt_depths.npz");
    let w = json(&worker(&[
        "eval",
        "--pred",
        p,
        "--gt",
        gt.to_str().unwrap(),
        "--eval-split",
        "eigen",
        "--disable-median-scaling",
        "--json",
    ]));
    for key in DEPTH_METRIC_NAMES {
        let (x, y) = (
            v["depth"][key].as_f64().unwrap(),
            w["depth"][key].as_f64().unwrap(),
        );
        assert!(
            (x - y).abs() <= 2e-3 * x.abs().max(1e-2),
            "{key}: {x} vs {y}"
        );
    }

    // A Cityscapes tree of one 64 x 32 frame: the loader crops 24 rows; the mask, median scaling.
    let cs = tmp.path().join("cityscapes");
    let dir = |folder: &str| {
        let d = cs.join(folder).join("val").join("aachen");
        std::fs::create_dir_all(&d).unwrap();
        d
    };
    let stem = "aachen_000000_000019";
    image::RgbImage::from_fn(64, 32, |x, y| {
        image::Rgb([(x * 4) as u8, (y * 8) as u8, 90])
    })
    .save(dir("leftImg8bit").join(format!("{stem}_leftImg8bit.png")))
    .unwrap();
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(64, 32, |x, _| {
        image::Luma([257 + 64 * x as u16])
    })
    .save(dir("disparity").join(format!("{stem}_disparity.png")))
    .unwrap();
    std::fs::write(
        dir("camera").join(format!("{stem}_camera.json")),
        r#"{"extrinsic": {"baseline": 0.2}, "intrinsic": {"fx": 100.0, "fy": 100.0, "u0": 32.0, "v0": 16.0}}"#,
    )
    .unwrap();
    let v = json(&worker(&[
        "eval",
        "--checkpoint",
        c,
        "--data",
        cs.to_str().unwrap(),
        "--format",
        "cityscapes",
        "--split",
        "val",
        "--json",
    ]));
    assert_eq!(v["images"], 1, "{v}");
    assert_eq!(v["options"]["split"], "cityscapes", "{v}");
    assert_eq!(v["options"]["median_scaling"], true, "{v}");
    assert!(
        v["depth"]["abs_rel"].as_f64().is_some_and(f64::is_finite),
        "{v}"
    );
}
