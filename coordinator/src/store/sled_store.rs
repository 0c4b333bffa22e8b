//! [`Store`] on sled: one tree per record kind, records as JSON, keys that sort the way readers want.

use crate::store::records::{CheckpointRecord, EvalRecord, JobRecord, MetricRecord, WorkerRecord};
use crate::store::{IdKind, Store, StoreError};
use serde::de::DeserializeOwned;
use serde::Serialize;
use std::path::Path;

/// Layout version written at creation; a store of another version is refused.
const SCHEMA_VERSION: &str = "mdd-store-1";

pub struct SledStore {
    db: sled::Db,
    meta: sled::Tree,
    jobs: sled::Tree,
    workers: sled::Tree,
    metrics: sled::Tree,
    evals: sled::Tree,
    checkpoints: sled::Tree,
}

fn backend(op: &str) -> impl FnOnce(sled::Error) -> StoreError + '_ {
    move |source| StoreError::Backend {
        op: op.to_string(),
        source,
    }
}

impl SledStore {
    /// Open (or create) the store in directory `path`.
    pub fn open(path: &Path) -> Result<SledStore, StoreError> {
        let db = sled::open(path).map_err(|source| StoreError::Open {
            path: path.display().to_string(),
            source,
        })?;
        let tree = |name: &str| db.open_tree(name).map_err(backend("open tree"));
        let store = SledStore {
            meta: tree("meta")?,
            jobs: tree("jobs")?,
            workers: tree("workers")?,
            metrics: tree("metrics")?,
            evals: tree("evals")?,
            checkpoints: tree("checkpoints")?,
            db,
        };
        match store.meta.get("schema").map_err(backend("read schema"))? {
            None => {
                store
                    .meta
                    .insert("schema", SCHEMA_VERSION)
                    .map_err(backend("write schema"))?;
            }
            Some(v) if v.as_ref() == SCHEMA_VERSION.as_bytes() => {}
            Some(v) => {
                return Err(StoreError::Schema(format!(
                    "{} holds a store of layout '{}', this coordinator reads '{SCHEMA_VERSION}'",
                    path.display(),
                    String::from_utf8_lossy(&v)
                )))
            }
        }
        Ok(store)
    }

    /// The tree of a record kind kept in a file of its own (`sample_rows.rs`); opened once, then shared.
    pub(crate) fn tree(&self, name: &str) -> Result<sled::Tree, StoreError> {
        self.db.open_tree(name).map_err(backend("open tree"))
    }

    fn put<T: Serialize>(tree: &sled::Tree, key: &str, value: &T) -> Result<(), StoreError> {
        let bytes = serde_json::to_vec(value).expect("records always serialise to JSON");
        tree.insert(key, bytes).map_err(backend("write"))?;
        Ok(())
    }

    /// Write and make it durable before answering: a record the coordinator acknowledged survives a
    /// SIGKILL or power loss (sled alone only flushes every 500 ms). Jobs, metric points, evaluations and
    /// checkpoint records are written a few times per training step at most, so the fsync is cheap;
    /// worker records (rewritten on heartbeats, rebuilt when workers re-register) are not flushed.
    fn put_durable<T: Serialize>(
        &self,
        tree: &sled::Tree,
        key: &str,
        value: &T,
    ) -> Result<(), StoreError> {
        Self::put(tree, key, value)?;
        Store::flush(self)
    }

    fn get<T: DeserializeOwned>(tree: &sled::Tree, key: &str) -> Result<Option<T>, StoreError> {
        match tree.get(key).map_err(backend("read"))? {
            None => Ok(None),
            Some(v) => decode(key.as_bytes(), &v).map(Some),
        }
    }

    fn scan<T: DeserializeOwned>(tree: &sled::Tree, prefix: &str) -> Result<Vec<T>, StoreError> {
        tree.scan_prefix(prefix)
            .map(|kv| {
                let (k, v) = kv.map_err(backend("scan"))?;
                decode(&k, &v)
            })
            .collect()
    }
}

fn decode<T: DeserializeOwned>(key: &[u8], value: &[u8]) -> Result<T, StoreError> {
    serde_json::from_slice(value).map_err(|source| StoreError::Corrupt {
        key: String::from_utf8_lossy(key).into_owned(),
        source,
    })
}

/// The largest trailing number of the keys of a tree (`job-000012` → 12), 0 for an empty tree.
fn highest_number(tree: &sled::Tree) -> Result<u64, StoreError> {
    let mut highest = 0;
    for key in tree.iter().keys() {
        let key = key.map_err(backend("scan ids"))?;
        let text = String::from_utf8_lossy(&key);
        let digits = &text[text.trim_end_matches(|c: char| c.is_ascii_digit()).len()..];
        if let Ok(n) = digits.parse::<u64>() {
            highest = highest.max(n);
        }
    }
    Ok(highest)
}

/// Metric and eval keys: `JOB/BRANCH/STEP` (zero-padded) so a prefix scan returns a job's points in order.
fn point_key(job_id: &str, branch: &str, rest: &str) -> String {
    format!("{job_id}/{branch}/{rest}")
}

impl Store for SledStore {
    fn next_id(&self, kind: IdKind) -> Result<u64, StoreError> {
        let key = format!("next_id/{}", kind.as_str());
        // A store written before ids were counted per kind has no counter yet: continue after the highest
        // number among that kind's records, so no id is reused.
        let floor = if self
            .meta
            .get(&key)
            .map_err(backend("read id counter"))?
            .is_none()
        {
            let tree = match kind {
                IdKind::Job => &self.jobs,
                IdKind::Worker => &self.workers,
            };
            highest_number(tree)?
        } else {
            0
        };
        let counted = self
            .meta
            .update_and_fetch(&key, |old| {
                let last = old
                    .and_then(|b| <[u8; 8]>::try_from(b).ok())
                    .map(u64::from_be_bytes)
                    .unwrap_or(0);
                Some((last.max(floor) + 1).to_be_bytes().to_vec())
            })
            .map_err(backend("count id"))?;
        let id = counted
            .and_then(|b| <[u8; 8]>::try_from(b.as_ref()).ok())
            .map(u64::from_be_bytes)
            .ok_or_else(|| StoreError::Schema(format!("the id counter {key} is not 8 bytes")))?;
        // Durable before it is handed out: an id is never given twice across a crash.
        Store::flush(self)?;
        Ok(id)
    }

    fn check(&self) -> Result<(), StoreError> {
        self.meta
            .get("schema")
            .map_err(backend("read schema"))?
            .map(|_| ())
            .ok_or_else(|| StoreError::Schema("the schema record is missing".into()))
    }

    fn flush(&self) -> Result<(), StoreError> {
        self.db.flush().map(|_| ()).map_err(backend("flush"))
    }

    fn put_job(&self, job: &JobRecord) -> Result<(), StoreError> {
        self.put_durable(&self.jobs, &job.id, job)
    }

    fn put_job_progress(&self, job: &JobRecord) -> Result<(), StoreError> {
        Self::put(&self.jobs, &job.id, job)
    }

    fn job(&self, id: &str) -> Result<Option<JobRecord>, StoreError> {
        Self::get(&self.jobs, id)
    }

    fn jobs(&self) -> Result<Vec<JobRecord>, StoreError> {
        Self::scan(&self.jobs, "")
    }

    fn put_worker(&self, worker: &WorkerRecord) -> Result<(), StoreError> {
        Self::put(&self.workers, &worker.id, worker)
    }

    fn workers(&self) -> Result<Vec<WorkerRecord>, StoreError> {
        Self::scan(&self.workers, "")
    }

    fn put_metric(&self, point: &MetricRecord) -> Result<(), StoreError> {
        let key = point_key(
            &point.job_id,
            point.branch.as_str(),
            &format!("{:020}", point.step),
        );
        self.put_durable(&self.metrics, &key, point)
    }

    fn metrics(&self, job_id: &str) -> Result<Vec<MetricRecord>, StoreError> {
        Self::scan(&self.metrics, &format!("{job_id}/"))
    }

    fn put_eval(&self, eval: &EvalRecord) -> Result<(), StoreError> {
        let key = point_key(
            &eval.job_id,
            eval.branch.as_str(),
            &format!("{}/{:020}", eval.split.as_str(), eval.step),
        );
        self.put_durable(&self.evals, &key, eval)
    }

    fn evals(&self, job_id: &str) -> Result<Vec<EvalRecord>, StoreError> {
        Self::scan(&self.evals, &format!("{job_id}/"))
    }

    fn put_checkpoint(
        &self,
        record: &CheckpointRecord,
    ) -> Result<Option<CheckpointRecord>, StoreError> {
        let bytes = serde_json::to_vec(record).expect("records always serialise to JSON");
        let old = self
            .checkpoints
            .insert(record.id.as_str(), bytes)
            .map_err(backend("write checkpoint"))?;
        Store::flush(self)?;
        old.map(|v| decode(record.id.as_bytes(), &v)).transpose()
    }

    fn checkpoint(&self, id: &str) -> Result<Option<CheckpointRecord>, StoreError> {
        Self::get(&self.checkpoints, id)
    }

    fn checkpoints(&self, job_id: &str) -> Result<Vec<CheckpointRecord>, StoreError> {
        Self::scan(&self.checkpoints, &format!("{job_id}/"))
    }

    fn delete_checkpoint(&self, id: &str) -> Result<(), StoreError> {
        self.checkpoints
            .remove(id)
            .map_err(backend("delete checkpoint"))?;
        Store::flush(self)
    }

    fn all_checkpoints(&self) -> Result<Vec<CheckpointRecord>, StoreError> {
        Self::scan(&self.checkpoints, "")
    }

    fn delete_job(&self, id: &str) -> Result<(), StoreError> {
        let prefix = format!("{id}/");
        for tree in [&self.checkpoints, &self.metrics, &self.evals] {
            for key in tree.scan_prefix(&prefix).keys() {
                let key = key.map_err(backend("scan for delete"))?;
                tree.remove(key).map_err(backend("delete"))?;
            }
        }
        // The record goes last: a crash before it leaves a job that can be deleted again.
        Store::flush(self)?;
        self.jobs.remove(id).map_err(backend("delete job"))?;
        Store::flush(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::records::{EvalSplit, JobState, PerBranch};
    use mdd_common::spec::{Branch, JobKind};

    fn job(id: &str) -> JobRecord {
        JobRecord {
            id: id.into(),
            name: "t".into(),
            kind: JobKind::Mutual,
            spec_toml: String::new(),
            steps_total: 4,
            state: JobState::Queued,
            message: String::new(),
            created_ms: 0,
            updated_ms: 0,
            generation: 0,
            runs: vec![],
            exchanges: 0,
            progress: PerBranch::default(),
            last_val: PerBranch::default(),
            test: PerBranch::default(),
            sweep: None,
        }
    }

    fn metric(job_id: &str, branch: Branch, step: u64, total: f64) -> MetricRecord {
        MetricRecord {
            job_id: job_id.into(),
            branch,
            step,
            generation: 1,
            losses: [("total".to_string(), total)].into(),
            lr: 1e-4,
            step_ms: 1.0,
            exchange_ms: 0.5,
            data_wait_ms: 0.25,
            non_finite: false,
            at_ms: 0,
        }
    }

    #[test]
    fn a_store_without_counters_continues_after_its_highest_ids() {
        // As a store written by an earlier version (one shared id sequence) looks: records, no counters.
        let dir = tempfile::tempdir().unwrap();
        {
            let s = SledStore::open(dir.path()).unwrap();
            s.put_job(&job("job-000007")).unwrap();
            s.put_job(&job("job-000003")).unwrap();
            s.flush().unwrap();
        }
        let s = SledStore::open(dir.path()).unwrap();
        assert_eq!(s.next_id(IdKind::Job).unwrap(), 8);
        assert_eq!(s.next_id(IdKind::Job).unwrap(), 9);
        assert_eq!(s.next_id(IdKind::Worker).unwrap(), 1);
    }

    #[test]
    fn records_survive_a_reopen() {
        let dir = tempfile::tempdir().unwrap();
        let first_id;
        {
            let s = SledStore::open(dir.path()).unwrap();
            first_id = s.next_id(IdKind::Job).unwrap();
            assert_eq!(first_id, 1, "a new store numbers jobs from 1");
            assert_eq!(
                s.next_id(IdKind::Worker).unwrap(),
                1,
                "workers count on their own"
            );
            s.put_job(&job("job-1")).unwrap();
            s.put_metric(&metric("job-1", Branch::Sup, 10, 2.0))
                .unwrap();
            s.put_metric(&metric("job-1", Branch::Sup, 9, 3.0)).unwrap();
            s.put_metric(&metric("job-10", Branch::Sup, 1, 1.0))
                .unwrap();
            s.put_eval(&EvalRecord {
                job_id: "job-1".into(),
                branch: Branch::Unsup,
                step: 10,
                split: EvalSplit::Val,
                metrics: [("abs_rel".to_string(), 0.2)].into(),
                images: 3,
                at_ms: 0,
            })
            .unwrap();
            s.flush().unwrap();
        }
        let s = SledStore::open(dir.path()).unwrap();
        s.check().unwrap();
        assert_eq!(s.next_id(IdKind::Job).unwrap(), first_id + 1);
        assert_eq!(s.next_id(IdKind::Worker).unwrap(), 2);
        assert_eq!(s.job("job-1").unwrap().unwrap(), job("job-1"));
        assert!(s.job("job-2").unwrap().is_none());
        // job-1's points only (not job-10's), in step order
        let steps: Vec<u64> = s.metrics("job-1").unwrap().iter().map(|m| m.step).collect();
        assert_eq!(steps, vec![9, 10]);
        assert_eq!(s.evals("job-1").unwrap().len(), 1);
    }

    #[test]
    fn a_rerun_step_replaces_its_point_and_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        let s = SledStore::open(dir.path()).unwrap();
        s.put_metric(&metric("job-1", Branch::Sup, 4, 2.0)).unwrap();
        s.put_metric(&metric("job-1", Branch::Sup, 4, 1.5)).unwrap();
        let m = s.metrics("job-1").unwrap();
        assert_eq!(m.len(), 1);
        assert_eq!(m[0].losses["total"], 1.5);

        let mut c = CheckpointRecord {
            id: CheckpointRecord::make_id("job-1", Branch::Sup, 4),
            job_id: "job-1".into(),
            branch: Branch::Sup,
            step: 4,
            generation: 1,
            size_bytes: 3,
            sha256: "aa".into(),
            file: "a".into(),
            at_ms: 0,
        };
        assert!(s.put_checkpoint(&c).unwrap().is_none());
        c.generation = 2;
        let old = s.put_checkpoint(&c).unwrap().unwrap();
        assert_eq!(old.generation, 1);
        assert_eq!(s.checkpoint(&c.id).unwrap().unwrap().generation, 2);
        assert_eq!(s.checkpoints("job-1").unwrap().len(), 1);
    }

    #[test]
    fn deleting_a_job_removes_its_records_and_no_other_jobs() {
        let dir = tempfile::tempdir().unwrap();
        let s = SledStore::open(dir.path()).unwrap();
        for id in ["job-1", "job-10"] {
            s.put_job(&job(id)).unwrap();
            s.put_metric(&metric(id, Branch::Sup, 3, 1.0)).unwrap();
            s.put_checkpoint(&CheckpointRecord {
                id: CheckpointRecord::make_id(id, Branch::Sup, 3),
                job_id: id.into(),
                branch: Branch::Sup,
                step: 3,
                generation: 1,
                size_bytes: 1,
                sha256: "aa".into(),
                file: format!("{id}/sup"),
                at_ms: 0,
            })
            .unwrap();
        }
        s.delete_job("job-1").unwrap();
        s.delete_job("job-1").unwrap();
        assert!(s.job("job-1").unwrap().is_none());
        assert!(s.metrics("job-1").unwrap().is_empty());
        assert!(s.checkpoints("job-1").unwrap().is_empty());
        // job-10 shares the prefix `job-1` but not `job-1/`.
        assert!(s.job("job-10").unwrap().is_some());
        assert_eq!(s.metrics("job-10").unwrap().len(), 1);
        assert_eq!(s.all_checkpoints().unwrap().len(), 1);
        let id = CheckpointRecord::make_id("job-10", Branch::Sup, 3);
        s.delete_checkpoint(&id).unwrap();
        assert!(s.checkpoint(&id).unwrap().is_none());
    }

    #[test]
    fn a_corrupt_record_is_reported_with_its_key() {
        let dir = tempfile::tempdir().unwrap();
        let s = SledStore::open(dir.path()).unwrap();
        s.jobs.insert("job-9", &b"{not json"[..]).unwrap();
        let err = s.job("job-9").unwrap_err();
        assert!(err.to_string().contains("job-9"), "{err}");
    }
}
