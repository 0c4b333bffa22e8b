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
//! The stream ends when the coordinator shuts down, so that a graceful shutdown never waits on a browser. At
//! most [`MAX_STREAMS`] are open at once; one more is answered 503.

use super::api::samples_view;
use super::api_error::ApiError;
use super::views;
use super::Dashboard;
use crate::state::events::Event;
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

/// Live event streams open at once, over all jobs.
pub const MAX_STREAMS: usize = 256;

type Tx = mpsc::Sender<Result<SseEvent, Infallible>>;

pub async fn job_events(
    State(dash): State<Arc<Dashboard>>,
    Path(id): Path<String>,
) -> Result<Sse<impl Stream<Item = Result<SseEvent, Infallible>>>, ApiError> {
    let Ok(place) = dash.streams.clone().try_acquire_owned() else {
        dash.core.refusals.refuse(
            crate::state::refusals::Reason::EventStreams,
            "too many event streams",
            None,
            std::time::Instant::now(),
        );
        return Err(ApiError::unavailable(format!(
            "{MAX_STREAMS} live streams are open already; try again later"
        )));
    };
    // Subscribe before reading the status, so nothing between the two is lost.
    let events = dash.core.events.subscribe();
    let rows = dash.rows.subscribe();
    views::job_summary(&dash.core, &dash.progress, &id)?;
    let (tx, rx) = mpsc::channel(256);
    tokio::spawn(async move {
        forward(dash, id, events, rows, tx).await;
        // The place is free again once the stream has ended.
        drop(place);
    });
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

#[cfg(test)]
mod tests {
    use crate::commands::serve;
    use crate::state::Config;
    use std::time::Duration;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    use tokio::net::TcpStream;

    /// Read from the stream until `text` has arrived.
    async fn read_until(s: &mut TcpStream, got: &mut Vec<u8>, text: &str) {
        let mut buf = [0u8; 4096];
        while !String::from_utf8_lossy(got).contains(text) {
            let n = tokio::time::timeout(Duration::from_secs(5), s.read(&mut buf))
                .await
                .unwrap_or_else(|_| panic!("no '{text}' in {}", String::from_utf8_lossy(got)))
                .unwrap();
            assert!(
                n > 0,
                "the stream ended early: {}",
                String::from_utf8_lossy(got)
            );
            got.extend_from_slice(&buf[..n]);
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_job_stream_follows_its_status_and_ends_with_the_server() {
        let dir = tempfile::tempdir().unwrap();
        let config = Config {
            data_dir: dir.path().to_path_buf(),
            data_roots: vec![],
            heartbeat_timeout: Duration::from_secs(5),
            limits: Default::default(),
        };
        let any = "127.0.0.1:0".parse().unwrap();
        let running = serve::start(config, any, any, crate::grpc::auth::RequireToken::new(None))
            .await
            .unwrap();
        let id = running.core.submit("[schedule]\nsteps = 3\n").unwrap();
        let mut s = TcpStream::connect(running.http_addr).await.unwrap();
        let req = format!("GET /api/jobs/{id}/events HTTP/1.1\r\nHost: test\r\n\r\n");
        s.write_all(req.as_bytes()).await.unwrap();
        let mut got = Vec::new();
        read_until(&mut s, &mut got, "\"state\":\"queued\"").await;
        let text = String::from_utf8_lossy(&got).to_string();
        assert!(text.contains("text/event-stream"), "{text}");
        assert!(text.contains("event: status"), "{text}");

        // A change of the job reaches the open stream.
        running.core.cancel(&id).unwrap();
        read_until(&mut s, &mut got, "\"state\":\"cancelled\"").await;

        // Shutting down ends the stream instead of waiting for the browser to leave.
        tokio::time::timeout(Duration::from_secs(10), running.shutdown())
            .await
            .expect("the shutdown waited on an open event stream")
            .unwrap();
        let mut rest = Vec::new();
        tokio::time::timeout(Duration::from_secs(5), s.read_to_end(&mut rest))
            .await
            .expect("the stream stayed open after the shutdown")
            .unwrap();
    }

    #[tokio::test]
    async fn an_unknown_job_has_no_stream() {
        let dir = tempfile::tempdir().unwrap();
        let config = Config {
            data_dir: dir.path().to_path_buf(),
            data_roots: vec![],
            heartbeat_timeout: Duration::from_secs(5),
            limits: Default::default(),
        };
        let any = "127.0.0.1:0".parse().unwrap();
        let running = serve::start(config, any, any, crate::grpc::auth::RequireToken::new(None))
            .await
            .unwrap();
        let mut s = TcpStream::connect(running.http_addr).await.unwrap();
        s.write_all(b"GET /api/jobs/job-404/events HTTP/1.0\r\n\r\n")
            .await
            .unwrap();
        let mut out = String::new();
        s.read_to_string(&mut out).await.unwrap();
        assert!(out.starts_with("HTTP/1.0 404"), "{out}");
        assert!(out.contains("no job 'job-404'"), "{out}");
        running.shutdown().await.unwrap();
    }
}
