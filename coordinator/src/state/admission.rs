//! What a job needs to run, checked at submission: its messages must fit the gRPC message limit and one step
//! of each branch must fit the memory a worker is stated to have, so a job that can never run is refused.

use mdd_api::pb::MAX_MESSAGE_BYTES;
use mdd_common::spec::{Branch, DataSource, JobSpec, SpecError};

/// Default of `coordinator serve --worker-memory-gib`.
pub const DEFAULT_WORKER_MEMORY_GIB: u64 = 32;

/// Bytes a message needs beyond its maps: fields and framing, and each sample's id.
const MESSAGE_FIXED_BYTES: u64 = 4096;
const MESSAGE_BYTES_PER_SAMPLE: u64 = 1024;

/// The fixed part of a step at channel multiplier 1, per branch (the unsup branch adds the pose network).
const FIXED_BYTES_SUP: u64 = 360 << 20;
const FIXED_BYTES_UNSUP: u64 = 600 << 20;
/// Activation bytes per pixel of a sample: `a + b · width multiplier`.
const ACTIVATION_SUP: (u64, u64) = (1100, 1450);
const ACTIVATION_UNSUP: (u64, u64) = (2100, 2750);
/// What a rendered synthetic frame keeps per pixel at most: both cameras' RGB, instance masks, projected
/// LiDAR and ground-truth depth.
const SYNTHETIC_BYTES_PER_PIXEL: u64 = 32;

/// The coordinator-wide limits a submission is checked against.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    /// Jobs the coordinator holds at most (any state); `--max-jobs`.
    pub max_jobs: usize,
    /// Memory one worker has for a step; `--worker-memory-gib`.
    pub worker_memory_bytes: u64,
}

/// Default of `coordinator serve --max-jobs`.
pub const DEFAULT_MAX_JOBS: usize = 1000;

impl Default for Limits {
    fn default() -> Limits {
        Limits {
            max_jobs: DEFAULT_MAX_JOBS,
            worker_memory_bytes: DEFAULT_WORKER_MEMORY_GIB << 30,
        }
    }
}

/// Estimated peak memory of one training step of `branch`, in bytes, split into its parts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StepMemory {
    pub fixed: u64,
    pub activations: u64,
    pub data: u64,
}

impl StepMemory {
    pub fn total(&self) -> u64 {
        self.fixed
            .saturating_add(self.activations)
            .saturating_add(self.data)
    }
}

/// Pixels of one sample, from the spec (validated, so each side is at most 4096).
fn pixels(spec: &JobSpec) -> u64 {
    (spec.dataset.width as u64).saturating_mul(spec.dataset.height as u64)
}

/// The larger channel multiplier, in thousandths (at least 1/4: small networks still keep full-resolution
/// loss maps).
fn width_milli(spec: &JobSpec) -> u64 {
    let w = spec
        .model
        .encoder_width
        .max(spec.model.decoder_width)
        .max(0.25);
    (w * 1000.0).ceil() as u64
}

/// The step memory estimate of one branch of a job (saturating: sizes come from a client).
///
/// Linear in the pixels of a batch: a fixed part (weights, gradients, Adam's moments, the runtime) that grows
/// with the square of the widest channel multiplier, the activations the backward pass keeps per pixel of a
/// sample (linear in that multiplier; the unsup branch's photometric loss over its source views keeps about
/// twice the sup branch's), and, for synthetic data, the frames a worker renders and keeps in memory. The
/// constants are generous estimates worked out from the networks' sizes, not measured peaks: where they
/// refuse a job that does fit, raise `--worker-memory-gib`.
pub fn step_memory(spec: &JobSpec, branch: Branch) -> StepMemory {
    let (fixed, (a, b)) = match branch {
        Branch::Sup => (FIXED_BYTES_SUP, ACTIVATION_SUP),
        Branch::Unsup => (FIXED_BYTES_UNSUP, ACTIVATION_UNSUP),
    };
    let wm = width_milli(spec);
    let fixed = fixed.saturating_mul(wm).saturating_mul(wm) / 1_000_000;
    let per_pixel = a.saturating_add(b.saturating_mul(wm) / 1000);
    let activations = per_pixel
        .saturating_mul(pixels(spec))
        .saturating_mul(spec.schedule.batch_size as u64);
    let data = match spec.dataset.source {
        DataSource::Synthetic => SYNTHETIC_BYTES_PER_PIXEL
            .saturating_mul(pixels(spec))
            .saturating_mul(spec.dataset.drives as u64)
            .saturating_mul(spec.dataset.frames_per_drive as u64),
        DataSource::Kitti => 0,
    };
    StepMemory {
        fixed,
        activations,
        data,
    }
}

/// Bytes of a prediction message of `batch` samples (depth and log σ, f16, and the signal mask's bit per
/// pixel), with its overhead; None when it does not fit a u64.
pub fn prediction_message_bytes(spec: &JobSpec, batch: u64) -> Option<u64> {
    let n = batch.checked_mul(pixels(spec))?;
    let maps = n.checked_mul(2 * 2)?.checked_add(n.div_ceil(8))?;
    maps.checked_add(MESSAGE_FIXED_BYTES)?
        .checked_add(batch.checked_mul(MESSAGE_BYTES_PER_SAMPLE)?)
}

fn gib(bytes: u64) -> String {
    format!("{:.1} GiB", bytes as f64 / f64::from(1u32 << 30))
}

/// Refuse a validated spec that cannot run: its exchange (mutual jobs) or its metrics report with the
/// preview does not fit the gRPC message limit, or a branch's step does not fit the worker memory budget.
pub fn admit(spec: &JobSpec, limits: &Limits) -> Result<(), SpecError> {
    let limit = MAX_MESSAGE_BYTES as u64;
    let (w, h, b) = (
        spec.dataset.width,
        spec.dataset.height,
        spec.schedule.batch_size,
    );
    if spec.kind.branches().len() == 2 {
        let bytes = prediction_message_bytes(spec, b as u64).unwrap_or(u64::MAX);
        if bytes > limit {
            return Err(SpecError::new(
                "schedule.batch_size",
                format!(
                    "a mutual job's exchange message of schedule.batch_size {b} × dataset.height {h} × dataset.width {w} × 2 maps × 2 bytes (f16) is {bytes} bytes with its overhead, over the gRPC message limit of {limit}: lower the batch size or the resolution"
                ),
            ));
        }
    }
    // The thumbnail (at most half size, RGB) travels with the preview of one sample.
    let thumbnail = (w as u64 / 2) * (h as u64 / 2) * 3;
    let report = prediction_message_bytes(spec, 1)
        .and_then(|p| p.checked_add(thumbnail))
        .unwrap_or(u64::MAX);
    if report > limit {
        return Err(SpecError::new(
            "dataset.width",
            format!(
                "the metrics report's preview of one dataset.height {h} × dataset.width {w} sample is {report} bytes, over the gRPC message limit of {limit}: lower the resolution"
            ),
        ));
    }
    for &branch in spec.kind.branches() {
        let m = step_memory(spec, branch);
        if m.total() > limits.worker_memory_bytes {
            let field = if m.data > m.activations {
                "dataset.frames_per_drive"
            } else {
                "schedule.batch_size"
            };
            return Err(SpecError::new(
                field,
                format!(
                    "a {branch} step needs about {} (model {}, activations of schedule.batch_size {b} × dataset.height {h} × dataset.width {w}: {}, in-memory data of dataset.drives × dataset.frames_per_drive frames: {}), over the {} a worker has (coordinator serve --worker-memory-gib): lower the batch size, the resolution or the synthetic data",
                    gib(m.total()),
                    gib(m.fixed),
                    gib(m.activations),
                    gib(m.data),
                    gib(limits.worker_memory_bytes)
                ),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(text: &str) -> JobSpec {
        let s = JobSpec::from_toml(text).unwrap();
        s.validate(&[]).unwrap();
        s
    }

    #[test]
    fn the_defaults_and_the_examples_are_admitted() {
        let limits = Limits::default();
        admit(&JobSpec::default(), &limits).unwrap();
        for text in [
            include_str!("../../../examples/default.toml"),
            include_str!("../../../examples/sup_only.toml"),
            include_str!("../../../examples/unsup_only.toml"),
            include_str!("../../../examples/combined.toml"),
        ] {
            admit(&spec(text), &limits).unwrap();
        }
        // The KITTI example's paths do not exist here: parsed, not validated.
        let kitti =
            JobSpec::from_toml(include_str!("../../../examples/kitti_mutual.toml")).unwrap();
        admit(&kitti, &limits).unwrap();
    }

    #[test]
    fn an_exchange_over_the_message_limit_is_refused_naming_the_fields() {
        // The probe's job: 16 × 1024 × 1024 × 2 maps × 2 bytes = 67,108,864 bytes of maps alone, and the
        // signal mask's bit per pixel, 16 × 1024 × 1024 / 8 bytes.
        let s = spec("[dataset]\nwidth = 1024\nheight = 1024\n[schedule]\nbatch_size = 16\n");
        assert_eq!(
            prediction_message_bytes(&s, 16),
            Some(67_108_864 + 2_097_152 + 4096 + 16 * 1024)
        );
        let e = admit(&s, &Limits::default()).unwrap_err();
        assert_eq!(e.field, "schedule.batch_size");
        assert!(
            e.message.contains("exchange") && e.message.contains("67108864"),
            "{e}"
        );
        // The same shape without an exchange still sends one sample's preview: that fits.
        let single = spec("kind = \"sup_only\"\n[dataset]\nwidth = 1024\nheight = 1024\n[schedule]\nbatch_size = 1\n");
        admit(&single, &Limits::default()).unwrap();
        // 4096 × 4096: one sample's preview alone is 64 MiB of maps.
        let big = spec("kind = \"sup_only\"\n[dataset]\nwidth = 4096\nheight = 4096\n[schedule]\nbatch_size = 1\n");
        let e = admit(&big, &Limits::default()).unwrap_err();
        assert_eq!(e.field, "dataset.width");
    }

    #[test]
    fn a_step_over_the_memory_budget_is_refused_naming_the_fields() {
        // The probe's 4096² × 256: refused (its exchange first).
        let s = spec("[dataset]\nwidth = 4096\nheight = 4096\n[schedule]\nbatch_size = 256\n");
        assert!(admit(&s, &Limits::default()).is_err());
        // Alone, its activations: 256 × 4096² px × (2100 + 2750) bytes for the unsup branch.
        let m = step_memory(&s, Branch::Unsup);
        assert_eq!(m.activations, 256 * 4096 * 4096 * 4850);
        assert_eq!(m.fixed, 600 << 20);
        // Synthetic frames: 4 drives × 60 frames × 4096² px × 32 bytes.
        assert_eq!(m.data, 4 * 60 * 4096 * 4096 * 32);
        // A single-branch job at 640 × 192 with a batch of 256: 256 × 122,880 px × 2550 bytes ≈ 74.7 GiB.
        let wide = spec("kind = \"sup_only\"\n[schedule]\nbatch_size = 256\n");
        let e = admit(&wide, &Limits::default()).unwrap_err();
        assert_eq!(e.field, "schedule.batch_size");
        assert!(
            e.message.contains("sup step") && e.message.contains("--worker-memory-gib"),
            "{e}"
        );
        // A larger budget admits it.
        let roomy = Limits {
            worker_memory_bytes: 128 << 30,
            ..Limits::default()
        };
        admit(&wide, &roomy).unwrap();
        // Many synthetic frames: the data is what is too large, and that field is named.
        let frames = spec("kind = \"sup_only\"\n[dataset]\ndrives = 1000\nframes_per_drive = 1000\n[schedule]\nbatch_size = 1\n");
        let e = admit(&frames, &Limits::default()).unwrap_err();
        assert_eq!(e.field, "dataset.frames_per_drive");
    }

    #[test]
    fn the_estimate_by_hand() {
        // 640 × 192 batch 16 at width 1, the KITTI example's unsup branch: 600 MiB + 16 × 122,880 × 4850.
        let s = JobSpec::from_toml(include_str!("../../../examples/kitti_mutual.toml")).unwrap();
        let m = step_memory(&s, Branch::Unsup);
        assert_eq!(
            (m.fixed, m.activations, m.data),
            (600 << 20, 16 * 122_880 * 4850, 0)
        );
        // Width 0.5: a quarter of the fixed part, 2100 + 1375 bytes per pixel.
        let half = spec(
            "[model]\nencoder_width = 0.5\ndecoder_width = 0.25\n[schedule]\nbatch_size = 2\n",
        );
        let m = step_memory(&half, Branch::Sup);
        assert_eq!(m.fixed, (360u64 << 20) / 4);
        assert_eq!(m.activations, 2 * 122_880 * (1100 + 725));
    }
}
