//! `evaluate_model`: a tiny network over hand-built samples whose ground truth is made from the network's own
//! prediction, so that the metrics are known exactly: with gt = 2·pred and no scaling, abs_rel = 1/2,
//! sq_rel = mean(pred)/2, rmse = sqrt(mean(pred²)), rmse_log = ln 2 and δ1 = δ2 = δ3 = 0 (2 > 1.25³); with
//! median scaling everything is perfect and the ratio is 2.

use std::collections::BTreeMap;

use candle_core::{Device, Tensor};
use mdd_common::data::{DataError, Dataset, DepthMap, FrameId, Image, Sample, Side};
use mdd_common::evaluate::{evaluate_model, evaluate_model_with_progress, EvalError};
use mdd_common::geometry::disp_to_depth;
use mdd_common::metrics::{
    compute_aucs, flip_horizontal, post_process_disparity, prepare_image, resize_inter_linear,
    EvalOptions, EvalSplit, MapView,
};
use mdd_common::model::DepthNet;
use mdd_common::spec::{Branch, JobSpec};
use mdd_common::train::BranchTrainer;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SPEC: &str = r#"
name = "eval-tiny"
kind = "sup_only"
seed = 11
[dataset]
width = 64
height = 64
[model]
encoder_width = 0.125
decoder_width = 0.25
"#;

const N: usize = 64;

struct Samples {
    samples: Vec<Sample>,
}

impl Dataset for Samples {
    fn len(&self) -> usize {
        self.samples.len()
    }
    fn get(&self, index: usize) -> Result<Sample, DataError> {
        self.samples
            .get(index)
            .cloned()
            .ok_or(DataError::IndexOutOfRange {
                index,
                len: self.samples.len(),
            })
    }
    fn name(&self) -> &str {
        "hand-built"
    }
}

fn image(seed: u64) -> Image {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // Smooth colour gradients plus noise, so that the network's output varies over the image.
    let mut data = vec![0.0f32; 3 * N * N];
    for c in 0..3 {
        for y in 0..N {
            for x in 0..N {
                let base =
                    (x as f32 / N as f32) * (c as f32 + 1.0) / 3.0 + (y as f32 / N as f32) * 0.3;
                data[(c * N + y) * N + x] = (base + rng.gen_range(-0.1..0.1f32)).clamp(0.0, 1.0);
            }
        }
    }
    Image {
        c: 3,
        h: N,
        w: N,
        data,
    }
}

fn sample(id: &str, img: Image, gt: Option<DepthMap>) -> Sample {
    let mut frames = BTreeMap::new();
    frames.insert(FrameId::Cur, img);
    let mut k = [[0.0f32; 4]; 4];
    k[0][0] = 50.0;
    k[1][1] = 50.0;
    k[2][2] = 1.0;
    k[3][3] = 1.0;
    Sample {
        id: id.to_string(),
        frames,
        k,
        baseline: 0.54,
        side: Side::Left,
        sparse_depth: None,
        gt_depth: gt,
        instances: None,
    }
}

/// The network's scaled disparity and log σ for `img` (and its mirror image, flipped back, when `flipped`).
fn net_maps(net: &DepthNet, spec: &JobSpec, img: &Image, flipped: bool) -> (Vec<f32>, Vec<f32>) {
    let dev = Device::Cpu;
    let mut x = Tensor::from_vec(img.data.clone(), (1, 3, N, N), &dev).unwrap();
    if flipped {
        x = x.flip(&[3]).unwrap();
    }
    let out = net.forward_t(&x, false).unwrap();
    let (scaled, _) =
        disp_to_depth(&out.disp[0], spec.model.min_depth, spec.model.max_depth).unwrap();
    let mut d: Vec<f32> = scaled.flatten_all().unwrap().to_vec1().unwrap();
    let mut s: Vec<f32> = out.log_sigma[0].flatten_all().unwrap().to_vec1().unwrap();
    if flipped {
        d = flip_horizontal(MapView::new("d", &d, N, N).unwrap());
        s = flip_horizontal(MapView::new("s", &s, N, N).unwrap());
    }
    (d, s)
}

fn depth_times(disp: &[f32], k: f32) -> DepthMap {
    DepthMap {
        h: N,
        w: N,
        data: disp.iter().map(|d| k / d).collect(),
    }
}

fn trainer() -> BranchTrainer {
    let spec = JobSpec::from_toml(SPEC).expect("spec");
    BranchTrainer::new(&spec, Branch::Sup, &Device::Cpu).expect("trainer")
}

fn close(a: f64, b: f64, tol: f64, what: &str) {
    assert!(
        (a - b).abs() <= tol * b.abs().max(1.0),
        "{what}: got {a}, want {b}"
    );
}

#[test]
fn ground_truth_twice_the_prediction_gives_the_hand_worked_metrics() {
    let t = trainer();
    let (net, spec) = (t.net(), t.spec());
    let mut samples = Vec::new();
    let mut preds = Vec::new();
    for i in 0..3 {
        let img = image(i);
        let (d, _) = net_maps(net, spec, &img, false);
        preds.push(d.iter().map(|v| f64::from(1.0 / v)).collect::<Vec<f64>>());
        samples.push(sample(&format!("s{i}"), img, Some(depth_times(&d, 2.0))));
    }
    let data = Samples { samples };
    let dev = Device::Cpu;

    let got = evaluate_model(
        net,
        spec,
        &dev,
        &data,
        0,
        &EvalOptions::metric(EvalSplit::Other),
        false,
    )
    .expect("eval");
    assert_eq!(got.images, 3);
    assert!(got.ratios.is_none());
    let mean = |f: &dyn Fn(&[f64]) -> f64| preds.iter().map(|p| f(p)).sum::<f64>() / 3.0;
    let m = got.depth;
    close(m.abs_rel, 0.5, 1e-5, "abs_rel");
    close(
        m.sq_rel,
        mean(&|p| p.iter().sum::<f64>() / p.len() as f64 / 2.0),
        1e-4,
        "sq_rel",
    );
    close(
        m.rmse,
        mean(&|p| (p.iter().map(|v| v * v).sum::<f64>() / p.len() as f64).sqrt()),
        1e-4,
        "rmse",
    );
    close(m.rmse_log, 2f64.ln(), 1e-5, "rmse_log");
    assert_eq!((m.a1, m.a2, m.a3), (0.0, 0.0, 0.0));
    // Every pixel has relative error 1/2 and is an outlier: removing any of them changes nothing, so the curve
    // equals its oracle (AUSE 0) and is flat at the full-set value v up to the closing 0 at x = 1, whose last
    // trapezoid takes v·(1/50)/2 off the area (AURG = v/100).
    close(got.uncertainty.abs_rel.ause, 0.0, 1e-5, "abs_rel AUSE");
    close(got.uncertainty.abs_rel.aurg, 0.005, 1e-5, "abs_rel AURG");
    close(got.uncertainty.a1.ause, 0.0, 1e-9, "a1 AUSE");
    close(got.uncertainty.a1.aurg, 0.01, 1e-9, "a1 AURG");

    let got = evaluate_model(
        net,
        spec,
        &dev,
        &data,
        0,
        &EvalOptions::mono(EvalSplit::Other),
        false,
    )
    .expect("eval");
    close(got.depth.abs_rel, 0.0, 1e-5, "median-scaled abs_rel");
    assert_eq!(got.depth.a1, 1.0);
    let r = got.ratios.expect("ratios");
    close(r.median, 2.0, 1e-5, "ratio median");
    close(r.std, 0.0, 1e-5, "ratio spread");
}

#[test]
fn post_processing_blends_the_mirrored_prediction() {
    let t = trainer();
    let (net, spec) = (t.net(), t.spec());
    let img = image(7);
    let (l, _) = net_maps(net, spec, &img, false);
    let (r, _) = net_maps(net, spec, &img, true);
    let pp = post_process_disparity(
        MapView::new("l", &l, N, N).unwrap(),
        MapView::new("r", &r, N, N).unwrap(),
    )
    .unwrap();
    let data = Samples {
        samples: vec![sample("pp", img, Some(depth_times(&pp, 2.0)))],
    };
    let opts = EvalOptions::metric(EvalSplit::Other);
    let with = evaluate_model(net, spec, &Device::Cpu, &data, 0, &opts, true).expect("eval");
    close(with.depth.abs_rel, 0.5, 1e-5, "post-processed abs_rel");
    assert!(with.post_process);
    let without = evaluate_model(net, spec, &Device::Cpu, &data, 0, &opts, false).expect("eval");
    assert!(
        (without.depth.abs_rel - 0.5).abs() > 1e-4,
        "{}",
        without.depth.abs_rel
    );
}

#[test]
fn sigma_is_resized_to_the_ground_truth_and_read_at_its_valid_pixels() {
    let t = trainer();
    let (net, spec) = (t.net(), t.spec());
    let img = image(3);
    let (d, s) = net_maps(net, spec, &img, false);
    // Ground truth at another size (96 wide, 80 high) with a hole: a smooth field of 1..30 m.
    let (gw, gh) = (96, 80);
    let mut gt = DepthMap {
        h: gh,
        w: gw,
        data: (0..gw * gh)
            .map(|i| 1.0 + ((i % gw) as f32 * 0.3 + (i / gw) as f32 * 0.1))
            .collect(),
    };
    gt.data[5 * gw + 7] = 0.0;
    let data = Samples {
        samples: vec![sample("sigma", img, Some(gt.clone()))],
    };
    let opts = EvalOptions::mono(EvalSplit::Eigen);
    let got = evaluate_model(net, spec, &Device::Cpu, &data, 0, &opts, false).expect("eval");

    let prepared = prepare_image(
        MapView::new("gt", &gt.data, gw, gh).unwrap(),
        MapView::new("d", &d, N, N).unwrap(),
        &opts,
    )
    .unwrap();
    let sigma: Vec<f32> = s.iter().map(|v| v.exp()).collect();
    let sigma = resize_inter_linear(MapView::new("s", &sigma, N, N).unwrap(), gw, gh).unwrap();
    let at: Vec<f32> = prepared.indices.iter().map(|&i| sigma[i]).collect();
    let want = compute_aucs(&prepared.gt, &prepared.pred, &at).unwrap();
    for (g, w) in got.uncertainty.to_array().iter().zip(want.to_array()) {
        close(*g, w, 1e-9, "AUSE/AURG");
    }
}

#[test]
fn limit_progress_and_errors() {
    let t = trainer();
    let (net, spec) = (t.net(), t.spec());
    let dev = Device::Cpu;
    let opts = EvalOptions::metric(EvalSplit::Other);
    let make = |i: u64| {
        let img = image(i);
        let (d, _) = net_maps(net, spec, &img, false);
        sample(&format!("s{i}"), img, Some(depth_times(&d, 1.5)))
    };
    let data = Samples {
        samples: vec![make(0), make(1), make(2)],
    };
    let mut calls = Vec::new();
    let got = evaluate_model_with_progress(
        net,
        spec,
        &dev,
        &data,
        2,
        &opts,
        false,
        &mut |done, total| calls.push((done, total)),
    )
    .expect("eval");
    assert_eq!(got.images, 2);
    assert_eq!(calls, vec![(1, 2), (2, 2)]);
    assert_eq!(
        evaluate_model(net, spec, &dev, &data, 0, &opts, false)
            .expect("all")
            .images,
        3
    );
    assert_eq!(
        evaluate_model(net, spec, &dev, &data, 99, &opts, false)
            .expect("all")
            .images,
        3
    );

    let no_gt = Samples {
        samples: vec![sample("drive_0001 5 l", image(0), None)],
    };
    let err = evaluate_model(net, spec, &dev, &no_gt, 0, &opts, false).unwrap_err();
    assert!(
        matches!(err, EvalError::NoGroundTruth { .. })
            && err.to_string().contains("drive_0001 5 l"),
        "{err}"
    );

    let small = Image {
        c: 3,
        h: 32,
        w: 64,
        data: vec![0.5; 3 * 32 * 64],
    };
    let wrong = Samples {
        samples: vec![sample("small", small, Some(DepthMap::zeros(32, 64)))],
    };
    let err = evaluate_model(net, spec, &dev, &wrong, 0, &opts, false).unwrap_err();
    assert!(
        matches!(err, EvalError::InputSize { .. }) && err.to_string().contains("3x64x64"),
        "{err}"
    );

    let empty = Samples { samples: vec![] };
    assert!(matches!(
        evaluate_model(net, spec, &dev, &empty, 0, &opts, false),
        Err(EvalError::Empty { .. })
    ));
}
