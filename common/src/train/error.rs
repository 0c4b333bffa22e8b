//! What can go wrong training a branch, one variant per cause: a bad batch, the data, the exchange with the
//! other branch, checkpoints, the pretrained encoder weights, the Monodepth2 initialisation, non-finite
//! losses, evaluation, the thumbnail.

use crate::checkpoint::CheckpointError;
use crate::data::DataError;
use crate::evaluate::EvalError;
use crate::monodepth2::Monodepth2Error;
use crate::peer::PeerError;
use crate::pretrained::PretrainedError;
use crate::viz::VizError;

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A batch the branch cannot train on (missing frames or depth, wrong sizes, non-finite pixels).
    #[error("bad batch: {0}")]
    Batch(String),
    #[error(transparent)]
    Data(#[from] DataError),
    #[error("exchange with the other branch failed: {0}")]
    Peer(#[from] PeerError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// The spec's `model.pretrained` weights could not be loaded into the `encoder` (depth or pose) encoder.
    #[error("model.pretrained ({encoder} encoder): {source}")]
    Pretrained {
        encoder: &'static str,
        #[source]
        source: Box<PretrainedError>,
    },
    /// The spec's `model.init_monodepth2` model files could not be loaded into the networks.
    #[error("model.init_monodepth2: {0}")]
    Monodepth2(Box<Monodepth2Error>),
    #[error("{count} steps had a non-finite loss (limit {limit}); last at step {step}: {terms}")]
    NonFinite {
        count: u32,
        limit: u32,
        step: u64,
        terms: String,
    },
    #[error("evaluation: {0}")]
    Eval(#[from] Box<EvalError>),
    /// The input thumbnail of a metrics step could not be made.
    #[error("thumbnail: {0}")]
    Png(#[from] VizError),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}
