//! Evaluation: the seven Eigen depth metrics under Monodepth2's protocol, and AUSE/AURG of a
//! predicted uncertainty (Poggi et al. 2020). Plain Rust on `f32` slices; no tensors.

pub mod depth;
pub mod error;
pub mod map_view;
pub mod quantile;
pub mod resize;

pub use depth::{compute_errors, DepthMetrics, DepthMetricsMean};
pub use error::MetricsError;
pub use map_view::MapView;
pub use resize::resize_inter_linear;
