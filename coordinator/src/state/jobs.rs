//! Job operations for clients: submit (validated, nothing stored when refused), read, list, cancel, history.

use crate::error::CoordError;
use crate::state::Coordinator;
use crate::store::records::{
    now_ms, CheckpointPair, CheckpointRecord, EvalRecord, JobRecord, JobState, MetricRecord,
    PerBranch,
};
use crate::sweep::spec::{Sweep, SweepJob, SweepMember};
use mdd_common::spec::JobSpec;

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
    /// Parse and validate a spec and store it as a queued job; returns the job id. An invalid spec is refused
    /// with the field at fault, and nothing is stored.
    pub fn submit(&self, spec_toml: &str) -> Result<String, CoordError> {
        let spec = JobSpec::from_toml(spec_toml)?;
        spec.validate(&self.config.data_roots)?;
        let id = self.queue_job(&spec, None)?;
        let mut reg = self.registry();
        self.schedule(&mut reg)?;
        Ok(id)
    }

    /// Parse a sweep file, validate every job it expands to, and queue them all (row-major, so that the
    /// first seeds of all rows are not waiting behind one row); returns the sweep's name and the job ids. A
    /// bad row refuses the whole sweep and nothing is stored; so does a sweep name already in use.
    pub fn submit_sweep(&self, sweep_toml: &str) -> Result<(String, Vec<String>), CoordError> {
        let sweep = Sweep::from_toml(sweep_toml, &self.config.data_roots)?;
        {
            let reg = self.registry();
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
        }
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
            ids.push(self.queue_job(&job.spec, Some(job.member.clone()))?);
        }
        tracing::info!(sweep = %sweep.name, jobs = ids.len(), rows = sweep.rows.len(), seeds = sweep.seeds.len(), "sweep submitted");
        let mut reg = self.registry();
        self.schedule(&mut reg)?;
        Ok((sweep.name, ids))
    }

    /// Store a validated spec as a queued job.
    fn queue_job(&self, spec: &JobSpec, sweep: Option<SweepMember>) -> Result<String, CoordError> {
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
        self.registry().jobs.insert(id.clone(), job);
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
