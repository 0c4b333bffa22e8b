//! The scheduler: places waiting jobs on idle workers (a mutual job needs one sup and one unsup worker, a
//! single-branch job one worker of its branch), pauses a job whose worker stopped heartbeating, and resumes a
//! paused job from its newest verified checkpoint pair once workers are free again.
//!
//! Placement is first come, first served with backfill: a job that cannot be placed yet does not hold back a
//! later job whose workers are available.

use crate::error::CoordError;
use crate::state::registry::{ActiveRun, Assignment, Registry};
use crate::state::Coordinator;
use crate::store::records::{
    now_ms, BranchProgress, CheckpointPair, JobRecord, JobState, PerBranch, RunRecord,
};
use mdd_common::spec::{Branch, JobSpec};
use std::time::{Duration, Instant};

/// A job waiting for workers.
#[derive(Clone, Debug, PartialEq)]
pub struct WaitingJob {
    pub id: String,
    pub branches: Vec<Branch>,
}

/// An idle worker.
#[derive(Clone, Debug, PartialEq)]
pub struct IdleWorker {
    pub id: String,
    pub branch: Branch,
}

/// A job and the worker each of its branches gets.
#[derive(Clone, Debug, PartialEq)]
pub struct Placement {
    pub job_id: String,
    pub workers: Vec<(Branch, String)>,
}

/// Place jobs (oldest first) on idle workers (in the given order).
pub fn plan(waiting: &[WaitingJob], idle: &[IdleWorker]) -> Vec<Placement> {
    let mut free: Vec<&IdleWorker> = idle.iter().collect();
    let mut out = Vec::new();
    for job in waiting {
        let mut picked: Vec<(Branch, String)> = Vec::new();
        let mut taken: Vec<usize> = Vec::new();
        for &b in &job.branches {
            if let Some(i) = (0..free.len()).find(|i| free[*i].branch == b && !taken.contains(i)) {
                taken.push(i);
                picked.push((b, free[i].id.clone()));
            }
        }
        if picked.len() == job.branches.len() {
            taken.sort_unstable();
            for i in taken.into_iter().rev() {
                free.remove(i);
            }
            out.push(Placement {
                job_id: job.id.clone(),
                workers: picked,
            });
        }
    }
    out
}

/// Workers whose last heartbeat is older than `timeout` at `now`.
pub fn overdue<'a>(
    last_seen: impl Iterator<Item = (&'a str, Instant)>,
    now: Instant,
    timeout: Duration,
) -> Vec<String> {
    last_seen
        .filter(|(_, seen)| now.saturating_duration_since(*seen) > timeout)
        .map(|(id, _)| id.to_string())
        .collect()
}

impl Coordinator {
    /// Place every waiting job that idle workers can take.
    pub fn schedule(&self, reg: &mut Registry) -> Result<(), CoordError> {
        let waiting: Vec<WaitingJob> = reg
            .jobs
            .values()
            .filter(|j| j.state.is_waiting())
            .map(|j| WaitingJob {
                id: j.id.clone(),
                branches: j.branches().to_vec(),
            })
            .collect();
        if waiting.is_empty() {
            return Ok(());
        }
        let idle: Vec<IdleWorker> = reg
            .workers
            .values()
            .filter(|w| w.is_idle())
            .map(|w| IdleWorker {
                id: w.record.id.clone(),
                branch: w.record.branch,
            })
            .collect();
        for p in plan(&waiting, &idle) {
            self.start_run(reg, &p)?;
        }
        Ok(())
    }

    /// The newest checkpoint pair of a job whose blobs all pass their checksums; corrupt ones are reported
    /// and skipped.
    pub fn newest_verified_pair(
        &self,
        job_id: &str,
        branches: &[Branch],
    ) -> Result<Option<CheckpointPair>, CoordError> {
        let records = self.store.checkpoints(job_id)?;
        for pair in CheckpointPair::candidates(branches, &records) {
            let bad = pair
                .checkpoints
                .iter()
                .find_map(|c| self.blobs.verify(&c.file, &c.sha256).err());
            match bad {
                None => return Ok(Some(pair)),
                Some(e) => tracing::error!(
                    job = %job_id, step = pair.step, error = %e,
                    "checkpoint pair unusable; trying an older one"
                ),
            }
        }
        Ok(None)
    }

    /// Start (or resume) a job on the placed workers.
    fn start_run(&self, reg: &mut Registry, p: &Placement) -> Result<(), CoordError> {
        let job = reg.job(&p.job_id)?.clone();
        let spec = JobSpec::from_toml(&job.spec_toml)?;
        let pair = self.newest_verified_pair(&job.id, job.branches())?;
        let generation = job.generation + 1;
        let start_step = pair.as_ref().map_or(0, |p| p.step);
        let assignments: Vec<Assignment> = p
            .workers
            .iter()
            .map(|(branch, worker_id)| Assignment {
                id: format!("{}.g{generation}.{}", job.id, branch.as_str()),
                job_id: job.id.clone(),
                generation,
                branch: *branch,
                worker_id: worker_id.clone(),
                start_step,
                checkpoint_id: pair.as_ref().and_then(|pair| {
                    pair.checkpoints
                        .iter()
                        .find(|c| c.branch == *branch)
                        .map(|c| c.id.clone())
                }),
                finished: false,
            })
            .collect();
        let mut workers = PerBranch::default();
        for a in &assignments {
            workers.set(a.branch, a.worker_id.clone());
            reg.worker_mut(&a.worker_id)?.assignment = Some(a.id.clone());
        }
        let reason = if job.generation == 0 {
            "submitted".to_string()
        } else {
            format!(
                "resumed from step {start_step} after: {}",
                if job.message.is_empty() {
                    "a pause"
                } else {
                    &job.message
                }
            )
        };
        tracing::info!(job = %job.id, generation, start_step, workers = ?p.workers, "{reason}");
        reg.runs.insert(
            job.id.clone(),
            ActiveRun {
                generation,
                assignments,
                exchange_timeout: Duration::from_secs_f64(spec.schedule.exchange_timeout_s),
                exchange_shape: (
                    spec.schedule.batch_size as u32,
                    spec.dataset.height as u32,
                    spec.dataset.width as u32,
                ),
            },
        );
        let job = reg.job_mut(&p.job_id)?;
        job.generation = generation;
        job.state = JobState::Running;
        job.message.clear();
        job.runs.push(RunRecord {
            generation,
            start_step,
            started_ms: now_ms(),
            workers,
            reason,
        });
        job.progress = PerBranch::default();
        for &b in job.kind.branches() {
            job.progress.set(
                b,
                BranchProgress {
                    step: start_step,
                    finished: false,
                },
            );
        }
        self.persist_job(job)
    }

    /// End a job's current run (if any) and put the job in `state`: its workers become free (they learn it on
    /// their next heartbeat), and any exchange it is waiting in is aborted.
    pub fn end_run(
        &self,
        reg: &mut Registry,
        job_id: &str,
        state: JobState,
        message: &str,
    ) -> Result<(), CoordError> {
        if let Some(run) = reg.runs.remove(job_id) {
            for a in &run.assignments {
                if let Some(w) = reg.workers.get_mut(&a.worker_id) {
                    if w.assignment.as_deref() == Some(a.id.as_str()) {
                        w.assignment = None;
                    }
                }
                let why = if message.is_empty() {
                    state.as_str()
                } else {
                    message
                };
                reg.mark_ended(&a.id, why);
            }
        }
        self.rendezvous.abort_job(
            job_id,
            &format!("job {job_id} is {}: {message}", state.as_str()),
        );
        let job = reg.job_mut(job_id)?;
        job.state = state;
        job.message = message.to_string();
        self.persist_job(job)
    }

    /// Mark workers silent for longer than the heartbeat timeout as lost and pause their jobs.
    pub fn check_liveness(&self, reg: &mut Registry, now: Instant) -> Result<(), CoordError> {
        let timeout = self.config.heartbeat_timeout;
        let lost = overdue(
            reg.workers
                .values()
                .filter(|w| !w.record.lost)
                .map(|w| (w.record.id.as_str(), w.last_seen)),
            now,
            timeout,
        );
        for id in lost {
            let w = reg.worker_mut(&id)?;
            w.record.lost = true;
            let branch = w.record.branch;
            let w = w.clone();
            self.persist_worker(&w)?;
            let reason = format!(
                "worker {id} ({branch}) stopped heartbeating for more than {:.1} s",
                timeout.as_secs_f64()
            );
            tracing::warn!(worker = %id, "{reason}");
            if let Some(a) = reg.assignment_of(&id).cloned() {
                let job = reg.job(&a.job_id)?;
                match restarts_exhausted(job) {
                    Some(limit) => {
                        let message = format!("{reason}; {limit}");
                        tracing::error!(job = %a.job_id, "failing the job: {message}");
                        self.end_run(reg, &a.job_id, JobState::Failed, &message)?;
                    }
                    None => {
                        tracing::warn!(job = %a.job_id, "pausing the job until a replacement {branch} worker registers");
                        self.end_run(reg, &a.job_id, JobState::Paused, &reason)?;
                    }
                }
            }
        }
        Ok(())
    }
}

/// Why a job whose run was just lost must fail instead of pausing: it has been restarted
/// `schedule.max_restarts` times already (a crash loop). None while it may be restarted again.
pub fn restarts_exhausted(job: &JobRecord) -> Option<String> {
    let max = JobSpec::from_toml(&job.spec_toml)
        .map(|s| s.schedule.max_restarts)
        .unwrap_or(0);
    let restarts = job.generation.saturating_sub(1);
    (restarts >= u64::from(max)).then(|| {
        format!(
            "the job was restarted {restarts} times already, its limit (schedule.max_restarts = {max})"
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn job(id: &str, branches: &[Branch]) -> WaitingJob {
        WaitingJob {
            id: id.into(),
            branches: branches.to_vec(),
        }
    }

    fn worker(id: &str, branch: Branch) -> IdleWorker {
        IdleWorker {
            id: id.into(),
            branch,
        }
    }

    const MUTUAL: &[Branch] = &[Branch::Sup, Branch::Unsup];

    #[test]
    fn a_mutual_job_takes_one_worker_of_each_branch() {
        let idle = [
            worker("w-1", Branch::Unsup),
            worker("w-2", Branch::Unsup),
            worker("w-3", Branch::Sup),
        ];
        let p = plan(&[job("j1", MUTUAL)], &idle);
        assert_eq!(
            p,
            vec![Placement {
                job_id: "j1".into(),
                workers: vec![(Branch::Sup, "w-3".into()), (Branch::Unsup, "w-1".into())],
            }]
        );
    }

    #[test]
    fn a_job_waits_until_every_branch_has_a_worker_and_later_jobs_backfill() {
        let idle = [worker("w-1", Branch::Sup)];
        let waiting = [job("j1", MUTUAL), job("j2", &[Branch::Sup])];
        let p = plan(&waiting, &idle);
        assert_eq!(p.len(), 1);
        assert_eq!(p[0].job_id, "j2");
    }

    #[test]
    fn single_branch_jobs_get_their_branch_only_and_oldest_first() {
        let idle = [worker("w-1", Branch::Unsup), worker("w-2", Branch::Sup)];
        let waiting = [
            job("j1", &[Branch::Unsup]),
            job("j2", &[Branch::Unsup]),
            job("j3", &[Branch::Sup]),
        ];
        let p = plan(&waiting, &idle);
        let placed: Vec<(&str, &str)> = p
            .iter()
            .map(|p| (p.job_id.as_str(), p.workers[0].1.as_str()))
            .collect();
        assert_eq!(placed, vec![("j1", "w-1"), ("j3", "w-2")]);
    }

    #[test]
    fn overdue_workers_are_those_silent_longer_than_the_timeout() {
        let now = Instant::now();
        let seen = [
            ("a", now - Duration::from_secs(3)),
            ("b", now - Duration::from_millis(500)),
        ];
        let lost = overdue(
            seen.iter().map(|(i, t)| (*i, *t)),
            now,
            Duration::from_secs(2),
        );
        assert_eq!(lost, vec!["a".to_string()]);
    }
}
