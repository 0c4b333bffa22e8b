//! The worker's job loop: register with the coordinator, heartbeat, and train each assignment it is given on
//! a thread of its own (never on the async runtime): batches from the shared sampler, the prediction exchange
//! for mutual jobs, metrics every `metrics_every` steps, checkpoints every `checkpoint_every` steps and at
//! the end, validation every `eval_every` steps and the test list at the end. A cancel stops it between steps
//! (or inside an exchange); a coordinator that restarted is registered with again.

use crate::train::client::{ClientError, CoordinatorClient};
use crate::train::grpc_peer::{ExchangeTag, GrpcPeer, Stop};
use crate::train::health::{self, Readiness};
use anyhow::Context;
use candle_core::Device;
use mdd_api::auth::{Token, TOKEN_ENV, TOKEN_FILE_ENV};
use mdd_api::conversions::eval_metrics;
use mdd_api::pb;
use mdd_common::data::prefetch::{load_batch, Prefetcher};
use mdd_common::data::Dataset;
use mdd_common::job::open_job_data;
use mdd_common::peer::Peer;
use mdd_common::spec::{Branch, JobKind, JobSpec};
use mdd_common::train::BranchTrainer;
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::runtime::Handle;
use tokio::sync::watch;
use tonic::Code;

/// The training mode of the `worker` binary.
#[derive(clap::Args, Debug, Clone)]
pub struct TrainArgs {
    /// The branch this worker trains (required without a subcommand; an Option only so that the tool
    /// subcommands parse without it).
    #[arg(long, required = true)]
    pub branch: Option<Branch>,
    /// gRPC address of the coordinator.
    #[arg(
        long,
        env = "MDD_COORDINATOR",
        default_value = "http://127.0.0.1:50051"
    )]
    pub coordinator: String,
    /// The CA certificate (PEM) to trust when the coordinator URL is https:// (TLS).
    #[arg(long, env = mdd_api::tls::TLS_CA_ENV)]
    pub tls_ca: Option<std::path::PathBuf>,
    /// CPU threads of the trainer (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Where the trainer runs: `cpu`, or `cuda` / `cuda:N` in a build with `--features cuda`.
    #[arg(long, env = "MDD_DEVICE", default_value = "cpu")]
    pub device: String,
    /// Training batches loaded ahead on a prefetch thread (each one's samples in parallel); 0 loads every
    /// batch on the training thread, one sample after another.
    #[arg(long, env = "MDD_PREFETCH", default_value_t = mdd_common::data::prefetch::DEFAULT_PREFETCH_DEPTH)]
    pub prefetch: usize,
    /// Serve /healthz and /readyz on this address (off unless given).
    #[arg(long)]
    pub health_addr: Option<SocketAddr>,
    /// A job's dataset and weight paths must resolve (symlinks followed) under one of these directories, or
    /// the job is refused before anything is read (repeatable, or MDD_DATA_ROOT as a ':'-separated list);
    /// without it, under the working directory.
    #[arg(long = "data-root", env = "MDD_DATA_ROOT", value_delimiter = ':')]
    pub data_roots: Vec<std::path::PathBuf>,
    /// Read a job's paths anywhere this worker can (no confinement: only for your own jobs).
    #[arg(long, conflicts_with = "data_roots")]
    pub any_data_path: bool,
}

/// Run the worker until SIGINT/SIGTERM.
pub fn run(args: &TrainArgs) -> anyhow::Result<()> {
    let branch = args
        .branch
        .context("--branch sup|unsup is required to train (or give a subcommand, see --help)")?;
    if let Some(n) = args.threads {
        anyhow::ensure!(n > 0, "--threads must be at least 1");
        // candle and rayon read this when their pools start, which is after this point (no thread yet).
        std::env::set_var("RAYON_NUM_THREADS", n.to_string());
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let handle = rt.handle().clone();
    rt.block_on(job_loop(args.clone(), branch, handle))
}

/// A training thread and how to stop it.
struct Running {
    assignment_id: String,
    cancel: watch::Sender<bool>,
    step: Arc<AtomicU64>,
    thread: std::thread::JoinHandle<()>,
}

impl Running {
    fn stop(&self, why: &str) {
        if !*self.cancel.borrow() {
            tracing::info!(assignment = %self.assignment_id, "stopping: {why}");
            let _ = self.cancel.send(true);
        }
    }
}

async fn job_loop(args: TrainArgs, branch: Branch, handle: Handle) -> anyhow::Result<()> {
    let token = Token::from_env().context("reading the service token")?;
    if token.is_none() {
        tracing::warn!("no service token ({TOKEN_ENV} or {TOKEN_FILE_ENV}): a coordinator that requires one will refuse this worker");
    }
    let client = CoordinatorClient::new(&args.coordinator, token, args.tls_ca.as_deref())?;
    let data_roots = Arc::new(
        mdd_common::spec::data_roots(&args.data_roots, args.any_data_path)
            .context("this worker's data roots")?,
    );
    match data_roots.as_slice() {
        [] => tracing::warn!("--any-data-path: jobs may name any file this worker can read"),
        roots => tracing::info!(?roots, "job paths are confined to these data roots"),
    }
    let readiness = Readiness::default();
    if let Some(addr) = args.health_addr {
        health::spawn(addr, readiness.clone()).await?;
    }
    let threads = args
        .threads
        .unwrap_or_else(candle_core::utils::get_num_threads);
    let device = crate::device::open_device(&args.device)?;
    let mut current: Option<Running> = None;
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    loop {
        let reg = client
            .register(pb::RegisterRequest {
                branch: pb::Branch::from(branch).into(),
                device: crate::device::device_label(&device),
                version: env!("CARGO_PKG_VERSION").into(),
                hostname: hostname(),
                threads: threads as u32,
            })
            .await?;
        readiness.set(true);
        let interval = Duration::from_millis(u64::from(reg.heartbeat_interval_ms).max(20));
        tracing::info!(worker = %reg.worker_id, branch = %branch, coordinator = %client.url(), threads, "registered");
        loop {
            if current.as_ref().is_some_and(|r| r.thread.is_finished()) {
                let r = current.take().expect("checked above");
                if r.thread.join().is_err() {
                    tracing::error!(assignment = %r.assignment_id, "the training thread panicked");
                }
            }
            let (assignment_id, step) = current
                .as_ref()
                .map(|r| (r.assignment_id.clone(), r.step.load(Ordering::Relaxed)))
                .unwrap_or_default();
            let answer = client
                .heartbeat(pb::HeartbeatRequest {
                    worker_id: reg.worker_id.clone(),
                    assignment_id,
                    step,
                })
                .await;
            use pb::heartbeat_response::Action;
            match answer {
                Err(e) if e.code() == Some(Code::NotFound) => {
                    tracing::warn!(
                        "the coordinator no longer knows this worker ({e}); registering again"
                    );
                    readiness.set(false);
                    if let Some(r) = &current {
                        r.stop("the coordinator restarted");
                    }
                    break;
                }
                Err(e) => {
                    tracing::warn!("heartbeat refused: {e}");
                }
                Ok(r) => match r.action {
                    Some(Action::Assign(a)) if current.is_none() => {
                        current = Some(start(
                            &client,
                            &handle,
                            branch,
                            &device,
                            &data_roots,
                            args.prefetch,
                            a,
                        )?);
                    }
                    Some(Action::Assign(a)) => {
                        tracing::warn!(assignment = %a.assignment_id, "assigned while still busy; ignored");
                    }
                    Some(Action::Cancel(c)) => {
                        if let Some(r) = current
                            .as_ref()
                            .filter(|r| r.assignment_id == c.assignment_id)
                        {
                            r.stop(&c.reason);
                        }
                    }
                    Some(Action::Idle(_)) | Some(Action::Proceed(_)) | None => {}
                },
            }
            let stop = tokio::select! {
                _ = tokio::time::sleep(interval) => false,
                _ = tokio::signal::ctrl_c() => true,
                _ = term.recv() => true,
            };
            if stop {
                shutdown(current);
                return Ok(());
            }
        }
    }
}

fn shutdown(current: Option<Running>) {
    tracing::info!("shutting down");
    if let Some(r) = current {
        r.stop("the worker is shutting down");
    }
}

fn hostname() -> String {
    std::fs::read_to_string("/etc/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown".into())
}

/// Start training an assignment on its own thread.
fn start(
    client: &CoordinatorClient,
    handle: &Handle,
    branch: Branch,
    device: &Device,
    data_roots: &Arc<Vec<std::path::PathBuf>>,
    prefetch: usize,
    a: pb::Assignment,
) -> anyhow::Result<Running> {
    tracing::info!(assignment = %a.assignment_id, job = %a.job_id, start_step = a.start_step, checkpoint = %a.checkpoint_id, "assignment received");
    let (cancel, cancel_rx) = watch::channel(false);
    let step = Arc::new(AtomicU64::new(a.start_step));
    let ctx = Assignment {
        client: client.clone(),
        runtime: handle.clone(),
        branch,
        device: device.clone(),
        data_roots: data_roots.clone(),
        prefetch,
        stop: Stop {
            cancel: cancel_rx,
            aborted: Arc::default(),
        },
        step: step.clone(),
        assignment_id: a.assignment_id.clone(),
        job_id: a.job_id.clone(),
        start_step: a.start_step,
        checkpoint_id: a.checkpoint_id.clone(),
        spec_toml: a.spec_toml,
    };
    let thread = std::thread::Builder::new()
        .name(format!("train-{}", branch.as_str()))
        .spawn(move || ctx.run())
        .context("starting the training thread")?;
    Ok(Running {
        assignment_id: a.assignment_id,
        cancel,
        step,
        thread,
    })
}

/// Everything the training thread needs.
struct Assignment {
    client: CoordinatorClient,
    runtime: Handle,
    branch: Branch,
    device: Device,
    /// Where the job's paths may lead (empty: anywhere).
    data_roots: Arc<Vec<std::path::PathBuf>>,
    /// Batches loaded ahead (0: none, the training thread loads them).
    prefetch: usize,
    stop: Stop,
    step: Arc<AtomicU64>,
    assignment_id: String,
    job_id: String,
    start_step: u64,
    checkpoint_id: String,
    spec_toml: String,
}

/// How a training thread ended.
enum Outcome {
    Finished(u64),
    Cancelled,
}

impl Assignment {
    /// The worker or the coordinator ended this assignment.
    fn cancelled(&self) -> bool {
        self.stop.requested()
    }

    /// Train, then tell the coordinator how it ended (a cancelled assignment is not reported: the
    /// coordinator ended it).
    fn run(self) {
        let result = self.train();
        let step = self.step.load(Ordering::Relaxed);
        let report = match result {
            Ok(Outcome::Cancelled) => {
                tracing::info!(assignment = %self.assignment_id, step, "assignment stopped");
                return;
            }
            Err(e) if self.cancelled() => {
                tracing::info!(assignment = %self.assignment_id, step, "assignment stopped: {}", describe(&e));
                return;
            }
            Ok(Outcome::Finished(done)) => {
                tracing::info!(assignment = %self.assignment_id, step = done, "assignment finished");
                pb::FinishAssignmentRequest {
                    job_id: self.job_id.clone(),
                    assignment_id: self.assignment_id.clone(),
                    step: done,
                    error: String::new(),
                }
            }
            Err(e) => {
                let error = describe(&e);
                tracing::error!(assignment = %self.assignment_id, step, "assignment failed: {error}");
                pb::FinishAssignmentRequest {
                    job_id: self.job_id.clone(),
                    assignment_id: self.assignment_id.clone(),
                    step,
                    error,
                }
            }
        };
        if let Err(e) = self.runtime.block_on(self.client.finish(report)) {
            tracing::error!(assignment = %self.assignment_id, "cannot report the end of the assignment: {e}");
        }
    }

    fn call<T>(
        &self,
        fut: impl std::future::Future<Output = Result<T, ClientError>>,
    ) -> anyhow::Result<T> {
        Ok(self.runtime.block_on(fut)?)
    }

    fn train(&self) -> anyhow::Result<Outcome> {
        let spec = JobSpec::from_toml(&self.spec_toml).context("the assignment's job spec")?;
        // This worker's own data roots, before anything is read.
        spec.check_paths(&self.data_roots)
            .context("this worker refuses the job's paths (its --data-root)")?;
        let s = &spec.schedule;
        let data = open_job_data(&spec, self.branch).context("opening the job's data")?;
        let train: Arc<dyn Dataset> = Arc::from(data.train);
        let mut trainer =
            BranchTrainer::new(&spec, self.branch, &self.device).context("building the trainer")?;
        if !self.checkpoint_id.is_empty() {
            let bytes = self.call(self.client.fetch_checkpoint(&self.checkpoint_id))?;
            trainer
                .load_checkpoint(&bytes)
                .with_context(|| format!("loading checkpoint {}", self.checkpoint_id))?;
            anyhow::ensure!(
                trainer.next_step() == self.start_step,
                "checkpoint {} resumes at step {}, the assignment starts at {}",
                self.checkpoint_id,
                trainer.next_step(),
                self.start_step
            );
            tracing::info!(checkpoint = %self.checkpoint_id, step = self.start_step, "resumed from checkpoint");
        }
        let mut peer = (spec.kind == JobKind::Mutual).then(|| {
            GrpcPeer::new(
                self.client.clone(),
                self.runtime.clone(),
                ExchangeTag {
                    job_id: self.job_id.clone(),
                    assignment_id: self.assignment_id.clone(),
                    branch: self.branch.into(),
                },
                Duration::from_secs_f64(s.exchange_timeout_s),
                self.stop.clone(),
            )
        });
        // A fresh run is evaluated before its first step too, so the validation curve has its start.
        if self.start_step == 0 && s.eval_every > 0 && s.steps > 0 {
            self.evaluate(&trainer, &*data.val, spec.dataset.val_limit, "val", 0)?;
        }
        let mut prefetcher = (self.prefetch > 0)
            .then(|| {
                Prefetcher::spawn(
                    train.clone(),
                    spec.seed,
                    s.batch_size,
                    self.start_step..s.steps,
                    self.prefetch,
                )
            })
            .transpose()
            .context("starting the prefetch thread")?;
        for step in self.start_step..s.steps {
            if self.cancelled() {
                return Ok(Outcome::Cancelled);
            }
            // The time this step waits for its batch: all of the loading without a prefetcher.
            let wait = Instant::now();
            let samples = match prefetcher.as_mut() {
                Some(p) => {
                    let batch = p
                        .next()
                        .context("the prefetcher ended early")?
                        .with_context(|| format!("loading the batch of step {step}"))?;
                    anyhow::ensure!(
                        batch.step == step,
                        "prefetched step {} for {step}",
                        batch.step
                    );
                    batch.samples
                }
                None => load_batch(&*train, spec.seed, step, s.batch_size)
                    .with_context(|| format!("loading the batch of step {step}"))?,
            };
            let data_wait_ms = wait.elapsed().as_secs_f64() * 1e3;
            let report = trainer
                .step(step, samples, peer.as_mut().map(|p| p as &mut dyn Peer))
                .with_context(|| format!("training step {step}"))?;
            let done = step + 1;
            self.step.store(done, Ordering::Relaxed);
            // The trainer refuses non-finite steps itself and fails past schedule.max_bad_steps.
            let last = done == s.steps;
            // On the trainer's metrics steps (the ones with a thumbnail), and the last.
            if step % s.metrics_every == 0 || last {
                let point = pb::MetricPoint {
                    branch: pb::Branch::from(self.branch).into(),
                    step: report.step,
                    losses: report
                        .losses
                        .iter()
                        .map(|(k, v)| (k.clone(), *v))
                        .collect::<HashMap<_, _>>(),
                    lr: report.lr,
                    step_ms: report.step_ms,
                    exchange_ms: report.exchange_ms,
                    data_wait_ms,
                    non_finite: report.non_finite,
                    at_unix_ms: 0,
                };
                self.call(self.client.report_metrics(pb::ReportMetricsRequest {
                    job_id: self.job_id.clone(),
                    assignment_id: self.assignment_id.clone(),
                    point: Some(point),
                    thumbnail_png: report.thumbnail_png.clone().unwrap_or_default().into(),
                    preview: report.preview.as_ref().map(pb::Prediction::from),
                }))?;
            }
            if done % s.checkpoint_every == 0 || last {
                let bytes = trainer.save_checkpoint().context("saving a checkpoint")?;
                self.call(self.client.upload_checkpoint(
                    &self.job_id,
                    &self.assignment_id,
                    self.branch.into(),
                    done,
                    bytes.into(),
                ))?;
            }
            if (s.eval_every > 0 && done % s.eval_every == 0) || last {
                self.evaluate(&trainer, &*data.val, spec.dataset.val_limit, "val", done)?;
            }
        }
        if self.cancelled() {
            return Ok(Outcome::Cancelled);
        }
        self.evaluate(&trainer, &*data.test, 0, "test", s.steps)?;
        Ok(Outcome::Finished(s.steps))
    }

    fn evaluate(
        &self,
        trainer: &BranchTrainer,
        data: &dyn Dataset,
        limit: usize,
        split: &str,
        step: u64,
    ) -> anyhow::Result<()> {
        let report = trainer
            .evaluate(data, limit)
            .with_context(|| format!("evaluating on the {split} list at step {step}"))?;
        self.call(self.client.report_eval(pb::ReportEvalRequest {
            job_id: self.job_id.clone(),
            assignment_id: self.assignment_id.clone(),
            point: Some(pb::EvalPoint {
                branch: pb::Branch::from(self.branch).into(),
                step,
                split: split.to_string(),
                metrics: eval_metrics(&report.metrics, report.ause, report.aurg),
                images: report.images as u32,
                at_unix_ms: 0,
            }),
        }))
    }
}

/// An error and its causes in one line, each cause once (errors that print their source are not repeated).
fn describe(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let msg = cause.to_string();
        if !out.contains(&msg) {
            if !out.is_empty() {
                out.push_str(": ");
            }
            out.push_str(&msg);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("exchange failed: {0}")]
    struct Outer(#[source] Inner);

    #[derive(Debug, thiserror::Error)]
    #[error("the peer timed out")]
    struct Inner;

    #[test]
    fn causes_are_described_once() {
        let e = anyhow::Error::new(Outer(Inner)).context("training step 7");
        assert_eq!(
            describe(&e),
            "training step 7: exchange failed: the peer timed out"
        );
    }
}
