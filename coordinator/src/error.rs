//! What the coordinator's operations can fail with; the gRPC layer maps each kind to a status code.

use crate::state::rendezvous::ExchangeError;
use crate::store::blobs::BlobError;
use crate::store::StoreError;
use mdd_common::spec::SpecError;

#[derive(Debug, thiserror::Error)]
pub enum CoordError {
    /// The job spec cannot be used; nothing was stored.
    #[error(transparent)]
    InvalidSpec(#[from] SpecError),
    /// A request that can never succeed as sent (bad field, wrong shape).
    #[error("{0}")]
    Invalid(String),
    #[error("{0}")]
    NotFound(String),
    /// A request that does not fit the current state (an ended assignment, a finished job).
    #[error("{0}")]
    Stale(String),
    /// A bound of the coordinator is reached (the job quota); the message names it.
    #[error("{0}")]
    Quota(String),
    #[error(transparent)]
    Exchange(#[from] ExchangeError),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(transparent)]
    Blob(#[from] BlobError),
}
