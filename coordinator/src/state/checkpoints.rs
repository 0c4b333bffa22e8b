//! Checkpoint operations: an upload is checked against the worker's current assignment, written atomically
//! with its checksum, and indexed; a read verifies the checksum. A checkpoint of each branch at the same step
//! of the same run is a pair, the unit from which a job resumes; a completed pair applies the job's retention
//! policy (`retention.rs`).

use crate::error::CoordError;
use crate::state::events::Event;
use crate::state::Coordinator;
use crate::store::blobs::PendingBlob;
use crate::store::records::{now_ms, CheckpointPair, CheckpointRecord};
use mdd_common::spec::Branch;
use std::sync::Arc;

/// Largest checkpoint accepted (a full-width ResNet18 branch with Adam moments is ~0.2 GB).
pub const MAX_CHECKPOINT_BYTES: u64 = 4 << 30;

/// What a worker announces before sending a checkpoint's bytes.
#[derive(Clone, Debug)]
pub struct UploadHeader {
    pub job_id: String,
    pub assignment_id: String,
    pub branch: Branch,
    pub step: u64,
    pub size_bytes: u64,
    pub sha256: String,
}

/// A checkpoint being received.
pub struct Upload {
    header: UploadHeader,
    generation: u64,
    blob: PendingBlob,
}

impl Upload {
    pub fn write(&mut self, bytes: &[u8]) -> Result<(), CoordError> {
        if self.blob.written() + bytes.len() as u64 > self.header.size_bytes {
            return Err(CoordError::Invalid(format!(
                "checkpoint upload sends more than the {} bytes its header announced",
                self.header.size_bytes
            )));
        }
        Ok(self.blob.write(bytes)?)
    }
}

impl Coordinator {
    /// Accept the header of an upload from the worker of a current assignment.
    pub fn begin_upload(&self, header: UploadHeader) -> Result<Upload, CoordError> {
        let generation = {
            let reg = self.registry();
            let a = reg.current(&header.job_id, &header.assignment_id)?;
            if a.branch != header.branch {
                return Err(CoordError::Invalid(format!(
                    "assignment {} trains the {} branch, the upload claims {}",
                    a.id, a.branch, header.branch
                )));
            }
            let total = reg.job(&header.job_id)?.steps_total;
            if header.step <= a.start_step || header.step > total {
                return Err(CoordError::Invalid(format!(
                    "checkpoint step {} is outside this run's steps {}..={total}",
                    header.step,
                    a.start_step + 1
                )));
            }
            a.generation
        };
        if header.size_bytes == 0 || header.size_bytes > MAX_CHECKPOINT_BYTES {
            return Err(CoordError::Invalid(format!(
                "checkpoint size {} bytes is outside 1..={MAX_CHECKPOINT_BYTES}",
                header.size_bytes
            )));
        }
        if header.sha256.len() != 64 || !header.sha256.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(CoordError::Invalid(
                "checkpoint sha256 must be 64 hex digits".into(),
            ));
        }
        let name = format!(
            "{}/{}-{:010}-g{generation}.safetensors",
            header.job_id,
            header.branch.as_str(),
            header.step
        );
        let blob = self.blobs.begin(&name)?;
        Ok(Upload {
            header,
            generation,
            blob,
        })
    }

    /// Make an upload durable (checked against the announced size and checksum) and index it.
    pub async fn finish_upload(
        self: &Arc<Self>,
        upload: Upload,
    ) -> Result<CheckpointRecord, CoordError> {
        let Upload {
            header,
            generation,
            blob,
        } = upload;
        let size = header.size_bytes;
        let sha = header.sha256.clone();
        let info = tokio::task::spawn_blocking(move || blob.commit(Some(size), Some(&sha)))
            .await
            .expect("the blob commit task does not panic")?;
        let record = CheckpointRecord {
            id: CheckpointRecord::make_id(&header.job_id, header.branch, header.step),
            job_id: header.job_id.clone(),
            branch: header.branch,
            step: header.step,
            generation,
            size_bytes: info.size_bytes,
            sha256: info.sha256,
            file: info.name,
            at_ms: now_ms(),
        };
        if let Some(old) = self.store.put_checkpoint(&record)? {
            if old.file != record.file {
                self.blobs.remove(&old.file)?;
            }
        }
        tracing::info!(job = %record.job_id, branch = %record.branch, step = record.step, bytes = record.size_bytes, "checkpoint stored");
        let branches = self.registry().job(&record.job_id)?.branches();
        let records = self.store.checkpoints(&record.job_id)?;
        if let Some(pair) = CheckpointPair::candidates(branches, &records).first() {
            if pair.step == record.step && pair.generation == record.generation {
                tracing::info!(job = %record.job_id, step = pair.step, "checkpoint pair complete");
                self.apply_retention(&record.job_id)?;
            }
        }
        self.events.publish(Event::Checkpoint(record.clone()));
        Ok(record)
    }

    /// A stored checkpoint by id, with its bytes (checksum verified).
    pub async fn read_checkpoint(
        self: &Arc<Self>,
        checkpoint_id: &str,
    ) -> Result<(CheckpointRecord, Vec<u8>), CoordError> {
        let record = self
            .store
            .checkpoint(checkpoint_id)?
            .ok_or_else(|| CoordError::NotFound(format!("no checkpoint '{checkpoint_id}'")))?;
        let me = self.clone();
        let r = record.clone();
        let bytes = tokio::task::spawn_blocking(move || me.blobs.read(&r.file, &r.sha256))
            .await
            .expect("the blob read task does not panic")
            .inspect_err(|e| tracing::error!(checkpoint = %checkpoint_id, error = %e, "checkpoint unreadable"))?;
        Ok((record, bytes))
    }

    /// The checkpoint of a job's branch at `step`, or its newest when `step` is None.
    pub fn find_checkpoint(
        &self,
        job_id: &str,
        branch: Branch,
        step: Option<u64>,
    ) -> Result<CheckpointRecord, CoordError> {
        self.registry().job(job_id)?;
        self.store
            .checkpoints(job_id)?
            .into_iter()
            .filter(|c| c.branch == branch && step.is_none_or(|s| c.step == s))
            .max_by_key(|c| c.step)
            .ok_or_else(|| {
                CoordError::NotFound(match step {
                    Some(s) => format!("job {job_id} has no {branch} checkpoint at step {s}"),
                    None => format!("job {job_id} has no {branch} checkpoint yet"),
                })
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::state::testing::coordinator;
    use crate::state::workers::{HeartbeatAnswer, WorkerInfo};
    use crate::store::records::JobState;
    use sha2::{Digest, Sha256};
    use std::time::{Duration, Instant};

    fn info(branch: Branch) -> WorkerInfo {
        WorkerInfo {
            branch,
            device: "cpu".into(),
            version: "test".into(),
            hostname: "h".into(),
            threads: 1,
        }
    }

    async fn upload(
        c: &Arc<Coordinator>,
        job: &str,
        assignment: &str,
        branch: Branch,
        step: u64,
        bytes: &[u8],
    ) -> Result<CheckpointRecord, CoordError> {
        let mut u = c.begin_upload(UploadHeader {
            job_id: job.into(),
            assignment_id: assignment.into(),
            branch,
            step,
            size_bytes: bytes.len() as u64,
            sha256: hex::encode(Sha256::digest(bytes)),
        })?;
        for chunk in bytes.chunks(3) {
            u.write(chunk)?;
        }
        c.finish_upload(u).await
    }

    fn assignment_id(a: HeartbeatAnswer) -> String {
        match a {
            HeartbeatAnswer::Assign { assignment, .. } => assignment.id,
            other => panic!("{other:?}"),
        }
    }

    #[tokio::test]
    async fn a_resume_starts_from_the_newest_verified_pair() {
        let (dir, c) = coordinator(Duration::from_secs(2));
        let t0 = Instant::now();
        let job = c.submit("[schedule]\nsteps = 10\n").unwrap();
        let sup = c.register(info(Branch::Sup), t0).unwrap();
        let unsup = c.register(info(Branch::Unsup), t0).unwrap();
        let a_sup = assignment_id(c.heartbeat(&sup, "", 0, t0).unwrap());
        let a_unsup = assignment_id(c.heartbeat(&unsup, "", 0, t0).unwrap());

        upload(&c, &job, &a_sup, Branch::Sup, 2, b"sup at 2")
            .await
            .unwrap();
        upload(&c, &job, &a_unsup, Branch::Unsup, 2, b"unsup at 2")
            .await
            .unwrap();
        upload(&c, &job, &a_sup, Branch::Sup, 4, b"sup at 4")
            .await
            .unwrap();
        upload(&c, &job, &a_unsup, Branch::Unsup, 4, b"unsup at 4")
            .await
            .unwrap();
        // the sup half of step 6 arrived, the unsup half never did
        upload(&c, &job, &a_sup, Branch::Sup, 6, b"sup at 6")
            .await
            .unwrap();
        assert_eq!(c.job_view(&job).unwrap().latest_pair.unwrap().step, 4);

        // an upload that does not match its announced checksum is refused and leaves nothing
        let mut bad = c
            .begin_upload(UploadHeader {
                job_id: job.clone(),
                assignment_id: a_unsup.clone(),
                branch: Branch::Unsup,
                step: 6,
                size_bytes: 3,
                sha256: hex::encode(Sha256::digest(b"abc")),
            })
            .unwrap();
        bad.write(b"abd").unwrap();
        assert!(c.finish_upload(bad).await.is_err());
        assert!(c
            .store
            .checkpoint(&CheckpointRecord::make_id(&job, Branch::Unsup, 6))
            .unwrap()
            .is_none());
        // and one for the wrong branch is refused up front
        assert!(upload(&c, &job, &a_unsup, Branch::Sup, 8, b"x")
            .await
            .is_err());

        // corrupt the unsup half of step 4 on disk: the resume must fall back to step 2
        let rec = c
            .store
            .checkpoint(&CheckpointRecord::make_id(&job, Branch::Unsup, 4))
            .unwrap()
            .unwrap();
        std::fs::write(dir.path().join("checkpoints").join(&rec.file), b"garbage").unwrap();
        assert!(matches!(
            c.read_checkpoint(&rec.id).await,
            Err(CoordError::Blob(
                crate::store::blobs::BlobError::Checksum { .. }
            ))
        ));

        let t1 = t0 + Duration::from_secs(3);
        c.heartbeat(&sup, &a_sup, 6, t1).unwrap();
        c.tick(t1).unwrap();
        assert_eq!(c.job_view(&job).unwrap().record.state, JobState::Paused);
        let fresh = c.register(info(Branch::Unsup), t1).unwrap();
        c.heartbeat(&sup, &a_sup, 6, t1).unwrap();
        let resumed = match c.heartbeat(&fresh, "", 0, t1).unwrap() {
            HeartbeatAnswer::Assign { assignment, .. } => assignment,
            other => panic!("{other:?}"),
        };
        assert_eq!(resumed.start_step, 2);
        let ck = resumed.checkpoint_id.unwrap();
        let (record, bytes) = c.read_checkpoint(&ck).await.unwrap();
        assert_eq!((record.branch, record.step), (Branch::Unsup, 2));
        assert_eq!(bytes, b"unsup at 2");
        // the stale run's uploads are refused
        assert!(matches!(
            upload(&c, &job, &a_sup, Branch::Sup, 8, b"late").await,
            Err(CoordError::Stale(_))
        ));
        assert_eq!(c.find_checkpoint(&job, Branch::Sup, None).unwrap().step, 6);
        assert_eq!(
            c.find_checkpoint(&job, Branch::Sup, Some(2)).unwrap().step,
            2
        );
        assert!(c.find_checkpoint(&job, Branch::Unsup, Some(6)).is_err());
    }
}
