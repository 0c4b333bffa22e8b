//! placeholder
pub mod metrics;
pub mod viz;
