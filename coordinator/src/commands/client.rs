//! The client commands (`submit`, `jobs`, `status`, `history`, `watch`, `cancel`, `delete`, `prune`, `export`):
//! gRPC calls to a running coordinator, printed for people (and `history --csv` for programs).

use crate::sweep::report::{Split, SweepReport};
use anyhow::{bail, Context};
use mdd_api::auth::{with_token, AuthChannel, Token};
use mdd_api::conversions::branch_field;
use mdd_api::pb;
use mdd_api::pb::job_service_client::JobServiceClient;
use mdd_common::spec::Branch;
use sha2::{Digest, Sha256};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use tokio_stream::StreamExt;

/// The CA certificate client commands trust for an `https://` coordinator (`--tls-ca` / `MDD_TLS_CA`), set
/// once by `main` before any command runs; unset, [`connect`] reads `MDD_TLS_CA` itself.
static TLS_CA: OnceLock<Option<PathBuf>> = OnceLock::new();

pub fn trust_ca(ca: Option<PathBuf>) {
    // Set once at start; a second call (none is made) would keep the first value.
    let _ = TLS_CA.set(ca);
}

/// A job-service client whose calls carry the service token from the environment, over TLS for an
/// `https://` URL.
pub async fn connect(url: &str) -> anyhow::Result<JobServiceClient<AuthChannel>> {
    let token = Token::from_env().context("reading the service token")?;
    let ca = TLS_CA
        .get()
        .cloned()
        .unwrap_or_else(mdd_api::tls::ca_from_env);
    connect_tls(url, token, ca.as_deref()).await
}

/// A plaintext connection (`http://` URLs), as in-process callers use.
pub async fn connect_with(
    url: &str,
    token: Option<Token>,
) -> anyhow::Result<JobServiceClient<AuthChannel>> {
    connect_tls(url, token, None).await
}

pub async fn connect_tls(
    url: &str,
    token: Option<Token>,
    ca: Option<&Path>,
) -> anyhow::Result<JobServiceClient<AuthChannel>> {
    let hint = if url.starts_with("https://") {
        "is `coordinator serve` running, with --tls-cert/--tls-key, and is --tls-ca the CA that signed its certificate?"
    } else {
        "is `coordinator serve` running? (if it serves TLS, use an https:// URL and --tls-ca)"
    };
    let channel = mdd_api::tls::endpoint(url, ca)?
        .connect()
        .await
        .with_context(|| format!("cannot reach the coordinator at {url}; {hint}"))?;
    Ok(JobServiceClient::new(with_token(channel, token))
        .max_decoding_message_size(pb::MAX_MESSAGE_BYTES)
        .max_encoding_message_size(pb::MAX_MESSAGE_BYTES))
}

/// A refused call, said plainly.
fn refused(what: &str, s: tonic::Status) -> anyhow::Error {
    // The coordinator never answers these codes itself, nor with an HTTP/2 error: the connection failed under
    // the call, most often a plaintext client talking to a TLS port.
    use tonic::Code::{Cancelled, Unavailable, Unknown};
    let transport = matches!(s.code(), Cancelled | Unavailable | Unknown)
        || s.message().starts_with("h2 protocol error");
    let hint = if transport {
        "; the connection failed: if the coordinator serves TLS, use an https:// URL and --tls-ca (or MDD_TLS_CA)"
    } else {
        ""
    };
    anyhow::anyhow!("{what} refused ({:?}): {}{hint}", s.code(), s.message())
}

/// Whether a job in `state` has ended (succeeded, failed or cancelled).
pub fn is_terminal(state: i32) -> bool {
    matches!(
        pb::JobState::try_from(state),
        Ok(pb::JobState::Succeeded | pb::JobState::Failed | pb::JobState::Cancelled)
    )
}

pub fn state_name(state: i32) -> &'static str {
    match pb::JobState::try_from(state) {
        Ok(pb::JobState::Queued) => "queued",
        Ok(pb::JobState::Running) => "running",
        Ok(pb::JobState::Paused) => "paused",
        Ok(pb::JobState::Succeeded) => "succeeded",
        Ok(pb::JobState::Failed) => "failed",
        Ok(pb::JobState::Cancelled) => "cancelled",
        _ => "unknown",
    }
}

pub fn branch_name(b: i32) -> &'static str {
    branch_field(b, "branch").map_or("?", Branch::as_str)
}

/// Submit a job file, or a sweep file (one with a `[sweep]` table); prints the job id(s) on stdout, one per
/// line.
pub async fn submit(url: &str, file: &Path) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(file)
        .with_context(|| format!("cannot read job file {}", file.display()))?;
    let mut c = connect(url).await?;
    if crate::sweep::spec::is_sweep(&text) {
        let r = c
            .submit_sweep(pb::SubmitSweepRequest { sweep_toml: text })
            .await
            .map_err(|s| refused(&format!("sweep {}", file.display()), s))?
            .into_inner();
        eprintln!(
            "sweep {}: {} jobs queued; results with `coordinator report {}`, on the dashboard at /compare?sweep={}",
            r.sweep,
            r.job_ids.len(),
            r.sweep,
            r.sweep
        );
        for id in r.job_ids {
            println!("{id}");
        }
        return Ok(());
    }
    let r = c
        .submit_job(pb::SubmitJobRequest { spec_toml: text })
        .await
        .map_err(|s| refused(&format!("job {}", file.display()), s))?;
    println!("{}", r.into_inner().job_id);
    Ok(())
}

/// Every job the coordinator holds, page by page (each page is a bounded message whatever the store holds).
pub async fn list_all_jobs(
    c: &mut JobServiceClient<AuthChannel>,
) -> anyhow::Result<Vec<pb::JobStatus>> {
    let mut jobs = Vec::new();
    let mut page_token = String::new();
    loop {
        let page = c
            .list_jobs(pb::ListJobsRequest {
                page_size: 0,
                page_token,
            })
            .await
            .map_err(|s| refused("listing jobs", s))?
            .into_inner();
        jobs.extend(page.jobs);
        if page.next_page_token.is_empty() {
            return Ok(jobs);
        }
        page_token = page.next_page_token;
    }
}

/// Print a sweep's results (Markdown table, or JSON).
pub async fn report(url: &str, sweep: &str, split: Split, json: bool) -> anyhow::Result<()> {
    let mut c = connect(url).await?;
    let jobs = list_all_jobs(&mut c).await?;
    let Some(report) = SweepReport::build(sweep, &jobs, split) else {
        bail!("no job belongs to a sweep named '{sweep}' (`coordinator jobs` lists the jobs)");
    };
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.markdown());
    }
    Ok(())
}

pub async fn jobs(url: &str) -> anyhow::Result<()> {
    let mut c = connect(url).await?;
    let jobs = list_all_jobs(&mut c).await?;
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "{:<12} {:<20} {:<10} {:<9} {:>13} {:>9}",
        "JOB", "NAME", "KIND", "STATE", "STEP", "EXCHANGES"
    )?;
    for j in jobs {
        let step = j.branches.iter().map(|b| b.step).min().unwrap_or(0);
        writeln!(
            out,
            "{:<12} {:<20} {:<10} {:<9} {:>13} {:>9}",
            j.job_id,
            j.name,
            j.kind,
            state_name(j.state),
            format!("{step}/{}", j.steps_total),
            j.exchanges
        )?;
    }
    Ok(())
}

fn print_status(j: &pb::JobStatus) {
    println!("job        {} ({})", j.job_id, j.name);
    println!("kind       {}", j.kind);
    println!("state      {}", state_name(j.state));
    if !j.message.is_empty() {
        println!("message    {}", j.message);
    }
    println!("steps      {}", j.steps_total);
    println!("exchanges  {}", j.exchanges);
    for b in &j.branches {
        let worker = if b.worker_id.is_empty() {
            "-"
        } else {
            &b.worker_id
        };
        println!(
            "branch     {:<5} step {:>7}{}  worker {worker}",
            branch_name(b.branch),
            b.step,
            if b.finished { " (finished)" } else { "" }
        );
        for (label, e) in [("val", &b.last_val), ("test", &b.test)] {
            if let Some(e) = e {
                let mut m: Vec<_> = e.metrics.iter().collect();
                m.sort_by(|a, b| a.0.cmp(b.0));
                let m: Vec<String> = m.iter().map(|(k, v)| format!("{k} {v:.4}")).collect();
                println!("  {label:<4} @{:<6} {}", e.step, m.join("  "));
            }
        }
    }
    for r in &j.runs {
        println!(
            "run        g{} from step {}: {}",
            r.generation, r.start_step, r.reason
        );
    }
    if let Some(p) = &j.latest_pair {
        println!("pair       step {} (run g{})", p.step, p.generation);
    }
}

pub async fn status(url: &str, job_id: &str) -> anyhow::Result<()> {
    let mut c = connect(url).await?;
    let j = c
        .get_job(pb::GetJobRequest {
            job_id: job_id.to_string(),
        })
        .await
        .map_err(|s| refused("status", s))?
        .into_inner();
    print_status(&j);
    Ok(())
}

/// Print a job's training points (or evaluations) as aligned text or CSV.
pub async fn history(url: &str, job_id: &str, csv: bool, evals: bool) -> anyhow::Result<()> {
    let mut c = connect(url).await?;
    let h = c
        .get_history(pb::GetHistoryRequest {
            job_id: job_id.to_string(),
        })
        .await
        .map_err(|s| refused("history", s))?
        .into_inner();
    let table = if evals {
        let e: Vec<crate::history::Evaluation> = h.evals.iter().map(Into::into).collect();
        crate::history::evaluations(&e)
    } else {
        let p: Vec<crate::history::TrainingPoint> = h.metrics.iter().map(Into::into).collect();
        crate::history::training(&p)
    };
    let out = if csv { table.csv() } else { table.text() };
    std::io::stdout().lock().write_all(out.as_bytes())?;
    Ok(())
}

/// Print a job's events until it ends; fails when the job did not succeed.
pub async fn watch(url: &str, job_id: &str) -> anyhow::Result<()> {
    let mut c = connect(url).await?;
    let mut events = c
        .watch_job(pb::WatchJobRequest {
            job_id: job_id.to_string(),
        })
        .await
        .map_err(|s| refused("watch", s))?
        .into_inner();
    let mut last_state = -1;
    while let Some(ev) = events.next().await {
        match ev.map_err(|s| refused("watch", s))?.event {
            Some(pb::job_event::Event::Status(s)) if s.state != last_state => {
                println!(
                    "{} {}{}",
                    s.job_id,
                    state_name(s.state),
                    if s.message.is_empty() {
                        String::new()
                    } else {
                        format!(": {}", s.message)
                    }
                );
                last_state = s.state;
            }
            Some(pb::job_event::Event::Metrics(m)) => {
                let total = m.losses.get("total").copied().unwrap_or(f64::NAN);
                println!(
                    "{:<5} step {:>6}  total {total:.4}  {:.0} ms/step  exchange {:.1} ms",
                    branch_name(m.branch),
                    m.step,
                    m.step_ms,
                    m.exchange_ms
                );
            }
            Some(pb::job_event::Event::Eval(e)) => {
                let abs_rel = e.metrics.get("abs_rel").copied().unwrap_or(f64::NAN);
                println!(
                    "{:<5} {} @{}  abs_rel {abs_rel:.4}",
                    branch_name(e.branch),
                    e.split,
                    e.step
                );
            }
            Some(pb::job_event::Event::Checkpoint(k)) => {
                println!(
                    "{:<5} checkpoint @{} ({} bytes)",
                    branch_name(k.branch),
                    k.step,
                    k.size_bytes
                );
            }
            Some(pb::job_event::Event::Status(_)) | None => {}
        }
    }
    if last_state != pb::JobState::Succeeded as i32 {
        bail!("job {job_id} ended {}", state_name(last_state));
    }
    Ok(())
}

pub async fn cancel(url: &str, job_id: &str) -> anyhow::Result<()> {
    let mut c = connect(url).await?;
    let j = c
        .cancel_job(pb::CancelJobRequest {
            job_id: job_id.to_string(),
        })
        .await
        .map_err(|s| refused("cancel", s))?
        .into_inner();
    println!("{} {}", j.job_id, state_name(j.state));
    Ok(())
}

/// What `export` writes.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExportFormat {
    /// The branch checkpoint itself (safetensors), for `worker eval`/`predict` and resuming.
    Checkpoint,
    /// Monodepth2's model folder (`mdd_common::monodepth2::export`).
    Monodepth2,
}

/// Delete a finished job and everything stored for it.
pub async fn delete(url: &str, job_id: &str) -> anyhow::Result<()> {
    let mut c = connect(url).await?;
    let r = c
        .delete_job(pb::DeleteJobRequest {
            job_id: job_id.to_string(),
        })
        .await
        .map_err(|s| refused("delete", s))?
        .into_inner();
    println!(
        "{} deleted ({} checkpoints, {} bytes)",
        r.job_id, r.checkpoints, r.bytes
    );
    Ok(())
}

/// Delete every finished job last updated more than `older_than` ago; prints their ids.
pub async fn prune(url: &str, older_than: std::time::Duration) -> anyhow::Result<()> {
    let mut c = connect(url).await?;
    let r = c
        .prune_jobs(pb::PruneJobsRequest {
            older_than_s: older_than.as_secs_f64(),
        })
        .await
        .map_err(|s| refused("prune", s))?
        .into_inner();
    for id in &r.job_ids {
        println!("{id}");
    }
    eprintln!(
        "{} finished jobs deleted ({} checkpoints, {} bytes)",
        r.job_ids.len(),
        r.checkpoints,
        r.bytes
    );
    Ok(())
}

/// Download a branch's checkpoint (the newest, or the one at `step`), verify it and write it atomically, or
/// as Monodepth2's model files into the folder `output`.
pub async fn export(
    url: &str,
    job_id: &str,
    branch: Branch,
    step: Option<u64>,
    format: ExportFormat,
    output: &Path,
) -> anyhow::Result<()> {
    let mut c = connect(url).await?;
    let mut stream = c
        .download_checkpoint(pb::DownloadCheckpointRequest {
            job_id: job_id.to_string(),
            branch: pb::Branch::from(branch).into(),
            step,
        })
        .await
        .map_err(|s| refused("export", s))?
        .into_inner();
    let mut info = None;
    let mut bytes = Vec::new();
    while let Some(chunk) = stream.next().await {
        match chunk.map_err(|s| refused("export", s))?.part {
            Some(pb::checkpoint_chunk::Part::Header(h)) => info = h.info,
            Some(pb::checkpoint_chunk::Part::Data(d)) => bytes.extend_from_slice(&d),
            None => {}
        }
    }
    let info = info.context("the coordinator sent no checkpoint header")?;
    let sha = hex::encode(Sha256::digest(&bytes));
    if bytes.len() as u64 != info.size_bytes || sha != info.sha256 {
        bail!(
            "the downloaded checkpoint does not match its header ({} bytes, sha256 {sha}; expected {} bytes, {})",
            bytes.len(),
            info.size_bytes,
            info.sha256
        );
    }
    if format == ExportFormat::Monodepth2 {
        let files =
            mdd_common::monodepth2::export_checkpoint(&bytes, output).with_context(|| {
                format!("writing the {branch} branch of {job_id} as Monodepth2 model files")
            })?;
        println!(
            "{}: {} branch of {job_id} at step {} as Monodepth2 model files ({})",
            output.display(),
            branch,
            info.step,
            files
                .iter()
                .filter_map(|f| f.file_name()?.to_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
        return Ok(());
    }
    let dir = output
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let mut tmp = tempfile::NamedTempFile::new_in(dir)
        .with_context(|| format!("cannot create a file in {}", dir.display()))?;
    tmp.write_all(&bytes)?;
    tmp.as_file().sync_all()?;
    tmp.persist(output)
        .with_context(|| format!("cannot write {}", output.display()))?;
    println!(
        "{}: {} branch of {job_id} at step {} ({} bytes, sha256 {})",
        output.display(),
        branch,
        info.step,
        info.size_bytes,
        info.sha256
    );
    Ok(())
}
