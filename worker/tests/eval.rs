//! `worker eval` end to end: saved predictions against a gt_depths.npz (table and JSON), and a checkpoint over
//! the test list of a synthetic dataset written the way `worker synth` writes it.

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
