//! A prediction as it travels, checked: the wire message whose layout and values passed the exchange's one
//! check (`mdd_common::peer::check_maps`, run on the f16 bytes), so that the coordinator can forward and keep
//! the bytes without decoding them, and a worker decodes them knowing they are whole.

use crate::codec::{self, F16Map};
use crate::pb;
use bytes::Bytes;
use mdd_common::peer::{check_maps, check_signal, Header, LayoutError, Prediction};

/// Why a wire prediction was refused.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PredictionError {
    #[error("dtype {0} is not DTYPE_F16, the only one accepted")]
    Dtype(i32),
    #[error(transparent)]
    Layout(#[from] LayoutError),
}

/// A [`pb::Prediction`] that passed [`CheckedPrediction::check`]; its fields can be read, not changed.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckedPrediction(pb::Prediction);

impl CheckedPrediction {
    /// The one check of a prediction from the network: f16 maps, one sample id per sample, both maps
    /// `batch × height × width × 2` bytes long (checked arithmetic), finite values and positive depth, and a
    /// signal mask that is empty or one bit per pixel.
    pub fn check(p: pb::Prediction) -> Result<CheckedPrediction, PredictionError> {
        if p.dtype != pb::Dtype::F16 as i32 {
            return Err(PredictionError::Dtype(p.dtype));
        }
        check_maps(&header(&p), &F16Map(&p.depth), &F16Map(&p.log_sigma))?;
        // The maps passed: their byte length is the checked pixel count times 2.
        check_signal(p.signal.len(), p.depth.len() / 2)?;
        Ok(CheckedPrediction(p))
    }

    /// Step, samples and size, for the pair check of an exchange ([`Header::check_pair`]).
    pub fn header(&self) -> Header<'_> {
        header(&self.0)
    }

    pub fn step(&self) -> u64 {
        self.0.step
    }

    pub fn sample_ids(&self) -> &[String] {
        &self.0.sample_ids
    }

    pub fn batch(&self) -> u32 {
        self.0.batch
    }

    pub fn height(&self) -> u32 {
        self.0.height
    }

    pub fn width(&self) -> u32 {
        self.0.width
    }

    /// Depth in metres, f16 little-endian, `batch × height × width`.
    pub fn depth(&self) -> &Bytes {
        &self.0.depth
    }

    /// log σ, same layout.
    pub fn log_sigma(&self) -> &Bytes {
        &self.0.log_sigma
    }

    /// The maps as f32, for the trainer.
    pub fn decode(&self) -> Prediction {
        let p = &self.0;
        Prediction {
            step: p.step,
            sample_ids: p.sample_ids.clone(),
            batch: p.batch as usize,
            height: p.height as usize,
            width: p.width as usize,
            depth: codec::decode_whole(&p.depth),
            log_sigma: codec::decode_whole(&p.log_sigma),
            signal: p.signal.to_vec(),
        }
    }

    /// Depth and log σ of the first sample as f32, row-major; `None` when the maps hold no value.
    pub fn first_sample(&self) -> Option<(Vec<f32>, Vec<f32>)> {
        let p = &self.0;
        // The check made sure that batch × height × width × 2 bytes exist, so one sample's bytes fit.
        let bytes = (p.height as usize)
            .checked_mul(p.width as usize)?
            .checked_mul(2)?;
        if p.batch == 0 || bytes == 0 {
            return None;
        }
        let first = |b: &Bytes| b.get(..bytes).map(codec::decode_whole);
        Some((first(&p.depth)?, first(&p.log_sigma)?))
    }

    /// The first sample alone, in buffers of its own (so that keeping it does not keep the whole batch's
    /// bytes alive); itself when it holds one sample or none.
    pub fn first_sample_only(&self) -> CheckedPrediction {
        let p = &self.0;
        let Some(bytes) = (p.height as usize)
            .checked_mul(p.width as usize)
            .and_then(|n| n.checked_mul(2))
        else {
            return self.clone();
        };
        if p.batch <= 1 {
            return self.clone();
        }
        // The check made sure that batch × height × width × 2 bytes exist, so one sample's bytes fit.
        let copy = |b: &Bytes| Bytes::copy_from_slice(&b[..bytes.min(b.len())]);
        CheckedPrediction(pb::Prediction {
            step: p.step,
            sample_ids: p.sample_ids.iter().take(1).cloned().collect(),
            batch: 1,
            height: p.height,
            width: p.width,
            dtype: p.dtype,
            depth: copy(&p.depth),
            log_sigma: copy(&p.log_sigma),
            // The signal mask is for the distillation loss, not for pictures: a view keeps none.
            signal: Bytes::new(),
        })
    }

    pub fn into_inner(self) -> pb::Prediction {
        self.0
    }
}

fn header(p: &pb::Prediction) -> Header<'_> {
    Header {
        step: p.step,
        sample_ids: &p.sample_ids,
        batch: p.batch.into(),
        height: p.height.into(),
        width: p.width.into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::encode_f16;

    #[test]
    fn the_first_sample_alone_is_a_checked_prediction_of_its_own() {
        let depth: Vec<f32> = (1..=12).map(|v| v as f32).collect();
        let p = CheckedPrediction::check(pb::Prediction {
            step: 3,
            sample_ids: vec!["a".into(), "b".into()],
            batch: 2,
            height: 2,
            width: 3,
            dtype: pb::Dtype::F16 as i32,
            depth: encode_f16(&depth),
            log_sigma: encode_f16(&[0.5; 12]),
            signal: Default::default(),
        })
        .unwrap();
        let one = p.first_sample_only();
        assert_eq!((one.batch(), one.height(), one.width()), (1, 2, 3));
        assert_eq!(one.sample_ids(), ["a".to_string()]);
        assert_eq!(one.depth().len(), 12);
        assert_eq!(one.decode().depth, depth[..6].to_vec());
        assert_eq!(one.first_sample(), p.first_sample());
        // It passes the check on its own.
        CheckedPrediction::check(one.clone().into_inner()).unwrap();
        assert_eq!(one.first_sample_only(), one);
    }
}
