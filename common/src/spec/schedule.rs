//! `[schedule]`: the optimiser (Adam and its step decay), the job's length and batch size, how often a
//! branch reports, checkpoints, evaluates and waits for its peer, which checkpoints the coordinator keeps,
//! and how often a job may be restarted.

use serde::{Deserialize, Serialize};

use super::SpecError;
use crate::metrics::DEPTH_METRIC_NAMES;

/// Most entries of `lr_decay_steps` (a job's status carries its spec).
pub const MAX_LR_DECAY_STEPS: usize = 64;

/// The validation metrics `keep_best` may name: the depth metrics and the uncertainty's AUSE / AURG.
pub fn keep_best_metrics() -> impl Iterator<Item = &'static str> {
    DEPTH_METRIC_NAMES.into_iter().chain(["ause", "aurg"])
}

/// Optimiser and schedule.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ScheduleSpec {
    pub steps: u64,
    pub batch_size: usize,
    /// Adam learning rate (paper: 1e-4).
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Step decay: lr ← lr·gamma at each of these steps (Monodepth2: ×0.1 at 70 % of training).
    pub lr_decay_steps: Vec<u64>,
    pub lr_decay_gamma: f64,
    /// Report scalars every N steps.
    pub metrics_every: u64,
    /// Upload a checkpoint every K steps (and at the end).
    pub checkpoint_every: u64,
    /// Evaluate on the validation list every E steps (0 = only at the end).
    pub eval_every: u64,
    /// Refuse a step with non-finite loss; fail the job after this many such steps.
    pub max_bad_steps: u32,
    /// Seconds a branch waits for its peer's predictions before the step fails.
    pub exchange_timeout_s: f64,
    /// Checkpoint pairs the coordinator keeps: the newest N (older ones are deleted as new pairs complete).
    pub keep_checkpoints: u32,
    /// Also keep the pair with the best value of this validation metric (`abs_rel`, …, `a3`, `ause`,
    /// `aurg`) among the evaluated ones; empty = none.
    pub keep_best: String,
    /// Restarts (resumes after a lost worker or a coordinator restart) before the job fails instead.
    pub max_restarts: u32,
}

impl Default for ScheduleSpec {
    fn default() -> Self {
        ScheduleSpec {
            steps: 1000,
            batch_size: 16,
            lr: 1e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            lr_decay_steps: Vec::new(),
            lr_decay_gamma: 0.1,
            metrics_every: 10,
            checkpoint_every: 100,
            eval_every: 200,
            max_bad_steps: 5,
            exchange_timeout_s: 120.0,
            keep_checkpoints: 3,
            keep_best: "abs_rel".into(),
            max_restarts: 10,
        }
    }
}

impl ScheduleSpec {
    /// Bounded lengths and batch, Adam's constants in range, an increasing decay and positive intervals.
    pub fn validate(&self) -> Result<(), SpecError> {
        if self.steps == 0 || self.steps > 100_000_000 {
            return Err(SpecError::new(
                "schedule.steps",
                "must be between 1 and 1e8",
            ));
        }
        if self.batch_size == 0 || self.batch_size > 256 {
            return Err(SpecError::new(
                "schedule.batch_size",
                "must be between 1 and 256",
            ));
        }
        if !(self.lr.is_finite() && self.lr > 0.0 && self.lr < 1.0) {
            return Err(SpecError::new(
                "schedule.lr",
                format!("{}: must be in (0, 1)", self.lr),
            ));
        }
        for (field, v) in [
            ("schedule.beta1", self.beta1),
            ("schedule.beta2", self.beta2),
        ] {
            if !(0.0..1.0).contains(&v) {
                return Err(SpecError::new(field, format!("{v}: must be in [0, 1)")));
            }
        }
        if !(self.eps.is_finite() && self.eps > 0.0) {
            return Err(SpecError::new("schedule.eps", "must be positive"));
        }
        if !(self.lr_decay_gamma.is_finite()
            && self.lr_decay_gamma > 0.0
            && self.lr_decay_gamma <= 1.0)
        {
            return Err(SpecError::new(
                "schedule.lr_decay_gamma",
                "must be in (0, 1]",
            ));
        }
        if self.lr_decay_steps.len() > MAX_LR_DECAY_STEPS {
            return Err(SpecError::new(
                "schedule.lr_decay_steps",
                format!("at most {MAX_LR_DECAY_STEPS} steps"),
            ));
        }
        if self.lr_decay_steps.windows(2).any(|w| w[0] >= w[1]) {
            return Err(SpecError::new(
                "schedule.lr_decay_steps",
                "must be strictly increasing",
            ));
        }
        if self.metrics_every == 0 {
            return Err(SpecError::new(
                "schedule.metrics_every",
                "must be at least 1",
            ));
        }
        if self.checkpoint_every == 0 {
            return Err(SpecError::new(
                "schedule.checkpoint_every",
                "must be at least 1",
            ));
        }
        if !(self.exchange_timeout_s.is_finite()
            && self.exchange_timeout_s > 0.0
            && self.exchange_timeout_s <= 3600.0)
        {
            return Err(SpecError::new(
                "schedule.exchange_timeout_s",
                "must be in (0, 3600]",
            ));
        }
        if self.keep_checkpoints == 0 || self.keep_checkpoints > 1000 {
            return Err(SpecError::new(
                "schedule.keep_checkpoints",
                "must be between 1 and 1000",
            ));
        }
        if !self.keep_best.is_empty() && !keep_best_metrics().any(|m| m == self.keep_best) {
            let names: Vec<&str> = keep_best_metrics().collect();
            return Err(SpecError::new(
                "schedule.keep_best",
                format!(
                    "'{}' is not a validation metric: expected one of {} or \"\"",
                    self.keep_best.chars().take(32).collect::<String>(),
                    names.join(", ")
                ),
            ));
        }
        if self.max_restarts > 1000 {
            return Err(SpecError::new(
                "schedule.max_restarts",
                "must be at most 1000",
            ));
        }
        Ok(())
    }
}
