//! Data: the synthetic KITTI-like dataset, KITTI loaders, the Cityscapes evaluation loader, per-branch
//! augmentation and the shared batch sampler.
//!
//! Everything a dataset delivers is a [`Sample`]; [`SyntheticDataset`] (generated in memory)
//! and [`KittiDataset`] (read from a KITTI tree, e.g. one written by `worker synth`) build
//! samples through the same code ([`assemble`]), so they agree exactly on the same data.

pub mod assemble;
pub mod augment;
pub mod bounded_read;
pub mod calib;
pub mod cityscapes;
pub mod color_jitter;
pub mod config;
pub mod error;
pub mod excerpt;
pub mod image;
pub mod image_io;
pub mod kitti;
pub mod prefetch;
pub mod resize;
pub mod sample;
pub mod sampler;
pub mod seed;
pub mod skip_report;
pub mod split;
pub mod synthetic;
pub mod velodyne;

pub use augment::{augment, AugmentSpec, Augmented};
pub use calib::Calibration;
pub use cityscapes::CityscapesDataset;
pub use color_jitter::JitterParams;
pub use config::{DataConfig, GtSource, SparseSource};
pub use error::DataError;
pub use image::{DepthMap, Image, Mask, Rgb8};
pub use kitti::KittiDataset;
pub use prefetch::{load_batch, Batch, Prefetcher};
pub use sample::{Dataset, FrameId, Sample, Side};
pub use sampler::batch_indices;
pub use skip_report::SkipReport;
pub use split::{Split, SplitLine};
pub use synthetic::{SyntheticConfig, SyntheticDataset};
