//! Loading training batches ahead of the trainer: a prefetch thread loads the batches of the coming steps,
//! the samples of each batch in parallel (rayon), and keeps at most `depth` finished batches waiting.
//!
//! The batches are exactly those of loading on the training thread ([`load_batch`]), in step order: the
//! sampler's indices of each step ([`batch_indices`]) and the dataset's samples for them, in batch order. A
//! sample is a function of its index alone and augmentation is drawn later, by the trainer, from the seed and
//! the step, so neither depends on when or on which thread a batch was loaded.

use std::ops::Range;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, Receiver};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rayon::prelude::*;

use super::error::DataError;
use super::sample::{Dataset, Sample};
use super::sampler::batch_indices;

/// Batches the prefetcher keeps ready when nobody says otherwise (the worker's `--prefetch`).
pub const DEFAULT_PREFETCH_DEPTH: usize = 2;

/// Threads a batch's samples are loaded on (rayon's pool: `RAYON_NUM_THREADS`, or every core).
pub fn loader_threads() -> usize {
    rayon::current_num_threads()
}

/// The batch of training step `step`, loaded one sample after another on this thread.
pub fn load_batch(
    data: &dyn Dataset,
    seed: u64,
    step: u64,
    batch_size: usize,
) -> Result<Vec<Sample>, DataError> {
    batch_indices(seed, step, data.len(), batch_size)
        .into_iter()
        .map(|i| data.get(i))
        .collect()
}

/// The batch of training step `step`, its samples loaded in parallel on rayon's pool (the same samples, in
/// the same order, as [`load_batch`]; if samples fail, the error of one of them).
pub fn load_batch_parallel(
    data: &dyn Dataset,
    seed: u64,
    step: u64,
    batch_size: usize,
) -> Result<Vec<Sample>, DataError> {
    batch_indices(seed, step, data.len(), batch_size)
        .into_par_iter()
        .map(|i| data.get(i))
        .collect()
}

/// One prefetched batch and how long the consumer waited for it.
#[derive(Debug)]
pub struct Batch {
    pub step: u64,
    pub samples: Vec<Sample>,
    /// Time [`Prefetcher::next`] blocked before this batch was ready (zero when it was waiting already).
    pub waited: Duration,
}

type Loaded = (u64, Result<Vec<Sample>, DataError>);

/// The batches of a range of steps, loaded ahead on a thread of their own. Iterating yields them in step
/// order; after a failed batch (its error is yielded) the iteration ends. Dropping it stops the thread (after
/// the batch it is loading, if any).
pub struct Prefetcher {
    rx: Option<Receiver<Loaded>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    next: u64,
    end: u64,
}

impl Prefetcher {
    /// Starts loading the batches of `steps` (seeded like the sampler with `seed`); at most `depth` finished
    /// batches wait for the consumer (at least 1), and one more may be in loading.
    pub fn spawn(
        data: Arc<dyn Dataset>,
        seed: u64,
        batch_size: usize,
        steps: Range<u64>,
        depth: usize,
    ) -> std::io::Result<Prefetcher> {
        let (tx, rx) = sync_channel::<Loaded>(depth.max(1));
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let range = steps.clone();
        let thread = std::thread::Builder::new()
            .name("prefetch".into())
            .spawn(move || {
                for step in range {
                    if flag.load(Ordering::Relaxed) {
                        return;
                    }
                    let batch = load_batch_parallel(&*data, seed, step, batch_size);
                    let failed = batch.is_err();
                    // A closed channel: the consumer is gone.
                    if tx.send((step, batch)).is_err() || failed {
                        return;
                    }
                }
            })?;
        Ok(Prefetcher {
            rx: Some(rx),
            stop,
            thread: Some(thread),
            next: steps.start,
            end: steps.end,
        })
    }

    /// The step whose batch comes next.
    pub fn next_step(&self) -> u64 {
        self.next
    }
}

impl Iterator for Prefetcher {
    type Item = Result<Batch, DataError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.next >= self.end {
            return None;
        }
        let rx = self.rx.as_ref()?;
        let t = Instant::now();
        let received = rx.recv();
        let waited = t.elapsed();
        match received {
            Ok((step, Ok(samples))) => {
                debug_assert_eq!(step, self.next);
                self.next += 1;
                Some(Ok(Batch {
                    step,
                    samples,
                    waited,
                }))
            }
            Ok((_, Err(e))) => {
                self.rx = None;
                Some(Err(e))
            }
            Err(_) => {
                // The thread ended without a batch for this step: it panicked.
                self.rx = None;
                Some(Err(DataError::Config(format!(
                    "the prefetch thread stopped before the batch of step {}",
                    self.next
                ))))
            }
        }
    }
}

impl Drop for Prefetcher {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        // Closing the channel wakes a thread blocked on a full one.
        self.rx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
