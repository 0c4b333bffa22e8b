//! The dashboard's JSON API: everything the pages show, under `/api/`.
//!
//! - `GET /api/overview`: `{jobs, workers, now_ms}` (the overview page)
//! - `GET /api/jobs`, `GET /api/jobs/{id}`: job summaries; one job with its spec, runs and checkpoints
//! - `GET /api/jobs/{id}/metrics`, `/evals`: every reported training point and evaluation
//! - `GET /api/jobs/{id}/metrics.csv`, `/evals.csv`: the same as CSV downloads ([`crate::history`])
//! - `GET /api/jobs/{id}/samples`: the latest sample row and the gallery over training, with image URLs
//! - `GET /api/jobs/{id}/samples/{step}/{image}.png`: one picture of a row
//! - `GET /api/workers`: workers with branch, state, last heartbeat and speed
//! - `GET /api/compare?jobs=a,b&branch=final|sup|unsup`: one row of final metrics per job, best marked

use super::api_error::ApiError;
use super::compare::{self, BranchChoice, Comparison};
use super::sample_row::{ImageKind, SampleRow};
use super::views::{self, JobDetail, JobSummary, WorkerSummary};
use super::Dashboard;
use crate::history::{self, Evaluation, TrainingPoint};
use crate::store::records::{now_ms, EvalRecord, JobRecord, MetricRecord};
use axum::extract::{Path, Query, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

type Dash = State<Arc<Dashboard>>;

#[derive(Serialize)]
pub struct Overview {
    pub jobs: Vec<JobSummary>,
    pub workers: Vec<WorkerSummary>,
    pub now_ms: i64,
}

/// One picture of a row, as the page loads it.
#[derive(Clone, Debug, Serialize)]
pub struct ImageMeta {
    pub kind: ImageKind,
    pub url: String,
    pub width: u32,
    pub height: u32,
}

#[derive(Clone, Debug, Serialize)]
pub struct RowMeta {
    pub step: u64,
    pub generation: u64,
    pub sample_id: String,
    pub at_ms: i64,
    pub images: Vec<ImageMeta>,
    /// The step of the input picture (the row's own, or the nearest with a thumbnail).
    pub input_step: Option<u64>,
}

/// A job's sample rows: the newest, and those kept over training (oldest first).
#[derive(Clone, Debug, Serialize)]
pub struct SamplesView {
    pub latest: Option<RowMeta>,
    pub gallery: Vec<RowMeta>,
}

fn row_meta(job_id: &str, row: &SampleRow) -> RowMeta {
    RowMeta {
        step: row.step,
        generation: row.generation,
        sample_id: row.sample_id.clone(),
        at_ms: row.at_ms,
        images: row
            .images
            .iter()
            .map(|(kind, p)| ImageMeta {
                kind: *kind,
                // The run's generation in the query: a resumed run's picture of the same step is a new URL.
                url: format!(
                    "/api/jobs/{job_id}/samples/{}/{}.png?g={}",
                    row.step,
                    kind.as_str(),
                    row.generation
                ),
                width: p.width,
                height: p.height,
            })
            .collect(),
        input_step: row.input_step,
    }
}

pub fn samples_view(dash: &Dashboard, job_id: &str) -> SamplesView {
    match dash.gallery(job_id) {
        Some(g) => SamplesView {
            latest: g.latest().map(|r| row_meta(job_id, r)),
            gallery: g.rows().iter().map(|r| row_meta(job_id, r)).collect(),
        },
        None => SamplesView {
            latest: None,
            gallery: vec![],
        },
    }
}

pub async fn overview(State(dash): Dash) -> Result<Json<Overview>, ApiError> {
    Ok(Json(Overview {
        jobs: views::job_summaries(&dash.core, &dash.progress)?,
        workers: views::worker_summaries(&dash.core, &dash.progress),
        now_ms: now_ms(),
    }))
}

pub async fn jobs(State(dash): Dash) -> Result<Json<Vec<JobSummary>>, ApiError> {
    Ok(Json(views::job_summaries(&dash.core, &dash.progress)?))
}

pub async fn job(State(dash): Dash, Path(id): Path<String>) -> Result<Json<JobDetail>, ApiError> {
    Ok(Json(views::job_detail(&dash.core, &dash.progress, &id)?))
}

pub async fn metrics(
    State(dash): Dash,
    Path(id): Path<String>,
) -> Result<Json<Vec<MetricRecord>>, ApiError> {
    Ok(Json(dash.core.history(&id)?.0))
}

pub async fn evals(
    State(dash): Dash,
    Path(id): Path<String>,
) -> Result<Json<Vec<EvalRecord>>, ApiError> {
    Ok(Json(dash.core.history(&id)?.1))
}

/// A CSV download named after the job.
fn csv_download(job_id: &str, what: &str, body: String) -> Response {
    // Job ids are the coordinator's own (`job-000001`); anything else is kept out of the header.
    let name: String = job_id
        .chars()
        .filter(|c| c.is_ascii_alphanumeric() || *c == '-' || *c == '_')
        .take(64)
        .collect();
    (
        [
            (header::CONTENT_TYPE, "text/csv; charset=utf-8".to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{name}-{what}.csv\""),
            ),
        ],
        body,
    )
        .into_response()
}

pub async fn metrics_csv(State(dash): Dash, Path(id): Path<String>) -> Result<Response, ApiError> {
    let points: Vec<TrainingPoint> = dash.core.history(&id)?.0.iter().map(Into::into).collect();
    Ok(csv_download(
        &id,
        "metrics",
        history::training(&points).csv(),
    ))
}

pub async fn evals_csv(State(dash): Dash, Path(id): Path<String>) -> Result<Response, ApiError> {
    let evals: Vec<Evaluation> = dash.core.history(&id)?.1.iter().map(Into::into).collect();
    Ok(csv_download(
        &id,
        "evals",
        history::evaluations(&evals).csv(),
    ))
}

pub async fn samples(
    State(dash): Dash,
    Path(id): Path<String>,
) -> Result<Json<SamplesView>, ApiError> {
    dash.core.registry().job(&id)?;
    Ok(Json(samples_view(&dash, &id)))
}

pub async fn sample_image(
    State(dash): Dash,
    Path((id, step, file)): Path<(String, u64, String)>,
) -> Result<Response, ApiError> {
    let kind = file
        .strip_suffix(".png")
        .and_then(ImageKind::parse)
        .ok_or_else(|| {
            ApiError::not_found(format!(
                "no picture '{file}': rows have input.png, sup_depth.png, sup_sigma.png, unsup_depth.png and unsup_sigma.png"
            ))
        })?;
    dash.core.registry().job(&id)?;
    let gallery = dash
        .gallery(&id)
        .ok_or_else(|| ApiError::not_found(format!("job '{id}' has no sample rows yet")))?;
    let row = gallery.row(step).ok_or_else(|| {
        ApiError::not_found(format!(
            "job '{id}' keeps no sample row of step {step} (see /api/jobs/{id}/samples for the rows kept)"
        ))
    })?;
    let picture = row.image(kind).ok_or_else(|| {
        ApiError::not_found(format!(
            "the row of step {step} of job '{id}' has no {} picture",
            kind.as_str()
        ))
    })?;
    Ok((
        [
            (header::CONTENT_TYPE, "image/png"),
            (header::CACHE_CONTROL, "public, max-age=86400"),
        ],
        picture.png.clone(),
    )
        .into_response())
}

pub async fn workers(State(dash): Dash) -> Json<Vec<WorkerSummary>> {
    Json(views::worker_summaries(&dash.core, &dash.progress))
}

#[derive(Deserialize)]
pub struct CompareQuery {
    /// Comma-separated job ids; none = every job (or every job of `sweep`).
    #[serde(default)]
    pub jobs: String,
    /// A sweep's name: its jobs, with the per-row summary over seeds.
    #[serde(default)]
    pub sweep: String,
    #[serde(default)]
    pub branch: String,
}

pub async fn compare(
    State(dash): Dash,
    Query(q): Query<CompareQuery>,
) -> Result<Json<Comparison>, ApiError> {
    let choice: BranchChoice = q.branch.parse().map_err(ApiError::bad_request)?;
    let sweep = q.sweep.trim();
    let (records, sweeps): (Vec<JobRecord>, Vec<String>) = {
        let reg = dash.core.registry();
        let ids: Vec<&str> = q
            .jobs
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .collect();
        let sweeps: std::collections::BTreeSet<String> = reg
            .jobs
            .values()
            .filter_map(|j| j.sweep.as_ref().map(|m| m.sweep.clone()))
            .collect();
        let records = if !ids.is_empty() {
            ids.iter()
                .map(|id| reg.job(id).cloned())
                .collect::<Result<_, _>>()?
        } else if !sweep.is_empty() {
            let of_sweep: Vec<JobRecord> = reg
                .jobs
                .values()
                .filter(|j| j.sweep.as_ref().is_some_and(|m| m.sweep == sweep))
                .cloned()
                .collect();
            if of_sweep.is_empty() {
                return Err(ApiError::not_found(format!("no sweep named '{sweep}'")));
            }
            of_sweep
        } else {
            reg.jobs.values().cloned().collect()
        };
        (records, sweeps.into_iter().collect())
    };
    let mut c = compare::compare(&records, choice);
    if !sweep.is_empty() {
        c.summary = Some(compare::sweep_summary(&records));
    }
    c.sweeps = sweeps;
    Ok(Json(c))
}
