//! The dashboard: a live view of training for researchers, served by the coordinator's HTTP server.
//!
//! Pages (`pages.rs`, assets in `coordinator/assets/`): the overview of jobs and workers, a job's loss curves,
//! validation metrics, latest sample row and gallery over training, and the comparison of several jobs. The
//! pages read the JSON API (`api.rs`) and follow a job live through server-sent events (`sse.rs`); `/metrics`
//! is the Prometheus text (`metrics.rs`). The pictures are made from what the coordinator already receives
//! (`sample_row.rs`, `images.rs`) by a background task (`feed.rs`), kept in memory (`gallery.rs`) and in the
//! store under a byte budget (`gallery_store.rs`), so that a restart keeps them.
//!
//! Every page is read-only: there is no cancel button (cancelling needs the service token of issue #7).

pub mod api;
pub mod api_error;
pub mod compare;
pub mod exposition;
pub mod feed;
pub mod gallery;
pub mod gallery_store;
pub mod images;
pub mod metrics;
pub mod pages;
pub mod progress;
pub mod sample_row;
pub mod sse;
pub mod views;

use crate::state::Coordinator;
use anyhow::Context;
use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use gallery::{Galleries, Gallery};
use gallery_store::{GalleryStore, SampleBudget};
use progress::ProgressTracker;
use std::sync::Arc;
use tokio::sync::{broadcast, watch};
use tokio::task::JoinHandle;

pub struct Dashboard {
    pub core: Arc<Coordinator>,
    pub progress: ProgressTracker,
    pub galleries: Galleries,
    /// The galleries' rows in the store.
    pub sample_rows: GalleryStore,
    /// Ids of jobs whose sample rows changed.
    rows: broadcast::Sender<String>,
    /// Set when the coordinator stops: live streams end.
    stop: watch::Receiver<bool>,
    /// Places for live event streams ([`sse::MAX_STREAMS`]); one more is refused.
    streams: Arc<tokio::sync::Semaphore>,
}

impl Dashboard {
    /// The dashboard over `core`, with its background task (which ends when `stop` turns true). The progress
    /// tracker starts from the metrics the store holds, so speeds and latest losses survive a restart; sample
    /// rows are kept in the store within `samples`.
    pub fn start(
        core: Arc<Coordinator>,
        stop: watch::Receiver<bool>,
        samples: SampleBudget,
    ) -> anyhow::Result<(Arc<Dashboard>, JoinHandle<anyhow::Result<()>>)> {
        let events = core.events.subscribe();
        let sample_rows = GalleryStore::open(core.store.clone(), samples, &|id| {
            core.registry().job(id).is_ok()
        })
        .context("reading the stored sample rows")?;
        let dash = Arc::new(Dashboard {
            core,
            progress: ProgressTracker::default(),
            galleries: Galleries::default(),
            sample_rows,
            rows: broadcast::channel(256).0,
            stop: stop.clone(),
            streams: Arc::new(tokio::sync::Semaphore::new(sse::MAX_STREAMS)),
        });
        dash.seed_progress();
        let task = tokio::spawn(feed::run(dash.clone(), events, stop));
        Ok((dash, task))
    }

    /// A job's gallery, from memory or else from the store; none for a job the coordinator does not have.
    pub fn gallery(&self, job_id: &str) -> Option<Gallery> {
        let steps_total = self.core.registry().job(job_id).ok()?.steps_total;
        match self
            .sample_rows
            .gallery(&self.galleries, job_id, steps_total)
        {
            Ok(g) => g,
            Err(e) => {
                tracing::warn!(job = %job_id, "cannot read the job's stored sample rows: {e}");
                self.galleries.get(job_id)
            }
        }
    }

    /// Give a job's gallery a new row, kept in the store too.
    pub fn offer_row(&self, job_id: &str, steps_total: u64, row: sample_row::SampleRow) {
        let known = |id: &str| self.core.registry().job(id).is_ok();
        if let Err(e) = self
            .sample_rows
            .offer(&self.galleries, job_id, steps_total, row, &known)
        {
            tracing::warn!(job = %job_id, "the sample row is not stored: {e}");
        }
    }

    fn seed_progress(&self) {
        let ids: Vec<String> = self.core.registry().jobs.keys().cloned().collect();
        for id in ids {
            match self.core.store.metrics(&id) {
                Ok(points) => {
                    for m in &points {
                        self.progress.observe(m);
                    }
                }
                Err(e) => {
                    tracing::warn!(job = %id, "dashboard: cannot read the job's metrics: {e}")
                }
            }
        }
    }

    /// The dashboard's routes: pages, assets, `/api/...` and `/metrics`.
    pub fn router(self: &Arc<Self>) -> Router {
        Router::new()
            .route("/", get(pages::overview))
            .route("/jobs/{id}", get(pages::job))
            .route("/compare", get(pages::compare))
            .route("/assets/{name}", get(pages::asset))
            .route("/api/overview", get(api::overview))
            .route("/api/jobs", get(api::jobs))
            .route("/api/jobs/{id}", get(api::job))
            .route("/api/jobs/{id}/metrics", get(api::metrics))
            .route("/api/jobs/{id}/evals", get(api::evals))
            .route("/api/jobs/{id}/metrics.csv", get(api::metrics_csv))
            .route("/api/jobs/{id}/evals.csv", get(api::evals_csv))
            .route("/api/jobs/{id}/samples", get(api::samples))
            .route(
                "/api/jobs/{id}/samples/{step}/{file}",
                get(api::sample_image),
            )
            .route("/api/jobs/{id}/events", get(sse::job_events))
            .route("/api/workers", get(api::workers))
            .route("/api/compare", get(api::compare))
            .route("/metrics", get(prometheus))
            .with_state(self.clone())
    }
}

async fn prometheus(State(dash): State<Arc<Dashboard>>) -> Result<Response, api_error::ApiError> {
    let text = metrics::render(&dash.core, &dash.progress)?;
    Ok(([(header::CONTENT_TYPE, exposition::CONTENT_TYPE)], text).into_response())
}
