//! The deterministic batch sampler.

use std::collections::BTreeSet;

use mdd_common::data::batch_indices;
use mdd_common::data::sampler::{epoch_permutation, steps_per_epoch};

#[test]
fn same_seed_and_step_give_the_same_batch() {
    for step in [0u64, 1, 7, 100, 12345] {
        assert_eq!(batch_indices(3, step, 50, 4), batch_indices(3, step, 50, 4));
    }
    assert_ne!(batch_indices(3, 0, 50, 4), batch_indices(4, 0, 50, 4));
}

#[test]
fn an_epoch_visits_distinct_indices_with_drop_last() {
    let (len, b) = (23usize, 4usize);
    assert_eq!(steps_per_epoch(len, b), 5);
    for epoch in 0..3u64 {
        let mut seen = BTreeSet::new();
        for pos in 0..5 {
            let batch = batch_indices(9, epoch * 5 + pos, len, b);
            assert_eq!(batch.len(), b);
            for i in batch {
                assert!(i < len);
                assert!(seen.insert(i), "index {i} repeated within epoch {epoch}");
            }
        }
        // 5 × 4 = 20 of 23 indices: the last 3 of the permutation are dropped.
        assert_eq!(seen.len(), 20);
        let perm = epoch_permutation(9, epoch, len);
        let dropped: BTreeSet<usize> = perm[20..].iter().copied().collect();
        assert!(dropped.is_disjoint(&seen));
    }
    // Different epochs are different permutations.
    assert_ne!(epoch_permutation(9, 0, len), epoch_permutation(9, 1, len));
}

#[test]
fn permutation_is_a_permutation() {
    let mut p = epoch_permutation(1, 2, 100);
    p.sort();
    assert_eq!(p, (0..100).collect::<Vec<_>>());
}

#[test]
fn small_and_empty_datasets() {
    let b = batch_indices(1, 3, 3, 8);
    assert_eq!(b.len(), 8);
    assert!(b.iter().all(|&i| i < 3));
    assert!(batch_indices(1, 0, 0, 4).is_empty());
    assert!(batch_indices(1, 0, 10, 0).is_empty());
}
