//! `[loss]`: the weights and switches of every loss term (supervised likelihood, photometric likelihood,
//! smoothness, unprojected point filtering, mutual distillation and the naive combined loss), with the paper's
//! values as defaults.

use serde::{Deserialize, Serialize};

use super::SpecError;
pub use crate::losses::DistillVariant;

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
            combined_lambda: 1.0,
            unsup_mode: UnsupMode::MS,
            automask: true,
        }
    }
}

impl LossSpec {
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
        Ok(())
    }
}
