//! The method: the networks and the differentiable ops candle lacks, geometry, losses, metrics and the
//! evaluation protocol, data, the job spec, checkpoints and the branch trainer. Nothing here knows the wire.

pub mod allocator;
pub mod checkpoint;
pub mod data;
pub mod elementwise_pool;
pub mod evaluate;
pub mod evaluate_saved;
pub mod geometry;
pub mod gradcheck;
pub mod init;
pub mod job;
pub mod losses;
pub mod metrics;
pub mod model;
pub mod monodepth2;
pub mod npy;
pub mod ops;
pub mod optim;
pub mod peer;
pub mod predict;
pub mod pretrained;
pub mod spec;
pub mod torch_pth;
pub mod train;
pub mod viz;
