//! Errors of the ops module: bad shapes or dtypes given to an op.

use candle_core::DType;

/// Why an op refused its input. Converted into a `candle_core::Error` (the ops return candle's
/// `Result` so that they compose with candle code); the message is kept.
#[derive(Debug, thiserror::Error)]
pub enum OpsError {
    /// An input tensor does not have the rank or dimensions the op needs.
    #[error("{op}: {what} has shape {got:?}, expected {expected}")]
    Shape {
        op: &'static str,
        what: &'static str,
        got: Vec<usize>,
        expected: String,
    },
    /// The two inputs of an op disagree (batch size, dtype, device).
    #[error("{op}: {detail}")]
    Mismatch { op: &'static str, detail: String },
    /// The op does not support this dtype.
    #[error("{op}: dtype {dtype:?} is not supported ({supported})")]
    DType {
        op: &'static str,
        dtype: DType,
        supported: &'static str,
    },
    /// A padding or output size the input cannot provide.
    #[error("{op}: {detail}")]
    Size { op: &'static str, detail: String },
}

impl From<OpsError> for candle_core::Error {
    fn from(e: OpsError) -> Self {
        candle_core::Error::wrap(e)
    }
}
