//! The method's loss terms, each a function of tensors and its own small parameter types: the job spec
//! depends on the losses, never the other way.

pub mod distill;
pub mod distill_stats;
pub mod photometric;
pub mod smoothness;
pub mod ssim;
pub mod supervised;
pub mod unsupervised;

pub use distill::{
    distill_weight, distillation, DistillError, DistillParams, DistillVariant, Distilled,
    TeacherMaps,
};
pub use distill_stats::{weight_stats, WeightStats};
pub use photometric::{min_reprojection, photometric_error, photometric_error_composite};
pub use smoothness::edge_aware_smoothness;
pub use ssim::ssim_term;
pub use supervised::{supervised_l1, supervised_nll, SupervisedTerms};
pub use unsupervised::uncertainty_weighted;
