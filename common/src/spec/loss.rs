//! `[loss]`: the weights and switches of every loss term (supervised likelihood, photometric likelihood,
//! smoothness, unprojected point filtering, mutual distillation and the naive combined loss), with the paper's
//! values as defaults.

use serde::{Deserialize, Serialize};

use super::SpecError;
pub use crate::losses::{DistillError, DistillVariant};

/// Which views the unsupervised photometric loss uses (Monodepth2's M, S and MS).
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
pub enum UnsupMode {
    /// Monocular video: frames −1 and +1, with a pose network.
    M,
    /// Stereo pairs: the other camera, with the rig's known transform.
    S,
    /// Both.
    MS,
}

/// Loss weights and switches (the paper's values as defaults).
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct LossSpec {
    /// Weight of the log σ term of the supervised likelihood.
    pub mu_s: f64,
    /// Weight of the log σ term of the unsupervised likelihood.
    pub mu_u: f64,
    /// Weight of L_S,d in the sup total.
    pub lambda_s: f64,
    /// Weight of L_U,d in the unsup total.
    pub lambda_u: f64,
    /// Weight of the edge-aware smoothness (divided by 2^scale).
    pub lambda_smooth: f64,
    /// SSIM weight α of the photometric error.
    pub alpha: f64,
    /// The unprojected point filtering term (the ablation's "M").
    pub unprojected_filtering: bool,
    /// Its constant M, metres (not given by the paper; chosen on the synthetic validation list).
    pub filter_m: f64,
    /// Mutual distillation (the ablation's "D"); only used by mutual jobs.
    pub distill: bool,
    pub distill_variant: DistillVariant,
    /// Threshold τ on σ of the UT and UWT variants.
    pub tau: f64,
    /// The distillation error: `metres` (|D_s − D_t|, the paper's), or scale-free `relative`
    /// (|D_s − D_t|/D_t) or `inverse` (|1/D_s − 1/D_t|).
    pub distill_error: DistillError,
    /// No distillation weight where the teacher had no depth signal of its own (the sup teacher: no LiDAR
    /// label at or above the pixel in its column; the unsup teacher: auto-masked, its identity error was the
    /// minimum).
    pub distill_signal_mask: bool,
    /// Ours, beyond the paper: distil only where the teacher is more certain than the student, each σ taken
    /// relative to its own image's median (the branches' σ have different units).
    pub distill_relative_confidence: bool,
    /// Steps without distillation at the start (the networks train alone first).
    pub distill_warmup: u64,
    /// Steps over which λ_S and λ_U then grow linearly from 0 to their values (0 = at once).
    pub distill_ramp: u64,
    /// λ of the naive combined loss L_S + λ·L_U + λ_smooth·L_smooth.
    pub combined_lambda: f64,
    /// Unsupervised views.
    pub unsup_mode: UnsupMode,
    /// Auto-masking of static pixels (Monodepth2).
    pub automask: bool,
}

impl Default for LossSpec {
    fn default() -> Self {
        LossSpec {
            mu_s: 3.0,
            mu_u: 0.03,
            lambda_s: 1.0,
            lambda_u: 0.05,
            lambda_smooth: 1e-3,
            alpha: 0.85,
            unprojected_filtering: true,
            // Chosen on the synthetic benchmark's validation drive (benchmarks/filter_m.toml, README
            // "Sweeps"): M ∈ {1, 3, 10, 30} m with the full method, 2 seeds; 30 had the best mean validation
            // abs_rel of both branches.
            filter_m: 30.0,
            distill: true,
            distill_variant: DistillVariant::Uw,
            tau: 0.1,
            distill_error: DistillError::Metres,
            distill_signal_mask: false,
            distill_relative_confidence: false,
            distill_warmup: 0,
            distill_ramp: 0,
            combined_lambda: 1.0,
            unsup_mode: UnsupMode::MS,
            automask: true,
        }
    }
}

impl LossSpec {
    /// The share of λ_S and λ_U that applies at `step`: 0 before `distill_warmup`, then rising linearly to 1
    /// over `distill_ramp` steps (the first ramp step has 1/ramp), 1 afterwards.
    pub fn distill_factor(&self, step: u64) -> f64 {
        if step < self.distill_warmup {
            0.0
        } else if self.distill_ramp == 0 {
            1.0
        } else {
            ((step - self.distill_warmup + 1) as f64 / self.distill_ramp as f64).min(1.0)
        }
    }

    /// Every weight finite and non-negative, the σ weights positive, α in [0, 1].
    pub fn validate(&self) -> Result<(), SpecError> {
        for (field, v) in [
            ("loss.mu_s", self.mu_s),
            ("loss.mu_u", self.mu_u),
            ("loss.lambda_s", self.lambda_s),
            ("loss.lambda_u", self.lambda_u),
            ("loss.lambda_smooth", self.lambda_smooth),
            ("loss.filter_m", self.filter_m),
            ("loss.tau", self.tau),
            ("loss.combined_lambda", self.combined_lambda),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(SpecError::new(
                    field,
                    format!("{v}: must be a finite number >= 0"),
                ));
            }
        }
        if self.mu_s == 0.0 || self.mu_u == 0.0 {
            return Err(SpecError::new(
                if self.mu_s == 0.0 {
                    "loss.mu_s"
                } else {
                    "loss.mu_u"
                },
                "must be > 0 (σ would diverge)",
            ));
        }
        if !(0.0..=1.0).contains(&self.alpha) {
            return Err(SpecError::new("loss.alpha", "must be in [0, 1]"));
        }
        for (field, v) in [
            ("loss.distill_warmup", self.distill_warmup),
            ("loss.distill_ramp", self.distill_ramp),
        ] {
            if v > 10_000_000 {
                return Err(SpecError::new(
                    field,
                    format!("{v}: must be at most 10000000 steps"),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_distillation_factor_by_hand() {
        let mut l = LossSpec::default();
        // Off by default: the paper's λ from step 0.
        assert_eq!(l.distill_factor(0), 1.0);
        // Warm-up of 100 steps, ramp of 4: steps 0..99 → 0, 100 → 1/4, 101 → 2/4, 102 → 3/4, 103 on → 1.
        l.distill_warmup = 100;
        l.distill_ramp = 4;
        let f: Vec<f64> = [0, 99, 100, 101, 102, 103, 5000]
            .into_iter()
            .map(|s| l.distill_factor(s))
            .collect();
        assert_eq!(f, vec![0.0, 0.0, 0.25, 0.5, 0.75, 1.0, 1.0]);
        // A ramp without warm-up starts at step 0 with 1/ramp.
        l.distill_warmup = 0;
        l.distill_ramp = 2;
        assert_eq!((l.distill_factor(0), l.distill_factor(1)), (0.5, 1.0));
        // A warm-up alone switches on at once.
        l.distill_warmup = 3;
        l.distill_ramp = 0;
        assert_eq!((l.distill_factor(2), l.distill_factor(3)), (0.0, 1.0));
    }
}
