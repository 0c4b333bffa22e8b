//! The worker's tool subcommands: `synth` (write the synthetic dataset), `bench`, `eval`, `predict` and `export`.

pub mod bench;
pub mod eval;
pub mod export;
pub mod predict;
pub mod synth;
