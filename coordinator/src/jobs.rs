//! Job operations for clients: submit (validated, nothing stored when refused), read, list, cancel, history.

use crate::error::CoordError;
use crate::records::{
    now_ms, CheckpointPair, CheckpointRecord, EvalRecord, JobRecord, JobState, MetricRecord,
    PerBranch,
};
use crate::state::Coordinator;
use common::spec::{JobSpec, SpecError};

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

/// Parse errors of unknown variants and wrong types say what is wrong and on which line, but not the key:
/// read the key (with its table) off that line of the spec.
fn name_the_field(text: &str, e: SpecError) -> SpecError {
    if e.field != "<spec>" {
        return e;
    }
    let line_no = e
        .message
        .rsplit_once("(line ")
        .and_then(|(_, rest)| rest.strip_suffix(')'))
        .and_then(|n| n.parse::<usize>().ok());
    let Some(line_no) = line_no else {
        return e;
    };
    let mut table = String::new();
    for (i, line) in text.lines().enumerate() {
        let t = line.trim();
        if t.starts_with('[') {
            table = t.trim_matches(|c| c == '[' || c == ']').trim().to_string();
        }
        if i + 1 == line_no {
            if let Some((key, _)) = t.split_once('=') {
                let key = key.trim().trim_matches('"');
                if !key.is_empty() && !t.starts_with('[') {
                    let field = if table.is_empty() {
                        key.to_string()
                    } else {
                        format!("{table}.{key}")
                    };
                    return SpecError::new(field, e.message);
                }
            }
            break;
        }
    }
    e
}

impl Coordinator {
    /// Parse and validate a spec and store it as a queued job; returns the job id. An invalid spec is refused
    /// with the field at fault, and nothing is stored.
    pub fn submit(&self, spec_toml: &str) -> Result<String, CoordError> {
        let spec = JobSpec::from_toml(spec_toml).map_err(|e| name_the_field(spec_toml, e))?;
        spec.validate(&self.config.data_roots)?;
        let id = format!("job-{:06}", self.store.next_id()?);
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
        };
        self.persist_job(&mut job)?;
        tracing::info!(job = %id, name = %spec.name, kind = spec.kind.as_str(), steps = spec.schedule.steps, "job submitted");
        let mut reg = self.registry();
        reg.jobs.insert(id.clone(), job);
        self.schedule(&mut reg)?;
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
        assert_eq!(v.record.state, crate::records::JobState::Queued);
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
            crate::records::JobState::Cancelled
        );
        assert!(matches!(c.cancel(&id), Err(CoordError::Stale(_))));
        assert!(matches!(
            c.job_view("job-404"),
            Err(CoordError::NotFound(_))
        ));
    }
}
