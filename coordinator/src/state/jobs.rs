//! Job operations for clients: submit (validated and admitted, within the job quota; nothing stored when
//! refused), read, list a page, cancel, history, and delete or prune finished jobs with everything stored for
//! them.

use crate::error::CoordError;
use crate::state::admission;
use crate::state::registry::Registry;
use crate::state::Coordinator;
use crate::store::records::{
    now_ms, CheckpointPair, CheckpointRecord, EvalRecord, JobRecord, JobState, MetricRecord,
    PerBranch,
};
use crate::sweep::spec::{Sweep, SweepJob, SweepMember};
use mdd_common::spec::{JobSpec, SpecError};

/// Jobs per `ListJobs` page when the client does not say, and at most.
pub const DEFAULT_PAGE_SIZE: usize = 100;
pub const MAX_PAGE_SIZE: usize = 500;

/// What deleting a job removed.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Removed {
    pub checkpoints: u64,
    pub bytes: u64,
}

/// A job with what the registry and the checkpoint index add to its record.
#[derive(Clone, Debug)]
pub struct JobView {
    pub record: JobRecord,
    /// Worker of each branch in the current run.
    pub workers: PerBranch<String>,
    pub checkpoints: Vec<CheckpointRecord>,
    /// The newest complete pair in the index (its blobs are verified when a resume uses it).
    pub latest_pair: Option<CheckpointPair>,
}

impl Coordinator {
    /// Parse, validate and admit a spec and store it as a queued job; returns the job id. An invalid spec
    /// or one that cannot run is refused with the field at fault, and nothing is stored.
    pub fn submit(&self, spec_toml: &str) -> Result<String, CoordError> {
        let spec = JobSpec::from_toml(spec_toml)?;
        spec.validate(&self.config.data_roots)?;
        admission::admit(&spec, &self.config.limits)?;
        let mut reg = self.registry();
        self.check_quota(&reg, 1)?;
        let id = self.queue_job(&mut reg, &spec, None)?;
        self.schedule(&mut reg)?;
        Ok(id)
    }

    /// Parse a sweep file, validate and admit every job it expands to, and queue them all (row-major, so
    /// that the first seeds of all rows are not waiting behind one row); returns the sweep's name and the job
    /// ids. A bad row refuses the whole sweep and nothing is stored; so does a sweep name already in use, or
    /// more jobs than the quota leaves room for.
    pub fn submit_sweep(&self, sweep_toml: &str) -> Result<(String, Vec<String>), CoordError> {
        let sweep = Sweep::from_toml(sweep_toml, &self.config.data_roots)?;
        for job in &sweep.jobs {
            admission::admit(&job.spec, &self.config.limits).map_err(|e| {
                SpecError::new(
                    format!(
                        "row {} seed {}: {}",
                        job.member.row, job.member.seed, e.field
                    ),
                    e.message,
                )
            })?;
        }
        let mut reg = self.registry();
        if reg
            .jobs
            .values()
            .any(|j| j.sweep.as_ref().is_some_and(|m| m.sweep == sweep.name))
        {
            return Err(CoordError::Invalid(format!(
                "a sweep named '{}' was already submitted; give this one another sweep.name",
                sweep.name
            )));
        }
        self.check_quota(&reg, sweep.jobs.len())?;
        // Interleave seeds: every row's first seed, then every row's second, so that a partial run of the
        // sweep already has one result per row.
        let mut order: Vec<&SweepJob> = sweep.jobs.iter().collect();
        order.sort_by_key(|j| {
            let seed_rank = sweep.seeds.iter().position(|s| *s == j.member.seed);
            let row_rank = sweep.rows.iter().position(|(r, _)| *r == j.member.row);
            (seed_rank, row_rank)
        });
        let mut ids = Vec::with_capacity(order.len());
        for job in order {
            ids.push(self.queue_job(&mut reg, &job.spec, Some(job.member.clone()))?);
        }
        tracing::info!(sweep = %sweep.name, jobs = ids.len(), rows = sweep.rows.len(), seeds = sweep.seeds.len(), "sweep submitted");
        self.schedule(&mut reg)?;
        Ok((sweep.name, ids))
    }

    /// Refuse `adding` more jobs when the coordinator would hold more than its quota.
    fn check_quota(&self, reg: &Registry, adding: usize) -> Result<(), CoordError> {
        let max = self.config.limits.max_jobs;
        let held = reg.jobs.len();
        if held.saturating_add(adding) > max {
            return Err(CoordError::Quota(format!(
                "the coordinator holds {held} jobs and its quota is {max} (coordinator serve --max-jobs); {adding} more do not fit: delete finished jobs (`coordinator delete JOB`, `coordinator prune --older-than 7d`) or raise --max-jobs"
            )));
        }
        Ok(())
    }

    /// Store a validated spec as a queued job (the registry held, so the quota check and the insert are one
    /// step).
    fn queue_job(
        &self,
        reg: &mut Registry,
        spec: &JobSpec,
        sweep: Option<SweepMember>,
    ) -> Result<String, CoordError> {
        let id = format!("job-{:06}", self.store.next_id(crate::store::IdKind::Job)?);
        let now = now_ms();
        let mut job = JobRecord {
            id: id.clone(),
            name: spec.name.clone(),
            kind: spec.kind,
            spec_toml: spec.to_toml(),
            steps_total: spec.schedule.steps,
            state: JobState::Queued,
            message: String::new(),
            created_ms: now,
            updated_ms: now,
            generation: 0,
            runs: vec![],
            exchanges: 0,
            progress: PerBranch::default(),
            last_val: PerBranch::default(),
            test: PerBranch::default(),
            sweep,
        };
        self.persist_job(&mut job)?;
        tracing::info!(job = %id, name = %spec.name, kind = spec.kind.as_str(), steps = spec.schedule.steps, "job submitted");
        reg.jobs.insert(id.clone(), job);
        Ok(id)
    }

    /// Stop a job that has not ended; its workers are told on their next heartbeat.
    pub fn cancel(&self, job_id: &str) -> Result<(), CoordError> {
        let mut reg = self.registry();
        let state = reg.job(job_id)?.state;
        if state.is_terminal() {
            return Err(CoordError::Stale(format!(
                "job {job_id} has already {}",
                state.as_str()
            )));
        }
        self.end_run(
            &mut reg,
            job_id,
            JobState::Cancelled,
            "cancelled by a client",
        )?;
        tracing::info!(job = %job_id, "job cancelled");
        self.schedule(&mut reg)
    }

    pub fn job_view(&self, job_id: &str) -> Result<JobView, CoordError> {
        let (record, workers) = {
            let reg = self.registry();
            let record = reg.job(job_id)?.clone();
            let mut workers = PerBranch::default();
            if let Some(run) = reg.runs.get(job_id) {
                for a in &run.assignments {
                    workers.set(a.branch, a.worker_id.clone());
                }
            }
            (record, workers)
        };
        let checkpoints = self.store.checkpoints(job_id)?;
        let latest_pair = CheckpointPair::candidates(record.branches(), &checkpoints)
            .into_iter()
            .next();
        Ok(JobView {
            record,
            workers,
            checkpoints,
            latest_pair,
        })
    }

    /// Every job, oldest first.
    pub fn job_views(&self) -> Result<Vec<JobView>, CoordError> {
        let ids: Vec<String> = self.registry().jobs.keys().cloned().collect();
        ids.iter().map(|id| self.job_view(id)).collect()
    }

    /// One page of jobs, oldest first: at most `page_size` (0 = [`DEFAULT_PAGE_SIZE`], capped at
    /// [`MAX_PAGE_SIZE`]) after the job `after` (empty = from the first), and the id to continue after when
    /// more follow.
    pub fn job_page(
        &self,
        after: &str,
        page_size: usize,
    ) -> Result<(Vec<JobView>, Option<String>), CoordError> {
        let size = match page_size {
            0 => DEFAULT_PAGE_SIZE,
            n => n.min(MAX_PAGE_SIZE),
        };
        let (ids, more) = {
            let reg = self.registry();
            let mut it = reg
                .jobs
                .keys()
                .filter(|id| after.is_empty() || id.as_str() > after);
            let ids: Vec<String> = it.by_ref().take(size).cloned().collect();
            (ids, it.next().is_some())
        };
        let views = ids
            .iter()
            .map(|id| self.job_view(id))
            .collect::<Result<Vec<_>, _>>()?;
        let next = if more { ids.last().cloned() } else { None };
        Ok((views, next))
    }

    /// Delete a finished job (succeeded, failed or cancelled) and everything stored for it: its checkpoints
    /// (each index entry before its blob, so an index entry never outlives its blob), metrics, evaluations
    /// and record. A job that has not ended is refused. Each part is idempotent: after a crash half-way the
    /// job is still listed and deleting it again finishes the work.
    pub fn delete_job(&self, job_id: &str) -> Result<Removed, CoordError> {
        let mut reg = self.registry();
        let state = reg.job(job_id)?.state;
        if !state.is_terminal() {
            return Err(CoordError::Stale(format!(
                "job {job_id} is {}: only finished jobs can be deleted (cancel it first: `coordinator cancel {job_id}`)",
                state.as_str()
            )));
        }
        let mut removed = Removed::default();
        for c in self.store.checkpoints(job_id)? {
            self.store.delete_checkpoint(&c.id)?;
            self.blobs.remove(&c.file)?;
            removed.checkpoints += 1;
            removed.bytes += c.size_bytes;
        }
        self.blobs.remove_dir(job_id)?;
        self.store.delete_job(job_id)?;
        reg.jobs.remove(job_id);
        drop(reg);
        self.live.remove_job(job_id);
        tracing::info!(job = %job_id, checkpoints = removed.checkpoints, bytes = removed.bytes, "job deleted");
        // Watchers read the status again and find the job gone.
        self.events.publish(crate::state::events::Event::Status {
            job_id: job_id.to_string(),
        });
        Ok(removed)
    }

    /// Delete every finished job last updated more than `older_than_ms` ago; returns their ids and what was
    /// removed.
    pub fn prune(&self, older_than_ms: i64) -> Result<(Vec<String>, Removed), CoordError> {
        let cutoff = now_ms().saturating_sub(older_than_ms);
        let ids: Vec<String> = self
            .registry()
            .jobs
            .values()
            .filter(|j| j.state.is_terminal() && j.updated_ms < cutoff)
            .map(|j| j.id.clone())
            .collect();
        let mut total = Removed::default();
        for id in &ids {
            let r = self.delete_job(id)?;
            total.checkpoints += r.checkpoints;
            total.bytes += r.bytes;
        }
        Ok((ids, total))
    }

    /// Metrics and evaluations recorded for a job.
    pub fn history(
        &self,
        job_id: &str,
    ) -> Result<(Vec<MetricRecord>, Vec<EvalRecord>), CoordError> {
        self.registry().job(job_id)?;
        Ok((self.store.metrics(job_id)?, self.store.evals(job_id)?))
    }
}

#[cfg(test)]
mod tests {
    use crate::error::CoordError;
    use crate::state::testing::coordinator;
    use std::time::Duration;

    #[test]
    fn bad_specs_are_refused_naming_the_field_and_nothing_is_stored() {
        let (dir, c) = coordinator(Duration::from_secs(5));
        let cases = [
            ("[schedule]\nlr = -0.001\n", "schedule.lr"),
            ("[dataset]\nsource = \"kitti\"\nroot = \"/no/such/kitti\"\ntrain_split = \"t.txt\"\n", "dataset.root"),
        ];
        for (text, field) in cases {
            match c.submit(text) {
                Err(CoordError::InvalidSpec(e)) => assert_eq!(e.field, field, "{text}"),
                other => panic!("{text}: {other:?}"),
            }
        }
        match c.submit("name = \"x\"\n[loss]\nmu_s = 3.0\ndistill_variant = \"fancy\"\n") {
            Err(CoordError::InvalidSpec(e)) => {
                assert_eq!(e.field, "loss.distill_variant", "{e}");
                assert!(e.message.contains("fancy"), "{e}");
            }
            other => panic!("{other:?}"),
        }
        assert!(c.job_views().unwrap().is_empty());
        assert!(c.store.jobs().unwrap().is_empty());
        let blobs: Vec<_> = std::fs::read_dir(dir.path().join("checkpoints"))
            .unwrap()
            .collect();
        assert!(blobs.is_empty());
    }

    #[test]
    fn a_good_spec_is_stored_normalised_and_queued() {
        let (_dir, c) = coordinator(Duration::from_secs(5));
        let id = c
            .submit("name = \"tiny\"\n[schedule]\nsteps = 3\n")
            .unwrap();
        let v = c.job_view(&id).unwrap();
        assert_eq!(v.record.name, "tiny");
        assert_eq!(v.record.steps_total, 3);
        assert_eq!(v.record.state, crate::store::records::JobState::Queued);
        // the stored spec carries every default, so workers of any version train the same job
        assert!(
            v.record.spec_toml.contains("mu_s"),
            "{}",
            v.record.spec_toml
        );
        assert_eq!(c.store.job(&id).unwrap().unwrap(), v.record);
        c.cancel(&id).unwrap();
        assert_eq!(
            c.job_view(&id).unwrap().record.state,
            crate::store::records::JobState::Cancelled
        );
        assert!(matches!(c.cancel(&id), Err(CoordError::Stale(_))));
        assert!(matches!(
            c.job_view("job-404"),
            Err(CoordError::NotFound(_))
        ));
    }
}
