//! Sweeps: a file that queues rows × seeds jobs differing in named spec fields ([`spec`]), and the report
//! of their results, mean ± sd per row and branch ([`report`]).

pub mod report;
pub mod spec;
