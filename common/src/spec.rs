//! The job spec: every hyperparameter of a training job, as TOML, with the paper's values as defaults.
//!
//! A spec is parsed strictly (unknown keys are refused with their name) and validated before anything is
//! stored: [`JobSpec::validate`] names the offending field in a [`SpecError`].

use serde::{Deserialize, Serialize};
use std::path::{Component, Path, PathBuf};

pub use crate::data::AugmentSpec;

/// Largest spec text accepted, in bytes.
pub const MAX_SPEC_BYTES: usize = 64 * 1024;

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

pub use crate::losses::DistillVariant;

/// Where the training data comes from.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DatasetSpec {
    /// `synthetic` (generated in memory) or `kitti` (a KITTI raw tree on disk).
    #[serde(default = "default_source")]
    pub source: DataSource,
    /// Training resolution.
    #[serde(default = "default_width")]
    pub width: usize,
    #[serde(default = "default_height")]
    pub height: usize,
    /// Synthetic: drives in all. With three or more the last is the test drive and the one before it the
    /// validation drive (with two: drive 1 is the test drive, drive 0 is split 85/15 into train/val).
    #[serde(default = "default_drives")]
    pub drives: usize,
    /// Synthetic, with three or more drives: how many of the last drives are held out for the test list
    /// (the drive before them is the validation drive).
    #[serde(default = "default_test_drives")]
    pub test_drives: usize,
    /// Synthetic: frames per drive.
    #[serde(default = "default_frames_per_drive")]
    pub frames_per_drive: usize,
    /// Synthetic: seed of the scenes (independent of the job seed, so the jobs of a sweep share data).
    #[serde(default = "default_data_seed")]
    pub data_seed: u64,
    /// KITTI: root of the raw tree.
    #[serde(default)]
    pub root: Option<PathBuf>,
    /// KITTI: split files in Monodepth2's format, relative to `root` or absolute.
    #[serde(default)]
    pub train_split: Option<PathBuf>,
    #[serde(default)]
    pub val_split: Option<PathBuf>,
    #[serde(default)]
    pub test_split: Option<PathBuf>,
    /// KITTI: the sup branch's sparse depth: `velodyne` (projected scans) or `annotated` (depth benchmark PNGs).
    #[serde(default = "default_sparse")]
    pub sparse: SparseKind,
    /// Image file extension of the KITTI tree.
    #[serde(default = "default_ext")]
    pub ext: String,
    /// Validation images evaluated at each evaluation (0 = all).
    #[serde(default = "default_val_limit")]
    pub val_limit: usize,
}

#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum DataSource {
    Synthetic,
    Kitti,
}

#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum SparseKind {
    Velodyne,
    Annotated,
}

/// Network shape.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ModelSpec {
    /// Channel multiplier of the ResNet18 encoder (1.0 = torchvision's; smaller for CPU runs).
    #[serde(default = "one")]
    pub encoder_width: f64,
    /// Channel multiplier of the decoders (1.0 = Monodepth2's 16/32/64/128/256).
    #[serde(default = "one")]
    pub decoder_width: f64,
    /// Depth range of disp_to_depth, metres.
    #[serde(default = "default_min_depth")]
    pub min_depth: f64,
    #[serde(default = "default_max_depth")]
    pub max_depth: f64,
    /// Number of output scales (Monodepth2: 4).
    #[serde(default = "default_scales")]
    pub scales: usize,
    /// Optional torchvision ResNet18 ImageNet weights (`.safetensors` or `.pth`).
    #[serde(default)]
    pub pretrained: Option<PathBuf>,
}

/// Optimiser and schedule.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ScheduleSpec {
    #[serde(default = "default_steps")]
    pub steps: u64,
    #[serde(default = "default_batch")]
    pub batch_size: usize,
    /// Adam learning rate (paper: 1e-4).
    #[serde(default = "default_lr")]
    pub lr: f64,
    #[serde(default = "default_beta1")]
    pub beta1: f64,
    #[serde(default = "default_beta2")]
    pub beta2: f64,
    #[serde(default = "default_adam_eps")]
    pub eps: f64,
    /// Step decay: lr ← lr·gamma at each of these steps (Monodepth2: ×0.1 at 70 % of training).
    #[serde(default)]
    pub lr_decay_steps: Vec<u64>,
    #[serde(default = "default_gamma")]
    pub lr_decay_gamma: f64,
    /// Report scalars every N steps.
    #[serde(default = "default_metrics_every")]
    pub metrics_every: u64,
    /// Upload a checkpoint every K steps (and at the end).
    #[serde(default = "default_checkpoint_every")]
    pub checkpoint_every: u64,
    /// Evaluate on the validation list every E steps (0 = only at the end).
    #[serde(default = "default_eval_every")]
    pub eval_every: u64,
    /// Refuse a step with non-finite loss; fail the job after this many such steps.
    #[serde(default = "default_max_bad_steps")]
    pub max_bad_steps: u32,
    /// Seconds a branch waits for its peer's predictions before the step fails.
    #[serde(default = "default_exchange_timeout")]
    pub exchange_timeout_s: f64,
}

/// Loss weights and switches (the paper's values as defaults).
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LossSpec {
    /// Weight of the log σ term of the supervised likelihood.
    #[serde(default = "default_mu_s")]
    pub mu_s: f64,
    /// Weight of the log σ term of the unsupervised likelihood.
    #[serde(default = "default_mu_u")]
    pub mu_u: f64,
    /// Weight of L_S,d in the sup total.
    #[serde(default = "one")]
    pub lambda_s: f64,
    /// Weight of L_U,d in the unsup total.
    #[serde(default = "default_lambda_u")]
    pub lambda_u: f64,
    /// Weight of the edge-aware smoothness (divided by 2^scale).
    #[serde(default = "default_lambda_smooth")]
    pub lambda_smooth: f64,
    /// SSIM weight α of the photometric error.
    #[serde(default = "default_alpha")]
    pub alpha: f64,
    /// The unprojected point filtering term (the ablation's "M").
    #[serde(default = "yes")]
    pub unprojected_filtering: bool,
    /// Its constant M, metres (not given by the paper; chosen on the synthetic validation list).
    #[serde(default = "default_filter_m")]
    pub filter_m: f64,
    /// Mutual distillation (the ablation's "D"); only used by mutual jobs.
    #[serde(default = "yes")]
    pub distill: bool,
    #[serde(default = "default_variant")]
    pub distill_variant: DistillVariant,
    /// Threshold τ on σ of the UT and UWT variants.
    #[serde(default = "default_tau")]
    pub tau: f64,
    /// λ of the naive combined loss L_S + λ·L_U + λ_smooth·L_smooth.
    #[serde(default = "default_combined_lambda")]
    pub combined_lambda: f64,
    /// Unsupervised views.
    #[serde(default = "default_mode")]
    pub unsup_mode: UnsupMode,
    /// Auto-masking of static pixels (Monodepth2).
    #[serde(default = "yes")]
    pub automask: bool,
}

/// One branch's settings.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct BranchSpec {
    #[serde(default)]
    pub augment: AugmentSpec,
}

/// A whole job.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct JobSpec {
    #[serde(default = "default_name")]
    pub name: String,
    #[serde(default = "default_kind")]
    pub kind: JobKind,
    /// Seeds initial weights, batch order and augmentation draws.
    #[serde(default = "default_seed")]
    pub seed: u64,
    #[serde(default)]
    pub dataset: DatasetSpec,
    #[serde(default)]
    pub model: ModelSpec,
    #[serde(default)]
    pub schedule: ScheduleSpec,
    #[serde(default)]
    pub loss: LossSpec,
    #[serde(default = "default_sup_branch")]
    pub sup: BranchSpec,
    #[serde(default = "default_unsup_branch")]
    pub unsup: BranchSpec,
    /// `[encoder] pretrained = "PATH"`: another spelling of `model.pretrained`. Parsing moves it there, so a
    /// stored spec has one place for it.
    #[serde(default, skip_serializing_if = "EncoderSpec::is_unset")]
    pub encoder: EncoderSpec,
}

/// `[encoder]`: the ImageNet initialisation of both encoders, under the name users of the paper's code know.
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct EncoderSpec {
    /// Same as `model.pretrained`.
    #[serde(default)]
    pub pretrained: Option<PathBuf>,
}

impl EncoderSpec {
    fn is_unset(&self) -> bool {
        self.pretrained.is_none()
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

fn default_source() -> DataSource {
    DataSource::Synthetic
}
fn default_width() -> usize {
    640
}
fn default_height() -> usize {
    192
}
fn default_drives() -> usize {
    4
}
fn default_test_drives() -> usize {
    1
}
fn default_frames_per_drive() -> usize {
    60
}
fn default_data_seed() -> u64 {
    2022
}
fn default_sparse() -> SparseKind {
    SparseKind::Velodyne
}
fn default_ext() -> String {
    "png".into()
}
fn default_val_limit() -> usize {
    0
}
fn one() -> f64 {
    1.0
}
fn yes() -> bool {
    true
}
fn default_min_depth() -> f64 {
    0.1
}
fn default_max_depth() -> f64 {
    100.0
}
fn default_scales() -> usize {
    4
}
fn default_steps() -> u64 {
    1000
}
fn default_batch() -> usize {
    16
}
fn default_lr() -> f64 {
    1e-4
}
fn default_beta1() -> f64 {
    0.9
}
fn default_beta2() -> f64 {
    0.999
}
fn default_adam_eps() -> f64 {
    1e-8
}
fn default_gamma() -> f64 {
    0.1
}
fn default_metrics_every() -> u64 {
    10
}
fn default_checkpoint_every() -> u64 {
    100
}
fn default_eval_every() -> u64 {
    200
}
fn default_max_bad_steps() -> u32 {
    5
}
fn default_exchange_timeout() -> f64 {
    120.0
}
fn default_mu_s() -> f64 {
    3.0
}
fn default_mu_u() -> f64 {
    0.03
}
fn default_lambda_u() -> f64 {
    0.05
}
fn default_lambda_smooth() -> f64 {
    1e-3
}
fn default_alpha() -> f64 {
    0.85
}
fn default_filter_m() -> f64 {
    // Chosen on the synthetic benchmark's validation drive (benchmarks/filter_m.toml, README "Sweeps"):
    // M ∈ {1, 3, 10, 30} m with the full method, 2 seeds; 30 had the best mean validation abs_rel of both
    // branches (sup 0.260, unsup 0.279).
    30.0
}
fn default_variant() -> DistillVariant {
    DistillVariant::Uw
}
fn default_tau() -> f64 {
    0.1
}
fn default_combined_lambda() -> f64 {
    1.0
}
fn default_mode() -> UnsupMode {
    UnsupMode::MS
}
fn default_name() -> String {
    "job".into()
}
fn default_kind() -> JobKind {
    JobKind::Mutual
}
fn default_seed() -> u64 {
    0
}
fn default_sup_branch() -> BranchSpec {
    // The paper's instance-aware photometric noise goes to the supervised branch: its loss never looks at the
    // image, so noise on the background costs it nothing but context, which is what the augmentation removes.
    BranchSpec {
        augment: AugmentSpec {
            instance_noise: true,
            ..AugmentSpec::default()
        },
    }
}
fn default_unsup_branch() -> BranchSpec {
    BranchSpec {
        augment: AugmentSpec {
            instance_noise: false,
            ..AugmentSpec::default()
        },
    }
}

/// Parse errors of unknown variants and wrong types say what is wrong and on which line, but not the key:
/// read the key (with its table) off that line of the spec.
pub fn name_the_field(text: &str, e: SpecError) -> SpecError {
    if e.field != "<spec>" {
        return e;
    }
    let line_no = e
        .message
        .rsplit_once("(line ")
        .and_then(|(_, rest)| rest.strip_suffix(')'))
        .and_then(|n| n.parse::<usize>().ok());
    let Some(line_no) = line_no else {
        return e;
    };
    let mut table = String::new();
    for (i, line) in text.lines().enumerate() {
        let t = line.trim();
        if t.starts_with('[') {
            table = t.trim_matches(|c| c == '[' || c == ']').trim().to_string();
        }
        if i + 1 == line_no {
            if let Some((key, _)) = t.split_once('=') {
                let key = key.trim().trim_matches('"');
                if !key.is_empty() && !t.starts_with('[') {
                    let field = if table.is_empty() {
                        key.to_string()
                    } else {
                        format!("{table}.{key}")
                    };
                    return SpecError::new(field, e.message);
                }
            }
            break;
        }
    }
    e
}

macro_rules! impl_default_from_serde {
    ($($t:ty),*) => {$(
        impl Default for $t {
            fn default() -> Self {
                // An empty table takes every serde default: one source of truth for the defaults.
                toml::from_str("").expect("defaults of an empty table")
            }
        }
    )*};
}
impl_default_from_serde!(DatasetSpec, ModelSpec, ScheduleSpec, LossSpec, JobSpec);

impl JobSpec {
    /// Parse TOML text strictly: unknown keys, wrong types and oversize text are refused.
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
        let mut spec = toml::from_str::<JobSpec>(text).map_err(|e| {
            let msg = e.message().to_string();
            let field = unknown_field_name(&msg).unwrap_or_else(|| "<spec>".to_string());
            let at = e
                .span()
                .map(|s| line_of(text, s.start))
                .map(|l| format!(" (line {l})"))
                .unwrap_or_default();
            SpecError::new(field, format!("{msg}{at}"))
        })?;
        if let Some(path) = spec.encoder.pretrained.take() {
            match &spec.model.pretrained {
                Some(other) if *other != path => {
                    return Err(SpecError::new(
                        "encoder.pretrained",
                        format!(
                            "{} and model.pretrained = {} are the same setting with two different files; keep one",
                            path.display(),
                            other.display()
                        ),
                    ))
                }
                _ => spec.model.pretrained = Some(path),
            }
        }
        Ok(spec)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("a JobSpec always serialises")
    }

    /// Check every value; `data_roots` confines dataset paths (empty = no confinement, existence still checked).
    pub fn validate(&self, data_roots: &[PathBuf]) -> Result<(), SpecError> {
        fn e(field: &str, message: impl Into<String>) -> SpecError {
            SpecError::new(field, message)
        }
        if self.name.is_empty() || self.name.len() > 128 {
            return Err(e("name", "must be 1 to 128 characters"));
        }
        if !self
            .name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_.+ ".contains(c))
        {
            return Err(e(
                "name",
                "may contain only letters, digits, space and - _ . +",
            ));
        }
        let d = &self.dataset;
        if d.width < 64 || d.height < 64 || d.width % 32 != 0 || d.height % 32 != 0 {
            return Err(e(
                "dataset.width",
                format!(
                    "{}x{}: width and height must be multiples of 32 and at least 64 (the encoder's deepest features are 1/32 of the image and need 2 pixels for reflection padding)",
                    d.width, d.height
                ),
            ));
        }
        if d.width > 4096 || d.height > 4096 {
            return Err(e("dataset.width", "width and height must be at most 4096"));
        }
        match d.source {
            DataSource::Synthetic => {
                if d.drives == 0 || d.drives > 1000 {
                    return Err(e("dataset.drives", "must be between 1 and 1000"));
                }
                if d.test_drives == 0 || (d.drives >= 3 && d.test_drives + 2 > d.drives) {
                    return Err(e(
                        "dataset.test_drives",
                        format!(
                            "{} with {} drives: must be at least 1 and leave one validation and one training drive (at most drives − 2)",
                            d.test_drives, d.drives
                        ),
                    ));
                }
                if d.frames_per_drive < 5 || d.frames_per_drive > 100_000 {
                    return Err(e(
                        "dataset.frames_per_drive",
                        "must be between 5 and 100000",
                    ));
                }
            }
            DataSource::Kitti => {
                let root = d
                    .root
                    .as_ref()
                    .ok_or_else(|| e("dataset.root", "is required for source = \"kitti\""))?;
                check_path("dataset.root", root, data_roots, true)?;
                let train = d.train_split.as_ref().ok_or_else(|| {
                    e("dataset.train_split", "is required for source = \"kitti\"")
                })?;
                for (field, p) in [
                    ("dataset.train_split", Some(train)),
                    ("dataset.val_split", d.val_split.as_ref()),
                    ("dataset.test_split", d.test_split.as_ref()),
                ] {
                    if let Some(p) = p {
                        let full = if p.is_absolute() {
                            p.clone()
                        } else {
                            root.join(p)
                        };
                        check_path(field, &full, data_roots, false)?;
                    }
                }
                if !matches!(d.ext.as_str(), "png" | "jpg") {
                    return Err(e("dataset.ext", "must be \"png\" or \"jpg\""));
                }
            }
        }
        let m = &self.model;
        for (field, v) in [
            ("model.encoder_width", m.encoder_width),
            ("model.decoder_width", m.decoder_width),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 4.0) {
                return Err(e(field, format!("{v}: must be in (0, 4]")));
            }
        }
        if !(m.min_depth > 0.0 && m.min_depth < m.max_depth && m.max_depth.is_finite()) {
            return Err(e(
                "model.min_depth",
                "must satisfy 0 < min_depth < max_depth < inf",
            ));
        }
        if m.scales == 0 || m.scales > 4 {
            return Err(e("model.scales", "must be between 1 and 4"));
        }
        if let Some(p) = &m.pretrained {
            check_path("model.pretrained", p, data_roots, false)?;
        }
        let s = &self.schedule;
        if s.steps == 0 || s.steps > 100_000_000 {
            return Err(e("schedule.steps", "must be between 1 and 1e8"));
        }
        if s.batch_size == 0 || s.batch_size > 256 {
            return Err(e("schedule.batch_size", "must be between 1 and 256"));
        }
        if !(s.lr.is_finite() && s.lr > 0.0 && s.lr < 1.0) {
            return Err(e("schedule.lr", format!("{}: must be in (0, 1)", s.lr)));
        }
        for (field, v) in [("schedule.beta1", s.beta1), ("schedule.beta2", s.beta2)] {
            if !(0.0..1.0).contains(&v) {
                return Err(e(field, format!("{v}: must be in [0, 1)")));
            }
        }
        if !(s.eps.is_finite() && s.eps > 0.0) {
            return Err(e("schedule.eps", "must be positive"));
        }
        if !(s.lr_decay_gamma.is_finite() && s.lr_decay_gamma > 0.0 && s.lr_decay_gamma <= 1.0) {
            return Err(e("schedule.lr_decay_gamma", "must be in (0, 1]"));
        }
        if s.lr_decay_steps.windows(2).any(|w| w[0] >= w[1]) {
            return Err(e("schedule.lr_decay_steps", "must be strictly increasing"));
        }
        if s.metrics_every == 0 {
            return Err(e("schedule.metrics_every", "must be at least 1"));
        }
        if s.checkpoint_every == 0 {
            return Err(e("schedule.checkpoint_every", "must be at least 1"));
        }
        if !(s.exchange_timeout_s.is_finite()
            && s.exchange_timeout_s > 0.0
            && s.exchange_timeout_s <= 3600.0)
        {
            return Err(e("schedule.exchange_timeout_s", "must be in (0, 3600]"));
        }
        let l = &self.loss;
        for (field, v) in [
            ("loss.mu_s", l.mu_s),
            ("loss.mu_u", l.mu_u),
            ("loss.lambda_s", l.lambda_s),
            ("loss.lambda_u", l.lambda_u),
            ("loss.lambda_smooth", l.lambda_smooth),
            ("loss.filter_m", l.filter_m),
            ("loss.tau", l.tau),
            ("loss.combined_lambda", l.combined_lambda),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(e(field, format!("{v}: must be a finite number >= 0")));
            }
        }
        if l.mu_s == 0.0 || l.mu_u == 0.0 {
            return Err(e(
                if l.mu_s == 0.0 {
                    "loss.mu_s"
                } else {
                    "loss.mu_u"
                },
                "must be > 0 (σ would diverge)",
            ));
        }
        if !(0.0..=1.0).contains(&l.alpha) {
            return Err(e("loss.alpha", "must be in [0, 1]"));
        }
        for (field, a) in [
            ("sup.augment", &self.sup.augment),
            ("unsup.augment", &self.unsup.augment),
        ] {
            a.validate().map_err(|m| e(field, m))?;
        }
        Ok(())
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

fn line_of(text: &str, byte: usize) -> usize {
    text[..byte.min(text.len())]
        .bytes()
        .filter(|&b| b == b'\n')
        .count()
        + 1
}

/// serde reports "unknown field `x`, expected one of ..." : pull out `x`.
fn unknown_field_name(msg: &str) -> Option<String> {
    let rest = msg.strip_prefix("unknown field `")?;
    Some(rest[..rest.find('`')?].to_string())
}

/// A user-given path: no `..`, inside one of the data roots (when any are configured), and present.
fn check_path(field: &str, p: &Path, roots: &[PathBuf], want_dir: bool) -> Result<(), SpecError> {
    if p.components().any(|c| matches!(c, Component::ParentDir)) {
        return Err(SpecError::new(
            field,
            format!("{}: '..' is not allowed in paths", p.display()),
        ));
    }
    if !roots.is_empty() && !roots.iter().any(|r| p.starts_with(r)) {
        return Err(SpecError::new(
            field,
            format!(
                "{}: outside the coordinator's data roots ({})",
                p.display(),
                join_paths(roots)
            ),
        ));
    }
    let meta = std::fs::metadata(p).map_err(|err| {
        SpecError::new(
            field,
            format!("{}: does not exist or cannot be read ({err})", p.display()),
        )
    })?;
    if want_dir && !meta.is_dir() {
        return Err(SpecError::new(
            field,
            format!("{}: is not a directory", p.display()),
        ));
    }
    if !want_dir && !meta.is_file() {
        return Err(SpecError::new(
            field,
            format!("{}: is not a file", p.display()),
        ));
    }
    Ok(())
}

fn join_paths(roots: &[PathBuf]) -> String {
    roots
        .iter()
        .map(|r| r.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f32_fields_are_written_as_typed_and_read_back_exactly() {
        let text = JobSpec::default().to_toml();
        for line in [
            "brightness = 0.2\n",
            "hue = 0.1\n",
            "noise_std = 0.02\n",
            "p_flip = 0.5\n",
        ] {
            assert!(text.contains(line), "{line:?} not in\n{text}");
        }
        let mut s = JobSpec::default();
        s.sup.augment.contrast = 0.123_456_78;
        s.unsup.augment.noise_std = 1e-7;
        assert_eq!(JobSpec::from_toml(&s.to_toml()).unwrap(), s);
    }

    #[test]
    fn encoder_pretrained_is_model_pretrained() {
        let a = JobSpec::from_toml("[encoder]\npretrained = \"w/resnet18.pth\"\n").unwrap();
        let b = JobSpec::from_toml("[model]\npretrained = \"w/resnet18.pth\"\n").unwrap();
        assert_eq!(a, b);
        assert_eq!(
            a.model.pretrained.as_deref(),
            Some(Path::new("w/resnet18.pth"))
        );
        assert!(a.encoder.pretrained.is_none());
        // Stored once, under [model]; the text round-trips.
        let text = a.to_toml();
        assert!(!text.contains("[encoder]"), "{text}");
        assert_eq!(JobSpec::from_toml(&text).unwrap(), a);
        // Both spellings with the same file are fine; with two files, refused naming the key.
        let same = "[model]\npretrained = \"w.pth\"\n[encoder]\npretrained = \"w.pth\"\n";
        assert!(JobSpec::from_toml(same).is_ok());
        let two = "[model]\npretrained = \"a.pth\"\n[encoder]\npretrained = \"b.pth\"\n";
        let e = JobSpec::from_toml(two).unwrap_err();
        assert_eq!(e.field, "encoder.pretrained");
        assert!(
            e.message.contains("a.pth") && e.message.contains("b.pth"),
            "{e}"
        );
        // Only `pretrained` lives there.
        let e = JobSpec::from_toml("[encoder]\nwidth = 0.5\n").unwrap_err();
        assert!(e.to_string().contains("width"), "{e}");
    }

    #[test]
    fn empty_spec_takes_the_papers_values() {
        let s = JobSpec::from_toml("").unwrap();
        assert_eq!(s.kind, JobKind::Mutual);
        assert_eq!(s.loss.mu_s, 3.0);
        assert_eq!(s.loss.mu_u, 0.03);
        assert_eq!(s.loss.lambda_s, 1.0);
        assert_eq!(s.loss.lambda_u, 0.05);
        assert_eq!(s.loss.lambda_smooth, 1e-3);
        assert_eq!(s.loss.alpha, 0.85);
        assert_eq!(s.loss.tau, 0.1);
        assert_eq!(s.schedule.lr, 1e-4);
        assert_eq!(s.schedule.beta1, 0.9);
        assert_eq!(s.schedule.beta2, 0.999);
        assert_eq!(s.schedule.batch_size, 16);
        assert_eq!((s.dataset.width, s.dataset.height), (640, 192));
        assert_eq!(s.loss.distill_variant, DistillVariant::Uw);
        assert_eq!(s.loss.unsup_mode, UnsupMode::MS);
        assert!(s.sup.augment.instance_noise && !s.unsup.augment.instance_noise);
        s.validate(&[]).unwrap();
        assert_eq!(JobSpec::default(), s);
    }

    #[test]
    fn round_trips_through_toml() {
        let s = JobSpec::from_toml("name = \"a\"\n[loss]\ndistill_variant = \"ut\"\n").unwrap();
        let back = JobSpec::from_toml(&s.to_toml()).unwrap();
        assert_eq!(s, back);
    }

    #[test]
    fn unknown_keys_are_named() {
        let err = JobSpec::from_toml("[schedule]\nlearning_rate = 0.1\n").unwrap_err();
        assert_eq!(err.field, "learning_rate");
        assert!(err.message.contains("line 2"), "{}", err.message);
    }

    #[test]
    fn bad_values_name_their_field() {
        let cases = [
            ("[schedule]\nlr = -1e-4\n", "schedule.lr"),
            ("[dataset]\nwidth = 100\n", "dataset.width"),
            ("[loss]\nmu_s = 0.0\n", "loss.mu_s"),
            ("[schedule]\nbatch_size = 0\n", "schedule.batch_size"),
            ("[schedule]\nlr_decay_steps = [10, 5]\n", "schedule.lr_decay_steps"),
            ("[dataset]\nsource = \"kitti\"\nroot = \"/nonexistent/kitti\"\ntrain_split = \"t.txt\"\n", "dataset.root"),
            ("[dataset]\nsource = \"kitti\"\nroot = \"/tmp/../etc\"\ntrain_split = \"t.txt\"\n", "dataset.root"),
        ];
        for (text, field) in cases {
            let err = JobSpec::from_toml(text)
                .and_then(|s| s.validate(&[]).map(|_| s))
                .unwrap_err();
            assert_eq!(err.field, field, "{text}: {err}");
        }
        let err = JobSpec::from_toml("[loss]\ndistill_variant = \"fancy\"\n").unwrap_err();
        assert!(err.message.contains("fancy"), "{err}");
    }

    #[test]
    fn lr_step_decay() {
        let s = JobSpec::from_toml("[schedule]\nlr = 1e-4\nlr_decay_steps = [10, 20]\n").unwrap();
        assert_eq!(s.lr_at(0), 1e-4);
        assert!((s.lr_at(10) - 1e-5).abs() < 1e-18);
        assert!((s.lr_at(25) - 1e-6).abs() < 1e-19);
    }
}
