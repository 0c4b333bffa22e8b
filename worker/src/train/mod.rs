//! Training one branch for the coordinator: the run loop (register, heartbeat, take an assignment, train,
//! report), the gRPC client and exchange peer, and the worker's health endpoints.

pub mod client;
pub mod grpc_peer;
pub mod health;
pub mod run_loop;
