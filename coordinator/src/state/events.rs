//! Job events for watchers: the WatchJob stream and the dashboard's live updates.

use crate::store::records::{CheckpointRecord, EvalRecord, MetricRecord};
use std::sync::Arc;
use tokio::sync::broadcast;

/// Something that happened to a job.
#[derive(Clone, Debug)]
pub enum Event {
    /// The job's state, run or progress changed: read its status again.
    Status {
        job_id: String,
    },
    Metrics(MetricRecord),
    Eval(EvalRecord),
    Checkpoint(CheckpointRecord),
}

impl Event {
    pub fn job_id(&self) -> &str {
        match self {
            Event::Status { job_id } => job_id,
            Event::Metrics(m) => &m.job_id,
            Event::Eval(e) => &e.job_id,
            Event::Checkpoint(c) => &c.job_id,
        }
    }
}

/// A broadcast of every job's events; slow subscribers miss events (and are told so by the channel).
pub struct EventBus {
    tx: broadcast::Sender<Arc<Event>>,
}

impl EventBus {
    pub fn new(capacity: usize) -> EventBus {
        EventBus {
            tx: broadcast::channel(capacity).0,
        }
    }

    pub fn publish(&self, event: Event) {
        // No subscriber is not an error.
        let _ = self.tx.send(Arc::new(event));
    }

    pub fn subscribe(&self) -> broadcast::Receiver<Arc<Event>> {
        self.tx.subscribe()
    }
}
