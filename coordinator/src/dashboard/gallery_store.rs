//! The gallery's persistence, a layer under the in-memory [`Galleries`]: every row the gallery takes is written
//! to the store ([`crate::store::sample_rows`]) and the rows it lets go are deleted, so that a restarted
//! coordinator (or one whose memory dropped a job's gallery) serves the same rows again. The store keeps them
//! under a byte budget, per job and in total: beyond it the oldest rows go first, never the latest row of the
//! job just written; rows of jobs the coordinator no longer has are deleted.

use super::gallery::{Galleries, Gallery};
use super::images::Picture;
use super::sample_row::{ImageKind, SampleRow};
use crate::store::sample_rows::{StoredImage, StoredRow};
use crate::store::{Store, StoreError};
use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};

/// Bytes of sample rows the store may keep.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SampleBudget {
    /// Per job: a gallery of KITTI-sized rows (twelve rows of five pictures at 640×192) fits.
    pub per_job: u64,
    /// Over every job.
    pub total: u64,
}

pub const DEFAULT_PER_JOB_BYTES: u64 = 16 << 20;
pub const DEFAULT_TOTAL_BYTES: u64 = 256 << 20;

impl Default for SampleBudget {
    fn default() -> Self {
        SampleBudget {
            per_job: DEFAULT_PER_JOB_BYTES,
            total: DEFAULT_TOTAL_BYTES,
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct RowInfo {
    bytes: u64,
    at_ms: i64,
}

/// What the store holds, by job and step, and when each job was last written.
#[derive(Default)]
struct Index {
    rows: HashMap<String, BTreeMap<u64, RowInfo>>,
    total: u64,
    written: HashMap<String, u64>,
    clock: u64,
}

impl Index {
    fn insert(&mut self, job_id: &str, step: u64, info: RowInfo) {
        let old = self
            .rows
            .entry(job_id.to_string())
            .or_default()
            .insert(step, info);
        self.total = self.total - old.map_or(0, |o| o.bytes) + info.bytes;
    }

    fn remove(&mut self, job_id: &str, step: u64) {
        if let Some(rows) = self.rows.get_mut(job_id) {
            if let Some(old) = rows.remove(&step) {
                self.total -= old.bytes;
            }
            if rows.is_empty() {
                self.rows.remove(job_id);
                self.written.remove(job_id);
            }
        }
    }

    fn job_bytes(&self, job_id: &str) -> u64 {
        self.rows
            .get(job_id)
            .map_or(0, |r| r.values().map(|i| i.bytes).sum())
    }

    /// The row to give up next for the total budget: the oldest that is not its job's latest; else the latest
    /// row of the job written longest ago, other than `keep`'s.
    fn oldest(&self, keep: &str) -> Option<(String, u64)> {
        let older = self
            .rows
            .iter()
            .flat_map(|(job, rows)| {
                let latest = rows.keys().next_back().copied();
                rows.iter()
                    .filter(move |(s, _)| Some(**s) != latest)
                    .map(move |(s, i)| (i.at_ms, job, *s))
            })
            .min();
        if let Some((_, job, step)) = older {
            return Some((job.clone(), step));
        }
        self.rows
            .iter()
            .filter(|(job, _)| job.as_str() != keep)
            .min_by_key(|(job, _)| self.written.get(*job).copied().unwrap_or(0))
            .and_then(|(job, rows)| rows.keys().next_back().map(|s| (job.clone(), *s)))
    }
}

pub struct GalleryStore {
    store: Arc<dyn Store>,
    budget: SampleBudget,
    index: Mutex<Index>,
}

fn to_stored(job_id: &str, row: &SampleRow) -> StoredRow {
    StoredRow {
        job_id: job_id.to_string(),
        step: row.step,
        generation: row.generation,
        sample_id: row.sample_id.clone(),
        at_ms: row.at_ms,
        input_step: row.input_step,
        images: row
            .images
            .iter()
            .map(|(kind, p)| StoredImage {
                kind: kind.as_str().to_string(),
                width: p.width,
                height: p.height,
                png: p.png.clone(),
            })
            .collect(),
    }
}

fn from_stored(row: StoredRow) -> SampleRow {
    let images = row
        .images
        .into_iter()
        .filter_map(|i| match ImageKind::parse(&i.kind) {
            Some(kind) => Some((
                kind,
                Picture {
                    png: i.png,
                    width: i.width,
                    height: i.height,
                },
            )),
            None => {
                tracing::warn!(job = %row.job_id, step = row.step, kind = %i.kind, "a stored sample row has a picture of an unknown kind: left out");
                None
            }
        })
        .collect();
    SampleRow {
        step: row.step,
        generation: row.generation,
        sample_id: row.sample_id,
        at_ms: row.at_ms,
        images,
        input_step: row.input_step,
    }
}

impl GalleryStore {
    /// Index what `store` holds; rows of jobs `known` does not know are deleted, and the budget (which may have
    /// shrunk since they were written) applies at once, sparing the latest row of the job written last.
    pub fn open(
        store: Arc<dyn Store>,
        budget: SampleBudget,
        known: &dyn Fn(&str) -> bool,
    ) -> Result<GalleryStore, StoreError> {
        let mut index = Index::default();
        for info in store.sample_row_infos()? {
            index.insert(
                &info.job_id,
                info.step,
                RowInfo {
                    bytes: info.bytes,
                    at_ms: info.at_ms,
                },
            );
        }
        // Written in the order of each job's newest row.
        let mut newest: Vec<(i64, String)> = index
            .rows
            .iter()
            .map(|(j, r)| (r.values().map(|i| i.at_ms).max().unwrap_or(0), j.clone()))
            .collect();
        newest.sort();
        let last = newest.last().map(|(_, j)| j.clone()).unwrap_or_default();
        for (_, job) in newest {
            index.clock += 1;
            index.written.insert(job, index.clock);
        }
        let g = GalleryStore {
            store,
            budget,
            index: Mutex::new(index),
        };
        {
            let mut index = g.index.lock().expect("gallery store lock");
            g.sweep_unknown(&mut index, known)?;
            let jobs: Vec<String> = index.rows.keys().cloned().collect();
            for job in &jobs {
                g.fit_job(&mut index, job)?;
            }
            g.fit_total(&mut index, &last, known)?;
        }
        Ok(g)
    }

    /// Bytes stored now.
    pub fn stored_bytes(&self) -> u64 {
        self.index.lock().expect("gallery store lock").total
    }

    /// The steps stored for a job.
    pub fn stored_steps(&self, job_id: &str) -> Vec<u64> {
        self.index
            .lock()
            .expect("gallery store lock")
            .rows
            .get(job_id)
            .map(|r| r.keys().copied().collect())
            .unwrap_or_default()
    }

    /// Fill an absent gallery from the store (in step order, as the rows first came).
    fn restore_locked(
        &self,
        index: &Index,
        galleries: &Galleries,
        job_id: &str,
        steps_total: u64,
    ) -> Result<(), StoreError> {
        if galleries.get(job_id).is_some() || !index.rows.contains_key(job_id) {
            return Ok(());
        }
        for row in self.store.sample_rows(job_id)? {
            galleries.offer(job_id, steps_total, from_stored(row));
        }
        Ok(())
    }

    /// A job's gallery from memory, else restored from the store.
    pub fn gallery(
        &self,
        galleries: &Galleries,
        job_id: &str,
        steps_total: u64,
    ) -> Result<Option<Gallery>, StoreError> {
        if let Some(g) = galleries.get(job_id) {
            return Ok(Some(g));
        }
        let index = self.index.lock().expect("gallery store lock");
        self.restore_locked(&index, galleries, job_id, steps_total)?;
        Ok(galleries.get(job_id))
    }

    /// The gallery takes `row` (after its stored rows, if memory had none); the store follows it: the new
    /// row is written, the rows the gallery let go are deleted, and the budget applies.
    pub fn offer(
        &self,
        galleries: &Galleries,
        job_id: &str,
        steps_total: u64,
        row: SampleRow,
        known: &dyn Fn(&str) -> bool,
    ) -> Result<(), StoreError> {
        let mut index = self.index.lock().expect("gallery store lock");
        self.restore_locked(&index, galleries, job_id, steps_total)?;
        let (step, at_ms) = (row.step, row.at_ms);
        // Stored before it is shown. Rows ride on the next metric point's flush; the last step's row, after
        // which none may come, is flushed at once: a finished job's gallery is on disk when the page shows it.
        let bytes = self.store.put_sample_row(&to_stored(job_id, &row))?;
        if step + 1 >= steps_total {
            self.store.flush()?;
        }
        galleries.offer(job_id, steps_total, row);
        index.insert(job_id, step, RowInfo { bytes, at_ms });
        index.clock += 1;
        let now = index.clock;
        index.written.insert(job_id.to_string(), now);
        let kept: Vec<u64> = match galleries.get(job_id) {
            Some(g) => g.rows().iter().chain(g.latest()).map(|r| r.step).collect(),
            None => vec![step],
        };
        let gone: Vec<u64> = index
            .rows
            .get(job_id)
            .map(|r| r.keys().copied().filter(|s| !kept.contains(s)).collect())
            .unwrap_or_default();
        for s in gone {
            self.store.delete_sample_row(job_id, s)?;
            index.remove(job_id, s);
        }
        self.fit_job(&mut index, job_id)?;
        self.fit_total(&mut index, job_id, known)
    }

    /// Delete a job's rows (with the job).
    pub fn forget(&self, job_id: &str) -> Result<(), StoreError> {
        let mut index = self.index.lock().expect("gallery store lock");
        self.sweep_unknown(&mut index, &|j| j != job_id)
    }

    /// The job's oldest rows go until it fits its budget; its latest row stays.
    fn fit_job(&self, index: &mut Index, job_id: &str) -> Result<(), StoreError> {
        while index.job_bytes(job_id) > self.budget.per_job {
            let Some(rows) = index.rows.get(job_id) else {
                break;
            };
            if rows.len() < 2 {
                break;
            }
            let oldest = *rows.keys().next().expect("two rows");
            self.store.delete_sample_row(job_id, oldest)?;
            index.remove(job_id, oldest);
        }
        Ok(())
    }

    /// Delete the rows of jobs `known` does not know.
    fn sweep_unknown(
        &self,
        index: &mut Index,
        known: &dyn Fn(&str) -> bool,
    ) -> Result<(), StoreError> {
        let unknown: Vec<String> = index.rows.keys().filter(|j| !known(j)).cloned().collect();
        for job in unknown {
            self.store.delete_sample_rows(&job)?;
            if let Some(rows) = index.rows.remove(&job) {
                index.total -= rows.values().map(|i| i.bytes).sum::<u64>();
            }
            index.written.remove(&job);
        }
        Ok(())
    }

    /// Past the total budget: rows of unknown jobs go, then the oldest rows until everything fits, sparing the
    /// latest row of `keep`.
    fn fit_total(
        &self,
        index: &mut Index,
        keep: &str,
        known: &dyn Fn(&str) -> bool,
    ) -> Result<(), StoreError> {
        if index.total <= self.budget.total {
            return Ok(());
        }
        self.sweep_unknown(index, known)?;
        while index.total > self.budget.total {
            let Some((job, step)) = index.oldest(keep) else {
                break;
            };
            self.store.delete_sample_row(&job, step)?;
            index.remove(&job, step);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::sled_store::SledStore;
    use bytes::Bytes;

    /// A row of `step` with one picture of `bytes` bytes.
    fn row(step: u64, at_ms: i64, bytes: usize) -> SampleRow {
        SampleRow {
            step,
            generation: 1,
            sample_id: format!("s{step}"),
            at_ms,
            images: vec![(
                ImageKind::SupDepth,
                Picture {
                    png: Bytes::from(vec![step as u8; bytes]),
                    width: 6,
                    height: 4,
                },
            )],
            input_step: None,
        }
    }

    /// The stored size of `row(step, at_ms, bytes)` for job `job`: its header and its picture.
    fn record_size(job: &str, step: u64, at_ms: i64, bytes: usize) -> u64 {
        crate::store::sample_rows::encode(&to_stored(job, &row(step, at_ms, bytes))).len() as u64
    }

    fn open(dir: &std::path::Path, budget: SampleBudget) -> (Arc<dyn Store>, GalleryStore) {
        let store: Arc<dyn Store> = Arc::new(SledStore::open(dir).unwrap());
        let g = GalleryStore::open(store.clone(), budget, &|_| true).unwrap();
        (store, g)
    }

    #[test]
    fn the_store_follows_the_gallery_and_a_reopen_serves_the_same_rows() {
        let dir = tempfile::tempdir().unwrap();
        let all = |_: &str| true;
        {
            let (_, g) = open(dir.path(), SampleBudget::default());
            let mem = Galleries::default();
            // 100 steps, rows every 10 steps: the gallery keeps 0, 10, 20, … (12 fit) and its latest.
            for s in (0..100).step_by(10).chain([99]) {
                g.offer(&mem, "job-1", 100, row(s, s as i64, 50), &all)
                    .unwrap();
            }
            let kept: Vec<u64> = mem
                .get("job-1")
                .unwrap()
                .rows()
                .iter()
                .map(|r| r.step)
                .collect();
            assert_eq!(g.stored_steps("job-1"), kept);
        }
        let (_, g) = open(dir.path(), SampleBudget::default());
        let mem = Galleries::default();
        let back = g.gallery(&mem, "job-1", 100).unwrap().unwrap();
        assert_eq!(back.latest().unwrap().step, 99);
        assert_eq!(back.rows().len(), g.stored_steps("job-1").len());
        let r = back.row(50).unwrap();
        assert_eq!((r.sample_id.as_str(), r.images.len()), ("s50", 1));
        assert_eq!(r.images[0].1.png, Bytes::from(vec![50u8; 50]));
        assert!(g.gallery(&mem, "job-2", 10).unwrap().is_none());
    }

    #[test]
    fn a_row_not_kept_by_the_gallery_is_deleted_when_the_next_comes() {
        let dir = tempfile::tempdir().unwrap();
        let (_, g) = open(dir.path(), SampleBudget::default());
        let mem = Galleries::default();
        let all = |_: &str| true;
        // 100 planned steps, capacity 12: stride 9. Step 3 is the latest but not due; step 4 replaces it.
        g.offer(&mem, "j", 100, row(0, 0, 10), &all).unwrap();
        g.offer(&mem, "j", 100, row(3, 3, 10), &all).unwrap();
        assert_eq!(g.stored_steps("j"), vec![0, 3]);
        g.offer(&mem, "j", 100, row(4, 4, 10), &all).unwrap();
        assert_eq!(g.stored_steps("j"), vec![0, 4]);
        // A resumed run back at step 2 replaces the rows after it.
        g.offer(&mem, "j", 100, row(2, 5, 10), &all).unwrap();
        assert_eq!(g.stored_steps("j"), vec![0, 2]);
    }

    #[test]
    fn each_job_keeps_its_budget_oldest_first_but_never_its_latest_row() {
        let dir = tempfile::tempdir().unwrap();
        // Every row costs 100 bytes of picture plus its header: three fit a job's budget, not four.
        let size = record_size("j", 1, 1, 100);
        let budget = SampleBudget {
            per_job: 3 * size + size / 2,
            total: 1 << 30,
        };
        let (store, g) = open(dir.path(), budget);
        let mem = Galleries::default();
        let all = |_: &str| true;
        // 12 planned steps: the gallery keeps every step, so only the budget takes rows.
        for s in [1, 2, 3, 4, 5] {
            g.offer(&mem, "j", 12, row(s, s as i64, 100), &all).unwrap();
        }
        assert_eq!(g.stored_steps("j"), vec![3, 4, 5]);
        assert_eq!(store.sample_rows("j").unwrap().len(), 3);
        assert_eq!(g.stored_bytes(), 3 * size);
        // A row larger than the whole budget is still kept as the latest.
        g.offer(&mem, "j", 12, row(6, 6, 10_000), &all).unwrap();
        assert_eq!(g.stored_steps("j"), vec![6]);
    }

    #[test]
    fn the_total_budget_takes_the_oldest_rows_of_every_job_then_old_jobs_latest_rows() {
        let dir = tempfile::tempdir().unwrap();
        let size = record_size("a", 1, 1, 100);
        let budget = SampleBudget {
            per_job: 1 << 30,
            total: 4 * size,
        };
        let (_, g) = open(dir.path(), budget);
        let mem = Galleries::default();
        let all = |_: &str| true;
        // a: steps 1, 2 at times 1, 2; b: steps 1, 2 at times 3, 4; then b's step 3 at time 5.
        g.offer(&mem, "a", 12, row(1, 1, 100), &all).unwrap();
        g.offer(&mem, "a", 12, row(2, 2, 100), &all).unwrap();
        g.offer(&mem, "b", 12, row(1, 3, 100), &all).unwrap();
        g.offer(&mem, "b", 12, row(2, 4, 100), &all).unwrap();
        g.offer(&mem, "b", 12, row(3, 5, 100), &all).unwrap();
        // Five rows for a budget of four: a's step 1 (time 1) is the oldest that is not a latest row.
        assert_eq!(g.stored_steps("a"), vec![2]);
        assert_eq!(g.stored_steps("b"), vec![1, 2, 3]);
        // With a budget of one row, only the job just written keeps its latest row.
        drop(g);
        let (_, g) = open(
            dir.path(),
            SampleBudget {
                per_job: 1 << 30,
                total: size,
            },
        );
        assert_eq!(g.stored_steps("b"), vec![3]);
        assert!(g.stored_steps("a").is_empty(), "a was written longest ago");
    }

    #[test]
    fn rows_of_jobs_that_are_gone_are_deleted() {
        let dir = tempfile::tempdir().unwrap();
        let all = |_: &str| true;
        {
            let (_, g) = open(dir.path(), SampleBudget::default());
            let mem = Galleries::default();
            g.offer(&mem, "kept", 4, row(1, 1, 10), &all).unwrap();
            g.offer(&mem, "gone", 4, row(1, 2, 10), &all).unwrap();
            g.offer(&mem, "forgotten", 4, row(1, 3, 10), &all).unwrap();
            g.forget("forgotten").unwrap();
            assert!(g.stored_steps("forgotten").is_empty());
        }
        // A reopen sweeps the rows of jobs the coordinator no longer has (deleted while it was down)…
        let store: Arc<dyn Store> = Arc::new(SledStore::open(dir.path()).unwrap());
        assert!(store.sample_rows("forgotten").unwrap().is_empty());
        assert_eq!(store.sample_rows("gone").unwrap().len(), 1);
        let g =
            GalleryStore::open(store.clone(), SampleBudget::default(), &|j| j == "kept").unwrap();
        assert!(store.sample_rows("gone").unwrap().is_empty());
        assert_eq!(g.stored_steps("kept"), vec![1]);
        drop(g);
        // … and past the budget while running too; the latest row of the job written last outlives even a
        // zero budget.
        let g = GalleryStore::open(
            store.clone(),
            SampleBudget {
                per_job: 0,
                total: 0,
            },
            &|_| true,
        )
        .unwrap();
        assert_eq!(g.stored_steps("kept"), vec![1]);
        let mem = Galleries::default();
        g.offer(&mem, "other", 4, row(1, 9, 10), &|j| j != "kept")
            .unwrap();
        assert!(g.stored_steps("kept").is_empty());
        assert_eq!(g.stored_steps("other"), vec![1]);
    }
}
