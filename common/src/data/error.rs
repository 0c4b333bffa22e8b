//! The error type of everything under `data`.

use std::path::PathBuf;

/// What can go wrong producing a sample. Every variant that concerns a file names it.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{path}: {source} (check that the dataset is complete and readable)")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "{path}: missing file (expected by {needed_by}); check the dataset root and the split file"
    )]
    Missing { path: PathBuf, needed_by: String },
    /// An image that does not decode; `reason` is the decoder's message (sanitised) for a file that starts as
    /// a PNG or JPEG does, and says only that it is neither otherwise.
    #[error("{path}: cannot decode image: {reason} (the file is corrupt or not a PNG/JPEG; re-extract or regenerate it)")]
    Decode { path: PathBuf, reason: String },
    #[error("{path}: {reason}")]
    Corrupt { path: PathBuf, reason: String },
    /// A bad line of a split file; `excerpt` is a sanitised start of the line, only once the file has shown
    /// itself to be a split file (a valid line before it).
    #[error("{path}:{line_no}: bad split line: {reason}{}", quoted(excerpt))]
    SplitLine {
        path: PathBuf,
        line_no: usize,
        excerpt: Option<String>,
        reason: String,
    },
    #[error("{path}: bad calibration: {reason}")]
    Calib { path: PathBuf, reason: String },
    #[error("{path}: {what} is {got_w}x{got_h}, expected {want_w}x{want_h}")]
    Shape {
        path: PathBuf,
        what: String,
        got_w: usize,
        got_h: usize,
        want_w: usize,
        want_h: usize,
    },
    #[error("{id}: has no {which} frame (it is the first or last frame of its drive); drop the line or that frame")]
    NoNeighbour { id: String, which: String },
    #[error("{split}: no usable samples ({summary})")]
    NoSamples { split: String, summary: String },
    #[error("sample index {index} is out of range for a dataset of {len}")]
    IndexOutOfRange { index: usize, len: usize },
    #[error("invalid data configuration: {0}")]
    Config(String),
    #[error(transparent)]
    Npy(#[from] crate::npy::NpyError),
}

fn quoted(excerpt: &Option<String>) -> String {
    match excerpt {
        Some(e) => format!(" (the line starts \"{e}\")"),
        None => String::new(),
    }
}

impl DataError {
    /// An I/O error on `path`, mapping "not found" to [`DataError::Missing`].
    pub fn io(path: impl Into<PathBuf>, needed_by: &str, source: std::io::Error) -> Self {
        let path = path.into();
        if source.kind() == std::io::ErrorKind::NotFound {
            DataError::Missing {
                path,
                needed_by: needed_by.to_string(),
            }
        } else {
            DataError::Io { path, source }
        }
    }

    /// A short category for skip reports ("missing file", "corrupt file", ...).
    pub fn category(&self) -> &'static str {
        match self {
            DataError::Io { .. } => "unreadable file",
            DataError::Missing { .. } => "missing file",
            DataError::Decode { .. } | DataError::Corrupt { .. } => "corrupt file",
            DataError::SplitLine { .. } => "bad split line",
            DataError::Calib { .. } => "bad calibration",
            DataError::Shape { .. } => "wrong image size",
            DataError::NoNeighbour { .. } => "no neighbour frame",
            DataError::NoSamples { .. } => "no samples",
            DataError::IndexOutOfRange { .. } => "index out of range",
            DataError::Config(_) => "bad configuration",
            DataError::Npy(_) => "bad npy/npz file",
        }
    }
}
