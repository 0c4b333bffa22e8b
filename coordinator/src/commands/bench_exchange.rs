//! `coordinator bench-exchange`: the time of one prediction exchange on loopback, through the real server
//! (an in-process coordinator with a temporary data dir) and two clients on their own connections, each
//! playing one branch of a mutual job.

use crate::commands::serve;
use crate::grpc::auth::RequireToken;
use crate::state::Config;
use anyhow::{bail, Context};
use mdd_api::auth::{with_token, AuthChannel, Token};
use mdd_api::codec::{decode_f16, encode_f16};
use mdd_api::pb;
use mdd_api::pb::worker_service_client::WorkerServiceClient;
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct BenchArgs {
    #[arg(long, default_value_t = 2)]
    pub batch: u32,
    #[arg(long, default_value_t = 192)]
    pub height: u32,
    #[arg(long, default_value_t = 640)]
    pub width: u32,
    /// Timed exchanges (after 3 warm-up ones).
    #[arg(long, default_value_t = 30)]
    pub iters: u64,
}

const WARMUP: u64 = 3;

async fn client(url: &str, token: &Token) -> anyhow::Result<WorkerServiceClient<AuthChannel>> {
    let ch = tonic::transport::Endpoint::from_shared(url.to_string())?
        .tcp_nodelay(true)
        .initial_stream_window_size(8 << 20)
        .initial_connection_window_size(32 << 20)
        .max_frame_size(serve::MAX_FRAME)
        .connect()
        .await?;
    Ok(
        WorkerServiceClient::new(with_token(ch, Some(token.clone())))
            .max_decoding_message_size(pb::MAX_MESSAGE_BYTES)
            .max_encoding_message_size(pb::MAX_MESSAGE_BYTES),
    )
}

async fn register(
    c: &mut WorkerServiceClient<AuthChannel>,
    branch: pb::Branch,
) -> anyhow::Result<String> {
    Ok(c.register(pb::RegisterRequest {
        branch: branch as i32,
        device: "bench".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        hostname: "localhost".into(),
        threads: 1,
    })
    .await?
    .into_inner()
    .worker_id)
}

/// Heartbeat until the coordinator hands this worker its assignment.
async fn assignment(
    c: &mut WorkerServiceClient<AuthChannel>,
    worker_id: &str,
) -> anyhow::Result<pb::Assignment> {
    for _ in 0..100 {
        let r = c
            .heartbeat(pb::HeartbeatRequest {
                worker_id: worker_id.to_string(),
                assignment_id: String::new(),
                step: 0,
            })
            .await?
            .into_inner();
        if let Some(pb::heartbeat_response::Action::Assign(a)) = r.action {
            return Ok(a);
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    bail!("the benchmark job was never assigned")
}

/// Values of one map of `a`'s shape, refused when they would not fit in memory.
fn map_len(a: &BenchArgs) -> anyhow::Result<usize> {
    u64::from(a.batch)
        .checked_mul(u64::from(a.height))
        .and_then(|n| n.checked_mul(u64::from(a.width)))
        .and_then(|n| usize::try_from(n).ok())
        .filter(|n| n.checked_mul(4).is_some())
        .with_context(|| {
            format!(
                "--batch {} --height {} --width {}: maps of that size do not fit in memory",
                a.batch, a.height, a.width
            )
        })
}

/// Synthetic maps of `n` values: positive depths and small log σ, as a worker encodes them.
fn prediction(step: u64, a: &BenchArgs, n: usize, seed: u16) -> pb::Prediction {
    let depth: Vec<f32> = (0..n)
        .map(|i| 1.0 + ((i as u16 ^ seed) % 800) as f32 * 0.1)
        .collect();
    let log_sigma: Vec<f32> = (0..n).map(|i| ((i % 97) as f32 - 48.0) * 0.02).collect();
    pb::Prediction {
        step,
        sample_ids: (0..a.batch)
            .map(|i| format!("bench {} l", step * 100 + i as u64))
            .collect(),
        batch: a.batch,
        height: a.height,
        width: a.width,
        dtype: pb::Dtype::F16 as i32,
        depth: encode_f16(&depth),
        log_sigma: encode_f16(&log_sigma),
        signal: Default::default(),
    }
}

async fn side(
    mut c: WorkerServiceClient<AuthChannel>,
    a: pb::Assignment,
    args: &BenchArgs,
    n: usize,
    seed: u16,
) -> anyhow::Result<Vec<f64>> {
    let mut times = Vec::new();
    for step in 0..WARMUP + args.iters {
        let p = prediction(step, args, n, seed);
        let t = Instant::now();
        let r = c
            .exchange(pb::ExchangeRequest {
                job_id: a.job_id.clone(),
                assignment_id: a.assignment_id.clone(),
                branch: a.branch,
                prediction: Some(p),
            })
            .await
            .with_context(|| format!("exchange of step {step}"))?
            .into_inner();
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let got = r
            .peer
            .context("exchange answered without the peer's maps")?;
        if got.step != step {
            bail!("the peer's maps are of step {}, not {step}", got.step);
        }
        if step >= WARMUP {
            times.push(ms);
        }
    }
    Ok(times)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

pub async fn run(args: BenchArgs) -> anyhow::Result<()> {
    if args.iters == 0 {
        bail!("--iters must be at least 1");
    }
    let n = map_len(&args)?;
    let dir = tempfile::tempdir().context("creating a temporary data dir")?;
    // Authenticated like a real deployment, so the timing includes the token check.
    let token = Token::random();
    let running = serve::start(
        Config {
            data_dir: dir.path().to_path_buf(),
            data_roots: vec![],
            heartbeat_timeout: Duration::from_secs(60),
            // Nothing trains here: only the message limit applies to the shape.
            limits: crate::state::admission::Limits {
                worker_memory_bytes: u64::MAX,
                ..Default::default()
            },
        },
        "127.0.0.1:0".parse()?,
        "127.0.0.1:0".parse()?,
        RequireToken::new(Some(token.clone())),
    )
    .await?;
    let url = format!("http://{}", running.grpc_addr);
    let spec = format!(
        "name = \"bench-exchange\"\n[dataset]\nwidth = {}\nheight = {}\n[schedule]\nsteps = {}\nbatch_size = {}\n",
        args.width,
        args.height,
        WARMUP + args.iters,
        args.batch
    );
    let job_id = running
        .core
        .submit(&spec)
        .context("submitting the benchmark job")?;
    let mut sup = client(&url, &token).await?;
    let mut unsup = client(&url, &token).await?;
    let sup_id = register(&mut sup, pb::Branch::Sup).await?;
    let unsup_id = register(&mut unsup, pb::Branch::Unsup).await?;
    let a_sup = assignment(&mut sup, &sup_id).await?;
    let a_unsup = assignment(&mut unsup, &unsup_id).await?;

    // The codec on one side's f32 maps, as a worker encodes them before each exchange and decodes the peer's.
    let f32s: Vec<f32> = (0..2 * n).map(|i| 1.0 + (i % 1000) as f32 * 0.05).collect();
    let t = Instant::now();
    let enc = encode_f16(&f32s);
    let dec = decode_f16(&enc)?;
    let codec_ms = t.elapsed().as_secs_f64() * 1e3;
    anyhow::ensure!(dec.len() == f32s.len(), "the codec lost values");

    let (s, u) = tokio::join!(
        side(sup, a_sup, &args, n, 0x1234),
        side(unsup, a_unsup, &args, n, 0x4321)
    );
    let (mut s, mut u) = (s?, u?);
    let exchanges = running.core.exchanges(&job_id)?;
    let payload = 2 * n * 2;
    let mut all: Vec<f64> = s.iter().chain(u.iter()).copied().collect();
    let mean = all.iter().sum::<f64>() / all.len() as f64;
    println!(
        "exchange {}x{}x{} f16 depth + log σ: {payload} bytes per side per direction ({:.2} MB)",
        args.batch,
        args.height,
        args.width,
        payload as f64 / 1e6
    );
    println!(
        "  {} timed exchanges on loopback: median {:.2} ms (sup {:.2}, unsup {:.2}), mean {mean:.2} ms; {exchanges} counted",
        args.iters,
        median(&mut all),
        median(&mut s),
        median(&mut u)
    );
    println!("  f32 -> f16 -> f32 of one side's maps: {codec_ms:.2} ms");
    running.shutdown().await
}
