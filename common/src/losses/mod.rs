//! The method's loss terms, each a function of tensors.

pub mod distill;
pub mod photometric;
pub mod smoothness;
pub mod ssim;
pub mod supervised;
pub mod unsupervised;

pub use distill::distillation;
pub use photometric::{min_reprojection, photometric_error, photometric_error_composite};
pub use smoothness::edge_aware_smoothness;
pub use ssim::ssim_term;
pub use supervised::{supervised_l1, supervised_nll, SupervisedTerms};
pub use unsupervised::uncertainty_weighted;
