//! placeholder
pub mod data;
pub mod npy;
