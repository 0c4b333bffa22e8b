//! Both branches trained in-process with mutual distillation on 2 small samples: their total losses fall by
//! at least 5× within a bounded number of steps, and the distillation terms are non-zero.

use std::time::Duration;

use candle_core::Device;
use mdd_common::data::batch_indices;
use mdd_common::job::open_job_data;
use mdd_common::peer::InProcessPeer;
use mdd_common::spec::{Branch, JobSpec};
use mdd_common::train::BranchTrainer;

/// The issue's criterion.
const TOTAL_FACTOR: f64 = 5.0;
/// What the networks fit must fall too: the sup depth error and the unsup photometric error (measured at 300
/// steps, seeds 3–6: 2.6–2.8× and 1.9–2.2× lower).
const FIT_FACTOR: f64 = 1.5;

const SPEC: &str = r#"
name = "overfit"
kind = "mutual"
seed = 3
[dataset]
width = 96
height = 64
drives = 1
frames_per_drive = 8
[model]
encoder_width = 0.25
decoder_width = 0.5
[schedule]
steps = 300
batch_size = 2
lr = 1e-3
metrics_every = 1000
[loss]
unsup_mode = "MS"
[sup.augment]
flip = false
color_jitter = false
instance_noise = false
[unsup.augment]
flip = false
color_jitter = false
"#;

fn run_branch(
    spec: JobSpec,
    branch: Branch,
    mut peer: InProcessPeer,
) -> Vec<std::collections::BTreeMap<String, f64>> {
    let data = open_job_data(&spec, branch).expect("synthetic data");
    let mut trainer = BranchTrainer::new(&spec, branch, &Device::Cpu).expect("trainer");
    // The same two samples every step.
    let idx = batch_indices(spec.seed, 0, data.train.len(), 2);
    let mut out = Vec::new();
    for step in 0..spec.schedule.steps {
        let samples = idx
            .iter()
            .map(|&i| data.train.get(i).expect("sample"))
            .collect();
        let r = trainer.step(step, samples, Some(&mut peer)).expect("step");
        assert!(!r.non_finite, "step {step}: {:?}", r.losses);
        if step % 20 == 0 {
            eprintln!(
                "{branch} step {step}: total {:.4} ({:.0} ms)",
                r.losses["total"], r.step_ms
            );
        }
        out.push(r.losses);
    }
    out
}

#[test]
fn mutual_overfit_on_two_samples() {
    let spec = JobSpec::from_toml(SPEC).unwrap();
    spec.validate(&[]).unwrap();
    let (a, b) = InProcessPeer::pair(Duration::from_secs(600));
    let s2 = spec.clone();
    let sup = std::thread::spawn(move || run_branch(s2, Branch::Sup, a));
    let unsup = run_branch(spec.clone(), Branch::Unsup, b);
    let sup = sup.join().unwrap();
    let first = |v: &[std::collections::BTreeMap<String, f64>], k: &str| v[0][k];
    let last = |v: &[std::collections::BTreeMap<String, f64>], k: &str| {
        let tail = &v[v.len() - 20..];
        tail.iter().map(|m| m[k]).sum::<f64>() / tail.len() as f64
    };
    // The sup total contains the unprojected point filtering term (1/N_u) Σ (M·e^{−s} + μ_S·s), which no
    // network can push below its minimum over s, μ_S·(1 + ln(M/μ_S)) (9.91 for M = 30, μ_S = 3), so "5× lower"
    // is measured on the sup total above that floor; the unsup total has no such constant and is taken as it
    // is. Both raw totals must fall as well. The losses swing by ±30 % from step to step, so the end is the
    // mean of the last 20 steps. Measured with seeds 3–6 (the test's seed is 3), the unsup total falls
    // 6.6–9.5× in 300 steps (8.0× for seed 3) but only 4.4–5.5× in 200, where a change in the order of a
    // sum could fail the test; the sup total above its floor falls 19–33×.
    let l = &spec.loss;
    let sup_floor = if l.unprojected_filtering {
        l.mu_s * (1.0 + (l.filter_m / l.mu_s).ln())
    } else {
        0.0
    };
    for (name, v, fit, floor) in [
        ("sup", &sup, "abs_err", sup_floor),
        ("unsup", &unsup, "pe", 0.0),
    ] {
        let (t0, t1) = (first(v, "total"), last(v, "total"));
        let (f0, f1) = (first(v, fit), last(v, fit));
        eprintln!(
            "{name}: total {t0:.4} -> {t1:.4} (above its floor {floor:.3}: {:.4} -> {:.4}, {:.1}x), {fit} {f0:.4} -> {f1:.4}",
            t0 - floor,
            t1 - floor,
            (t0 - floor) / (t1 - floor)
        );
        assert!(t1 < t0, "{name}: total loss {t0} -> {t1} did not fall");
        assert!(
            t1 - floor < (t0 - floor) / TOTAL_FACTOR,
            "{name}: total above its floor {floor}: {} -> {}, not {TOTAL_FACTOR}x lower",
            t0 - floor,
            t1 - floor
        );
        assert!(
            f1 < f0 / FIT_FACTOR,
            "{name}: {fit} {f0} -> {f1}, not {FIT_FACTOR}x lower"
        );
    }
    assert!(
        sup.iter().all(|m| m["L_S,d"] > 0.0),
        "sup distillation term must be non-zero"
    );
    assert!(
        unsup.iter().all(|m| m["L_U,d"] > 0.0),
        "unsup distillation term must be non-zero"
    );
}
