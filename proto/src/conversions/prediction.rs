//! `Prediction` ↔ `pb::Prediction` (f32 maps ↔ the one f16 codec) and `pb::Prediction` → `CheckedPrediction`
//! (the one check), with the refusals as INVALID_ARGUMENT statuses.

use crate::codec::encode_f16;
use crate::pb;
use crate::prediction::{CheckedPrediction, PredictionError};
use mdd_common::peer::Prediction;
use tonic::Status;

/// A size that does not fit the wire's u32 saturates, and the prediction then fails the check.
fn wire_size(n: usize) -> u32 {
    u32::try_from(n).unwrap_or(u32::MAX)
}

impl From<&Prediction> for pb::Prediction {
    fn from(p: &Prediction) -> pb::Prediction {
        pb::Prediction {
            step: p.step,
            sample_ids: p.sample_ids.clone(),
            batch: wire_size(p.batch),
            height: wire_size(p.height),
            width: wire_size(p.width),
            dtype: pb::Dtype::F16 as i32,
            depth: encode_f16(&p.depth),
            log_sigma: encode_f16(&p.log_sigma),
            signal: p.signal.clone().into(),
        }
    }
}

impl From<PredictionError> for Status {
    fn from(e: PredictionError) -> Status {
        Status::invalid_argument(format!("prediction: {e}"))
    }
}

impl TryFrom<pb::Prediction> for CheckedPrediction {
    type Error = Status;

    fn try_from(p: pb::Prediction) -> Result<CheckedPrediction, Status> {
        Ok(CheckedPrediction::check(p)?)
    }
}

impl From<CheckedPrediction> for pb::Prediction {
    fn from(p: CheckedPrediction) -> pb::Prediction {
        p.into_inner()
    }
}

impl TryFrom<pb::Prediction> for Prediction {
    type Error = Status;

    fn try_from(p: pb::Prediction) -> Result<Prediction, Status> {
        Ok(CheckedPrediction::try_from(p)?.decode())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::decode_f16;
    use mdd_common::peer::LayoutError;
    use tonic::Code;

    fn ours() -> Prediction {
        Prediction {
            step: 7,
            sample_ids: vec!["2011_09_26 5 l".into(), "2011_09_26 6 r".into()],
            batch: 2,
            height: 2,
            width: 3,
            depth: (1..=12).map(|d| d as f32 * 0.75).collect(),
            log_sigma: (0..12).map(|s| s as f32 * 0.1 - 0.5).collect(),
            signal: vec![0b1010_0101, 0b0000_1001],
        }
    }

    fn wire(batch: u32, height: u32, width: u32, value: f32) -> pb::Prediction {
        let n = (batch * height * width) as usize;
        pb::Prediction {
            step: 1,
            sample_ids: (0..batch).map(|i| format!("s {i} l")).collect(),
            batch,
            height,
            width,
            dtype: pb::Dtype::F16 as i32,
            depth: encode_f16(&vec![value; n]),
            log_sigma: encode_f16(&vec![-1.0; n]),
            signal: Default::default(),
        }
    }

    fn refusal(p: pb::Prediction) -> PredictionError {
        CheckedPrediction::check(p).expect_err("must be refused")
    }

    #[test]
    fn a_prediction_round_trips_through_the_wire_as_f16() {
        let p = ours();
        let msg = pb::Prediction::from(&p);
        assert_eq!((msg.batch, msg.height, msg.width), (2, 2, 3));
        assert_eq!(msg.depth.len(), 24);
        assert_eq!(decode_f16(&msg.depth).unwrap()[1], 1.5);
        let back = Prediction::try_from(msg.clone()).unwrap();
        assert_eq!((back.step, &back.sample_ids), (7, &p.sample_ids));
        assert_eq!(back.signal, p.signal, "the signal mask travels as it is");
        for (a, b) in p
            .depth
            .iter()
            .chain(&p.log_sigma)
            .zip(back.depth.iter().chain(&back.log_sigma))
        {
            assert!((a - b).abs() <= 1e-3 * a.abs().max(1.0), "{a} -> {b}");
        }
        let checked = CheckedPrediction::try_from(msg.clone()).unwrap();
        assert_eq!(checked.header(), back.header());
        let (d, s) = checked.first_sample().unwrap();
        assert_eq!((d.len(), s.len()), (6, 6));
        assert_eq!(&d[..], &back.depth[..6]);
        assert_eq!(pb::Prediction::from(checked), msg, "forwarded unchanged");
    }

    #[test]
    fn refusals_name_what_is_wrong_as_invalid_argument() {
        let mut p = wire(2, 2, 3, 5.0);
        p.dtype = 77;
        assert_eq!(refusal(p.clone()), PredictionError::Dtype(77));
        let s = CheckedPrediction::try_from(p).unwrap_err();
        assert_eq!(s.code(), Code::InvalidArgument);
        assert!(
            s.message().starts_with("prediction: dtype 77"),
            "{}",
            s.message()
        );

        let mut p = wire(2, 2, 3, 5.0);
        p.sample_ids.pop();
        assert_eq!(refusal(p).to_string(), "1 sample ids for a batch of 2");

        // An odd byte count is refused by the length check, not decoded.
        let mut p = wire(2, 2, 3, 5.0);
        p.log_sigma = p.log_sigma.slice(1..);
        assert_eq!(
            refusal(p).to_string(),
            "log σ has 23 bytes, expected 2x2x3 f16 = 24"
        );

        let e = refusal(wire(2, 2, 3, 0.0)).to_string();
        assert!(
            e.contains("depth value 0 at index 0 is not a positive finite number"),
            "{e}"
        );
        let e = refusal(wire(2, 2, 3, -1.0)).to_string();
        assert!(e.contains("not a positive finite number"), "{e}");
        let mut p = wire(2, 2, 3, 5.0);
        p.log_sigma = encode_f16(&[
            0.0,
            1.0,
            2.0,
            f32::INFINITY,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        ]);
        assert!(matches!(
            refusal(p),
            PredictionError::Layout(LayoutError::LogSigma { index: 3, .. })
        ));
    }

    #[test]
    fn sizes_whose_product_wraps_are_refused_not_wrapped() {
        // 1 × 65536 × 32768 × 2 bytes is 2^32: in u32 arithmetic it wraps to 0, and empty maps would pass.
        let mut p = wire(1, 1, 1, 5.0);
        (p.height, p.width) = (65536, 32768);
        (p.depth, p.log_sigma) = (Default::default(), Default::default());
        let e = refusal(p).to_string();
        assert_eq!(
            e,
            "depth has 0 bytes, expected 1x65536x32768 f16 = 4294967296"
        );

        // A product past u64 (and so past usize) is too large to address at all.
        let mut p = wire(4, 1, 1, 5.0);
        (p.height, p.width) = (u32::MAX, u32::MAX);
        assert!(matches!(
            refusal(p),
            PredictionError::Layout(LayoutError::TooLarge { batch: 4, .. })
        ));
    }

    #[test]
    fn a_lying_byte_count_is_refused() {
        // Maps of one sample claimed to be of two.
        let mut p = wire(1, 4, 4, 5.0);
        p.batch = 2;
        p.sample_ids.push("s 1 l".into());
        assert_eq!(
            refusal(p).to_string(),
            "depth has 32 bytes, expected 2x4x4 f16 = 64"
        );
        // Longer maps than the shape says are refused too, not cut.
        let mut p = wire(1, 4, 4, 5.0);
        p.height = 2;
        assert_eq!(
            refusal(p).to_string(),
            "depth has 32 bytes, expected 1x2x4 f16 = 16"
        );
        let mut p = wire(1, 4, 4, 5.0);
        p.log_sigma = encode_f16(&[0.0; 15]);
        assert!(refusal(p).to_string().starts_with("log σ has 30 bytes"));
    }

    #[test]
    fn a_signal_mask_of_the_wrong_length_is_refused() {
        // 2×2×3 = 12 pixels: 2 bytes of mask, or none.
        let mut p = wire(2, 2, 3, 5.0);
        p.signal = vec![0xff, 0x0f].into();
        assert!(CheckedPrediction::check(p.clone()).is_ok());
        p.signal = vec![0xff].into();
        assert_eq!(
            refusal(p.clone()).to_string(),
            "signal mask has 1 bytes, expected 0 or 2"
        );
        p.signal = vec![0; 3].into();
        assert!(matches!(
            refusal(p),
            PredictionError::Layout(LayoutError::Signal { len: 3, want: 2 })
        ));
    }

    #[test]
    fn an_empty_batch_passes_and_has_no_first_sample() {
        let p = CheckedPrediction::check(wire(0, 4, 4, 5.0)).unwrap();
        assert!(p.first_sample().is_none());
        assert!(p.decode().depth.is_empty());
    }

    #[test]
    fn sizes_beyond_the_wire_saturate_and_fail_the_check() {
        let mut p = ours();
        p.width = usize::MAX;
        let msg = pb::Prediction::from(&p);
        assert_eq!(msg.width, u32::MAX);
        assert!(CheckedPrediction::try_from(msg).is_err());
    }
}
