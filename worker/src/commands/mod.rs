//! The worker's tool subcommands: `synth` (write the synthetic dataset), `bench`, `eval` and `predict`.

pub mod bench;
pub mod eval;
pub mod predict;
pub mod synth;
