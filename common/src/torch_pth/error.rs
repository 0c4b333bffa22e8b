//! What can go wrong reading or writing a `.pth` file. Messages name the file and, where it helps, the entry;
//! they never quote the file's content beyond a shortened entry name.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum PthError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {bytes} bytes is more than the {limit} bytes a state dict may have here")]
    TooLarge {
        path: PathBuf,
        bytes: u64,
        limit: u64,
    },
    #[error(
        "{path}: not a PyTorch file written by torch.save ({reason}); expected the zip layout of \
         PyTorch >= 1.6 or the legacy format before it"
    )]
    NotPth { path: PathBuf, reason: String },
    #[error("{path}: the file is damaged: {reason}")]
    Corrupt { path: PathBuf, reason: String },
    #[error("{path}: {what} is not supported")]
    Unsupported { path: PathBuf, what: String },
    #[error("writing {path}: entry {name}: {reason}")]
    Write {
        path: PathBuf,
        name: String,
        reason: String,
    },
}

/// An entry name from a file, shortened and quoted for an error message.
pub(super) fn shown(name: &str) -> String {
    const MAX: usize = 80;
    if name.chars().count() <= MAX {
        format!("{name:?}")
    } else {
        let short: String = name.chars().take(MAX).collect();
        format!("{short:?}…")
    }
}
