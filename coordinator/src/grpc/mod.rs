//! The gRPC side: the job service (clients) and the worker service (workers), the bearer-token check, the
//! per-client rate limit, the connection cap and handshake deadline, and the conversions between wire
//! messages and the coordinator's types.

pub mod auth;
pub mod connections;
pub mod conversions;
pub mod job_service;
pub mod rate_limit;
pub mod token_bucket;
pub mod worker_service;
