//! What the `coordinator` binary runs: `serve`, the client commands, `demo`, `sweep` and `bench-exchange`.

pub mod bench_exchange;
pub mod client;
pub mod demo;
pub mod serve;
pub mod sweep;
