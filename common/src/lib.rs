//! Everything the coordinator and the workers share: the job spec, the networks and the differentiable ops
//! candle lacks, geometry, losses, metrics, data, checkpoints, the branch trainer and the generated gRPC code.

pub mod augment_spec;
pub mod pb;
pub mod peer;
pub mod spec;
