//! The checks of a prediction exchange, written once for every way a prediction is held (f32 maps in memory
//! here, the wire's f16 bytes in the API crate): one prediction's layout and values on their own, and the two
//! predictions of one exchange against each other.

/// What a prediction says about itself: its step, its samples and the size of its maps.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Header<'a> {
    pub step: u64,
    pub sample_ids: &'a [String],
    pub batch: u64,
    pub height: u64,
    pub width: u64,
}

/// One map's values as a prediction holds them.
pub trait MapValues {
    /// The element type, as messages name it.
    const DTYPE: &'static str;
    /// Bytes of one value.
    const VALUE_BYTES: u64;
    /// Length of the map in bytes.
    fn byte_len(&self) -> usize;
    /// Index and value of the first value that is not finite or, with `positive`, not above zero.
    fn first_bad(&self, positive: bool) -> Option<(usize, f32)>;
}

impl MapValues for [f32] {
    const DTYPE: &'static str = "f32";
    const VALUE_BYTES: u64 = 4;

    fn byte_len(&self) -> usize {
        std::mem::size_of_val(self)
    }

    fn first_bad(&self, positive: bool) -> Option<(usize, f32)> {
        self.iter()
            .position(|v| !v.is_finite() || (positive && *v <= 0.0))
            .map(|i| (i, self[i]))
    }
}

/// Why one prediction is not well formed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum LayoutError {
    #[error("{ids} sample ids for a batch of {batch}")]
    SampleIds { ids: usize, batch: u64 },
    #[error("{batch}x{height}x{width} {dtype} maps are larger than this machine can address")]
    TooLarge {
        batch: u64,
        height: u64,
        width: u64,
        dtype: &'static str,
    },
    #[error("{map} has {len} bytes, expected {batch}x{height}x{width} {dtype} = {want}")]
    Length {
        map: &'static str,
        len: usize,
        batch: u64,
        height: u64,
        width: u64,
        dtype: &'static str,
        want: usize,
    },
    #[error("depth value {value} at index {index} is not a positive finite number")]
    Depth { index: usize, value: f32 },
    #[error("log σ value {value} at index {index} is not finite")]
    LogSigma { index: usize, value: f32 },
    #[error("signal mask has {len} bytes, expected 0 or {want}")]
    Signal { len: usize, want: usize },
}

/// The layout and values of one prediction: one sample id per sample, both maps `batch × height × width`
/// values long (the product computed with checked arithmetic: the sizes may come from an untrusted peer),
/// finite values, positive depth.
pub fn check_maps<M: MapValues + ?Sized>(
    header: &Header<'_>,
    depth: &M,
    log_sigma: &M,
) -> Result<(), LayoutError> {
    let Header {
        batch,
        height,
        width,
        ..
    } = *header;
    if usize::try_from(batch).ok() != Some(header.sample_ids.len()) {
        return Err(LayoutError::SampleIds {
            ids: header.sample_ids.len(),
            batch,
        });
    }
    let want = batch
        .checked_mul(height)
        .and_then(|n| n.checked_mul(width))
        .and_then(|n| n.checked_mul(M::VALUE_BYTES))
        .and_then(|n| usize::try_from(n).ok())
        .ok_or(LayoutError::TooLarge {
            batch,
            height,
            width,
            dtype: M::DTYPE,
        })?;
    for (map, len) in [("depth", depth.byte_len()), ("log σ", log_sigma.byte_len())] {
        if len != want {
            return Err(LayoutError::Length {
                map,
                len,
                batch,
                height,
                width,
                dtype: M::DTYPE,
                want,
            });
        }
    }
    if let Some((index, value)) = depth.first_bad(true) {
        return Err(LayoutError::Depth { index, value });
    }
    if let Some((index, value)) = log_sigma.first_bad(false) {
        return Err(LayoutError::LogSigma { index, value });
    }
    Ok(())
}

/// Two predictions of one exchange that do not describe the same samples at the same step and size.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{what}: {first}, {second}")]
pub struct PairMismatch {
    /// What differs ("steps differ", "sample ids differ at index 3", …).
    pub what: String,
    /// The first prediction's value, after its name.
    pub first: String,
    pub second: String,
}

/// Longest sample id an error shows (ids come from the peer).
const SHOWN_ID_CHARS: usize = 96;

fn shown_id(id: &str) -> String {
    match id.char_indices().nth(SHOWN_ID_CHARS) {
        Some((end, _)) => format!("{:?}…", &id[..end]),
        None => format!("{id:?}"),
    }
}

impl Header<'_> {
    /// Both predictions of an exchange must be of the same step, size and samples; `names` say whose each
    /// one is in the error (`self` first).
    pub fn check_pair(&self, other: &Header<'_>, names: [&str; 2]) -> Result<(), PairMismatch> {
        let [a, b] = names;
        let differ = |what: String, first: String, second: String| {
            Err(PairMismatch {
                what,
                first: format!("{a} {first}"),
                second: format!("{b} {second}"),
            })
        };
        if self.step != other.step {
            return differ(
                "steps differ".into(),
                self.step.to_string(),
                other.step.to_string(),
            );
        }
        let shape = |h: &Header<'_>| format!("{}x{}x{}", h.batch, h.height, h.width);
        if (self.batch, self.height, self.width) != (other.batch, other.height, other.width) {
            return differ("shapes differ".into(), shape(self), shape(other));
        }
        if self.sample_ids.len() != other.sample_ids.len() {
            return differ(
                "sample id counts differ".into(),
                self.sample_ids.len().to_string(),
                other.sample_ids.len().to_string(),
            );
        }
        if let Some(i) = self
            .sample_ids
            .iter()
            .zip(other.sample_ids)
            .position(|(x, y)| x != y)
        {
            return differ(
                format!("sample ids differ at index {i}"),
                shown_id(&self.sample_ids[i]),
                shown_id(&other.sample_ids[i]),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ids(n: usize) -> Vec<String> {
        (0..n).map(|i| format!("drive {i} l")).collect()
    }

    fn header(ids: &[String], h: u64, w: u64) -> Header<'_> {
        Header {
            step: 2,
            sample_ids: ids,
            batch: ids.len() as u64,
            height: h,
            width: w,
        }
    }

    #[test]
    fn f32_maps_are_checked_for_count_length_and_values() {
        let two = ids(2);
        let h = header(&two, 2, 3);
        let good = vec![1.5f32; 12];
        check_maps(&h, good.as_slice(), good.as_slice()).unwrap();

        let one_id = Header {
            batch: 2,
            ..header(&two[..1], 2, 3)
        };
        let e = check_maps(&one_id, good.as_slice(), good.as_slice()).unwrap_err();
        assert_eq!(e.to_string(), "1 sample ids for a batch of 2");

        let e = check_maps(&h, &good[..11], good.as_slice()).unwrap_err();
        assert_eq!(e.to_string(), "depth has 44 bytes, expected 2x2x3 f32 = 48");
        let mut bad = good.clone();
        bad[7] = 0.0;
        let e = check_maps(&h, bad.as_slice(), good.as_slice()).unwrap_err();
        assert_eq!(
            e,
            LayoutError::Depth {
                index: 7,
                value: 0.0
            }
        );
        let mut nan = good.clone();
        nan[4] = f32::NAN;
        let e = check_maps(&h, good.as_slice(), nan.as_slice()).unwrap_err();
        assert!(matches!(e, LayoutError::LogSigma { index: 4, .. }), "{e}");
        // log σ may be negative or zero
        let ls = vec![-3.0f32; 12];
        check_maps(&h, good.as_slice(), ls.as_slice()).unwrap();
    }

    #[test]
    fn sizes_that_overflow_are_refused_not_wrapped() {
        let one = ids(1);
        let e = check_maps(&header(&one, u64::MAX / 2, 3), &[][..] as &[f32], &[][..]).unwrap_err();
        assert!(matches!(e, LayoutError::TooLarge { .. }), "{e}");
    }

    #[test]
    fn the_pair_check_names_what_differs_and_whose_it_is() {
        let a = ids(3);
        let mut b = ids(3);
        let h = header(&a, 4, 5);
        h.check_pair(&header(&a, 4, 5), ["sup", "unsup"]).unwrap();

        let later = Header { step: 3, ..h };
        let e = later.check_pair(&h, ["peer", "ours"]).unwrap_err();
        assert_eq!(e.to_string(), "steps differ: peer 3, ours 2");

        let e = h
            .check_pair(&header(&a, 4, 6), ["sup", "unsup"])
            .unwrap_err();
        assert_eq!(e.to_string(), "shapes differ: sup 3x4x5, unsup 3x4x6");

        b[1] = "x".repeat(500);
        let e = h
            .check_pair(&header(&b, 4, 5), ["sup", "unsup"])
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("sample ids differ at index 1: sup \"drive 1 l\", unsup \"xxx"),
            "{e}"
        );
        assert!(e.len() < 200, "a long id is cut: {e}");

        let short = Header {
            batch: 3,
            ..header(&a[..2], 4, 5)
        };
        let e = h.check_pair(&short, ["sup", "unsup"]).unwrap_err();
        assert_eq!(e.to_string(), "sample id counts differ: sup 3, unsup 2");
    }
}
