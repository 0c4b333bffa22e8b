//! The deterministic batch sampler both branches share.

use rand::Rng;

use super::seed::{rng_for, tags};

/// A seeded permutation of `0..len` (Fisher–Yates).
///
/// Epochs are independent random permutations of `0..dataset_len`, seeded by (job seed,
/// epoch). With `drop_last` semantics an epoch has `floor(len / batch_size)` steps and a batch
/// never spans two epochs; the `len % batch_size` indices at the end of each permutation are
/// not used in that epoch. Step `t` is batch `t mod steps_per_epoch` of epoch
/// `t div steps_per_epoch`. So both branches, and a resumed run, get the same indices for the
/// same step without talking to each other.
///
/// If the dataset is smaller than one batch, every epoch is one step whose batch repeats the
/// epoch's permutation cyclically (so the batch is still full); an empty dataset or a zero batch
/// size gives an empty batch.
pub fn epoch_permutation(seed: u64, epoch: u64, len: usize) -> Vec<usize> {
    let mut rng = rng_for(&[tags::SAMPLER, seed, epoch]);
    let mut perm: Vec<usize> = (0..len).collect();
    for i in (1..len).rev() {
        let j = rng.gen_range(0..=i);
        perm.swap(i, j);
    }
    perm
}

/// Steps in one epoch under `drop_last` (at least 1 for a non-empty dataset).
pub fn steps_per_epoch(dataset_len: usize, batch_size: usize) -> u64 {
    if dataset_len == 0 || batch_size == 0 {
        return 0;
    }
    (dataset_len / batch_size).max(1) as u64
}

/// The sample indices of training step `step` (see the module docs).
pub fn batch_indices(seed: u64, step: u64, dataset_len: usize, batch_size: usize) -> Vec<usize> {
    let per_epoch = steps_per_epoch(dataset_len, batch_size);
    if per_epoch == 0 {
        return Vec::new();
    }
    let epoch = step / per_epoch;
    let pos = (step % per_epoch) as usize;
    let perm = epoch_permutation(seed, epoch, dataset_len);
    (0..batch_size)
        .map(|i| perm[(pos * batch_size + i) % dataset_len])
        .collect()
}
