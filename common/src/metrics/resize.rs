//! Bilinear resize of a single-channel `f32` map with OpenCV's `cv2.resize(…, INTER_LINEAR)` semantics.

use super::error::MetricsError;
use super::map_view::MapView;

/// The two source taps and weights of one destination coordinate along one axis.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Tap {
    /// First source index.
    i0: usize,
    /// Second source index (equal to `i0` where the coordinate was clamped).
    i1: usize,
    /// Weight of `i0`.
    w0: f32,
    /// Weight of `i1`.
    w1: f32,
    /// The coordinate fell outside `[0, n_src − 1)`: the value is the source value at `i0` as is.
    clamped: bool,
}

fn taps(src_len: usize, dst_len: usize) -> Vec<Tap> {
    let inv_scale = dst_len as f64 / src_len as f64;
    let scale = 1.0 / inv_scale;
    (0..dst_len)
        .map(|d| {
            let f = ((d as f64 + 0.5) * scale - 0.5) as f32;
            let s = f.floor();
            let frac = f - s;
            let s = s as i64;
            if s < 0 {
                Tap {
                    i0: 0,
                    i1: 0,
                    w0: 1.0,
                    w1: 0.0,
                    clamped: true,
                }
            } else if s as usize >= src_len - 1 {
                Tap {
                    i0: src_len - 1,
                    i1: src_len - 1,
                    w0: 1.0,
                    w1: 0.0,
                    clamped: true,
                }
            } else {
                let i0 = s as usize;
                Tap {
                    i0,
                    i1: i0 + 1,
                    w0: 1.0 - frac,
                    w1: frac,
                    clamped: false,
                }
            }
        })
        .collect()
}

fn apply(tap: &Tap, v0: f32, v1: f32) -> f32 {
    if tap.clamped {
        v0
    } else {
        v0 * tap.w0 + v1 * tap.w1
    }
}

/// Resizes `src` to `dst_width × dst_height` as `cv2.resize(src, (dst_width, dst_height))` does
/// (bilinear, half-pixel centres, clamped source coordinates). Returns the row-major result.
///
/// Monodepth2's evaluation resizes the predicted disparity to the ground truth's size with
/// `cv2.resize(pred_disp, (W_gt, H_gt))`, whose default is `INTER_LINEAR`. For a destination column
/// `dx`, OpenCV computes, in `f64` and then rounds to `f32`,
/// `fx = (dx + 0.5)·scale_x − 0.5` with `scale_x = 1/(W_dst/W_src)` (half-pixel centres),
/// `sx = floor(fx)` and the weight `fx − sx`. A source index before the first column becomes
/// column 0 with weight 0; one at or after the last column becomes the last column with weight 0:
/// the source coordinate is clamped to `[0, W_src − 1]`. Rows work the same way. The horizontal
/// pass runs first, in `f32`, then the vertical one. (For an exact 2× reduction in both directions
/// OpenCV switches to `INTER_AREA`, whose 2×2 mean equals this interpolation up to rounding.)
///
/// Checked against opencv-python 5.1 on random maps (192×640 → 375×1242, 96×320 → 370×1224 and
/// small odd sizes): equal to OpenCV's own code within 6e-8. The pip wheels route large `f32`
/// resizes through Intel IPP by default, which differs from OpenCV's own code by up to 3e-5 on
/// values in [0, 1] (`cv2.ipp.setUseIPP(False)` removes the difference); that moves the depth
/// metrics by about 1e-6, far below the 3 decimals they are reported with.
pub fn resize_inter_linear(
    src: MapView<'_>,
    dst_width: usize,
    dst_height: usize,
) -> Result<Vec<f32>, MetricsError> {
    if dst_width == 0 || dst_height == 0 {
        return Err(MetricsError::ZeroSize {
            what: "resize target",
            width: dst_width,
            height: dst_height,
        });
    }
    let (sw, sh) = (src.width(), src.height());
    if sw == dst_width && sh == dst_height {
        return Ok(src.data().to_vec());
    }
    let xs = taps(sw, dst_width);
    let ys = taps(sh, dst_height);

    // Horizontal pass over every source row.
    let data = src.data();
    let mut rows = vec![0.0f32; sh * dst_width];
    for (row_in, row_out) in data.chunks_exact(sw).zip(rows.chunks_exact_mut(dst_width)) {
        for (out, tap) in row_out.iter_mut().zip(&xs) {
            *out = apply(tap, row_in[tap.i0], row_in[tap.i1]);
        }
    }

    // Vertical pass.
    let mut dst = vec![0.0f32; dst_width * dst_height];
    for (row_out, tap) in dst.chunks_exact_mut(dst_width).zip(&ys) {
        let r0 = &rows[tap.i0 * dst_width..(tap.i0 + 1) * dst_width];
        let r1 = &rows[tap.i1 * dst_width..(tap.i1 + 1) * dst_width];
        for ((out, &v0), &v1) in row_out.iter_mut().zip(r0).zip(r1) {
            *out = apply(tap, v0, v1);
        }
    }
    Ok(dst)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_close(got: &[f32], want: &[f32]) {
        assert_eq!(got.len(), want.len());
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!(
                (g - w).abs() <= 1e-5 * w.abs().max(1.0),
                "index {i}: got {g}, want {w}"
            );
        }
    }

    #[test]
    fn upsample_2x2_to_5x3_by_hand() {
        // Source rows [0, 10] and [20, 30]; target width 5, height 3.
        // Columns: scale_x = 2/5 = 0.4, fx = (dx + 0.5)·0.4 − 0.5 = −0.3, 0.1, 0.5, 0.9, 1.3.
        //   −0.3 < 0 → column 0; 1.3 ≥ W − 1 = 1 → column 1; the rest interpolate.
        //   Row [0, 10] becomes [0, 1, 5, 9, 10]; row [20, 30] becomes [20, 21, 25, 29, 30].
        // Rows: scale_y = 2/3, fy = (dy + 0.5)·2/3 − 0.5 = −1/6, 0.5, 7/6.
        //   −1/6 → row 0; 0.5 → mean of the rows; 7/6 ≥ 1 → row 1.
        let src = [0.0, 10.0, 20.0, 30.0];
        let out = resize_inter_linear(MapView::new("src", &src, 2, 2).unwrap(), 5, 3).unwrap();
        #[rustfmt::skip]
        let want = [
            0.0, 1.0, 5.0, 9.0, 10.0,
            10.0, 11.0, 15.0, 19.0, 20.0,
            20.0, 21.0, 25.0, 29.0, 30.0,
        ];
        assert_close(&out, &want);
    }

    #[test]
    fn downsample_4_to_3_by_hand() {
        // One row [0, 3, 6, 12] to width 3: scale 4/3, fx = (dx + 0.5)·4/3 − 0.5 = 1/6, 1.5, 17/6.
        //   1/6:  0 + (3 − 0)·1/6   = 0.5
        //   1.5:  3 + (6 − 3)·0.5   = 4.5
        //   17/6: 6 + (12 − 6)·5/6  = 11
        let src = [0.0, 3.0, 6.0, 12.0];
        let out = resize_inter_linear(MapView::new("src", &src, 4, 1).unwrap(), 3, 1).unwrap();
        assert_close(&out, &[0.5, 4.5, 11.0]);
    }

    #[test]
    fn downsample_by_two_is_the_2x2_block_mean() {
        // fx = (dx + 0.5)·2 − 0.5 = 2·dx + 0.5: the mean of columns 2dx and 2dx + 1, same for rows.
        #[rustfmt::skip]
        let src = [
            1.0, 3.0, 5.0, 7.0,
            5.0, 7.0, 9.0, 11.0,
            0.0, 0.0, 2.0, 2.0,
            4.0, 8.0, 6.0, 6.0,
        ];
        let out = resize_inter_linear(MapView::new("src", &src, 4, 4).unwrap(), 2, 2).unwrap();
        // Blocks: (1+3+5+7)/4 = 4, (5+7+9+11)/4 = 8, (0+0+4+8)/4 = 3, (2+2+6+6)/4 = 4.
        assert_close(&out, &[4.0, 8.0, 3.0, 4.0]);
    }

    #[test]
    fn single_pixel_and_same_size_are_copies() {
        let one = [2.5];
        let out = resize_inter_linear(MapView::new("src", &one, 1, 1).unwrap(), 3, 2).unwrap();
        assert_close(&out, &[2.5; 6]);
        let src = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let out = resize_inter_linear(MapView::new("src", &src, 3, 2).unwrap(), 3, 2).unwrap();
        assert_eq!(out, src);
    }

    #[test]
    fn upsample_1x2_vertically_by_hand() {
        // A 1-wide column [0, 8] to height 4: fy = (dy + 0.5)/2 − 0.5 = −0.25, 0.25, 0.75, 1.25
        // → 0 (clamped), 2, 6, 8 (clamped).
        let src = [0.0, 8.0];
        let out = resize_inter_linear(MapView::new("src", &src, 1, 2).unwrap(), 1, 4).unwrap();
        assert_close(&out, &[0.0, 2.0, 6.0, 8.0]);
    }

    #[test]
    fn rejects_empty_target() {
        let src = [1.0];
        let err = resize_inter_linear(MapView::new("src", &src, 1, 1).unwrap(), 0, 3).unwrap_err();
        assert!(err.to_string().contains("resize target"), "{err}");
    }
}
