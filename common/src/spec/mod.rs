//! The job spec: every hyperparameter of a training job, as TOML, with the paper's values as defaults.
//!
//! A spec is parsed strictly (unknown keys, wrong types and unknown variants are refused naming the dotted
//! path of the key) and validated before anything is stored: [`JobSpec::validate`] names the offending field
//! in a [`SpecError`]. Each section lives in its own file with its defaults and its checks.

mod branch;
mod dataset;
mod eval;
mod loss;
mod model;
mod paths;
mod schedule;

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

pub use branch::{AugmentSpec, BranchSpec};
pub use dataset::{DataSource, DatasetSpec, SparseKind};
pub use eval::{EvalProtocol, EvalSpec};
pub use loss::{DistillError, DistillVariant, LossSpec, UnsupMode};
pub use model::{EncoderSpec, ModelSpec};
pub use paths::{data_roots, DataRootError};
pub use schedule::{keep_best_metrics, ScheduleSpec, MAX_LR_DECAY_STEPS};

/// Largest spec text accepted, in bytes.
pub const MAX_SPEC_BYTES: usize = 64 * 1024;

/// Longest field path a [`SpecError`] carries (a path may hold a key the user made up).
const MAX_FIELD_CHARS: usize = 128;

/// Which network a worker trains.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[serde(rename_all = "lowercase")]
pub enum Branch {
    Sup,
    Unsup,
}

impl Branch {
    pub fn as_str(self) -> &'static str {
        match self {
            Branch::Sup => "sup",
            Branch::Unsup => "unsup",
        }
    }
    /// Index used to seed per-branch random draws.
    pub fn index(self) -> u8 {
        match self {
            Branch::Sup => 0,
            Branch::Unsup => 1,
        }
    }
    pub fn other(self) -> Branch {
        match self {
            Branch::Sup => Branch::Unsup,
            Branch::Unsup => Branch::Sup,
        }
    }
}

impl std::str::FromStr for Branch {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "sup" => Ok(Branch::Sup),
            "unsup" => Ok(Branch::Unsup),
            other => Err(format!(
                "unknown branch '{other}': expected 'sup' or 'unsup'"
            )),
        }
    }
}

impl std::fmt::Display for Branch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What a job trains.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum JobKind {
    /// The paper's method: a sup and an unsup network distilling each other.
    Mutual,
    /// The supervised branch alone (no distillation).
    SupOnly,
    /// The unsupervised branch alone: Monodepth2 with uncertainty.
    UnsupOnly,
    /// One network trained with L = L_S + λ·L_U + λ_smooth·L_smooth (Kuznietsov et al.'s naive combination).
    Combined,
}

impl JobKind {
    /// The branches this job needs workers for.
    pub fn branches(self) -> &'static [Branch] {
        match self {
            JobKind::Mutual => &[Branch::Sup, Branch::Unsup],
            JobKind::SupOnly => &[Branch::Sup],
            JobKind::UnsupOnly | JobKind::Combined => &[Branch::Unsup],
        }
    }
    pub fn as_str(self) -> &'static str {
        match self {
            JobKind::Mutual => "mutual",
            JobKind::SupOnly => "sup_only",
            JobKind::UnsupOnly => "unsup_only",
            JobKind::Combined => "combined",
        }
    }
}

/// A whole job.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct JobSpec {
    pub name: String,
    pub kind: JobKind,
    /// Seeds initial weights, batch order and augmentation draws.
    pub seed: u64,
    pub dataset: DatasetSpec,
    pub model: ModelSpec,
    pub schedule: ScheduleSpec,
    /// How the validation and test lists are scored.
    pub eval: EvalSpec,
    pub loss: LossSpec,
    /// The supervised branch: the only one with the instance-aware noise on by default.
    pub sup: BranchSpec,
    pub unsup: BranchSpec,
    /// `[encoder] pretrained = "PATH"`: another spelling of `model.pretrained`. Parsing moves it there, so a
    /// stored spec has one place for it.
    #[serde(skip_serializing_if = "EncoderSpec::is_unset")]
    pub encoder: EncoderSpec,
}

impl Default for JobSpec {
    fn default() -> Self {
        JobSpec {
            name: "job".into(),
            kind: JobKind::Mutual,
            seed: 0,
            dataset: DatasetSpec::default(),
            model: ModelSpec::default(),
            schedule: ScheduleSpec::default(),
            eval: EvalSpec::default(),
            loss: LossSpec::default(),
            // The paper's instance-aware photometric noise goes to the supervised branch: its loss never looks
            // at the image, so noise on the background costs it nothing but context, which is what the
            // augmentation removes.
            sup: BranchSpec {
                augment: AugmentSpec {
                    instance_noise: true,
                    ..AugmentSpec::default()
                },
            },
            unsup: BranchSpec::default(),
            encoder: EncoderSpec::default(),
        }
    }
}

/// A spec that cannot be used, with the dotted name of the field at fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("job spec: {field}: {message}")]
pub struct SpecError {
    pub field: String,
    pub message: String,
}

impl SpecError {
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        SpecError {
            field: field.into(),
            message: message.into(),
        }
    }
}

impl JobSpec {
    /// Parse TOML text strictly: unknown keys, wrong types, unknown variants and oversize text are refused,
    /// naming the dotted path of the key at fault (`<spec>` for text that is not TOML at all).
    pub fn from_toml(text: &str) -> Result<JobSpec, SpecError> {
        if text.len() > MAX_SPEC_BYTES {
            return Err(SpecError::new(
                "<spec>",
                format!(
                    "is {} bytes; at most {MAX_SPEC_BYTES} are accepted",
                    text.len()
                ),
            ));
        }
        let mut spec: JobSpec = serde_path_to_error::deserialize(toml::Deserializer::new(text))
            .map_err(|e| parse_error(text, e))?;
        spec.encoder.fold_into(&mut spec.model)?;
        // A `[sup]` or `[sup.augment]` table fills its missing keys from the plain augmentation defaults; the
        // supervised branch's own default differs in one key, so keep it unless the text sets it.
        if !sets_key(text, &["sup", "augment", "instance_noise"]) {
            spec.sup.augment.instance_noise = JobSpec::default().sup.augment.instance_noise;
        }
        // A KITTI job trains its sup branch on the annotated depth maps, as the paper does, unless the text
        // asks for single scans; synthetic jobs keep `velodyne`, what their recorded results used.
        if spec.dataset.source == DataSource::Kitti && !sets_key(text, &["dataset", "sparse"]) {
            spec.dataset.sparse = SparseKind::Annotated;
        }
        Ok(spec)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("a JobSpec always serialises")
    }

    /// Check every value; `data_roots` confines dataset and weight paths by their real paths (empty = no
    /// confinement, existence still checked; see [`data_roots`]).
    pub fn validate(&self, data_roots: &[PathBuf]) -> Result<(), SpecError> {
        if self.name.is_empty() || self.name.len() > 128 {
            return Err(SpecError::new("name", "must be 1 to 128 characters"));
        }
        if !self
            .name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_.+ ".contains(c))
        {
            return Err(SpecError::new(
                "name",
                "may contain only letters, digits, space and - _ . +",
            ));
        }
        self.dataset.validate(data_roots)?;
        self.model.validate(data_roots)?;
        self.schedule.validate()?;
        self.eval.validate(self.dataset.source)?;
        self.loss.validate()?;
        self.sup.validate(Branch::Sup)?;
        self.unsup.validate(Branch::Unsup)?;
        Ok(())
    }

    /// Only the paths: the dataset's and the weights', confined to `data_roots` by their real paths (none =
    /// no confinement) and present. A worker checks a job against its own roots with this before it reads
    /// anything.
    pub fn check_paths(&self, data_roots: &[PathBuf]) -> Result<(), SpecError> {
        self.dataset.check_paths(data_roots)?;
        self.model.check_paths(data_roots)
    }

    /// Learning rate at `step` under the step decay.
    pub fn lr_at(&self, step: u64) -> f64 {
        let s = &self.schedule;
        let n = s.lr_decay_steps.iter().filter(|&&d| step >= d).count() as i32;
        s.lr * s.lr_decay_gamma.powi(n)
    }

    pub fn branch(&self, b: Branch) -> &BranchSpec {
        match b {
            Branch::Sup => &self.sup,
            Branch::Unsup => &self.unsup,
        }
    }
}

/// A parse error as a [`SpecError`]: the field is the path serde was at when it failed, the message serde's
/// own (never the offending text) with the line it points at.
fn parse_error(text: &str, e: serde_path_to_error::Error<toml::de::Error>) -> SpecError {
    let path = e.path();
    let field = if path.iter().next().is_none() {
        "<spec>".to_string()
    } else {
        path.to_string().chars().take(MAX_FIELD_CHARS).collect()
    };
    let inner = e.inner();
    let line = inner
        .span()
        .map(|s| {
            let before = &text.as_bytes()[..s.start.min(text.len())];
            format!(
                " (line {})",
                before.iter().filter(|&&b| b == b'\n').count() + 1
            )
        })
        .unwrap_or_default();
    SpecError::new(field, format!("{}{line}", inner.message()))
}

#[cfg(test)]
mod tests;

/// Whether the spec text (already parsed once as a `JobSpec`, so valid TOML) writes
/// `sup.augment.instance_noise` itself.
/// Whether the spec text sets the key at `path` (tables, then the key).
fn sets_key(text: &str, path: &[&str]) -> bool {
    let Ok(table) = text.parse::<toml::Table>() else {
        return false;
    };
    let mut at = table.get(path[0]);
    for key in &path[1..] {
        at = at.and_then(|v| v.get(key));
    }
    at.is_some()
}
