//! `GET /api/jobs/{id}/events`: a job's live updates as server-sent events, from the coordinator's event
//! bus and the dashboard's new sample rows:
//!
//! - `status`: the job summary (at once, then at most every [`STATUS_EVERY`] while it changes)
//! - `metric`: a training point as `/api/jobs/{id}/metrics` lists them
//! - `eval`: an evaluation as `/api/jobs/{id}/evals` lists them
//! - `checkpoint`: a stored checkpoint
//! - `samples`: the sample rows changed (the body is `/api/jobs/{id}/samples`)
//! - `resync`: events were missed (a slow reader): fetch everything again
//!
//! The stream ends when the coordinator shuts down, so that a graceful shutdown never waits on a browser.

use super::api::samples_view;
use super::api_error::ApiError;
use super::views;
use super::Dashboard;
use crate::events::Event;
use axum::extract::{Path, State};
use axum::response::sse::{Event as SseEvent, KeepAlive, Sse};
use serde::Serialize;
use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::watch;
use tokio::sync::{broadcast, mpsc};
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::Stream;

/// Status events come with nearly every report (progress, exchange counts): send at most one per this.
pub const STATUS_EVERY: Duration = Duration::from_millis(750);

type Tx = mpsc::Sender<Result<SseEvent, Infallible>>;

pub async fn job_events(
    State(dash): State<Arc<Dashboard>>,
    Path(id): Path<String>,
) -> Result<Sse<impl Stream<Item = Result<SseEvent, Infallible>>>, ApiError> {
    // Subscribe before reading the status, so nothing between the two is lost.
    let events = dash.core.events.subscribe();
    let rows = dash.rows.subscribe();
    views::job_summary(&dash.core, &dash.progress, &id)?;
    let (tx, rx) = mpsc::channel(256);
    tokio::spawn(forward(dash, id, events, rows, tx));
    Ok(Sse::new(ReceiverStream::new(rx)).keep_alive(KeepAlive::default()))
}

/// Send one event; false when the browser has gone.
async fn send(tx: &Tx, name: &str, body: &impl Serialize) -> bool {
    match SseEvent::default().event(name).json_data(body) {
        Ok(ev) => tx.send(Ok(ev)).await.is_ok(),
        Err(e) => {
            tracing::warn!(event = name, "cannot encode a dashboard event: {e}");
            true
        }
    }
}

async fn send_status(dash: &Dashboard, job_id: &str, tx: &Tx) -> bool {
    match views::job_summary(&dash.core, &dash.progress, job_id) {
        Ok(s) => send(tx, "status", &s).await,
        Err(e) => {
            tracing::warn!(job = %job_id, "dashboard status: {e}");
            true
        }
    }
}

/// The coordinator is stopping (or gone).
async fn stopped(stop: &mut watch::Receiver<bool>) {
    let _ = stop.wait_for(|s| *s).await;
}

async fn forward(
    dash: Arc<Dashboard>,
    job_id: String,
    mut events: broadcast::Receiver<Arc<Event>>,
    mut rows: broadcast::Receiver<String>,
    tx: Tx,
) {
    let mut stop = dash.stop.clone();
    if !send_status(&dash, &job_id, &tx).await {
        return;
    }
    let mut status_due = false;
    let mut tick = tokio::time::interval(STATUS_EVERY);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        let alive = tokio::select! {
            ev = events.recv() => match ev {
                Ok(ev) if ev.job_id() != job_id => true,
                Ok(ev) => match &*ev {
                    Event::Status { .. } => {
                        status_due = true;
                        true
                    }
                    Event::Metrics(m) => send(&tx, "metric", m).await,
                    Event::Eval(e) => send(&tx, "eval", e).await,
                    Event::Checkpoint(c) => send(&tx, "checkpoint", c).await,
                },
                Err(broadcast::error::RecvError::Lagged(_)) => send(&tx, "resync", &()).await,
                Err(broadcast::error::RecvError::Closed) => false,
            },
            row = rows.recv() => match row {
                Ok(j) if j != job_id => true,
                Ok(_) => send(&tx, "samples", &samples_view(&dash, &job_id)).await,
                Err(broadcast::error::RecvError::Lagged(_)) => {
                    send(&tx, "samples", &samples_view(&dash, &job_id)).await
                }
                Err(broadcast::error::RecvError::Closed) => false,
            },
            _ = tick.tick() => {
                if status_due {
                    status_due = false;
                    send_status(&dash, &job_id, &tx).await
                } else {
                    true
                }
            }
            _ = tx.closed() => false,
            _ = stopped(&mut stop) => false,
        };
        if !alive {
            return;
        }
    }
}
