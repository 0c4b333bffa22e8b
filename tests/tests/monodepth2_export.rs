//! `coordinator export --format monodepth2` on a full-width mutual job trained through real processes: the
//! coordinator's copy of each branch becomes Monodepth2's model folder (the unsup branch with its pose
//! files), and a trainer initialised from that folder (`model.init_monodepth2`) predicts the depth of the
//! checkpoint it was exported from.

use candle_core::Device;
use mdd_api::pb;
use mdd_common::spec::{Branch, JobSpec};
use mdd_common::train::BranchTrainer;
use mdd_e2e::Cluster;
use std::time::Duration;

const SPEC: &str = r#"name = "full-width"
kind = "mutual"
seed = 5

[dataset]
width = 64
height = 64
drives = 3
frames_per_drive = 6
val_limit = 1

[schedule]
steps = 2
batch_size = 1
checkpoint_every = 2
eval_every = 2
exchange_timeout_s = 120.0
"#;

#[test]
fn exported_model_folders_initialise_a_trainer_that_predicts_the_same_depth() {
    let mut cluster = Cluster::start("30s").unwrap();
    cluster.add_worker("sup").unwrap();
    cluster.add_worker("unsup").unwrap();
    let id = cluster.submit(SPEC).unwrap();
    let status = cluster
        .wait_state(&id, &[pb::JobState::Succeeded], Duration::from_secs(600))
        .unwrap();
    let spec = JobSpec::from_toml(&status.spec_toml).unwrap();
    for branch in [Branch::Sup, Branch::Unsup] {
        let dir = cluster.dir.path().join(format!("m2-{branch}"));
        let out = cluster
            .export(&id, &branch.to_string(), Some("monodepth2"), &dir)
            .unwrap();
        let said = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{said}{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(said.contains("at step 2"), "{said}");
        let mut files = vec!["encoder.pth", "depth.pth", "uncertainty.pth"];
        let pose = ["pose_encoder.pth", "pose.pth"];
        if branch == Branch::Unsup {
            files.extend(pose);
        } else {
            for f in pose {
                assert!(!dir.join(f).exists(), "{branch} has no pose network: {f}");
            }
        }
        for f in &files {
            assert!(dir.join(f).is_file(), "{branch} {f}: {said}");
            assert!(said.contains(f), "{said}");
        }

        // The checkpoint the folder came from, and a fresh trainer initialised from the folder.
        let (_, bytes) = cluster.download(&id, branch.into(), Some(2)).unwrap();
        let mut exported = BranchTrainer::new(&spec, branch, &Device::Cpu).unwrap();
        exported.load_checkpoint(&bytes).unwrap();
        let mut from_folder = spec.clone();
        from_folder.model.init_monodepth2 = Some(dir.clone());
        let imported = BranchTrainer::new(&from_folder, branch, &Device::Cpu).unwrap();
        let data = mdd_common::job::open_job_data(&spec, branch).unwrap();
        let want = exported.evaluate(&*data.test, 2).unwrap();
        let got = imported.evaluate(&*data.test, 2).unwrap();
        assert!(want.images > 0);
        assert_eq!(got.images, want.images);
        for (name, a, b) in [
            ("abs_rel", got.metrics.abs_rel, want.metrics.abs_rel),
            ("rmse", got.metrics.rmse, want.metrics.rmse),
            ("a1", got.metrics.a1, want.metrics.a1),
        ] {
            assert!(
                (a - b).abs() <= 1e-5 * b.abs().max(1e-3),
                "{branch} {name}: from the folder {a}, from the checkpoint {b}"
            );
        }
    }
}
