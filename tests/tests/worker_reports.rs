//! Values a worker reports, through the real coordinator: a 10 MB failure reason is stored cut with a marker,
//! a step beyond the job is refused, previews of a shape other than the job's (one whose size wraps a 32-bit
//! product, two of 2048 × 4096) are refused, and a 420 KB PNG decompression bomb is refused from its header
//! without the coordinator's memory growing.

use mdd_api::auth::with_token;
use mdd_api::pb;
use mdd_api::pb::worker_service_client::WorkerServiceClient;
use mdd_e2e::fake_worker::{register_until_assigned, registration, WorkerClient};
use mdd_e2e::{http_get, test_token, Cluster};
use std::io::Write;
use tonic::Code;

/// A PNG whose header says `width × height` 8-bit grey and whose IDAT inflates to all of it (zeros).
fn png_bomb(width: u32, height: u32) -> Vec<u8> {
    fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
        out.extend_from_slice(&(data.len() as u32).to_be_bytes());
        out.extend_from_slice(kind);
        out.extend_from_slice(data);
        let mut crc = crc32fast::Hasher::new();
        crc.update(kind);
        crc.update(data);
        out.extend_from_slice(&crc.finalize().to_be_bytes());
    }
    let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::best());
    let row = vec![0u8; width as usize + 1];
    for _ in 0..height {
        z.write_all(&row).unwrap();
    }
    let idat = z.finish().unwrap();
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&width.to_be_bytes());
    ihdr.extend_from_slice(&height.to_be_bytes());
    ihdr.extend_from_slice(&[8, 0, 0, 0, 0]);
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    chunk(&mut png, b"IHDR", &ihdr);
    chunk(&mut png, b"IDAT", &idat);
    chunk(&mut png, b"IEND", &[]);
    png
}

fn point(step: u64) -> pb::MetricPoint {
    pb::MetricPoint {
        branch: pb::Branch::Sup as i32,
        step,
        losses: [("total".to_string(), 1.0)].into(),
        lr: 1e-4,
        step_ms: 1.0,
        exchange_ms: 0.0,
        data_wait_ms: 0.0,
        non_finite: false,
        at_unix_ms: 0,
    }
}

fn preview(height: u32, width: u32, bytes: usize) -> pb::Prediction {
    pb::Prediction {
        step: 0,
        sample_ids: vec!["s".into()],
        batch: 1,
        height,
        width,
        dtype: pb::Dtype::F16 as i32,
        depth: vec![0u8; bytes].into(),
        log_sigma: vec![0u8; bytes].into(),
        signal: Default::default(),
    }
}

#[test]
fn a_workers_reports_are_bounded_before_they_are_stored() {
    let cluster = Cluster::start("30s").unwrap();
    let id = cluster
        .submit("name = \"reports\"\nkind = \"sup_only\"\n[dataset]\nwidth = 64\nheight = 64\n[schedule]\nsteps = 5\nbatch_size = 1\n")
        .unwrap();
    let endpoint = cluster.endpoint().unwrap();
    let (mut c, a): (WorkerClient, pb::Assignment) = cluster.rt.block_on(async {
        let ch = endpoint.connect().await.unwrap();
        let mut c = WorkerServiceClient::new(with_token(ch, Some(test_token())))
            .max_decoding_message_size(pb::MAX_MESSAGE_BYTES)
            .max_encoding_message_size(pb::MAX_MESSAGE_BYTES);
        let request = pb::RegisterRequest {
            hostname: "h".repeat(100_000),
            ..registration(pb::Branch::Sup)
        };
        let (_, a) = register_until_assigned(&mut c, request).await.unwrap();
        (c, a)
    });
    assert_eq!(a.job_id, id);
    let report =
        |c: &mut WorkerClient, p: pb::MetricPoint, png: Vec<u8>, maps: Option<pb::Prediction>| {
            cluster
                .rt
                .block_on(c.report_metrics(pb::ReportMetricsRequest {
                    job_id: a.job_id.clone(),
                    assignment_id: a.assignment_id.clone(),
                    point: Some(p),
                    thumbnail_png: png.into(),
                    preview: maps,
                }))
        };
    // A step of 10^15 for a 5-step job.
    let e = report(&mut c, point(1_000_000_000_000_000), vec![], None).unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
    assert!(
        e.message().contains("beyond this job's steps"),
        "{}",
        e.message()
    );
    // A preview whose pixel count wraps a 32-bit product, with 4 bytes.
    let e = report(
        &mut c,
        point(1),
        vec![],
        Some(preview(4_294_836_226, 2_147_549_185, 2)),
    )
    .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
    // The 420 KB bomb: its header says 20000 × 21000, far beyond the job's 64 × 64.
    let bomb = png_bomb(20_000, 21_000);
    assert!((300_000..600_000).contains(&bomb.len()), "{}", bomb.len());
    let before = cluster.coordinator.peak_rss().unwrap();
    let e = report(&mut c, point(1), bomb, None).unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
    assert!(e.message().contains("thumbnail"), "{}", e.message());
    let after = cluster.coordinator.peak_rss().unwrap();
    assert!(
        after < before + (64 << 20),
        "peak RSS {before} -> {after} bytes"
    );
    // Two previews of 2048 × 4096 (32 MiB of maps each).
    for _ in 0..2 {
        let e = report(
            &mut c,
            point(1),
            vec![],
            Some(preview(2048, 4096, 2048 * 4096 * 2)),
        )
        .unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
        assert!(e.message().contains("1x64x64"), "{}", e.message());
    }
    // A good report still passes, and the step stored is the one reported.
    let good = pb::Prediction {
        depth: mdd_api::codec::encode_f16(&[2.0; 64 * 64]),
        log_sigma: mdd_api::codec::encode_f16(&[0.0; 64 * 64]),
        ..preview(64, 64, 0)
    };
    report(&mut c, point(1), vec![], Some(good)).unwrap();
    let s = cluster.status(&id).unwrap();
    assert!(s.branches.iter().all(|b| b.step <= 5), "{:?}", s.branches);
    // A 10 MB failure reason: stored cut, with a marker.
    cluster
        .rt
        .block_on(c.finish_assignment(pb::FinishAssignmentRequest {
            job_id: a.job_id.clone(),
            assignment_id: a.assignment_id.clone(),
            step: 2,
            error: "x".repeat(10 << 20),
        }))
        .unwrap();
    let s = cluster.status(&id).unwrap();
    assert_eq!(s.state, pb::JobState::Failed as i32);
    assert!(s.message.len() < 5000, "{}", s.message.len());
    assert!(
        s.message.contains("more bytes cut]"),
        "{}",
        &s.message[s.message.len() - 60..]
    );
    let (code, overview) = http_get(cluster.http, "/api/overview").unwrap();
    assert_eq!(code, 200);
    assert!(
        overview.len() < 64 * 1024,
        "/api/overview is {} bytes",
        overview.len()
    );
}
