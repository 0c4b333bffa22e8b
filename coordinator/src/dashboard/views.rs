//! What the pages show of jobs and workers, as JSON-ready structs built from the coordinator's registry, its
//! store and the dashboard's progress tracker.

use super::progress::ProgressTracker;
use crate::error::CoordError;
use crate::state::Coordinator;
use crate::store::records::{
    CheckpointRecord, EvalRecord, EvalSplit, JobRecord, JobState, RunRecord,
};
use mdd_common::spec::Branch;
use serde::Serialize;
use std::collections::HashMap;

#[derive(Clone, Debug, Serialize)]
pub struct BranchSummary {
    pub branch: Branch,
    /// Steps completed.
    pub step: u64,
    pub finished: bool,
    /// The worker training it in the current run.
    pub worker: Option<String>,
    pub steps_per_s: Option<f64>,
    pub last_val: Option<EvalRecord>,
    pub test: Option<EvalRecord>,
}

/// The lowest validation abs_rel of a job over its evaluations, with where it was reached.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BestVal {
    pub branch: Branch,
    pub step: u64,
    pub abs_rel: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct JobSummary {
    pub id: String,
    pub name: String,
    pub kind: &'static str,
    pub state: &'static str,
    pub message: String,
    pub created_ms: i64,
    pub updated_ms: i64,
    pub steps_total: u64,
    /// Steps completed by every branch (the slowest branch's count).
    pub step: u64,
    pub generation: u64,
    pub exchanges: u64,
    pub branches: Vec<BranchSummary>,
    /// The slowest branch's speed.
    pub steps_per_s: Option<f64>,
    /// Seconds to the last step at the current speed, while running.
    pub eta_s: Option<f64>,
    pub best_val: Option<BestVal>,
}

#[derive(Clone, Debug, Serialize)]
pub struct JobDetail {
    #[serde(flatten)]
    pub summary: JobSummary,
    pub spec_toml: String,
    pub runs: Vec<RunRecord>,
    pub checkpoints: Vec<CheckpointRecord>,
    /// Step of the newest complete checkpoint pair (where a resume starts).
    pub latest_pair_step: Option<u64>,
    /// The evaluation metrics the page shows, in order, and whether lower is better (`[name, lower]`).
    pub metric_columns: Vec<(&'static str, bool)>,
}

#[derive(Clone, Debug, Serialize)]
pub struct WorkerSummary {
    pub id: String,
    pub branch: Branch,
    /// "training", "idle" or "lost".
    pub state: &'static str,
    pub job_id: Option<String>,
    /// Last step it reported in a heartbeat.
    pub step: u64,
    pub last_heartbeat_ms: i64,
    pub heartbeat_age_s: f64,
    pub steps_per_s: Option<f64>,
    pub device: String,
    pub hostname: String,
    pub threads: u32,
    pub version: String,
}

/// The lowest finite validation abs_rel among `evals`.
pub fn best_val(evals: &[EvalRecord]) -> Option<BestVal> {
    evals
        .iter()
        .filter(|e| e.split == EvalSplit::Val)
        .filter_map(|e| {
            let v = *e.metrics.get("abs_rel")?;
            v.is_finite().then_some(BestVal {
                branch: e.branch,
                step: e.step,
                abs_rel: v,
            })
        })
        .min_by(|a, b| a.abs_rel.total_cmp(&b.abs_rel))
}

/// Seconds left at `steps_per_s`, for a running job with steps left.
pub fn eta_seconds(
    state: JobState,
    step: u64,
    total: u64,
    steps_per_s: Option<f64>,
) -> Option<f64> {
    let rate = steps_per_s.filter(|r| *r > 0.0)?;
    (state == JobState::Running).then(|| total.saturating_sub(step) as f64 / rate)
}

fn summarise(
    job: &JobRecord,
    workers: &HashMap<Branch, String>,
    evals: &[EvalRecord],
    progress: &ProgressTracker,
) -> JobSummary {
    let branches: Vec<BranchSummary> = job
        .branches()
        .iter()
        .map(|&b| {
            let p = job.progress.get(b);
            BranchSummary {
                branch: b,
                step: p.map_or(0, |p| p.step),
                finished: p.is_some_and(|p| p.finished),
                worker: workers.get(&b).cloned(),
                steps_per_s: progress.steps_per_second(&job.id, b),
                last_val: job.last_val.get(b).cloned(),
                test: job.test.get(b).cloned(),
            }
        })
        .collect();
    let step = branches.iter().map(|b| b.step).min().unwrap_or(0);
    let steps_per_s = branches
        .iter()
        .map(|b| b.steps_per_s)
        .collect::<Option<Vec<f64>>>()
        .and_then(|v| v.into_iter().reduce(f64::min));
    JobSummary {
        id: job.id.clone(),
        name: job.name.clone(),
        kind: job.kind.as_str(),
        state: job.state.as_str(),
        message: job.message.clone(),
        created_ms: job.created_ms,
        updated_ms: job.updated_ms,
        steps_total: job.steps_total,
        step,
        generation: job.generation,
        exchanges: job.exchanges,
        eta_s: eta_seconds(job.state, step, job.steps_total, steps_per_s),
        steps_per_s,
        branches,
        best_val: best_val(evals),
    }
}

/// A job and the worker of each branch in its current run.
type JobWithWorkers = (JobRecord, HashMap<Branch, String>);

/// Jobs (with their current workers) as the registry holds them now.
fn jobs_now(core: &Coordinator, only: Option<&str>) -> Result<Vec<JobWithWorkers>, CoordError> {
    let reg = core.registry();
    let records: Vec<JobRecord> = match only {
        Some(id) => vec![reg.job(id)?.clone()],
        None => reg.jobs.values().cloned().collect(),
    };
    Ok(records
        .into_iter()
        .map(|job| {
            let workers = reg
                .runs
                .get(&job.id)
                .map(|run| {
                    run.assignments
                        .iter()
                        .map(|a| (a.branch, a.worker_id.clone()))
                        .collect()
                })
                .unwrap_or_default();
            (job, workers)
        })
        .collect())
}

/// Every job, oldest first.
pub fn job_summaries(
    core: &Coordinator,
    progress: &ProgressTracker,
) -> Result<Vec<JobSummary>, CoordError> {
    jobs_now(core, None)?
        .iter()
        .map(|(job, workers)| {
            let evals = core.store.evals(&job.id)?;
            Ok(summarise(job, workers, &evals, progress))
        })
        .collect()
}

pub fn job_summary(
    core: &Coordinator,
    progress: &ProgressTracker,
    job_id: &str,
) -> Result<JobSummary, CoordError> {
    let (job, workers) = jobs_now(core, Some(job_id))?.remove(0);
    let evals = core.store.evals(job_id)?;
    Ok(summarise(&job, &workers, &evals, progress))
}

pub fn job_detail(
    core: &Coordinator,
    progress: &ProgressTracker,
    job_id: &str,
) -> Result<JobDetail, CoordError> {
    let view = core.job_view(job_id)?;
    let workers = view.workers.iter().map(|(b, w)| (b, w.clone())).collect();
    let evals = core.store.evals(job_id)?;
    Ok(JobDetail {
        summary: summarise(&view.record, &workers, &evals, progress),
        spec_toml: view.record.spec_toml.clone(),
        runs: view.record.runs.clone(),
        checkpoints: view.checkpoints,
        latest_pair_step: view.latest_pair.map(|p| p.step),
        metric_columns: super::compare::columns(),
    })
}

/// Every registered worker, by id.
pub fn worker_summaries(core: &Coordinator, progress: &ProgressTracker) -> Vec<WorkerSummary> {
    let reg = core.registry();
    reg.workers
        .values()
        .map(|w| {
            let assignment = reg.assignment_of(&w.record.id);
            let state = if w.record.lost {
                "lost"
            } else if assignment.is_some() {
                "training"
            } else {
                "idle"
            };
            WorkerSummary {
                id: w.record.id.clone(),
                branch: w.record.branch,
                state,
                job_id: assignment.map(|a| a.job_id.clone()),
                step: w.step,
                last_heartbeat_ms: w.record.last_seen_ms,
                heartbeat_age_s: w.last_seen.elapsed().as_secs_f64(),
                steps_per_s: assignment
                    .and_then(|a| progress.steps_per_second(&a.job_id, a.branch)),
                device: w.record.device.clone(),
                hostname: w.record.hostname.clone(),
                threads: w.record.threads,
                version: w.record.version.clone(),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn val(branch: Branch, step: u64, abs_rel: f64, split: EvalSplit) -> EvalRecord {
        EvalRecord {
            job_id: "j".into(),
            branch,
            step,
            split,
            metrics: [("abs_rel".to_string(), abs_rel)].into(),
            images: 1,
            at_ms: 0,
        }
    }

    #[test]
    fn the_best_validation_is_the_lowest_finite_abs_rel() {
        let evals = [
            val(Branch::Sup, 0, 0.40, EvalSplit::Val),
            val(Branch::Unsup, 4, 0.21, EvalSplit::Val),
            val(Branch::Unsup, 8, f64::NAN, EvalSplit::Val),
            // test evaluations are not validation
            val(Branch::Sup, 8, 0.01, EvalSplit::Test),
        ];
        assert_eq!(
            best_val(&evals),
            Some(BestVal {
                branch: Branch::Unsup,
                step: 4,
                abs_rel: 0.21
            })
        );
        assert_eq!(best_val(&[]), None);
    }

    #[test]
    fn eta_is_the_remaining_steps_at_the_current_speed_while_running() {
        // 100 of 400 steps at 2.5 steps/s: 120 s.
        assert_eq!(
            eta_seconds(JobState::Running, 100, 400, Some(2.5)),
            Some(120.0)
        );
        assert_eq!(eta_seconds(JobState::Paused, 100, 400, Some(2.5)), None);
        assert_eq!(eta_seconds(JobState::Running, 100, 400, None), None);
        assert_eq!(eta_seconds(JobState::Running, 100, 400, Some(0.0)), None);
    }
}
