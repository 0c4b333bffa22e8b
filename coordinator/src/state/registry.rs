//! The coordinator's live view of who does what: jobs (a write-through cache of the store), workers with
//! their last heartbeat, and the current run of each running job with its assignments.

use crate::error::CoordError;
use crate::store::records::{JobRecord, WorkerRecord};
use mdd_common::spec::Branch;
use std::collections::{BTreeMap, HashMap};
use std::time::{Duration, Instant};

/// How many ended assignments are remembered (to tell a late worker why its assignment ended).
const ENDED_MEMORY: usize = 4096;

/// A worker as the coordinator sees it now.
#[derive(Clone, Debug)]
pub struct LiveWorker {
    pub record: WorkerRecord,
    pub last_seen: Instant,
    /// The assignment it should be training (delivered on its next idle heartbeat).
    pub assignment: Option<String>,
    /// Last step it reported.
    pub step: u64,
}

impl LiveWorker {
    pub fn is_idle(&self) -> bool {
        !self.record.lost && self.assignment.is_none()
    }
}

/// One branch of a job's run, given to one worker.
#[derive(Clone, Debug, PartialEq)]
pub struct Assignment {
    pub id: String,
    pub job_id: String,
    pub generation: u64,
    pub branch: Branch,
    pub worker_id: String,
    /// First step to run (the checkpoint's step when one is given).
    pub start_step: u64,
    pub checkpoint_id: Option<String>,
    pub finished: bool,
}

/// A running job's current run.
#[derive(Clone, Debug)]
pub struct ActiveRun {
    pub generation: u64,
    pub assignments: Vec<Assignment>,
    /// How long the first exchange arrival waits for the second.
    pub exchange_timeout: Duration,
    /// The exchanged maps' shape (batch, height, width), from the spec.
    pub exchange_shape: (u32, u32, u32),
}

#[derive(Default)]
pub struct Registry {
    pub jobs: BTreeMap<String, JobRecord>,
    pub workers: BTreeMap<String, LiveWorker>,
    pub runs: HashMap<String, ActiveRun>,
    ended: HashMap<String, String>,
    ended_order: std::collections::VecDeque<String>,
}

impl Registry {
    pub fn job(&self, id: &str) -> Result<&JobRecord, CoordError> {
        self.jobs
            .get(id)
            .ok_or_else(|| CoordError::NotFound(format!("no job '{id}'")))
    }

    pub fn job_mut(&mut self, id: &str) -> Result<&mut JobRecord, CoordError> {
        self.jobs
            .get_mut(id)
            .ok_or_else(|| CoordError::NotFound(format!("no job '{id}'")))
    }

    pub fn worker_mut(&mut self, id: &str) -> Result<&mut LiveWorker, CoordError> {
        self.workers.get_mut(id).ok_or_else(|| {
            CoordError::NotFound(format!(
                "unknown worker '{id}' (the coordinator may have restarted): register again"
            ))
        })
    }

    /// The assignment `assignment_id` of job `job_id` if it is part of the job's current run.
    pub fn current(&self, job_id: &str, assignment_id: &str) -> Result<&Assignment, CoordError> {
        self.runs
            .get(job_id)
            .and_then(|r| r.assignments.iter().find(|a| a.id == assignment_id))
            .ok_or_else(|| CoordError::Stale(self.why_not_current(job_id, assignment_id)))
    }

    pub fn current_mut(
        &mut self,
        job_id: &str,
        assignment_id: &str,
    ) -> Result<&mut Assignment, CoordError> {
        let why = self.why_not_current(job_id, assignment_id);
        self.runs
            .get_mut(job_id)
            .and_then(|r| r.assignments.iter_mut().find(|a| a.id == assignment_id))
            .ok_or(CoordError::Stale(why))
    }

    /// Why an assignment is not (or no longer) current, for the worker that holds it.
    pub fn why_not_current(&self, job_id: &str, assignment_id: &str) -> String {
        match self.ended.get(assignment_id) {
            Some(reason) => format!("assignment {assignment_id} has ended: {reason}"),
            None if !self.jobs.contains_key(job_id) => format!("no job '{job_id}'"),
            None => format!(
                "assignment {assignment_id} is not part of job {job_id}'s current run (the coordinator may have restarted)"
            ),
        }
    }

    pub fn ended_reason(&self, assignment_id: &str) -> Option<&str> {
        self.ended.get(assignment_id).map(String::as_str)
    }

    /// Remember why an assignment ended.
    pub fn mark_ended(&mut self, assignment_id: &str, reason: &str) {
        if self
            .ended
            .insert(assignment_id.to_string(), reason.to_string())
            .is_none()
        {
            self.ended_order.push_back(assignment_id.to_string());
        }
        while self.ended_order.len() > ENDED_MEMORY {
            if let Some(old) = self.ended_order.pop_front() {
                self.ended.remove(&old);
            }
        }
    }

    /// The assignment a worker holds, if any, with its run.
    pub fn assignment_of(&self, worker_id: &str) -> Option<&Assignment> {
        let id = self.workers.get(worker_id)?.assignment.as_ref()?;
        self.runs
            .values()
            .flat_map(|r| r.assignments.iter())
            .find(|a| &a.id == id)
    }
}
