//! Per-branch augmentation: horizontal flip, colour jitter and the paper's instance-aware
//! photometric noise.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::color_jitter::JitterParams;
use super::image::{Image, Mask};
use super::sample::{FrameId, Sample};
use super::seed::{rng_for, tags};

/// Writes an `f32` field as the shortest decimal that reads back to the same `f32` (`0.2`, not the
/// `0.20000000298023224` of its exact `f64` value), so specs and `coordinator defaults` read as typed.
fn shortest_f32<S: serde::Serializer>(v: &f32, s: S) -> Result<S::Ok, S::Error> {
    let shortest: f64 = v.to_string().parse().unwrap_or(f64::from(*v));
    s.serialize_f64(shortest)
}

/// Which augmentations a branch uses. Defaults are Monodepth2's (flip and jitter with p = 0.5,
/// brightness/contrast/saturation 0.2, hue 0.1); the instance-aware noise is off by default,
/// with p = 1 and a pixel-noise σ of 0.02 (our choice: the paper gives no value).
///
/// All draws of one sample come from one ChaCha8 stream seeded by (job seed, branch, step,
/// index in batch), in a fixed order, whatever is enabled: flip coin, jitter coin, jitter
/// draw, noise coin, noise jitter draw, pixel-noise seed. So a resumed run repeats them, and
/// turning one option off does not change the others' draws.
///
/// - **Flip** (p = `p_flip`): the whole sample, un-augmented frames included, with its sparse
///   and GT depth and mask ([`Sample::flip_horizontal`], which also mirrors cx). The trainer
///   flips the stereo sign from [`Augmented::flipped`].
/// - **Colour jitter** (p = `p_jitter`): one [`JitterParams`] draw (brightness, contrast,
///   saturation in `1 ± 0.2`, hue `± 0.1`, random order) applied to every frame of the sample,
///   as Monodepth2 does.
/// - **Instance-aware noise** (p = `p_noise`), applied after flip and jitter to the current
///   frame (the depth network's input; the other frames feed only the pose network and keep
///   the plain jitter). With `x` that frame, `J'` an independent jitter draw with the same
///   ranges, `n ~ N(0, noise_std²)` per pixel and channel, and `m` = 1 on instance pixels
///   (mask > 0) else 0:
///   `out = m·x + (1 − m)·clamp(J'(x) + n, 0, 1)`.
///   Instance pixels are therefore left exactly as they were. Without a mask the noise covers
///   the whole image, and a warning says so once per process.
///
/// Augmented images only feed the networks ([`Augmented::net_input`]); losses use the
/// un-augmented (possibly flipped) frames in [`Augmented::sample`].
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct AugmentSpec {
    /// Horizontal flip of the whole sample.
    pub flip: bool,
    /// One colour jitter draw for every frame of the sample.
    pub color_jitter: bool,
    /// The paper's instance-aware photometric noise on the current frame.
    pub instance_noise: bool,
    /// Probability of a flip.
    #[serde(serialize_with = "shortest_f32")]
    pub p_flip: f32,
    /// Probability of the colour jitter.
    #[serde(serialize_with = "shortest_f32")]
    pub p_jitter: f32,
    /// Jitter ranges: brightness, contrast and saturation factors in `1 ± x`, hue shift in `± hue`.
    #[serde(serialize_with = "shortest_f32")]
    pub brightness: f32,
    #[serde(serialize_with = "shortest_f32")]
    pub contrast: f32,
    #[serde(serialize_with = "shortest_f32")]
    pub saturation: f32,
    #[serde(serialize_with = "shortest_f32")]
    pub hue: f32,
    /// σ of the noise's per-pixel Gaussian.
    #[serde(serialize_with = "shortest_f32")]
    pub noise_std: f32,
    /// Probability of the instance-aware noise.
    #[serde(serialize_with = "shortest_f32")]
    pub p_noise: f32,
}

impl Default for AugmentSpec {
    fn default() -> Self {
        AugmentSpec {
            flip: true,
            color_jitter: true,
            instance_noise: false,
            p_flip: 0.5,
            p_jitter: 0.5,
            brightness: 0.2,
            contrast: 0.2,
            saturation: 0.2,
            hue: 0.1,
            noise_std: 0.02,
            p_noise: 1.0,
        }
    }
}

impl AugmentSpec {
    /// No augmentation at all (evaluation).
    pub fn none() -> Self {
        Self {
            flip: false,
            color_jitter: false,
            instance_noise: false,
            ..Self::default()
        }
    }
}

/// A sample after augmentation.
#[derive(Clone, Debug)]
pub struct Augmented {
    /// The un-augmented sample, flipped if `flipped` (losses use these frames).
    pub sample: Sample,
    /// What the networks see: the frames after flip, jitter and noise.
    pub net_input: BTreeMap<FrameId, Image>,
    pub flipped: bool,
    /// The jitter applied to every frame, if any.
    pub jitter: Option<JitterParams>,
    /// The noise's own jitter draw, if the instance-aware noise was applied.
    pub noise: Option<JitterParams>,
}

static WARNED_NO_MASK: AtomicBool = AtomicBool::new(false);

/// Augments one sample of a batch (see the module docs for the exact draws).
pub fn augment(
    sample: Sample,
    spec: &AugmentSpec,
    seed: u64,
    branch: u8,
    step: u64,
    index_in_batch: usize,
) -> Augmented {
    let mut rng = rng_for(&[
        tags::AUGMENT,
        seed,
        u64::from(branch),
        step,
        index_in_batch as u64,
    ]);
    let u_flip: f32 = rng.gen();
    let u_jitter: f32 = rng.gen();
    let jitter_draw = JitterParams::draw(
        &mut rng,
        spec.brightness,
        spec.contrast,
        spec.saturation,
        spec.hue,
    );
    let u_noise: f32 = rng.gen();
    let noise_draw = JitterParams::draw(
        &mut rng,
        spec.brightness,
        spec.contrast,
        spec.saturation,
        spec.hue,
    );
    let pixel_seed: u64 = rng.gen();

    let mut sample = sample;
    let flipped = spec.flip && u_flip < spec.p_flip;
    if flipped {
        sample.flip_horizontal();
    }
    let jitter = (spec.color_jitter && u_jitter < spec.p_jitter).then_some(jitter_draw);
    let mut net_input: BTreeMap<FrameId, Image> = sample
        .frames
        .iter()
        .map(|(&f, img)| (f, jitter.map_or_else(|| img.clone(), |j| j.apply(img))))
        .collect();
    let noise = (spec.instance_noise && u_noise < spec.p_noise).then_some(noise_draw);
    if let Some(draw) = noise {
        if sample.instances.is_none() && !WARNED_NO_MASK.swap(true, Ordering::Relaxed) {
            tracing::warn!(
                "no instance masks for {} (and possibly others): the instance-aware noise covers the whole image",
                sample.id
            );
        }
        if let Some(cur) = net_input.get_mut(&FrameId::Cur) {
            *cur = instance_noise(
                cur,
                sample.instances.as_ref(),
                &draw,
                spec.noise_std,
                pixel_seed,
            );
        }
    }
    Augmented {
        sample,
        net_input,
        flipped,
        jitter,
        noise,
    }
}

/// `m·x + (1 − m)·clamp(J(x) + n, 0, 1)` with `m` = 1 on mask pixels (> 0), `n ~ N(0, σ²)`
/// drawn from `pixel_seed`; no mask means noise everywhere.
pub fn instance_noise(
    x: &Image,
    mask: Option<&Mask>,
    draw: &JitterParams,
    noise_std: f32,
    pixel_seed: u64,
) -> Image {
    let mut noisy = draw.apply(x);
    let mut rng = ChaCha8Rng::seed_from_u64(pixel_seed);
    let plane = x.h * x.w;
    for (i, v) in noisy.data.iter_mut().enumerate() {
        let n: f32 = StandardNormal.sample(&mut rng);
        let keep = mask.is_some_and(|m| m.data.get(i % plane).is_some_and(|&id| id > 0));
        *v = if keep {
            x.data[i]
        } else {
            (*v + noise_std * n).clamp(0.0, 1.0)
        };
    }
    noisy
}

impl AugmentSpec {
    /// Ranges and probabilities must make sense; the message names the offending key.
    pub fn validate(&self) -> Result<(), String> {
        for (k, v) in [
            ("p_flip", self.p_flip),
            ("p_jitter", self.p_jitter),
            ("p_noise", self.p_noise),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(format!("{k} = {v}: must be a probability in [0, 1]"));
            }
        }
        for (k, v) in [
            ("brightness", self.brightness),
            ("contrast", self.contrast),
            ("saturation", self.saturation),
        ] {
            if !(0.0..1.0).contains(&v) {
                return Err(format!("{k} = {v}: must be in [0, 1)"));
            }
        }
        if !(0.0..=0.5).contains(&self.hue) {
            return Err(format!("hue = {}: must be in [0, 0.5]", self.hue));
        }
        if !(self.noise_std.is_finite() && (0.0..=1.0).contains(&self.noise_std)) {
            return Err(format!("noise_std = {}: must be in [0, 1]", self.noise_std));
        }
        Ok(())
    }
}
