//! Evaluation: the seven Eigen depth metrics under Monodepth2's protocol, and AUSE/AURG of a
//! predicted uncertainty (Poggi et al. 2020), in plain Rust on `f32` slices.

pub mod depth;
pub mod error;
pub mod image_mean;
pub mod map_view;
pub mod post_process;
pub mod protocol;
pub mod quantile;
pub mod resize;
pub mod uncertainty;

pub use depth::{
    compute_errors, DepthMetrics, DepthMetricsMean, DEPTH_METRIC_LOWER_IS_BETTER,
    DEPTH_METRIC_NAMES,
};
pub use error::MetricsError;
pub use image_mean::{ImageMean, PerImageMetrics};
pub use map_view::MapView;
pub use post_process::{flip_horizontal, post_process_disparity};
pub use protocol::{
    evaluate_batch, evaluate_image, garg_crop, prepare_image, BatchEval, EvalOptions, EvalSplit,
    ImageEval, PreparedImage,
};
pub use resize::resize_inter_linear;
pub use uncertainty::{compute_aucs, UncertaintyMetrics, UncertaintyMetricsMean};
