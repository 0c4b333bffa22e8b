//! The KITTI protocol on synthetic data, end to end from the job spec: the test list of a tiny synthetic job
//! (rendered at twice the training size) carries the velodyne scan projected at the native size as its
//! ground truth, and `eval_options_for` scores it inside the Garg crop with 1e-3 < gt < 80 m, metric for the
//! sup branch and median-scaled for a scale-free one; `eval.protocol = "dense"` scores the rendered depth
//! everywhere instead. The expected values were worked out with numpy alone, from the files `worker synth`
//! writes for the same data (`fixtures/kitti_protocol_synthetic.py`, which derives each step).

use mdd_common::data::{DepthMap, GtSource};
use mdd_common::evaluate::eval_options_for;
use mdd_common::job::{eval_data_config, eval_gt_source, open_job_data};
use mdd_common::metrics::{evaluate_batch, EvalSplit, MapView};
use mdd_common::spec::{Branch, EvalProtocol, JobKind, JobSpec, UnsupMode};

/// The data of `worker synth --drives 1 --frames 12 --width 64 --height 32 --seed 5`, trained at 32×16.
fn spec() -> JobSpec {
    let mut s = JobSpec::default();
    s.dataset.width = 32;
    s.dataset.height = 16;
    s.dataset.native_scale = 2;
    s.dataset.drives = 1;
    s.dataset.frames_per_drive = 12;
    s.dataset.data_seed = 5;
    s
}

/// The prediction of every test image at the training size: disparity 0.02 + 0.004·row.
fn disparity() -> Vec<f32> {
    (0..16)
        .flat_map(|y| std::iter::repeat_n(0.02 + 0.004 * y as f32, 32))
        .collect()
}

fn ground_truth(spec: &JobSpec) -> Vec<DepthMap> {
    let data = open_job_data(spec, Branch::Sup).expect("synthetic job data");
    (0..data.test.len())
        .map(|i| {
            data.test
                .get(i)
                .expect("test sample")
                .gt_depth
                .expect("the test list has ground truth")
        })
        .collect()
}

fn close(got: &[f64; 7], want: [f64; 7], what: &str) {
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= 2e-5 * w.abs().max(1.0),
            "{what} metric {i}: got {g}, numpy {w}"
        );
    }
}

#[test]
fn the_kitti_protocol_scores_the_native_velodyne_ground_truth() {
    let spec = spec();
    assert_eq!(spec.eval.protocol, EvalProtocol::Kitti, "the default");
    assert_eq!(eval_gt_source(&spec), GtSource::Velodyne);
    assert_eq!(eval_data_config(&spec).gt_source, GtSource::Velodyne);
    let gt = ground_truth(&spec);
    assert_eq!(gt.len(), 2, "frames 9 and 10 of the drive");
    for g in &gt {
        assert_eq!((g.w, g.h), (64, 32), "ground truth at the native size");
    }
    let disp = disparity();
    let pairs = || {
        gt.iter().map(|g| {
            (
                MapView::new("gt", &g.data, g.w, g.h).unwrap(),
                MapView::new("disp", &disp, 32, 16).unwrap(),
            )
        })
    };

    // The sup branch has metric depth: no scaling.
    let sup = eval_options_for(&spec, Branch::Sup);
    assert_eq!((sup.split, sup.median_scaling), (EvalSplit::Eigen, false));
    let got = evaluate_batch(pairs(), &sup).unwrap();
    let valid: Vec<usize> = got.per_image.iter().map(|e| e.valid_pixels).collect();
    assert_eq!(valid, vec![1046, 1046]);
    close(
        &got.mean.to_array(),
        [
            0.744665055,
            6.44405394,
            9.47505518,
            0.608738851,
            0.132887189,
            0.328393881,
            0.674952199,
        ],
        "kitti, metric",
    );

    // A branch trained on monocular video alone has no scale: per-image median scaling.
    let mut mono = spec.clone();
    mono.kind = JobKind::UnsupOnly;
    mono.loss.unsup_mode = UnsupMode::M;
    let free = eval_options_for(&mono, Branch::Unsup);
    assert_eq!((free.split, free.median_scaling), (EvalSplit::Eigen, true));
    let got = evaluate_batch(pairs(), &free).unwrap();
    let ratios: Vec<f64> = got.per_image.iter().filter_map(|e| e.ratio).collect();
    assert!((ratios[0] - 0.569327354).abs() < 1e-6, "{ratios:?}");
    assert!((ratios[1] - 0.547114253).abs() < 1e-6, "{ratios:?}");
    close(
        &got.mean.to_array(),
        [
            0.26220881,
            2.87077309,
            10.1480136,
            0.487495239,
            0.544455067,
            0.776290631,
            0.838910134,
        ],
        "kitti, median-scaled",
    );
    // In a mutual job the unsup branch gets its scale from the sup branch: metric.
    mono.kind = JobKind::Mutual;
    assert!(!eval_options_for(&mono, Branch::Unsup).median_scaling);
}

#[test]
fn the_dense_protocol_scores_the_rendered_depth_everywhere() {
    let mut spec = spec();
    spec.eval.protocol = EvalProtocol::Dense;
    assert_eq!(eval_gt_source(&spec), GtSource::Dense);
    let gt = ground_truth(&spec);
    let disp = disparity();
    let opts = eval_options_for(&spec, Branch::Sup);
    assert_eq!((opts.split, opts.median_scaling), (EvalSplit::Other, false));
    let pairs = gt.iter().map(|g| {
        (
            MapView::new("gt", &g.data, g.w, g.h).unwrap(),
            MapView::new("disp", &disp, 32, 16).unwrap(),
        )
    });
    let got = evaluate_batch(pairs, &opts).unwrap();
    let valid: Vec<usize> = got.per_image.iter().map(|e| e.valid_pixels).collect();
    assert_eq!(valid, vec![1880, 1879]);
    close(
        &got.mean.to_array(),
        [
            0.963369041,
            17.8941718,
            20.7457031,
            0.754820639,
            0.12716163,
            0.291831752,
            0.577803523,
        ],
        "dense",
    );
    // KITTI data has no dense depth: the spec refuses the protocol there.
    spec.dataset.source = mdd_common::spec::DataSource::Kitti;
    let err = spec.eval.validate(spec.dataset.source).unwrap_err();
    assert_eq!(err.field, "eval.protocol");
}
