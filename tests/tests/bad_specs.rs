//! Bad job specs are refused at submission with InvalidArgument naming the field, and nothing is stored.

use mdd_api::pb;
use mdd_e2e::{tiny_spec, Cluster};

#[test]
fn bad_specs_are_refused_naming_the_field_and_nothing_is_stored() {
    let cluster = Cluster::start("5s").unwrap();
    let good = tiny_spec("bad-specs", 4, 2);
    let cases = [
        (
            "negative lr",
            good.replace("lr = 1e-3", "lr = -1e-3"),
            "schedule.lr",
        ),
        (
            "unknown distillation variant",
            format!("{good}\n[loss]\ndistill_variant = \"fancy\"\n"),
            "loss.distill_variant",
        ),
        (
            "dataset path that does not exist",
            good.replace(
                "source = \"synthetic\"",
                "source = \"kitti\"\nroot = \"/nonexistent/kitti_raw\"\ntrain_split = \"splits/train.txt\"",
            ),
            "dataset.root",
        ),
    ];
    for (what, spec, field) in &cases {
        let err = cluster.submit(spec).expect_err(what);
        assert_eq!(err.code(), tonic::Code::InvalidArgument, "{what}: {err:?}");
        assert!(
            err.message().contains(field),
            "{what}: the message does not name {field}: {}",
            err.message()
        );
    }

    // The CLI says the same and fails.
    let file = cluster.dir.path().join("bad.toml");
    std::fs::write(&file, &cases[0].1).unwrap();
    let out = cluster.cli(&["submit", file.to_str().unwrap()]).unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("schedule.lr"), "{stderr}");

    // Nothing was stored: no job listed, no checkpoint written.
    let mut c = cluster.jobs().unwrap();
    let jobs = cluster
        .rt
        .block_on(c.list_jobs(pb::ListJobsRequest::default()))
        .unwrap()
        .into_inner()
        .jobs;
    assert!(jobs.is_empty(), "{jobs:?}");
    let blobs: Vec<_> = std::fs::read_dir(cluster.dir.path().join("data/checkpoints"))
        .unwrap()
        .collect();
    assert!(blobs.is_empty(), "{blobs:?}");

    // Generic gRPC tools can discover the API through server reflection.
    let services = cluster.reflected_services().unwrap();
    for s in ["mdd.v1.JobService", "mdd.v1.WorkerService"] {
        assert!(services.iter().any(|x| x == s), "{s} not in {services:?}");
    }

    // A good spec goes through, and is the only job.
    let id = cluster.submit(&good).unwrap();
    let jobs = cluster
        .rt
        .block_on(c.list_jobs(pb::ListJobsRequest::default()))
        .unwrap()
        .into_inner()
        .jobs;
    assert_eq!(jobs.len(), 1);
    assert_eq!(jobs[0].job_id, id);
}
