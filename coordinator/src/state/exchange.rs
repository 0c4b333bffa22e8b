//! The per-step prediction exchange of a mutual job: checked against the worker's current assignment and the
//! job's shape, met in the rendezvous, counted, and kept (the latest pair) for the dashboard.

use crate::error::CoordError;
use crate::state::live::LatestPair;
use crate::state::rendezvous::SlotKey;
use crate::state::Coordinator;
use crate::store::records::now_ms;
use mdd_api::pb;
use mdd_api::prediction::CheckedPrediction;
use mdd_common::spec::{Branch, JobKind};

impl Coordinator {
    /// Hand in one branch's maps for a step, as they came from the network (the rendezvous checks them), and
    /// wait for the other branch's.
    pub async fn exchange(
        &self,
        job_id: &str,
        assignment_id: &str,
        branch: Branch,
        maps: pb::Prediction,
    ) -> Result<CheckedPrediction, CoordError> {
        let (generation, timeout) = {
            let reg = self.registry();
            let a = reg.current(job_id, assignment_id)?;
            if a.branch != branch {
                return Err(CoordError::Invalid(format!(
                    "assignment {assignment_id} trains the {} branch, the exchange claims {branch}",
                    a.branch
                )));
            }
            let job = reg.job(job_id)?;
            if job.kind != JobKind::Mutual {
                return Err(CoordError::Invalid(format!(
                    "job {job_id} is {}: it has no peer to exchange with",
                    job.kind.as_str()
                )));
            }
            if maps.step < a.start_step || maps.step >= job.steps_total {
                return Err(CoordError::Invalid(format!(
                    "step {} is outside this run's steps {}..{}",
                    maps.step, a.start_step, job.steps_total
                )));
            }
            let run = &reg.runs[job_id];
            let (b, h, w) = run.exchange_shape;
            if (maps.batch, maps.height, maps.width) != (b, h, w) {
                return Err(CoordError::Invalid(format!(
                    "predictions of shape {}x{}x{}, the job's batches are {b}x{h}x{w}",
                    maps.batch, maps.height, maps.width
                )));
            }
            (run.generation, run.exchange_timeout)
        };
        let key = SlotKey {
            job_id: job_id.to_string(),
            generation,
            step: maps.step,
        };
        let exchanged = self.rendezvous.exchange(key, branch, maps, timeout).await?;
        if let Some(ours) = exchanged.completed {
            // The dashboard shows the first sample: keep only that, not the batch.
            let (sup, unsup) = match branch {
                Branch::Sup => (ours.first_sample_only(), exchanged.peer.first_sample_only()),
                Branch::Unsup => (exchanged.peer.first_sample_only(), ours.first_sample_only()),
            };
            let step = sup.step();
            self.live.set_pair(
                job_id,
                LatestPair {
                    step,
                    generation,
                    sup,
                    unsup,
                    at_ms: now_ms(),
                },
            );
            let mut reg = self.registry();
            // The run may have ended while we waited; the exchange still happened.
            if let Ok(job) = reg.job_mut(job_id) {
                job.exchanges += 1;
                self.persist_job_progress(job)?;
            }
        }
        Ok(exchanged.peer)
    }

    /// Completed exchanges of a job, over all its runs.
    pub fn exchanges(&self, job_id: &str) -> Result<u64, CoordError> {
        Ok(self.registry().job(job_id)?.exchanges)
    }
}
