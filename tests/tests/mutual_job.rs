//! A small mutual job through real processes: a coordinator and two workers on loopback, submitted over
//! gRPC, trained to the end.

use candle_core::Device;
use mdd_api::conversions::branch_field;
use mdd_api::pb;
use mdd_common::spec::{Branch, JobSpec};
use mdd_common::train::BranchTrainer;
use mdd_e2e::{http_get, tiny_spec, Cluster};
use sha2::{Digest, Sha256};
use std::time::Duration;

const STEPS: u64 = 8;

#[test]
fn a_mutual_job_trains_both_branches_through_the_coordinator() {
    let mut cluster = Cluster::start("10s").unwrap();
    cluster.add_worker("sup").unwrap();
    cluster.add_worker("unsup").unwrap();
    let id = cluster.submit(&tiny_spec("e2e-mutual", STEPS, 4)).unwrap();
    // A client follows the job with `coordinator watch` (the WatchJob stream) from the start.
    let watcher = cluster.cli_spawn(&["watch", &id]).unwrap();
    let status = cluster
        .wait_state(&id, &[pb::JobState::Succeeded], Duration::from_secs(600))
        .unwrap();
    let logs = cluster.logs();

    // Every step's distillation used the peer's predictions: one exchange per step.
    assert_eq!(status.exchanges, STEPS, "{logs}");
    assert_eq!(status.runs.len(), 1);

    // Both branches' total losses fell, and every step was reported.
    let history = cluster.history(&id).unwrap();
    for b in [Branch::Sup, Branch::Unsup] {
        let totals: Vec<f64> = history
            .metrics
            .iter()
            .filter(|m| branch_field(m.branch, "branch").unwrap() == b)
            .map(|m| m.losses.get("total").copied().expect("a total loss"))
            .collect();
        assert_eq!(totals.len() as u64, STEPS, "{b}: {totals:?}");
        let first = (totals[0] + totals[1]) / 2.0;
        let last = (totals[totals.len() - 2] + totals[totals.len() - 1]) / 2.0;
        assert!(last < first, "{b}: total loss did not fall: {totals:?}");
        assert!(
            history
                .metrics
                .iter()
                .filter(|m| branch_field(m.branch, "branch").unwrap() == b)
                .all(|m| m.exchange_ms > 0.0),
            "{b}: a step without an exchange"
        );
        // Every reported step says how long it waited for its batch.
        assert!(
            history
                .metrics
                .iter()
                .filter(|m| branch_field(m.branch, "branch").unwrap() == b)
                .all(|m| m.data_wait_ms.is_finite() && m.data_wait_ms > 0.0),
            "{b}: a step without its data wait"
        );
        // Every step carries the distillation weights' diagnostics: the effective sample size over the pixel
        // count in (0, 1], and the share of the weight where the teacher (which sends its signal mask) had no
        // depth signal, in [0, 1].
        for m in history
            .metrics
            .iter()
            .filter(|m| branch_field(m.branch, "branch").unwrap() == b)
        {
            let ess = m.losses.get("distill_ess").copied();
            assert!(ess.is_some_and(|v| v > 0.0 && v <= 1.0), "{b}: {ess:?}");
            let off = m.losses.get("distill_nosignal").copied();
            assert!(
                off.is_some_and(|v| (0.0..=1.0).contains(&v)),
                "{b}: {off:?}"
            );
        }
    }
    // They reach Prometheus as loss terms.
    let (code, prom) = http_get(cluster.http, "/metrics").unwrap();
    assert_eq!(code, 200);
    for term in ["distill_ess", "distill_nosignal"] {
        for branch in ["sup", "unsup"] {
            let series = format!("branch=\"{branch}\",term=\"{term}\"");
            assert!(prom.contains(&series), "no {series} in /metrics:\n{prom}");
        }
    }

    // Validation (and test) metrics were reported for both branches.
    assert_eq!(status.branches.len(), 2);
    for bs in &status.branches {
        let b = branch_field(bs.branch, "branch").unwrap();
        assert!(bs.finished, "{b}");
        for e in [bs.last_val.as_ref(), bs.test.as_ref()] {
            let e = e.unwrap_or_else(|| panic!("{b}: no evaluation"));
            let abs_rel = e.metrics["abs_rel"];
            assert!(abs_rel.is_finite() && abs_rel > 0.0, "{b}: {e:?}");
            assert!(e.images > 0, "{b}: {e:?}");
        }
    }

    // A checkpoint pair exists, its checksums verify, and each half reloads into its branch's trainer.
    let spec = JobSpec::from_toml(&status.spec_toml).unwrap();
    let pair = status.latest_pair.clone().expect("a checkpoint pair");
    assert_eq!(pair.step, STEPS);
    assert_eq!(pair.checkpoints.len(), 2);
    for ck in &pair.checkpoints {
        let b = branch_field(ck.branch, "branch").unwrap();
        let (info, bytes) = cluster.download(&id, b.into(), Some(pair.step)).unwrap();
        assert_eq!(info.sha256, ck.sha256);
        assert_eq!(hex::encode(Sha256::digest(&bytes)), ck.sha256, "{b}");
        assert_eq!(bytes.len() as u64, ck.size_bytes);
        let mut t = BranchTrainer::new(&spec, b, &Device::Cpu).unwrap();
        t.load_checkpoint(&bytes).unwrap();
        assert_eq!(t.next_step(), STEPS, "{b}");
    }

    // The exported unsup model predicts depth on the test list.
    let model = cluster.dir.path().join("model.safetensors");
    let out = cluster.export(&id, "unsup", None, &model).unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&model).unwrap();
    let mut t = BranchTrainer::new(&spec, Branch::Unsup, &Device::Cpu).unwrap();
    t.load_checkpoint(&bytes).unwrap();
    let data = mdd_common::job::open_job_data(&spec, Branch::Unsup).unwrap();
    let eval = t.evaluate(&*data.test, 2).unwrap();
    assert!(eval.images > 0);
    let m = &eval.metrics;
    assert!(m.abs_rel.is_finite() && m.abs_rel > 0.0, "{m:?}");
    assert!((0.0..=1.0).contains(&m.a1), "{m:?}");

    // Monodepth2's files hold only a network of Monodepth2's shape: this narrow one is refused, naming why,
    // and nothing is written (the full-width export is `monodepth2_export.rs`).
    let m2 = cluster.dir.path().join("monodepth2");
    let out = cluster
        .export(&id, "unsup", Some("monodepth2"), &m2)
        .unwrap();
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{said}");
    assert!(said.contains("model.encoder_width = 0.125"), "{said}");
    assert!(!m2.join("encoder.pth").exists(), "{said}");

    // And `worker predict` turns the exported file into depth maps for an image of another size.
    let img = cluster.dir.path().join("street.png");
    let ramp: Vec<f32> = (0..150 * 100).map(|i| 1.0 + (i % 150) as f32).collect();
    std::fs::write(
        &img,
        mdd_common::viz::depth_to_png(&ramp, 150, 100).unwrap(),
    )
    .unwrap();
    let pred_dir = cluster.dir.path().join("pred");
    let out = std::process::Command::new(mdd_e2e::binary("worker").unwrap())
        .args(["predict", "--checkpoint", model.to_str().unwrap(), "--out"])
        .arg(&pred_dir)
        .arg(&img)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let depth = mdd_common::npy::read_npy(&pred_dir.join("street_depth_fullres.npy")).unwrap();
    assert_eq!(depth.shape, vec![100, 150]);
    let values = depth.as_f32().expect("float32 depth");
    assert!(values.iter().all(|d| d.is_finite() && *d > 0.0));

    // The watcher saw the steps, the checkpoints and the end, then stopped by itself.
    let out = watcher.wait_with_output().unwrap();
    let watched = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{watched}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(watched.contains(&format!("{id} succeeded")), "{watched}");
    assert!(watched.contains("checkpoint @4"), "{watched}");
    assert!(watched.contains("val @8"), "{watched}");

    // The client commands and the health endpoints answer.
    for args in [vec!["jobs"], vec!["status", id.as_str()]] {
        let out = cluster.cli(&args).unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(String::from_utf8_lossy(&out.stdout).contains(&id));
    }
    assert_eq!(http_get(cluster.http, "/healthz").unwrap().0, 200);
    for (_, health) in &cluster.workers {
        assert_eq!(http_get(*health, "/healthz").unwrap().0, 200);
        assert_eq!(http_get(*health, "/readyz").unwrap().0, 200);
    }
}
