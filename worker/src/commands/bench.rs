//! `worker bench`: release-build timings of one branch (inference, sup step, unsup step, the copy of its
//! exchanged maps to the host) and of the bilinear sampler, printed in the same format as `bench/pytorch_bench.py`.

use std::time::Instant;

use anyhow::{Context, Result};
use candle_core::{Tensor, Var};
use mdd_common::data::{Dataset, Sample};
use mdd_common::job::open_job_data;
use mdd_common::ops::sample_bilinear;
use mdd_common::spec::{Branch, JobSpec};
use mdd_common::train::{map_to_host, BranchTrainer};

mod check;
mod loader;

#[derive(clap::Args, Debug)]
pub struct BenchArgs {
    /// Timed repetitions per measurement (after one warm-up); the median is printed.
    #[arg(long, default_value_t = 3)]
    pub iters: usize,
    /// Which configurations: `all`, `full` (640x192 b4), `full-b1`, `small` (192x64 b4), `default` (the
    /// embedded default job's 128x64 b2), `sampler`; or, with `--data`, `loader` (samples per second of the
    /// KITTI loader, serial and prefetched) and `loader-step` (training steps fed by the prefetcher: the time
    /// each waits for its batch).
    #[arg(long, default_value = "all")]
    pub only: String,
    /// `cpu`, or `cuda` / `cuda:N` in a build with `--features cuda`.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Which branches' steps: `both`, `sup` (with the inference timing) or `unsup`.
    #[arg(long, default_value = "both")]
    pub branch: String,
    /// Batch size instead of the configurations' own (e.g. `--only full --batch 16`, the paper's batch).
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..=64))]
    pub batch: Option<u16>,
    /// `--only loader` / `loader-step`: a KITTI tree (e.g. written by `worker synth`) whose training list is
    /// loaded at 640x192.
    #[arg(long)]
    pub data: Option<std::path::PathBuf>,
    /// `--only loader` / `loader-step`: training steps loaded (their batches, `--batch`, default 12).
    #[arg(long, default_value_t = 6)]
    pub loader_steps: u64,
    /// Compare every custom op and two training steps of each branch on `--device` with the CPU (relative
    /// tolerances in the table), instead of timing.
    #[arg(long)]
    pub check: bool,
    /// `--only loader` / `loader-step`: batches the prefetcher keeps ready.
    #[arg(long, default_value_t = mdd_common::data::prefetch::DEFAULT_PREFETCH_DEPTH)]
    pub prefetch: usize,
}

#[derive(Clone, Copy)]
struct Config {
    name: &'static str,
    width: usize,
    height: usize,
    batch: usize,
    encoder_width: f64,
    decoder_width: f64,
}

const CONFIGS: [Config; 4] = [
    Config {
        name: "full",
        width: 640,
        height: 192,
        batch: 4,
        encoder_width: 1.0,
        decoder_width: 1.0,
    },
    Config {
        name: "full-b1",
        width: 640,
        height: 192,
        batch: 1,
        encoder_width: 1.0,
        decoder_width: 1.0,
    },
    Config {
        name: "small",
        width: 192,
        height: 64,
        batch: 4,
        encoder_width: 0.5,
        decoder_width: 0.5,
    },
    // examples/default.toml, the embedded default of `coordinator demo`.
    Config {
        name: "default",
        width: 128,
        height: 64,
        batch: 2,
        encoder_width: 0.25,
        decoder_width: 0.5,
    },
];

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn time<F: FnMut() -> Result<()>>(iters: usize, mut f: F) -> Result<f64> {
    f()?;
    let mut t = Vec::with_capacity(iters);
    for _ in 0..iters.max(1) {
        let s = Instant::now();
        f()?;
        t.push(s.elapsed().as_secs_f64() * 1e3);
    }
    Ok(median(t))
}

fn spec_for(c: &Config) -> Result<JobSpec> {
    let text = format!(
        "kind = \"mutual\"\n[dataset]\nwidth = {}\nheight = {}\ndrives = 1\nframes_per_drive = {}\n[model]\nencoder_width = {}\ndecoder_width = {}\n[schedule]\nbatch_size = {}\nmetrics_every = 1000000\n",
        c.width,
        c.height,
        (c.batch + 4).max(8),
        c.encoder_width,
        c.decoder_width,
        c.batch
    );
    Ok(JobSpec::from_toml(&text)?)
}

fn samples(data: &dyn Dataset, n: usize) -> Result<Vec<Sample>> {
    (0..n)
        .map(|i| data.get(i % data.len()).context("bench sample"))
        .collect()
}

pub fn run(args: &BenchArgs) -> Result<()> {
    if !["both", "sup", "unsup"].contains(&args.branch.as_str()) {
        anyhow::bail!("--branch must be both, sup or unsup, not {:?}", args.branch);
    }
    let dev = crate::device::open_device(&args.device)?;
    if args.check {
        return check::run(&dev, &args.device);
    }
    if args.only == "loader" || args.only == "loader-step" {
        return loader::run(args, &dev);
    }
    let place = if dev.is_cpu() {
        format!("{} threads", candle_core::utils::get_num_threads())
    } else {
        args.device.clone()
    };
    println!("# mdd bench (candle, {place})");
    println!("{:<34} {:>10}", "measurement", "median ms");
    for c in CONFIGS
        .iter()
        .filter(|c| args.only == "all" || args.only == c.name)
    {
        let c = &Config {
            batch: args.batch.map_or(c.batch, usize::from),
            ..*c
        };
        let spec = spec_for(c)?;
        let label = format!(
            "{}x{} b{} e{} d{}",
            c.width, c.height, c.batch, c.encoder_width, c.decoder_width
        );
        for branch in [Branch::Sup, Branch::Unsup]
            .into_iter()
            .filter(|b| args.branch == "both" || args.branch == b.to_string())
        {
            let data = open_job_data(&spec, branch).context("synthetic bench data")?;
            let mut trainer = BranchTrainer::new(&spec, branch, &dev)?;
            if branch == Branch::Sup {
                let img = data.train.get(0)?.frames[&mdd_common::data::FrameId::Cur].clone();
                let x = Tensor::from_vec(img.data.clone(), (1, 3, img.h, img.w), &dev)?;
                let xb = x.repeat((c.batch, 1, 1, 1))?;
                let ms = time(args.iters, || {
                    trainer.net().forward_t(&xb, false)?;
                    dev.synchronize()?;
                    Ok(())
                })?;
                println!("{:<34} {:>10.1}", format!("{label} inference"), ms);
            }
            let batch = samples(data.train.as_ref(), c.batch)?;
            let mut step = 0u64;
            let ms = time(args.iters, || {
                trainer.step(step, batch.clone(), None)?;
                step += 1;
                dev.synchronize()?;
                Ok(())
            })?;
            println!("{:<34} {:>10.1}", format!("{label} {branch} step"), ms);
        }
        // What a step spends getting its two exchanged maps (depth and log σ, full resolution) to the host in
        // the wire's f16: on a GPU rounded on the device, then copied (part of each step above).
        let depth = Tensor::rand(1f32, 80f32, (c.batch, 1, c.height, c.width), &dev)?;
        let log_sigma = Tensor::rand(-3f32, 1f32, (c.batch, 1, c.height, c.width), &dev)?;
        let ms = time(args.iters * 4, || {
            map_to_host(&depth)?;
            map_to_host(&log_sigma)?;
            Ok(())
        })?;
        println!("{:<34} {:>10.3}", format!("{label} exchange copy"), ms);
    }
    if args.only == "all" || args.only == "sampler" {
        let (b, ch, h, w) = (12, 3, 192, 640);
        let img = Tensor::rand(0f32, 1f32, (b, ch, h, w), &dev)?;
        let u = Tensor::rand(-2f32, (w + 1) as f32, (b, h, w, 1), &dev)?;
        let v = Tensor::rand(-2f32, (h + 1) as f32, (b, h, w, 1), &dev)?;
        let pix = Tensor::cat(&[&u, &v], 3)?;
        let fwd = time(args.iters, || {
            sample_bilinear(&img, &pix)?;
            dev.synchronize()?;
            Ok(())
        })?;
        let iv = Var::from_tensor(&img)?;
        let pv = Var::from_tensor(&pix)?;
        let bwd = time(args.iters, || {
            let out = sample_bilinear(iv.as_tensor(), pv.as_tensor())?;
            out.sum_all()?.backward()?;
            dev.synchronize()?;
            Ok(())
        })?;
        println!("{:<34} {:>10.1}", "sampler 12x3x192x640 fwd", fwd);
        println!("{:<34} {:>10.1}", "sampler 12x3x192x640 fwd+bwd", bwd);
    }
    Ok(())
}
