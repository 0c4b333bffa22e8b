//! Shared library of the mutual-distillation depth service.

pub mod gradcheck;
pub mod ops;
