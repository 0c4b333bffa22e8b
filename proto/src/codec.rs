//! The one f16 codec of the exchanged maps: f32 values as IEEE 754 half precision, little-endian (the wire's
//! `DTYPE_F16`), and back; and those bytes seen as map values by the exchange's checks, without decoding.

use bytes::Bytes;
use half::slice::HalfFloatSliceExt;
use mdd_common::peer::MapValues;

/// f32 values as f16 little-endian bytes (rounded to nearest, ties to even; beyond ±65504 they become ±∞).
pub fn encode_f16(values: &[f32]) -> Bytes {
    let mut halves = vec![half::f16::ZERO; values.len()];
    halves.convert_from_f32_slice(values);
    let mut out = Vec::with_capacity(values.len() * 2);
    for h in halves {
        out.extend_from_slice(&h.to_le_bytes());
    }
    out.into()
}

/// A byte string that is not a whole number of f16 values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{len} bytes are not a whole number of 2-byte f16 values")]
pub struct OddLength {
    pub len: usize,
}

/// The inverse of [`encode_f16`].
pub fn decode_f16(bytes: &[u8]) -> Result<Vec<f32>, OddLength> {
    if !bytes.len().is_multiple_of(2) {
        return Err(OddLength { len: bytes.len() });
    }
    Ok(decode_whole(bytes))
}

/// [`decode_f16`] of bytes already known to be of even length.
pub(crate) fn decode_whole(bytes: &[u8]) -> Vec<f32> {
    let halves: Vec<half::f16> = bytes
        .chunks_exact(2)
        .map(|c| half::f16::from_le_bytes([c[0], c[1]]))
        .collect();
    let mut out = vec![0f32; halves.len()];
    halves.convert_to_f32_slice(&mut out);
    out
}

/// f16 little-endian bytes as the values of a map, for [`mdd_common::peer::check_maps`]: the checks look
/// at the bits, nothing is decoded.
#[derive(Clone, Copy, Debug)]
pub struct F16Map<'a>(pub &'a [u8]);

const EXPONENT: u16 = 0x7c00;
const SIGN: u16 = 0x8000;

impl MapValues for F16Map<'_> {
    const DTYPE: &'static str = "f16";
    const VALUE_BYTES: u64 = 2;

    fn byte_len(&self) -> usize {
        self.0.len()
    }

    fn first_bad(&self, positive: bool) -> Option<(usize, f32)> {
        // Infinity and NaN have every exponent bit set; a positive value has no sign bit and is not ±0.
        let bad = |bits: u16| {
            bits & EXPONENT == EXPONENT || (positive && (bits & SIGN != 0 || bits == 0))
        };
        self.0
            .chunks_exact(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]))
            .position(bad)
            .map(|i| {
                (
                    i,
                    half::f16::from_le_bytes([self.0[2 * i], self.0[2 * i + 1]]).to_f32(),
                )
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_round_trip_keeps_three_significant_digits_in_little_endian_order() {
        let v = [0.1f32, 1.0, 12.345, 80.0, -2.5, 1e-3, 0.0];
        let bytes = encode_f16(&v);
        assert_eq!(bytes.len(), 2 * v.len());
        let back = decode_f16(&bytes).unwrap();
        for (a, b) in v.iter().zip(&back) {
            assert!((a - b).abs() <= a.abs() * 1e-3, "{a} -> {b}");
        }
        assert_eq!(encode_f16(&[1.0]).as_ref(), &[0x00, 0x3c], "1.0 is 0x3c00");
        assert_eq!(
            encode_f16(&[-2.0]).as_ref(),
            &[0x00, 0xc0],
            "-2.0 is 0xc000"
        );
        // Values past f16's range saturate to infinity, which the checks then refuse.
        assert_eq!(
            decode_f16(&encode_f16(&[1e6])).unwrap(),
            vec![f32::INFINITY]
        );
        assert!(decode_f16(&[]).unwrap().is_empty());
    }

    #[test]
    fn an_odd_byte_count_is_refused() {
        let e = decode_f16(&[0x00, 0x3c, 0x00]).unwrap_err();
        assert_eq!(e, OddLength { len: 3 });
        assert!(e.to_string().contains("3 bytes"), "{e}");
    }

    #[test]
    fn the_bit_checks_agree_with_the_decoded_values() {
        let specials = [
            half::f16::NAN,
            half::f16::INFINITY,
            half::f16::NEG_INFINITY,
            half::f16::ZERO,
            half::f16::NEG_ZERO,
            half::f16::MIN_POSITIVE_SUBNORMAL,
            half::f16::MAX,
            half::f16::from_f32(-1.0),
        ];
        for h in specials {
            let bytes = h.to_le_bytes();
            let v = h.to_f32();
            let map = F16Map(&bytes);
            assert_eq!(map.first_bad(false).is_some(), !v.is_finite(), "{v}");
            assert_eq!(
                map.first_bad(true).is_some(),
                !(v.is_finite() && v > 0.0),
                "{v}"
            );
        }
        let bytes = encode_f16(&[1.0, 2.0, f32::NAN, 3.0]);
        let (i, v) = F16Map(&bytes).first_bad(false).unwrap();
        assert!(i == 2 && v.is_nan());
    }
}
