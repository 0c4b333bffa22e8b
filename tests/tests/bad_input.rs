//! Bad input from the network, through the real coordinator's gRPC API: malformed, mistyped, out-of-range
//! and unknown-key job specs; exchanges for a step the job is not at, of the wrong shape, of the wrong byte
//! length or dtype, or with non-finite values; checkpoint uploads for another job or with a wrong checksum.
//! Each is refused with a message naming what is wrong, and none changes the stored state.

use mdd_api::codec::encode_f16;
use mdd_api::pb;
use mdd_api::pb::worker_service_client::WorkerServiceClient;
use mdd_e2e::fake_worker::{register_until_assigned, registration, WorkerClient};
use mdd_e2e::{test_token, Cluster};
use std::time::Duration;
use tonic::Code;

fn spec(name: &str) -> String {
    format!(
        "name = \"{name}\"\nkind = \"mutual\"\n[dataset]\nwidth = 64\nheight = 64\ndrives = 3\nframes_per_drive = 6\n[schedule]\nsteps = 4\nbatch_size = 2\nexchange_timeout_s = 2.0\n"
    )
}

async fn client(url: String) -> WorkerClient {
    let ch = tonic::transport::Endpoint::from_shared(url)
        .unwrap()
        .connect()
        .await
        .unwrap();
    WorkerServiceClient::new(mdd_api::auth::with_token(ch, Some(test_token())))
        .max_decoding_message_size(pb::MAX_MESSAGE_BYTES)
        .max_encoding_message_size(pb::MAX_MESSAGE_BYTES)
}

fn maps(step: u64, b: u32, h: u32, w: u32, value: f32) -> pb::Prediction {
    let bytes = encode_f16(&vec![value; (b * h * w) as usize]);
    pb::Prediction {
        step,
        sample_ids: (0..b).map(|i| format!("s {i} l")).collect(),
        batch: b,
        height: h,
        width: w,
        dtype: pb::Dtype::F16 as i32,
        depth: bytes.clone(),
        log_sigma: bytes,
        signal: Default::default(),
    }
}

async fn exchange(c: &mut WorkerClient, a: &pb::Assignment, p: pb::Prediction) -> tonic::Status {
    c.exchange(pb::ExchangeRequest {
        job_id: a.job_id.clone(),
        assignment_id: a.assignment_id.clone(),
        branch: a.branch,
        prediction: Some(p),
    })
    .await
    .expect_err("a bad exchange must be refused")
}

#[test]
fn malformed_specs_are_refused_naming_the_key_and_nothing_is_stored() {
    let cluster = Cluster::start("10s").unwrap();
    for (text, named) in [
        ("name = \"x\"\n[schedule\nsteps = 3\n", "line"),
        ("[schedule]\nsteps = \"ten\"\n", "steps"),
        ("[schedule]\nbatch_size = -2\n", "batch_size"),
        ("[dataset]\nwidth = 99999999\n", "dataset.width"),
        ("[loss]\nlambda_typo = 1.0\n", "lambda_typo"),
        ("bogus_top_level = 1\n", "bogus_top_level"),
        (
            "[dataset]\nsource = \"kitti\"\nroot = \"../../etc\"\ntrain_split = \"a.txt\"\n",
            "dataset.root",
        ),
    ] {
        let err = cluster.submit(text).expect_err(text);
        assert_eq!(err.code(), Code::InvalidArgument, "{text}: {err:?}");
        assert!(err.message().contains(named), "{text}: {}", err.message());
    }
    let huge = format!("name = \"{}\"\n", "x".repeat(2 << 20));
    assert!(cluster.submit(&huge).is_err());
    let mut c = cluster.jobs().unwrap();
    let jobs = cluster
        .rt
        .block_on(c.list_jobs(pb::ListJobsRequest::default()))
        .unwrap()
        .into_inner()
        .jobs;
    assert!(jobs.is_empty(), "{jobs:?}");
}

#[test]
fn bad_exchanges_and_uploads_are_refused_and_change_nothing() {
    let cluster = Cluster::start("30s").unwrap();
    let job = cluster.submit(&spec("bad-input")).unwrap();
    let other = cluster.submit(&spec("other")).unwrap();
    let url = cluster.url();
    cluster.rt.block_on(async {
        let mut sup = client(url.clone()).await;
        let mut unsup = client(url.clone()).await;
        let (a, b) = tokio::join!(
            register_until_assigned(&mut sup, registration(pb::Branch::Sup)),
            register_until_assigned(&mut unsup, registration(pb::Branch::Unsup))
        );
        let ((_, a), (_, b)) = (a.unwrap(), b.unwrap());
        assert_eq!(a.job_id, job);

        // A step the job is not at.
        let s = exchange(&mut sup, &a, maps(99, 2, 64, 64, 5.0)).await;
        assert_eq!(s.code(), Code::InvalidArgument);
        assert!(s.message().contains("step 99"), "{}", s.message());
        // The wrong shape for this job.
        let s = exchange(&mut sup, &a, maps(0, 2, 32, 64, 5.0)).await;
        assert_eq!(s.code(), Code::InvalidArgument);
        assert!(s.message().contains("2x32x64"), "{}", s.message());
        // A payload whose length does not match its shape is refused, not reinterpreted.
        let mut p = maps(0, 2, 64, 64, 5.0);
        p.depth = p.depth.slice(0..p.depth.len() - 2);
        let s = exchange(&mut sup, &a, p).await;
        assert_eq!(s.code(), Code::InvalidArgument, "{s:?}");
        // An unknown dtype.
        let mut p = maps(0, 2, 64, 64, 5.0);
        p.dtype = 77;
        let s = exchange(&mut sup, &a, p).await;
        assert_eq!(s.code(), Code::InvalidArgument, "{s:?}");
        // Non-finite values from a first arrival: refused at once.
        let s = exchange(&mut sup, &a, maps(0, 2, 64, 64, f32::NAN)).await;
        assert_eq!(s.code(), Code::InvalidArgument, "{s:?}");
        assert!(
            s.message().contains("not a positive finite number"),
            "{}",
            s.message()
        );
        // From a second arrival: both sides get the same refusal, so neither trains on it.
        let (t, s) = tokio::join!(exchange(&mut unsup, &b, maps(0, 2, 64, 64, 5.0)), async {
            tokio::time::sleep(Duration::from_millis(300)).await;
            exchange(&mut sup, &a, maps(0, 2, 64, 64, f32::INFINITY)).await
        });
        for s in [s, t] {
            assert_eq!(s.code(), Code::InvalidArgument, "{s:?}");
            assert!(
                s.message().contains("not a positive finite number"),
                "{}",
                s.message()
            );
        }
        // An assignment that is not this job's.
        let mut wrong = a.clone();
        wrong.job_id = other.clone();
        let s = exchange(&mut sup, &wrong, maps(0, 2, 64, 64, 5.0)).await;
        assert_ne!(s.code(), Code::Ok);

        // A checkpoint upload for another job, and one whose bytes do not match the announced checksum.
        let upload = |job_id: String, data: Vec<u8>, sha: String| {
            let header = pb::UploadCheckpointRequest {
                part: Some(pb::upload_checkpoint_request::Part::Header(
                    pb::UploadHeader {
                        job_id,
                        assignment_id: a.assignment_id.clone(),
                        branch: pb::Branch::Sup as i32,
                        step: 2,
                        size_bytes: data.len() as u64,
                        sha256: sha,
                    },
                )),
            };
            let body = pb::UploadCheckpointRequest {
                part: Some(pb::upload_checkpoint_request::Part::Data(data.into())),
            };
            tokio_stream::iter(vec![header, body])
        };
        use sha2::Digest;
        let data = b"not really a checkpoint".to_vec();
        let sha = hex::encode(sha2::Sha256::digest(&data));
        let s = sup
            .upload_checkpoint(upload(other.clone(), data.clone(), sha.clone()))
            .await
            .expect_err("an upload for another job");
        assert_ne!(s.code(), Code::Ok);
        let s = sup
            .upload_checkpoint(upload(job.clone(), data.clone(), "0".repeat(64)))
            .await
            .expect_err("an upload with a wrong checksum");
        assert_ne!(s.code(), Code::Ok);
    });

    // Nothing was stored by any of it: no exchange counted, no checkpoint on either job.
    for id in [&job, &other] {
        let st = cluster.status(id).unwrap();
        assert_eq!(st.exchanges, 0, "{id}");
        assert!(st.checkpoints.is_empty(), "{id}: {:?}", st.checkpoints);
    }
    let blobs: Vec<_> = walk(&cluster.dir.path().join("data/checkpoints"));
    assert!(blobs.is_empty(), "{blobs:?}");
}

fn walk(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                out.extend(walk(&p));
            } else {
                out.push(p);
            }
        }
    }
    out
}
