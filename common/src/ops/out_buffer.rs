//! Output buffers of the CPU kernels. A custom op's `cpu_fwd` / `bwd` runs on the calling thread,
//! so a `vec![0.0; n]` for its result is a serial `memset` while rayon's threads wait: in a
//! profile of the 640×192 b1 sup step the calling thread spent 48 ms a step in `memset`, five
//! sixths of it on our ops' results, the rest on candle's zeros in `backward` (freed memory is
//! reused, so `calloc` cannot skip the zeroing). A kernel that writes every element of its result
//! takes an [`unfilled`] buffer and writes it through `MaybeUninit`; one that adds into its result
//! takes [`zeros`], zero-filled by the rayon threads when it is large.

use super::cpu_kernel::Real;
use rayon::prelude::*;
use std::mem::MaybeUninit;

/// `n` elements not yet written, for a kernel that writes every one of them (then [`filled`]).
pub(crate) fn unfilled<T>(n: usize) -> Box<[MaybeUninit<T>]> {
    Box::new_uninit_slice(n)
}

/// Writes `src` into the unwritten slots `dst` (of the same length; panics otherwise) and returns
/// them as the written slice (`<[MaybeUninit<T>]>::write_copy_of_slice`, which needs Rust 1.93).
pub(crate) fn write_slice<'a, T: Copy>(dst: &'a mut [MaybeUninit<T>], src: &[T]) -> &'a mut [T] {
    assert_eq!(dst.len(), src.len(), "write_slice: lengths differ");
    for (d, &s) in dst.iter_mut().zip(src) {
        d.write(s);
    }
    // SAFETY: every element of `dst` was written above, and `MaybeUninit<T>` has `T`'s layout.
    unsafe { &mut *(std::ptr::from_mut(dst) as *mut [T]) }
}

/// The buffer of [`unfilled`] once every element is written.
///
/// # Safety
/// Every element of `buf` has been written.
pub(crate) unsafe fn filled<T>(buf: Box<[MaybeUninit<T>]>) -> Vec<T> {
    // SAFETY: the caller guarantees that every element is initialised.
    unsafe { buf.assume_init() }.into_vec()
}

/// Below this many elements a buffer is zero-filled on the calling thread.
const PARALLEL_MIN: usize = 1 << 16;

/// `n` zeros; large buffers zero-filled in parallel.
pub(crate) fn zeros<T: Real>(n: usize) -> Vec<T> {
    if n < PARALLEL_MIN {
        return vec![T::ZERO; n];
    }
    let mut v = Vec::with_capacity(n);
    v.par_extend(rayon::iter::repeat_n(T::ZERO, n).with_min_len(PARALLEL_MIN / 4));
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unfilled_buffer_written_in_pieces() {
        let mut buf = unfilled::<f32>(10);
        let (a, b) = buf.split_at_mut(4);
        let a = write_slice(a, &[1.0, 2.0, 3.0, 4.0]);
        a[0] += 1.0;
        for (i, v) in b.iter_mut().enumerate() {
            v.write(i as f32);
        }
        // SAFETY: both pieces, all 10 elements, were written above.
        let v = unsafe { filled(buf) };
        assert_eq!(v, [2.0, 2.0, 3.0, 4.0, 0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
    }

    #[test]
    #[should_panic(expected = "lengths differ")]
    fn a_slice_of_another_length_is_refused() {
        let mut buf = unfilled::<f32>(3);
        write_slice(&mut buf, &[1.0, 2.0]);
    }

    #[test]
    fn zeros_of_any_size() {
        for n in [
            0,
            1,
            17,
            PARALLEL_MIN - 1,
            PARALLEL_MIN,
            3 * PARALLEL_MIN + 5,
        ] {
            let v: Vec<f32> = zeros(n);
            assert_eq!(v.len(), n);
            assert!(v.iter().all(|&x| x == 0.0 && x.is_sign_positive()));
            let v: Vec<f64> = zeros(n);
            assert_eq!(v.len(), n);
            assert!(v.iter().all(|&x| x == 0.0));
        }
    }
}
