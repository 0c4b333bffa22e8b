//! What can go wrong exporting to or importing from Monodepth2's files.

use std::path::PathBuf;

use crate::checkpoint::CheckpointError;
use crate::torch_pth::PthError;

#[derive(Debug, thiserror::Error)]
pub enum Monodepth2Error {
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error(transparent)]
    Pth(#[from] PthError),
    #[error("{field} = {reason}; only a network of Monodepth2's shape can be exported or initialised from its files")]
    Architecture { field: &'static str, reason: String },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{dir}: {file} is missing (a Monodepth2 model folder holds encoder.pth and depth.pth, as trainer.save_model writes them)")]
    MissingFile { dir: PathBuf, file: String },
    #[error("{path} lacks {count} tensor(s) of Monodepth2's layout: {names}")]
    MissingTensors {
        path: PathBuf,
        count: usize,
        names: String,
    },
    #[error("{path} has {count} tensor(s) Monodepth2's layout does not: {names}; is it another architecture?")]
    UnexpectedTensors {
        path: PathBuf,
        count: usize,
        names: String,
    },
    #[error("{path}: {name} has shape {found:?}, Monodepth2's layout has {expected:?}")]
    Shape {
        path: PathBuf,
        name: String,
        found: Vec<usize>,
        expected: Vec<usize>,
    },
    #[error("{path}: {name} has dtype {dtype:?}; weights must be floating point")]
    Dtype {
        path: PathBuf,
        name: String,
        dtype: candle_core::DType,
    },
    #[error("the network has no variable {name} (shape {expected:?}) for {path}")]
    NoVariable {
        path: PathBuf,
        name: String,
        expected: Vec<usize>,
    },
    #[error("the checkpoint has no tensor {name} for {file}")]
    NotInCheckpoint { file: &'static str, name: String },
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// Up to eight names, then how many more.
pub(super) fn name_list(names: &[String]) -> String {
    const SHOWN: usize = 8;
    let mut s = names
        .iter()
        .take(SHOWN)
        .cloned()
        .collect::<Vec<_>>()
        .join(", ");
    if names.len() > SHOWN {
        s.push_str(&format!(" and {} more", names.len() - SHOWN));
    }
    s
}
