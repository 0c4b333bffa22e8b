//! Conversions between the wire messages and the domain types of `mdd-common`, as `From` / `TryFrom` impls
//! whose errors are `tonic::Status` (INVALID_ARGUMENT, naming the field), so that a handler is
//! `req.try_into()?` and `.into()`. The coordinator's own types convert in the coordinator (the orphan rule).

mod branch;
mod eval;
mod prediction;

pub use branch::branch_field;
pub use eval::eval_metrics;
