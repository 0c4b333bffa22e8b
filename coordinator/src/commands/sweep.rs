//! `coordinator sweep FILE`: a sweep end to end on one machine. It starts a coordinator in this process and
//! `--pairs` sup/unsup worker pairs as child processes, submits the sweep over gRPC like any client, follows
//! every job with one progress bar, and when all have ended prints the sweep's report (and writes it to
//! `--report`). The store stays in `--data-dir`, so `coordinator serve --data-dir` reopens the results.

use crate::commands::client::{self, branch_name, state_name};
use crate::commands::demo::{spawn_worker, start_local, worker_binary, Local, Workers};
use crate::sweep::report::{Split, SweepReport};
use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};
use mdd_api::pb;
use std::collections::BTreeSet;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct SweepArgs {
    /// The sweep file (e.g. benchmarks/ablation.toml).
    pub file: PathBuf,
    /// Sup/unsup worker pairs to start (jobs of the sweep run side by side on them).
    #[arg(long, default_value_t = 1)]
    pub pairs: usize,
    /// Threads per worker.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    #[arg(long, default_value = "127.0.0.1:50051")]
    pub grpc_addr: SocketAddr,
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub http_addr: SocketAddr,
    /// Directory of the store and checkpoints (kept afterwards).
    #[arg(long, default_value = "sweep-data")]
    pub data_dir: PathBuf,
    /// Which evaluation the report uses.
    #[arg(long, value_enum, default_value = "test")]
    pub split: Split,
    /// Also write the report (Markdown) to this file.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// The worker binary (default: `worker` beside this executable).
    #[arg(long)]
    pub worker_bin: Option<PathBuf>,
    /// Keep the coordinator and dashboard up after the sweep ends, until Ctrl-C.
    #[arg(long)]
    pub keep_serving: bool,
}

pub async fn run(args: SweepArgs) -> anyhow::Result<()> {
    if args.pairs == 0 || args.pairs > 64 {
        bail!("--pairs must be between 1 and 64");
    }
    let sweep_toml = std::fs::read_to_string(&args.file)
        .with_context(|| format!("cannot read sweep file {}", args.file.display()))?;
    // Refuse a bad file before starting anything (the coordinator checks it again on submission).
    let sweep = crate::sweep::spec::Sweep::from_toml(&sweep_toml, &[])
        .with_context(|| format!("sweep file {}", args.file.display()))?;
    let worker_bin = worker_binary(args.worker_bin.as_deref())?;
    let local = start_local(&args.data_dir, args.grpc_addr, args.http_addr).await?;
    let client_env = local.client_env();
    let Local {
        running,
        url,
        token,
        dashboard_note,
        ..
    } = local;
    let mut workers = Workers(Vec::new());
    for i in 0..args.pairs {
        for branch in ["sup", "unsup"] {
            let child = spawn_worker(&worker_bin, branch, &url, args.threads, &token)?;
            workers.0.push((format!("{branch} #{i}"), child));
        }
    }
    let mut client = client::connect_with(&url, Some(token.clone())).await?;
    let submitted = client
        .submit_sweep(pb::SubmitSweepRequest { sweep_toml })
        .await
        .map_err(|s| anyhow::anyhow!("the sweep was refused ({:?}): {}", s.code(), s.message()))?
        .into_inner();
    let ids: BTreeSet<String> = submitted.job_ids.iter().cloned().collect();
    println!(
        "sweep {}: {} rows × {} seeds = {} jobs on {} worker pair(s); dashboard: http://{}/compare?sweep={} {}",
        submitted.sweep,
        sweep.rows.len(),
        sweep.seeds.len(),
        ids.len(),
        args.pairs,
        running.http_addr,
        submitted.sweep,
        dashboard_note
    );

    let started = Instant::now();
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} steps  eta {eta}  {msg}",
        )
        .expect("a valid template")
        .progress_chars("=> "),
    );
    let mut ended: BTreeSet<String> = BTreeSet::new();
    let mut tick = tokio::time::interval(Duration::from_secs(2));
    let jobs = loop {
        tokio::select! {
            _ = tick.tick() => {}
            r = tokio::signal::ctrl_c() => {
                r?;
                bar.abandon_with_message("interrupted");
                bail!("interrupted; the sweep's jobs stay in {} (state kept)", args.data_dir.display());
            }
        }
        workers.check_alive()?;
        let jobs: Vec<pb::JobStatus> = client::list_all_jobs(&mut client)
            .await
            .context("listing the sweep's jobs")?
            .into_iter()
            .filter(|j| ids.contains(&j.job_id))
            .collect();
        let total: u64 = jobs.iter().map(|j| j.steps_total).sum();
        let done: u64 = jobs
            .iter()
            .map(|j| {
                if client::is_terminal(j.state) {
                    j.steps_total
                } else {
                    j.branches.iter().map(|b| b.step).min().unwrap_or(0)
                }
            })
            .sum();
        bar.set_length(total);
        bar.set_position(done);
        let running_now = jobs
            .iter()
            .filter(|j| j.state == pb::JobState::Running as i32)
            .count();
        bar.set_message(format!(
            "{} of {} jobs ended, {running_now} running",
            ended.len(),
            jobs.len()
        ));
        for j in &jobs {
            if client::is_terminal(j.state) && ended.insert(j.job_id.clone()) {
                let results: Vec<String> = j
                    .branches
                    .iter()
                    .filter_map(|b| {
                        let e = b.test.as_ref()?;
                        Some(format!(
                            "{} abs_rel {:.4}",
                            branch_name(b.branch),
                            e.metrics.get("abs_rel").copied().unwrap_or(f64::NAN)
                        ))
                    })
                    .collect();
                bar.println(format!(
                    "{} {:<28} {}{}  {}",
                    j.job_id,
                    j.name,
                    state_name(j.state),
                    if j.message.is_empty() {
                        String::new()
                    } else {
                        format!(" ({})", j.message)
                    },
                    results.join(", ")
                ));
            }
        }
        if jobs.len() == ids.len() && jobs.iter().all(|j| client::is_terminal(j.state)) {
            break jobs;
        }
    };
    bar.finish_and_clear();
    let report = SweepReport::build(&submitted.sweep, &jobs, args.split)
        .context("the sweep's jobs are gone from the listing")?;
    let md = report.markdown();
    println!(
        "sweep {} ended after {:.1} min\n\n{md}",
        submitted.sweep,
        started.elapsed().as_secs_f64() / 60.0
    );
    if let Some(path) = &args.report {
        std::fs::write(path, &md).with_context(|| format!("cannot write {}", path.display()))?;
        println!("report written to {}", path.display());
    }
    if args.keep_serving {
        println!(
            "serving until Ctrl-C: http://{}/compare?sweep={}; client commands: `{client_env}coordinator report {} --coordinator {url}`",
            running.http_addr, submitted.sweep, submitted.sweep
        );
        tokio::signal::ctrl_c().await?;
    }
    drop(workers);
    running.shutdown().await?;
    let failed = report
        .states
        .iter()
        .filter(|(s, _)| s.as_str() != "succeeded")
        .map(|(_, n)| n)
        .sum::<usize>();
    if failed > 0 {
        bail!("{failed} job(s) of the sweep did not succeed (see above)");
    }
    Ok(())
}
