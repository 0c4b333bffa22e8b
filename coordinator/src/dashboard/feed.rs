//! The dashboard's background task: it follows the coordinator's events, keeps the progress tracker current
//! and renders a sample row whenever a branch's report completes a newer step's pictures (into the gallery and
//! the store).

use super::sample_row;
use super::Dashboard;
use crate::state::events::Event;
use crate::store::records::MetricRecord;
use anyhow::Context;
use std::sync::Arc;
use tokio::sync::{broadcast, watch};

/// Run until the coordinator stops.
pub async fn run(
    dash: Arc<Dashboard>,
    mut events: broadcast::Receiver<Arc<Event>>,
    mut stop: watch::Receiver<bool>,
) -> anyhow::Result<()> {
    loop {
        let ev = tokio::select! {
            ev = events.recv() => match ev {
                Ok(ev) => ev,
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    tracing::debug!(missed = n, "the dashboard feed lagged behind the events");
                    continue;
                }
                Err(broadcast::error::RecvError::Closed) => return Ok(()),
            },
            _ = stop.wait_for(|s| *s) => return Ok(()),
        };
        // A deleted job's status event: its pictures go too.
        if let Event::Status { job_id } = &*ev {
            if dash.core.registry().job(job_id).is_err() {
                dash.galleries.remove(job_id);
                if let Err(e) = dash.sample_rows.forget(job_id) {
                    // They are swept at the next start, as rows of a job the store no longer has.
                    tracing::warn!(job = %job_id, "the deleted job's stored sample rows stay until restart: {e}");
                }
            }
        }
        if let Event::Metrics(m) = &*ev {
            dash.progress.observe(m);
            if let Err(e) = render_row(&dash, m).await {
                tracing::warn!(job = %m.job_id, step = m.step, "no sample row: {e:#}");
            }
        }
    }
}

/// Render the newest complete row of `m`'s job if it is newer than the job's latest row (in memory, or stored
/// before a restart).
async fn render_row(dash: &Arc<Dashboard>, m: &MetricRecord) -> anyhow::Result<()> {
    let (branches, steps_total) = {
        let reg = dash.core.registry();
        match reg.job(&m.job_id) {
            Ok(job) => (job.branches(), job.steps_total),
            Err(_) => return Ok(()),
        }
    };
    let Some(source) = sample_row::assemble(&dash.core.live, &m.job_id, branches) else {
        return Ok(());
    };
    let latest = dash
        .gallery(&m.job_id)
        .and_then(|g| g.latest().map(|r| (r.generation, r.step)));
    if latest.is_some_and(|latest| (m.generation, source.step) <= latest) {
        return Ok(());
    }
    let (generation, at_ms) = (m.generation, m.at_ms);
    let (job_id, d) = (m.job_id.clone(), dash.clone());
    tokio::task::spawn_blocking(move || -> anyhow::Result<()> {
        let row = source.render(generation, at_ms)?;
        d.offer_row(&job_id, steps_total, row);
        Ok(())
    })
    .await
    .context("the rendering task panicked")??;
    // Nobody listening is fine.
    let _ = dash.rows.send(m.job_id.clone());
    Ok(())
}
