//! Worker operations: register, heartbeat (with the coordinator's answer), the end of an assignment, and the
//! metrics and evaluations a worker reports, each bounded before it is stored (`reported.rs`).

use crate::error::CoordError;
use crate::state::events::Event;
use crate::state::live::{Preview, Thumbnail};
use crate::state::registry::{Assignment, LiveWorker};
use crate::state::reported::{self, cap, MAX_ERROR_BYTES, MAX_NAME_BYTES};
use crate::state::Coordinator;
use crate::store::records::{
    now_ms, BranchProgress, EvalRecord, EvalSplit, JobState, MetricRecord, WorkerRecord,
};
use mdd_api::pb;
use mdd_api::prediction::CheckedPrediction;
use mdd_common::spec::Branch;
use std::collections::BTreeMap;
use std::time::Instant;

/// Who a worker is.
#[derive(Clone, Debug)]
pub struct WorkerInfo {
    pub branch: Branch,
    pub device: String,
    pub version: String,
    pub hostname: String,
    pub threads: u32,
}

/// The coordinator's answer to a heartbeat.
#[derive(Clone, Debug, PartialEq)]
pub enum HeartbeatAnswer {
    /// Nothing to do.
    Idle,
    /// Train this (with the job's spec).
    Assign {
        assignment: Assignment,
        spec_toml: String,
    },
    /// Keep training the assignment you reported.
    Proceed,
    /// Stop the assignment you reported.
    Cancel {
        assignment_id: String,
        reason: String,
    },
}

/// One step's scalars as a worker reports them.
#[derive(Clone, Debug)]
pub struct StepMetrics {
    pub step: u64,
    pub losses: BTreeMap<String, f64>,
    pub lr: f64,
    pub step_ms: f64,
    pub exchange_ms: f64,
    pub data_wait_ms: f64,
    pub non_finite: bool,
}

/// An evaluation as a worker reports it.
#[derive(Clone, Debug)]
pub struct EvalResult {
    pub step: u64,
    pub split: EvalSplit,
    pub metrics: BTreeMap<String, f64>,
    pub images: u32,
}

impl Coordinator {
    pub fn register(&self, info: WorkerInfo, now: Instant) -> Result<String, CoordError> {
        let id = format!("w-{:06}", self.store.next_id(crate::store::IdKind::Worker)?);
        let at = now_ms();
        let worker = LiveWorker {
            record: WorkerRecord {
                id: id.clone(),
                branch: info.branch,
                device: cap(&info.device, MAX_NAME_BYTES),
                version: cap(&info.version, MAX_NAME_BYTES),
                hostname: cap(&info.hostname, MAX_NAME_BYTES),
                threads: info.threads,
                registered_ms: at,
                last_seen_ms: at,
                lost: false,
            },
            last_seen: now,
            assignment: None,
            step: 0,
        };
        self.persist_worker(&worker)?;
        tracing::info!(worker = %id, branch = %info.branch, device = %worker.record.device, "worker registered");
        let mut reg = self.registry();
        reg.workers.insert(id.clone(), worker);
        self.schedule(&mut reg)?;
        Ok(id)
    }

    /// A worker is alive; `assignment_id` is what it trains (empty when idle), `step` how far it got.
    pub fn heartbeat(
        &self,
        worker_id: &str,
        assignment_id: &str,
        step: u64,
        now: Instant,
    ) -> Result<HeartbeatAnswer, CoordError> {
        let mut reg = self.registry();
        if !assignment_id.is_empty() {
            if let Some(a) = reg
                .assignment_of(worker_id)
                .filter(|a| a.id == assignment_id)
            {
                reported::check_step("heartbeat", step, reg.job(&a.job_id)?.steps_total)?;
            }
        }
        let w = reg.worker_mut(worker_id)?;
        w.last_seen = now;
        w.record.last_seen_ms = now_ms();
        w.step = step;
        if w.record.lost {
            w.record.lost = false;
            tracing::info!(worker = %worker_id, "lost worker is back");
            let w = w.clone();
            self.persist_worker(&w)?;
            self.schedule(&mut reg)?;
        }
        let current = reg.workers[worker_id].assignment.clone();
        if !assignment_id.is_empty() {
            if current.as_deref() == Some(assignment_id) {
                if let Some(a) = reg.assignment_of(worker_id).cloned() {
                    if let Ok(job) = reg.job_mut(&a.job_id) {
                        let p = job
                            .progress
                            .slot(a.branch)
                            .get_or_insert_with(BranchProgress::default);
                        p.step = p.step.max(step);
                    }
                }
                return Ok(HeartbeatAnswer::Proceed);
            }
            let reason = reg
                .ended_reason(assignment_id)
                .map(str::to_string)
                .unwrap_or_else(|| {
                    "the coordinator does not know this assignment (it may have restarted)"
                        .to_string()
                });
            return Ok(HeartbeatAnswer::Cancel {
                assignment_id: assignment_id.to_string(),
                reason,
            });
        }
        match reg.assignment_of(worker_id).cloned() {
            Some(assignment) => {
                let spec_toml = reg.job(&assignment.job_id)?.spec_toml.clone();
                Ok(HeartbeatAnswer::Assign {
                    assignment,
                    spec_toml,
                })
            }
            None => Ok(HeartbeatAnswer::Idle),
        }
    }

    /// An assignment ended: all its steps done (`error` = None) or failed. Reports of ended assignments are
    /// ignored: the job has moved on.
    pub fn finish_assignment(
        &self,
        job_id: &str,
        assignment_id: &str,
        step: u64,
        error: Option<&str>,
    ) -> Result<(), CoordError> {
        let mut reg = self.registry();
        let a = match reg.current(job_id, assignment_id) {
            Ok(a) if a.finished => {
                tracing::info!(job = %job_id, assignment = %assignment_id, "ignoring a second end of a finished assignment");
                return Ok(());
            }
            Ok(a) => a.clone(),
            Err(e) => {
                tracing::info!(job = %job_id, assignment = %assignment_id, "ignoring the end of a stale assignment: {e}");
                return Ok(());
            }
        };
        let steps_total = reg.job(job_id)?.steps_total;
        reported::check_step("finish", step, steps_total)?;
        if let Some(error) = error {
            let message = format!(
                "the {} branch failed at step {step}: {}",
                a.branch,
                cap(error, MAX_ERROR_BYTES)
            );
            tracing::error!(job = %job_id, "{message}");
            self.end_run(&mut reg, job_id, JobState::Failed, &message)?;
            return self.schedule(&mut reg);
        }
        if step != steps_total {
            return Err(CoordError::Invalid(format!(
                "assignment {assignment_id} reports finishing at step {step}, the job has {steps_total} steps"
            )));
        }
        reg.current_mut(job_id, assignment_id)?.finished = true;
        if let Some(w) = reg.workers.get_mut(&a.worker_id) {
            w.assignment = None;
        }
        reg.mark_ended(assignment_id, "finished");
        let all_done = reg.runs[job_id].assignments.iter().all(|a| a.finished);
        let job = reg.job_mut(job_id)?;
        job.progress.set(
            a.branch,
            BranchProgress {
                step,
                finished: true,
            },
        );
        tracing::info!(job = %job_id, branch = %a.branch, "branch finished");
        if all_done {
            tracing::info!(job = %job_id, exchanges = job.exchanges, "job succeeded");
            self.end_run(&mut reg, job_id, JobState::Succeeded, "")?;
        } else {
            self.persist_job(job)?;
        }
        self.schedule(&mut reg)
    }

    pub fn record_metrics(
        &self,
        job_id: &str,
        assignment_id: &str,
        m: StepMetrics,
        thumbnail_png: Option<bytes::Bytes>,
        preview: Option<pb::Prediction>,
    ) -> Result<(), CoordError> {
        // Checked before the registry is held for the write: a thumbnail is decoded here.
        let (steps_total, (_, height, width)) = {
            let reg = self.registry();
            reg.current(job_id, assignment_id)?;
            (
                reg.job(job_id)?.steps_total,
                reg.runs[job_id].exchange_shape,
            )
        };
        reported::check_step("point", m.step, steps_total.saturating_sub(1))?;
        reported::check_scalars("point.losses", &m.losses)?;
        let preview = preview
            .map(|maps| {
                reported::check_preview_shape(
                    m.step,
                    (maps.batch, maps.height, maps.width),
                    (height, width),
                )?;
                CheckedPrediction::check(maps).map_err(|detail| {
                    CoordError::Invalid(format!("the preview of step {}: {detail}", m.step))
                })
            })
            .transpose()?;
        if let Some(png) = &thumbnail_png {
            reported::check_thumbnail(png, width, height).map_err(|e| {
                CoordError::Invalid(format!("the thumbnail of step {}: {e}", m.step))
            })?;
        }
        let mut reg = self.registry();
        let a = reg.current(job_id, assignment_id)?.clone();
        let record = MetricRecord {
            job_id: job_id.to_string(),
            branch: a.branch,
            step: m.step,
            generation: a.generation,
            losses: m.losses,
            lr: m.lr,
            step_ms: m.step_ms,
            exchange_ms: m.exchange_ms,
            data_wait_ms: m.data_wait_ms,
            non_finite: m.non_finite,
            at_ms: now_ms(),
        };
        self.store.put_metric(&record)?;
        if let Some(png) = thumbnail_png {
            self.live.set_thumbnail(
                job_id,
                a.branch,
                Thumbnail {
                    step: m.step,
                    png,
                    at_ms: record.at_ms,
                },
            );
        }
        if let Some(maps) = preview {
            self.live.set_preview(
                job_id,
                a.branch,
                Preview {
                    maps,
                    at_ms: record.at_ms,
                },
            );
        }
        let job = reg.job_mut(job_id)?;
        let p = job
            .progress
            .slot(a.branch)
            .get_or_insert_with(BranchProgress::default);
        p.step = p.step.max(m.step.saturating_add(1));
        self.persist_job(job)?;
        self.events.publish(Event::Metrics(record));
        Ok(())
    }

    pub fn record_eval(
        &self,
        job_id: &str,
        assignment_id: &str,
        e: EvalResult,
    ) -> Result<(), CoordError> {
        let mut reg = self.registry();
        let a = reg.current(job_id, assignment_id)?.clone();
        reported::check_step("point", e.step, reg.job(job_id)?.steps_total)?;
        reported::check_scalars("point.metrics", &e.metrics)?;
        let record = EvalRecord {
            job_id: job_id.to_string(),
            branch: a.branch,
            step: e.step,
            split: e.split,
            metrics: e.metrics,
            images: e.images,
            at_ms: now_ms(),
        };
        self.store.put_eval(&record)?;
        let job = reg.job_mut(job_id)?;
        match e.split {
            EvalSplit::Val => job.last_val.set(a.branch, record.clone()),
            EvalSplit::Test => job.test.set(a.branch, record.clone()),
        }
        self.persist_job(job)?;
        tracing::info!(job = %job_id, branch = %a.branch, split = e.split.as_str(), step = e.step, metrics = ?record.metrics, "evaluation");
        self.events.publish(Event::Eval(record));
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::state::testing::coordinator;
    use std::time::Duration;

    fn info(branch: Branch) -> WorkerInfo {
        WorkerInfo {
            branch,
            device: "cpu".into(),
            version: "test".into(),
            hostname: "localhost".into(),
            threads: 1,
        }
    }

    fn assigned(a: HeartbeatAnswer) -> Assignment {
        match a {
            HeartbeatAnswer::Assign { assignment, .. } => assignment,
            other => panic!("expected an assignment, got {other:?}"),
        }
    }

    const TIMEOUT: Duration = Duration::from_secs(2);

    #[test]
    fn a_mutual_job_waits_for_both_branches_then_runs_and_succeeds() {
        let (_d, c) = coordinator(TIMEOUT);
        let t0 = Instant::now();
        let job = c.submit("[schedule]\nsteps = 4\n").unwrap();
        let sup = c.register(info(Branch::Sup), t0).unwrap();
        assert_eq!(c.heartbeat(&sup, "", 0, t0).unwrap(), HeartbeatAnswer::Idle);
        assert_eq!(c.job_view(&job).unwrap().record.state, JobState::Queued);
        let unsup = c.register(info(Branch::Unsup), t0).unwrap();
        let a_sup = assigned(c.heartbeat(&sup, "", 0, t0).unwrap());
        let a_unsup = assigned(c.heartbeat(&unsup, "", 0, t0).unwrap());
        assert_eq!((a_sup.branch, a_unsup.branch), (Branch::Sup, Branch::Unsup));
        assert_eq!((a_sup.start_step, a_sup.checkpoint_id.clone()), (0, None));
        assert_eq!(c.job_view(&job).unwrap().record.state, JobState::Running);
        assert_eq!(
            c.heartbeat(&sup, &a_sup.id, 2, t0).unwrap(),
            HeartbeatAnswer::Proceed
        );
        c.finish_assignment(&job, &a_sup.id, 4, None).unwrap();
        assert_eq!(c.job_view(&job).unwrap().record.state, JobState::Running);
        // a report of an ended assignment changes nothing
        c.finish_assignment(&job, &a_sup.id, 4, Some("late"))
            .unwrap();
        c.finish_assignment(&job, &a_unsup.id, 4, None).unwrap();
        let v = c.job_view(&job).unwrap();
        assert_eq!(v.record.state, JobState::Succeeded);
        assert!(v.record.progress.get(Branch::Unsup).unwrap().finished);
        assert_eq!(c.heartbeat(&sup, "", 4, t0).unwrap(), HeartbeatAnswer::Idle);
    }

    #[test]
    fn a_silent_worker_pauses_its_job_until_a_replacement_registers() {
        let (_d, c) = coordinator(TIMEOUT);
        let t0 = Instant::now();
        let job = c.submit("[schedule]\nsteps = 10\n").unwrap();
        let sup = c.register(info(Branch::Sup), t0).unwrap();
        let unsup = c.register(info(Branch::Unsup), t0).unwrap();
        let a_sup = assigned(c.heartbeat(&sup, "", 0, t0).unwrap());
        let _a_unsup = assigned(c.heartbeat(&unsup, "", 0, t0).unwrap());

        // the sup worker keeps beating, the unsup worker falls silent
        let t1 = t0 + Duration::from_secs(3);
        c.heartbeat(&sup, &a_sup.id, 3, t1).unwrap();
        c.tick(t1).unwrap();
        let v = c.job_view(&job).unwrap();
        assert_eq!(v.record.state, JobState::Paused);
        assert!(v.record.message.contains(&unsup), "{}", v.record.message);
        // the survivor is told to stop, then is idle (its job needs an unsup worker too)
        match c.heartbeat(&sup, &a_sup.id, 3, t1).unwrap() {
            HeartbeatAnswer::Cancel { reason, .. } => {
                assert!(reason.contains("stopped heartbeating"))
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(c.heartbeat(&sup, "", 3, t1).unwrap(), HeartbeatAnswer::Idle);

        let fresh = c.register(info(Branch::Unsup), t1).unwrap();
        let b_sup = assigned(c.heartbeat(&sup, "", 0, t1).unwrap());
        let b_unsup = assigned(c.heartbeat(&fresh, "", 0, t1).unwrap());
        assert_eq!(b_sup.generation, 2);
        assert_eq!(b_unsup.worker_id, fresh);
        let v = c.job_view(&job).unwrap();
        assert_eq!(v.record.state, JobState::Running);
        assert_eq!(v.record.runs.len(), 2);
        assert!(
            v.record.runs[1].reason.contains("resumed"),
            "{:?}",
            v.record.runs
        );
        // no checkpoint pair yet: the resume starts over
        assert_eq!(b_sup.start_step, 0);

        // the lost worker comes back late: its assignment is over
        match c.heartbeat(&unsup, &_a_unsup.id, 3, t1).unwrap() {
            HeartbeatAnswer::Cancel { .. } => {}
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_failed_branch_fails_the_job_and_frees_both_workers() {
        let (_d, c) = coordinator(TIMEOUT);
        let t0 = Instant::now();
        let job = c.submit("[schedule]\nsteps = 10\n").unwrap();
        let sup = c.register(info(Branch::Sup), t0).unwrap();
        let unsup = c.register(info(Branch::Unsup), t0).unwrap();
        let a_sup = assigned(c.heartbeat(&sup, "", 0, t0).unwrap());
        let a_unsup = assigned(c.heartbeat(&unsup, "", 0, t0).unwrap());
        c.finish_assignment(
            &job,
            &a_unsup.id,
            2,
            Some("the peer's predictions do not match"),
        )
        .unwrap();
        let v = c.job_view(&job).unwrap();
        assert_eq!(v.record.state, JobState::Failed);
        assert!(
            v.record.message.contains("unsup branch failed at step 2"),
            "{}",
            v.record.message
        );
        assert!(matches!(
            c.heartbeat(&sup, &a_sup.id, 2, t0).unwrap(),
            HeartbeatAnswer::Cancel { .. }
        ));
        // reports of the ended run are refused as stale
        let m = StepMetrics {
            step: 2,
            losses: BTreeMap::new(),
            lr: 1e-4,
            step_ms: 1.0,
            exchange_ms: 0.0,
            data_wait_ms: 0.0,
            non_finite: false,
        };
        assert!(matches!(
            c.record_metrics(&job, &a_sup.id, m, None, None),
            Err(CoordError::Stale(_))
        ));
    }

    #[test]
    fn unknown_workers_are_told_to_register_again() {
        let (_d, c) = coordinator(TIMEOUT);
        assert!(matches!(
            c.heartbeat("w-999", "", 0, Instant::now()),
            Err(CoordError::NotFound(_))
        ));
    }

    #[test]
    fn single_branch_jobs_use_one_worker_of_their_branch() {
        let (_d, c) = coordinator(TIMEOUT);
        let t0 = Instant::now();
        let sup_job = c
            .submit("kind = \"sup_only\"\n[schedule]\nsteps = 2\n")
            .unwrap();
        let comb_job = c
            .submit("kind = \"combined\"\n[schedule]\nsteps = 2\n")
            .unwrap();
        let unsup = c.register(info(Branch::Unsup), t0).unwrap();
        let a = assigned(c.heartbeat(&unsup, "", 0, t0).unwrap());
        assert_eq!(a.job_id, comb_job);
        assert_eq!(c.job_view(&sup_job).unwrap().record.state, JobState::Queued);
        let sup = c.register(info(Branch::Sup), t0).unwrap();
        let b = assigned(c.heartbeat(&sup, "", 0, t0).unwrap());
        assert_eq!(b.job_id, sup_job);
    }
}
