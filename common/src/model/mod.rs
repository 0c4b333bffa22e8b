//! The networks of both branches: a ResNet18 encoder shared by a depth decoder and a log σ decoder
//! ([`DepthNet`]), and Monodepth2's pose network ([`PoseNet`]) for the video views of the unsup branch.

pub mod batch_norm;
pub mod conv;
pub mod depth_decoder;
pub mod depth_net;
pub mod pose;
pub mod resnet;

pub use batch_norm::BatchNorm2d;
pub use depth_decoder::DepthDecoder;
pub use depth_net::{DepthNet, DepthNetConfig, DepthOutput};
pub use pose::{PoseDecoder, PoseNet};
pub use resnet::{ResnetEncoder, ResnetEncoderConfig};

/// Channels after a width multiplier: at least 4, so that tiny CPU configurations keep every layer.
pub fn scaled_channels(c: usize, width: f64) -> usize {
    ((c as f64 * width).round() as usize).max(4)
}
