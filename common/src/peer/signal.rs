//! The signal mask that travels with a prediction: one bit per pixel, set where the branch had a depth
//! signal of its own (the sup branch: a LiDAR label, or a labelled pixel above it in the same column; the
//! unsup branch: the warped views, not the unwarped identity, gave its minimum reprojection error). The
//! student needs it to measure, and optionally mask, the distillation weight that sits where its teacher
//! learned nothing about depth. Bits are packed eight to a byte, least significant first, row-major over
//! `batch × height × width`; no bytes at all mean "no mask" (every pixel counts as signalled).

use super::check::LayoutError;

/// The bytes of a mask of `n` pixels.
pub fn signal_bytes(n: usize) -> usize {
    n.div_ceil(8)
}

/// `bits` packed, least significant bit first.
pub fn pack_signal(bits: &[bool]) -> Vec<u8> {
    let mut out = vec![0u8; signal_bytes(bits.len())];
    for (i, _) in bits.iter().enumerate().filter(|(_, &b)| b) {
        out[i / 8] |= 1 << (i % 8);
    }
    out
}

/// The first `n` bits of `bytes` (which must hold at least `n`; [`check_signal`] makes sure).
pub fn unpack_signal(bytes: &[u8], n: usize) -> Vec<bool> {
    (0..n)
        .map(|i| bytes.get(i / 8).is_some_and(|b| b & (1 << (i % 8)) != 0))
        .collect()
}

/// A mask of `len` bytes for maps of `pixels` values: empty, or exactly the packed size.
pub fn check_signal(len: usize, pixels: usize) -> Result<(), LayoutError> {
    let want = signal_bytes(pixels);
    if len == 0 || len == want {
        Ok(())
    } else {
        Err(LayoutError::Signal { len, want })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bits_round_trip_least_significant_first() {
        let bits = [
            true, false, false, true, false, false, false, false, true, true,
        ];
        let packed = pack_signal(&bits);
        // Bits 0 and 3 in the first byte (1 + 8), bits 8 and 9 in the second (1 + 2).
        assert_eq!(packed, vec![9, 3]);
        assert_eq!(unpack_signal(&packed, bits.len()), bits);
        assert_eq!(signal_bytes(0), 0);
        assert_eq!(signal_bytes(8), 1);
        assert_eq!(signal_bytes(9), 2);
    }

    #[test]
    fn lengths_other_than_empty_or_packed_are_refused() {
        assert!(check_signal(0, 100).is_ok());
        assert!(check_signal(13, 100).is_ok());
        let e = check_signal(12, 100).unwrap_err().to_string();
        assert_eq!(e, "signal mask has 12 bytes, expected 0 or 13");
        assert!(check_signal(14, 100).is_err());
    }
}
