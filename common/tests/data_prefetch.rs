//! The prefetching loader: its batches are the serially loaded ones, byte for byte and in step order (also
//! when a resumed run starts it at step t), augmentation draws included; it keeps at most `depth` batches
//! waiting; a failing sample ends it with that error; dropping it stops its thread.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use mdd_common::data::prefetch::{load_batch, Prefetcher};
use mdd_common::data::synthetic::writer::{split_dir, write_dataset};
use mdd_common::data::{
    augment, AugmentSpec, DataConfig, DataError, Dataset, Image, KittiDataset, Sample, Split,
    SyntheticConfig, SyntheticDataset,
};

const SEED: u64 = 11;
const BATCH: usize = 3;

/// A KITTI tree written by the synthetic generator at 320×96 and loaded at 200×64, so that every frame goes
/// through PNG decoding and the resize.
fn kitti() -> (tempfile::TempDir, Arc<dyn Dataset>) {
    let cfg = SyntheticConfig {
        drives: 4,
        frames_per_drive: 6,
        width: 320,
        height: 96,
        seed: 5,
        ..SyntheticConfig::default()
    };
    let dir = tempfile::tempdir().expect("temp dir");
    write_dataset(&cfg, dir.path(), &|_, _| {}).expect("write the synthetic tree");
    let list = split_dir(dir.path()).join(Split::Train.file_name());
    let data = KittiDataset::open(dir.path(), &list, DataConfig::new(200, 64)).expect("open");
    assert!(data.len() > BATCH, "{} samples", data.len());
    (dir, Arc::new(data))
}

fn image_bytes(img: &Image, out: &mut Vec<u8>) {
    out.extend_from_slice(&(img.c as u64).to_le_bytes());
    out.extend_from_slice(&(img.h as u64).to_le_bytes());
    out.extend_from_slice(&(img.w as u64).to_le_bytes());
    out.extend(img.data.iter().flat_map(|v| v.to_le_bytes()));
}

fn frames_bytes(frames: &BTreeMap<mdd_common::data::FrameId, Image>, out: &mut Vec<u8>) {
    for (f, img) in frames {
        out.extend_from_slice(format!("{f:?}").as_bytes());
        image_bytes(img, out);
    }
}

/// Every value of a sample as bytes (f32s by their bits), so that equal means byte for byte.
fn sample_bytes(s: &Sample) -> Vec<u8> {
    let mut out = s.id.as_bytes().to_vec();
    frames_bytes(&s.frames, &mut out);
    out.extend(s.k.iter().flatten().flat_map(|v| v.to_le_bytes()));
    out.extend_from_slice(&s.baseline.to_le_bytes());
    out.extend_from_slice(format!("{:?}", s.side).as_bytes());
    for d in [&s.sparse_depth, &s.gt_depth].into_iter().flatten() {
        out.extend_from_slice(&(d.w as u64).to_le_bytes());
        out.extend(d.data.iter().flat_map(|v| v.to_le_bytes()));
    }
    if let Some(m) = &s.instances {
        out.extend_from_slice(&(m.w as u64).to_le_bytes());
        out.extend(m.data.iter().flat_map(|v| v.to_le_bytes()));
    }
    out
}

/// A batch as the trainer sees it: each sample augmented with the draws of (seed, branch, step, index).
fn augmented_bytes(samples: Vec<Sample>, step: u64) -> Vec<Vec<u8>> {
    let spec = AugmentSpec::default();
    samples
        .into_iter()
        .enumerate()
        .map(|(i, s)| {
            let a = augment(s, &spec, SEED, 1, step, i);
            let mut out = sample_bytes(&a.sample);
            frames_bytes(&a.net_input, &mut out);
            out.extend_from_slice(format!("{} {:?} {:?}", a.flipped, a.jitter, a.noise).as_bytes());
            out
        })
        .collect()
}

fn serial(data: &dyn Dataset, step: u64) -> Vec<Vec<u8>> {
    let samples = load_batch(data, SEED, step, BATCH).expect("a serial batch");
    augmented_bytes(samples, step)
}

#[test]
fn prefetched_batches_are_the_serial_ones_byte_for_byte_also_after_a_resume() {
    let (_dir, data) = kitti();
    // Several epochs (steps per epoch = len / BATCH), so that the sampler's reshuffles are covered.
    let steps = 3 * (data.len() / BATCH) as u64 + 1;
    let expected: Vec<Vec<Vec<u8>>> = (0..steps).map(|t| serial(&*data, t)).collect();
    assert!(
        expected.windows(2).any(|w| w[0] != w[1]),
        "the batches differ"
    );
    for depth in [1, 2, 4] {
        let got: Vec<(u64, Vec<Vec<u8>>)> =
            Prefetcher::spawn(data.clone(), SEED, BATCH, 0..steps, depth)
                .expect("spawn")
                .map(|b| {
                    let b = b.expect("a prefetched batch");
                    assert_eq!(b.samples.len(), BATCH);
                    (b.step, augmented_bytes(b.samples, b.step))
                })
                .collect();
        assert_eq!(got.len() as u64, steps, "depth {depth}");
        for (t, (step, batch)) in got.into_iter().enumerate() {
            assert_eq!(step, t as u64);
            assert!(batch == expected[t], "depth {depth}: step {t} differs");
        }
    }
    // A run resumed from a checkpoint at step t starts the prefetcher at t: the same batches from there on.
    let t = steps / 2 + 1;
    let mut resumed = Prefetcher::spawn(data.clone(), SEED, BATCH, t..steps, 2).expect("spawn");
    assert_eq!(resumed.next_step(), t);
    for step in t..steps {
        let b = resumed.next().expect("a batch").expect("loaded");
        assert_eq!(b.step, step);
        assert!(
            augmented_bytes(b.samples, step) == expected[step as usize],
            "step {step}"
        );
    }
    assert!(resumed.next().is_none());
}

#[test]
fn the_parallel_load_of_a_synthetic_batch_is_the_serial_one() {
    let cfg = SyntheticConfig {
        drives: 3,
        frames_per_drive: 8,
        width: 96,
        height: 32,
        seed: 2,
        ..SyntheticConfig::default()
    };
    let data: Arc<dyn Dataset> = Arc::new(
        SyntheticDataset::new(cfg, Split::Train, DataConfig::new(96, 32)).expect("synthetic"),
    );
    let got: Vec<Vec<Sample>> = Prefetcher::spawn(data.clone(), SEED, 4, 0..5, 3)
        .expect("spawn")
        .map(|b| b.expect("batch").samples)
        .collect();
    for (t, samples) in got.iter().enumerate() {
        let want = load_batch(&*data, SEED, t as u64, 4).expect("serial");
        assert_eq!(
            samples.iter().map(sample_bytes).collect::<Vec<_>>(),
            want.iter().map(sample_bytes).collect::<Vec<_>>(),
            "step {t}"
        );
    }
}

/// A dataset of cheap samples that counts the loads and fails at one index.
struct Counting {
    inner: SyntheticDataset,
    loads: AtomicUsize,
    fail_at: Option<usize>,
}

impl Dataset for Counting {
    fn len(&self) -> usize {
        self.inner.len()
    }
    fn get(&self, index: usize) -> Result<Sample, DataError> {
        self.loads.fetch_add(1, Ordering::SeqCst);
        if Some(index) == self.fail_at {
            return Err(DataError::Config(format!("sample {index} is broken")));
        }
        self.inner.get(index)
    }
    fn name(&self) -> &str {
        "counting"
    }
}

fn counting(fail_at: Option<usize>) -> Arc<Counting> {
    let cfg = SyntheticConfig {
        drives: 3,
        frames_per_drive: 12,
        width: 64,
        height: 32,
        seed: 3,
        ..SyntheticConfig::default()
    };
    Arc::new(Counting {
        inner: SyntheticDataset::new(cfg, Split::Train, DataConfig::new(64, 32))
            .expect("synthetic"),
        loads: AtomicUsize::new(0),
        fail_at,
    })
}

fn wait_until(what: &str, mut done: impl FnMut() -> bool) {
    let t = Instant::now();
    while !done() {
        assert!(t.elapsed() < Duration::from_secs(30), "timed out: {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn at_most_depth_batches_wait_and_one_more_is_loading() {
    let data = counting(None);
    let depth = 2;
    let batch = 2;
    let mut p = Prefetcher::spawn(data.clone(), SEED, batch, 0..100, depth).expect("spawn");
    // depth batches in the channel and one loaded batch blocked on sending it.
    let bound = (depth + 1) * batch;
    wait_until("the prefetcher fills up", || {
        data.loads.load(Ordering::SeqCst) >= bound
    });
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(
        data.loads.load(Ordering::SeqCst),
        bound,
        "loaded past the bound"
    );
    // Taking one batch frees one place: one more batch is loaded, not more.
    let first = p.next().expect("a batch").expect("loaded");
    assert_eq!(first.step, 0);
    wait_until("the freed place is refilled", || {
        data.loads.load(Ordering::SeqCst) >= bound + batch
    });
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(data.loads.load(Ordering::SeqCst), bound + batch);
    // The next batch was ready: taking it does not wait for a load.
    let second = p.next().expect("a batch").expect("loaded");
    assert_eq!(second.step, 1);
    assert!(
        second.waited < Duration::from_millis(100),
        "{:?}",
        second.waited
    );
    // Dropping it while its thread is blocked on a full channel returns (the thread ends).
    let t = Instant::now();
    drop(p);
    assert!(t.elapsed() < Duration::from_secs(10));
    let after = data.loads.load(Ordering::SeqCst);
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(data.loads.load(Ordering::SeqCst), after, "loading went on");
}

#[test]
fn a_failing_sample_ends_the_batches_with_its_error() {
    let data = counting(None);
    // The step whose batch holds index 5 first.
    let failing = (0..100)
        .find(|&t| mdd_common::data::batch_indices(SEED, t, data.len(), 2).contains(&5))
        .expect("index 5 is drawn");
    let data = counting(Some(5));
    let mut p = Prefetcher::spawn(data, SEED, 2, 0..100, 2).expect("spawn");
    for step in 0..failing {
        assert_eq!(p.next().expect("a batch").expect("loaded").step, step);
    }
    let e = p.next().expect("the failed batch").expect_err("an error");
    assert!(e.to_string().contains("sample 5 is broken"), "{e}");
    assert!(p.next().is_none(), "no batch after a failed one");
}
