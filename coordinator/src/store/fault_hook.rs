//! Fault injection for the end-to-end tests, read from the environment once at start. Not for production:
//! nothing sets these unless a test does.

/// Environment variable of the blob-write crash hook.
pub const ABORT_IN_BLOB_WRITE_ENV: &str = "MDD_FAULT_ABORT_IN_BLOB_WRITE";

/// `MDD_FAULT_ABORT_IN_BLOB_WRITE=<n>`: the coordinator `std::process::abort()`s in the middle of writing the
/// n-th checkpoint blob it receives (counted from 1 since this process started), after part of the bytes have
/// reached the blob's temp file, as a power cut or SIGKILL at that moment would leave it
/// (`tests/tests/faults.rs`).
#[derive(Debug, thiserror::Error)]
#[error("{ABORT_IN_BLOB_WRITE_ENV}='{value}' is not a blob number (1, 2, ...); unset it outside the fault tests")]
pub struct FaultHookError {
    value: String,
}

/// The blob number to abort in, if the hook is set.
pub fn abort_in_blob_write() -> Result<Option<u64>, FaultHookError> {
    match std::env::var(ABORT_IN_BLOB_WRITE_ENV) {
        Err(_) => Ok(None),
        Ok(v) if v.is_empty() => Ok(None),
        Ok(v) => match v.trim().parse::<u64>() {
            Ok(n) if n >= 1 => {
                tracing::warn!("{ABORT_IN_BLOB_WRITE_ENV}={n}: this coordinator will abort while writing checkpoint blob {n} (a test hook)");
                Ok(Some(n))
            }
            _ => Err(FaultHookError { value: v }),
        },
    }
}
