//! Dense matrix products on the CPU through the `gemm` crate (the library candle's own CPU
//! matmul uses), for the hand-written kernels: strided views of slices, bounds checked before
//! the unsafe call, optional accumulation into the destination, and rayon threads inside.

use super::out_buffer::{filled, unfilled};
use rayon::current_num_threads;

/// A matrix view into a slice: element `(i, j)` is `data[i * rs + j * cs]`.
#[derive(Clone, Copy)]
pub(crate) struct View<'a, T> {
    pub data: &'a [T],
    pub rows: usize,
    pub cols: usize,
    pub rs: usize,
    pub cs: usize,
}

impl<'a, T> View<'a, T> {
    /// A row-major `rows × cols` matrix.
    pub fn row_major(data: &'a [T], rows: usize, cols: usize) -> Self {
        View {
            data,
            rows,
            cols,
            rs: cols,
            cs: 1,
        }
    }

    /// The transpose of this view (no copy).
    pub fn t(self) -> Self {
        View {
            data: self.data,
            rows: self.cols,
            cols: self.rows,
            rs: self.cs,
            cs: self.rs,
        }
    }

    /// Whether every element the view addresses lies inside `data`.
    fn in_bounds(&self) -> bool {
        self.rows == 0
            || self.cols == 0
            || (self.rows - 1) * self.rs + (self.cols - 1) * self.cs < self.data.len()
    }
}

/// `dst = a · b` (or `dst += a · b` with `accumulate`), `dst` a row-major `a.rows × b.cols`
/// matrix. Runs on the current rayon pool's threads when the product is large enough.
///
/// Panics if a view addresses memory outside its slice or the shapes disagree (both are
/// programming errors of the calling kernel).
pub(crate) fn matmul<T: 'static + Copy>(
    dst: &mut [T],
    a: View<'_, T>,
    b: View<'_, T>,
    accumulate: bool,
    one: T,
) {
    matmul_with(dst.as_mut_ptr(), dst.len(), a, b, accumulate, one, true)
}

/// `a · b` as a new row-major `a.rows × b.cols` matrix, written by the GEMM without zero-filling
/// it first (the gemm crate reads its destination only when accumulating). Runs on the rayon
/// threads as [`matmul`].
pub(crate) fn product<T: 'static + Copy>(a: View<'_, T>, b: View<'_, T>, one: T) -> Vec<T> {
    let mut dst = unfilled(a.rows * b.cols);
    matmul_with(
        dst.as_mut_ptr().cast::<T>(),
        dst.len(),
        a,
        b,
        false,
        one,
        true,
    );
    // SAFETY: without accumulation the GEMM writes every element of its m × n destination (and
    // with m or n zero there is none).
    unsafe { filled(dst) }
}

/// [`matmul`] on the calling thread only (for kernels that parallelise over tiles themselves).
pub(crate) fn matmul_serial<T: 'static + Copy>(
    dst: &mut [T],
    a: View<'_, T>,
    b: View<'_, T>,
    accumulate: bool,
    one: T,
) {
    matmul_with(dst.as_mut_ptr(), dst.len(), a, b, accumulate, one, false)
}

/// The product into the `dst_len` elements at `dst`, which the caller holds exclusively; they
/// are read only with `accumulate` (and must then be initialised).
fn matmul_with<T: 'static + Copy>(
    dst: *mut T,
    dst_len: usize,
    a: View<'_, T>,
    b: View<'_, T>,
    accumulate: bool,
    one: T,
    threads: bool,
) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert_eq!(b.rows, k, "matmul: inner dimensions differ");
    assert!(dst_len >= m * n, "matmul: destination too small");
    assert!(a.in_bounds() && b.in_bounds(), "matmul: view out of bounds");
    if m == 0 || n == 0 {
        return;
    }
    // Small products lose more to thread hand-off than they gain.
    let parallelism = if threads && current_num_threads() > 1 && m * n * k >= 1 << 15 {
        gemm::Parallelism::Rayon(current_num_threads())
    } else {
        gemm::Parallelism::None
    };
    // The gemm crate is fastest with the destination's contiguous dimension as its row index,
    // so it is given the transposed problem Cᵀ = Bᵀ·Aᵀ (the same memory).
    // SAFETY: every view was checked to lie inside its slice, `dst` holds the m × n result and
    // comes from a `&mut` slice (so cannot alias the inputs); the gemm crate reads it only with
    // `read_dst` (`accumulate`), when the caller's slice is initialised.
    unsafe {
        gemm::gemm(
            n,
            m,
            k,
            dst,
            n as isize,
            1,
            accumulate,
            b.data.as_ptr(),
            b.rs as isize,
            b.cs as isize,
            a.data.as_ptr(),
            a.rs as isize,
            a.cs as isize,
            one,
            one,
            false,
            false,
            false,
            parallelism,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(a: &[f64], b: &[f64], m: usize, k: usize, n: usize) -> Vec<f64> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k).map(|l| a[i * k + l] * b[l * n + j]).sum();
            }
        }
        c
    }

    #[test]
    fn products_transposes_and_accumulation_match_the_definition() {
        let (m, k, n) = (5, 7, 3);
        let a: Vec<f64> = (0..m * k).map(|i| (i as f64 * 0.37).sin()).collect();
        let b: Vec<f64> = (0..k * n).map(|i| (i as f64 * 0.91).cos()).collect();
        let want = naive(&a, &b, m, k, n);
        let mut c = vec![0.0; m * n];
        matmul(
            &mut c,
            View::row_major(&a, m, k),
            View::row_major(&b, k, n),
            false,
            1.0,
        );
        for (g, w) in c.iter().zip(&want) {
            assert!((g - w).abs() < 1e-12);
        }
        // bᵀ stored as n × k, viewed transposed.
        let bt: Vec<f64> = (0..n * k).map(|i| b[(i % k) * n + i / k]).collect();
        let mut c2 = vec![1.0; m * n];
        matmul(
            &mut c2,
            View::row_major(&a, m, k),
            View::row_major(&bt, n, k).t(),
            true,
            1.0,
        );
        for (g, w) in c2.iter().zip(&want) {
            assert!((g - (w + 1.0)).abs() < 1e-12);
        }
    }

    #[test]
    fn a_product_into_an_unwritten_destination() {
        let (m, k, n) = (4, 6, 9);
        let a: Vec<f64> = (0..m * k).map(|i| (i as f64 * 0.37).sin()).collect();
        let b: Vec<f64> = (0..k * n).map(|i| (i as f64 * 0.91).cos()).collect();
        let c = product(View::row_major(&a, m, k), View::row_major(&b, k, n), 1.0);
        assert_eq!(c.len(), m * n);
        for (g, w) in c.iter().zip(&naive(&a, &b, m, k, n)) {
            assert!((g - w).abs() < 1e-12);
        }
    }

    #[test]
    #[should_panic(expected = "out of bounds")]
    fn a_view_past_its_slice_is_refused() {
        let a = vec![0.0f32; 5];
        let mut c = vec![0.0f32; 4];
        matmul(
            &mut c,
            View::row_major(&a, 2, 3),
            View::row_major(&a, 3, 2),
            false,
            1.0,
        );
    }
}
