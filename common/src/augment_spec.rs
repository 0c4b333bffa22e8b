//! Per-branch augmentation settings as they appear in the job spec (applied by `data::augment`).

use serde::{Deserialize, Serialize};

/// Augmentation of one branch's network input. Losses always use the un-augmented images.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct AugmentSpec {
    /// Horizontal flip of all frames, depth and masks (stereo sign flipped).
    pub flip: bool,
    pub p_flip: f32,
    /// Monodepth2's colour jitter, one draw per sample for all its frames.
    pub color_jitter: bool,
    pub p_jitter: f32,
    /// Jitter ranges: factors in [1 − x, 1 + x] for brightness, contrast, saturation; hue shift in [−h, h].
    pub brightness: f32,
    pub contrast: f32,
    pub saturation: f32,
    pub hue: f32,
    /// The paper's photometric noise injected everywhere except on object instances.
    pub instance_noise: bool,
    /// Standard deviation of the per-pixel Gaussian part of that noise.
    pub noise_std: f32,
}

impl Default for AugmentSpec {
    fn default() -> Self {
        AugmentSpec {
            flip: true,
            p_flip: 0.5,
            color_jitter: true,
            p_jitter: 0.5,
            brightness: 0.2,
            contrast: 0.2,
            saturation: 0.2,
            hue: 0.1,
            instance_noise: false,
            noise_std: 0.05,
        }
    }
}

impl AugmentSpec {
    /// Ranges and probabilities must make sense; the message names the offending key.
    pub fn validate(&self) -> Result<(), String> {
        for (k, v) in [("p_flip", self.p_flip), ("p_jitter", self.p_jitter)] {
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
