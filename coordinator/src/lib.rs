//! The coordinator of the mutual-distillation depth training service: job and worker gRPC services, the
//! store, checkpoint blobs, the scheduler, the exchange rendezvous, and the client commands.
//!
//! `state::Coordinator` is the shared state; `jobs`, `workers`, `exchange`, `checkpoints` and `scheduler`
//! hold its operations; `job_service` and `worker_service` translate gRPC to them; `http` serves the probes
//! and the dashboard (`dashboard/`).

pub mod auth;
pub mod bench_exchange;
pub mod blobs;
pub mod checkpoints;
pub mod client_commands;
pub mod dashboard;
pub mod demo;
pub mod error;
pub mod events;
pub mod exchange;
pub mod fault_hook;
pub mod histogram;
pub mod http;
pub mod job_service;
pub mod jobs;
pub mod live;
pub mod rate_limit;
pub mod records;
pub mod registry;
pub mod rendezvous;
pub mod scheduler;
pub mod serve;
pub mod sled_store;
pub mod state;
pub mod store;
pub mod sweep_report;
pub mod sweep_run;
pub mod token_bucket;
pub mod wire;
pub mod worker_service;
pub mod workers;
