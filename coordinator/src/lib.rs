//! The coordinator of the mutual-distillation depth training service.
//!
//! - [`state`]: the shared [`state::Coordinator`] and its operations (jobs, workers, scheduler, the exchange
//!   rendezvous, checkpoints, the live view for the dashboard, events).
//! - [`grpc`]: the job and worker services, authentication, rate limiting and the wire conversions.
//! - [`store`]: the `Store` trait, its sled implementation, the persisted records and checkpoint blobs.
//! - [`http`] and [`dashboard`]: probes, pages, JSON API and Prometheus metrics; [`dashboard_access`]: who may
//!   read them (login or anonymous) and the security headers of every response.
//! - [`sweep`]: sweep files and their reports; [`commands`]: `serve`, the client commands, `demo`, `sweep`,
//!   `bench-exchange`; [`history`]: a job's history as a table (the CSV of `coordinator history` and the
//!   dashboard).

pub mod commands;
pub mod dashboard;
pub mod dashboard_access;
pub mod error;
pub mod grpc;
pub mod history;
pub mod http;
pub mod state;
pub mod store;
pub mod sweep;
