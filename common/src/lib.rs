//! Everything the coordinator and the workers share: the job spec, the networks and the differentiable ops
//! candle lacks, geometry, losses, metrics, data, checkpoints, the branch trainer and the generated gRPC code.

pub mod auth;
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
pub mod npy;
pub mod ops;
pub mod optim;
pub mod pb;
pub mod peer;
pub mod predict;
pub mod pretrained;
pub mod spec;
pub mod sweep;
pub mod tls;
pub mod train;
pub mod viz;
