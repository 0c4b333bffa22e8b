//! Jobs that name files they should not, against the real coordinator and workers:
//!
//! - the worker's token file as a split: the job fails naming the file and line, and the token appears
//!   nowhere, not in the job's status, the dashboard's JSON or either process's log;
//! - a worker whose own `--data-root` does not hold the job's paths refuses the job before reading anything;
//! - the coordinator resolves paths before confining them (a symlink out of a data root is refused), answers
//!   a missing path outside the roots as it answers an existing one, refuses path fields on a synthetic job,
//!   and without `--data-root` confines jobs to its working directory.

use mdd_api::pb;
use mdd_e2e::{http_get, Cluster, Setup, TEST_TOKEN};
use std::path::Path;
use std::time::Duration;

/// A tiny KITTI job of `kind` on the tree at `root` with `train_split`.
fn kitti_job(name: &str, kind: &str, root: &Path, train_split: &Path) -> String {
    format!(
        r#"name = "{name}"
kind = "{kind}"
[dataset]
source = "kitti"
root = "{}"
train_split = "{}"
width = 96
height = 64
[model]
encoder_width = 0.125
decoder_width = 0.25
[schedule]
steps = 2
batch_size = 1
eval_every = 0
"#,
        root.display(),
        train_split.display()
    )
}

#[test]
fn a_token_file_as_a_split_leaks_nowhere_and_workers_keep_to_their_roots() {
    let data = tempfile::tempdir().unwrap();
    let d = data.path().canonicalize().unwrap();
    let kitti = d.join("kitti");
    std::fs::create_dir_all(&kitti).unwrap();
    std::fs::create_dir_all(d.join("elsewhere")).unwrap();
    // The worker's token file, inside the data root by a deployment mistake.
    let token_file = d.join("secrets/token");
    std::fs::create_dir_all(token_file.parent().unwrap()).unwrap();
    std::fs::write(&token_file, format!("{TEST_TOKEN}\n")).unwrap();
    // A split the second worker must not even open: reading it would fail on its second line.
    let split = kitti.join("train.txt");
    std::fs::write(&split, "2011_09_26/x_sync 1 l\nnot a split line at all\n").unwrap();

    let mut cluster = Cluster::start_with(
        "10s",
        Setup {
            serve_args: vec!["--data-root".into(), d.display().to_string()],
            ..Setup::default()
        },
    )
    .unwrap();
    cluster
        .add_worker_with("sup", &["--data-root".into(), d.display().to_string()])
        .unwrap();
    cluster
        .add_worker_with(
            "unsup",
            &[
                "--data-root".into(),
                d.join("elsewhere").display().to_string(),
            ],
        )
        .unwrap();

    // 1. The token file as the training split.
    let leak = cluster
        .submit(&kitti_job("leak", "sup_only", &kitti, &token_file))
        .unwrap();
    let s = cluster
        .wait_state(&leak, &[pb::JobState::Failed], Duration::from_secs(120))
        .unwrap();
    assert!(
        s.message.contains("secrets/token:1: bad split line"),
        "the error names neither file nor line: {}",
        s.message
    );
    assert!(!s.message.contains(TEST_TOKEN), "{}", s.message);
    for path in [format!("/api/jobs/{leak}"), "/api/overview".to_string()] {
        let (code, body) = http_get(cluster.http, &path).unwrap();
        assert_eq!(code, 200, "{path}: {body}");
        assert!(
            body.contains("bad split line"),
            "{path} does not show the error: {body}"
        );
        assert!(!body.contains(TEST_TOKEN), "{path} shows the token: {body}");
    }

    // 2. A job whose paths the coordinator accepts but the unsup worker's own roots do not hold.
    let outside = cluster
        .submit(&kitti_job("outside", "unsup_only", &kitti, &split))
        .unwrap();
    let s = cluster
        .wait_state(&outside, &[pb::JobState::Failed], Duration::from_secs(120))
        .unwrap();
    assert!(
        s.message.contains("this worker refuses the job's paths")
            && s.message.contains("dataset.root")
            && s.message.contains("outside the data roots"),
        "{}",
        s.message
    );
    assert!(
        !s.message.contains("bad split line"),
        "the worker read the split before refusing it: {}",
        s.message
    );

    // Neither log holds the token, and both saw the failure.
    let coordinator_log = cluster.coordinator.log();
    assert!(
        coordinator_log.contains("bad split line"),
        "{coordinator_log}"
    );
    let (sup, _) = &cluster.workers[0];
    let sup_log = sup.log();
    assert!(sup_log.contains("bad split line"), "{sup_log}");
    for (who, log) in [("coordinator", &coordinator_log), ("sup worker", &sup_log)] {
        assert!(!log.contains(TEST_TOKEN), "the {who} log holds the token");
    }
}

#[test]
fn the_coordinator_resolves_paths_before_confining_them() {
    let data = tempfile::tempdir().unwrap();
    let base = data.path().canonicalize().unwrap();
    let d = base.join("D");
    let o = base.join("O");
    std::fs::create_dir_all(d.join("kitti")).unwrap();
    std::fs::create_dir_all(&o).unwrap();
    std::fs::write(d.join("kitti/train.txt"), "a/b_sync 1 l\n").unwrap();
    std::fs::write(o.join("secret.txt"), "s3cret\n").unwrap();
    std::os::unix::fs::symlink(&o, d.join("link")).unwrap();
    let cluster = Cluster::start_with(
        "10s",
        Setup {
            serve_args: vec!["--data-root".into(), d.display().to_string()],
            ..Setup::default()
        },
    )
    .unwrap();
    let refused = |split: &Path| -> String {
        let e = cluster
            .submit(&kitti_job("p", "sup_only", &d.join("kitti"), split))
            .expect_err("refused");
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
        e.message().replace(&split.display().to_string(), "<path>")
    };
    // The symlink escape and `..`.
    let escape = refused(&d.join("link/secret.txt"));
    assert!(
        escape.contains("dataset.train_split") && escape.contains("outside the data roots"),
        "{escape}"
    );
    let dots = refused(&d.join("kitti/../../O/secret.txt"));
    assert!(dots.contains("'..' is not allowed"), "{dots}");
    // Outside the roots, a missing file gets the same answer as an existing one.
    assert_eq!(refused(&o.join("missing.txt")), escape);
    assert_eq!(refused(&d.join("link/missing.txt")), escape);
    assert_eq!(refused(Path::new("/etc/shadow")), escape);
    assert_eq!(refused(Path::new("/no/such/file")), escape);
    // Inside, it is said to be missing.
    let missing = refused(&d.join("kitti/missing.txt"));
    assert!(missing.contains("does not exist"), "{missing}");
    // The good path goes through.
    cluster
        .submit(&kitti_job(
            "ok",
            "sup_only",
            &d.join("kitti"),
            Path::new("train.txt"),
        ))
        .unwrap();
    // A synthetic job has no use for a split: refused, not stored.
    let e = cluster
        .submit(&mdd_e2e::tiny_spec("synth", 2, 2).replace(
            "source = \"synthetic\"",
            "source = \"synthetic\"\nval_split = \"/etc/shadow\"",
        ))
        .expect_err("refused");
    assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
    assert!(e.message().contains("dataset.val_split"), "{e:?}");
}

#[test]
fn without_data_roots_the_coordinator_confines_jobs_to_its_working_directory() {
    let data = tempfile::tempdir().unwrap();
    let d = data.path().canonicalize().unwrap();
    std::fs::write(d.join("train.txt"), "a/b_sync 1 l\n").unwrap();
    // The test runs in the crate's directory; the temporary tree is outside it.
    let cluster = Cluster::start("10s").unwrap();
    let e = cluster
        .submit(&kitti_job("cwd", "sup_only", &d, Path::new("train.txt")))
        .expect_err("refused");
    assert!(
        e.message().contains("dataset.root") && e.message().contains("outside the data roots"),
        "{e:?}"
    );
}
