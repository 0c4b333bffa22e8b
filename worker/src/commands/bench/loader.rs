//! `worker bench --only loader | loader-step --data DIR`: the KITTI loader on a KITTI tree at 640x192, loading
//! the batches of the same training steps serially and through the prefetcher (samples per second of each, and
//! a check that both gave the same batches), or training steps of full-size networks fed by the prefetcher
//! (how long each step waited for its batch, beside its own time).

use std::collections::hash_map::DefaultHasher;
use std::hash::{Hash, Hasher};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use candle_core::Device;
use mdd_common::data::prefetch::{load_batch, loader_threads, Prefetcher};
use mdd_common::data::synthetic::writer::split_dir;
use mdd_common::data::{Dataset, KittiDataset, Sample, Split};
use mdd_common::job::train_data_config;
use mdd_common::spec::{Branch, JobSpec};
use mdd_common::train::BranchTrainer;

use super::BenchArgs;

const WIDTH: usize = 640;
const HEIGHT: usize = 192;
const SEED: u64 = 0;

/// The paper's network at 640x192, batch `batch`.
fn spec(batch: usize) -> Result<JobSpec> {
    let text = format!(
        "kind = \"mutual\"\n[dataset]\nwidth = {WIDTH}\nheight = {HEIGHT}\n[schedule]\nbatch_size = {batch}\nmetrics_every = 1000000\n"
    );
    Ok(JobSpec::from_toml(&text)?)
}

/// A digest of a batch's values (f32s by their bits), to compare the two loads without keeping both.
fn digest(samples: &[Sample]) -> u64 {
    let mut h = DefaultHasher::new();
    for s in samples {
        s.id.hash(&mut h);
        for img in s.frames.values() {
            img.data.iter().for_each(|v| v.to_bits().hash(&mut h));
        }
        if let Some(d) = &s.sparse_depth {
            d.data.iter().for_each(|v| v.to_bits().hash(&mut h));
        }
    }
    h.finish()
}

pub fn run(args: &BenchArgs, dev: &Device) -> Result<()> {
    let root = args
        .data
        .as_deref()
        .context("--only loader needs --data DIR, a KITTI tree (e.g. `worker synth --width 1242 --height 375 --out DIR`)")?;
    anyhow::ensure!(args.loader_steps > 0, "--loader-steps must be at least 1");
    let batch = args.batch.map_or(12, usize::from);
    let spec = spec(batch)?;
    let list = split_dir(root).join(Split::Train.file_name());
    let branches: Vec<Branch> = [Branch::Sup, Branch::Unsup]
        .into_iter()
        .filter(|b| args.branch == "both" || args.branch == b.to_string())
        .collect();
    let threads = loader_threads();
    println!(
        "# mdd bench loader ({}, {WIDTH}x{HEIGHT} b{batch}, {} steps, prefetch {}, {threads} loader threads)",
        root.display(),
        args.loader_steps,
        args.prefetch
    );
    for branch in branches {
        let data: Arc<dyn Dataset> = Arc::new(
            KittiDataset::open(root, &list, train_data_config(&spec, branch))
                .with_context(|| format!("opening the training list of {}", root.display()))?,
        );
        let steps = 0..args.loader_steps;
        let samples = args.loader_steps as f64 * batch as f64;
        if args.only == "loader" {
            // One untimed pass, so that both timed ones read from the page cache.
            for step in steps.clone() {
                load_batch(&*data, SEED, step, batch)?;
            }
            let t = Instant::now();
            let mut serial = Vec::new();
            for step in steps.clone() {
                serial.push(digest(&load_batch(&*data, SEED, step, batch)?));
            }
            let serial_s = t.elapsed().as_secs_f64();
            let t = Instant::now();
            let mut prefetched = Vec::new();
            for b in Prefetcher::spawn(data.clone(), SEED, batch, steps, args.prefetch.max(1))? {
                prefetched.push(digest(&b?.samples));
            }
            let prefetched_s = t.elapsed().as_secs_f64();
            anyhow::ensure!(
                serial == prefetched,
                "the prefetched batches differ from the serial ones"
            );
            println!(
                "{:<34} {:>10.1} samples/s",
                format!("{branch} loader serial"),
                samples / serial_s
            );
            println!(
                "{:<34} {:>10.1} samples/s  (same batches)",
                format!("{branch} loader prefetched"),
                samples / prefetched_s
            );
        } else {
            let mut trainer = BranchTrainer::new(&spec, branch, dev)?;
            let (mut wait_ms, mut step_ms) = (0.0, 0.0);
            for b in Prefetcher::spawn(data.clone(), SEED, batch, steps, args.prefetch.max(1))? {
                let b = b?;
                let t = Instant::now();
                trainer.step(b.step, b.samples, None)?;
                dev.synchronize()?;
                let ms = t.elapsed().as_secs_f64() * 1e3;
                let waited = b.waited.as_secs_f64() * 1e3;
                println!(
                    "{:<34} {:>10.1} ms step {:>10.1} ms data wait",
                    format!("{branch} step {}", b.step),
                    ms,
                    waited
                );
                // The first step waits for the first batch whatever the prefetcher does.
                if b.step > 0 {
                    wait_ms += waited;
                    step_ms += ms;
                }
            }
            if args.loader_steps > 1 {
                println!(
                    "{:<34} {:>10.1} %  (steps 1.., data wait / (wait + step))",
                    format!("{branch} data-wait share"),
                    100.0 * wait_ms / (wait_ms + step_ms)
                );
            }
        }
    }
    Ok(())
}
