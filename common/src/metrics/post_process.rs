//! Monodepth2's `--post_process`: blend the disparity of an image with the disparity of its
//! horizontal mirror image, flipped back.

use super::error::MetricsError;
use super::map_view::MapView;

/// Mirrors a row-major map left to right (to undo the flip of a prediction on a flipped input).
///
/// With `x = linspace(0, 1, W)` per column, `l_mask = 1 − clip(20·(x − 0.05), 0, 1)` and
/// `r_mask = l_mask` mirrored, the result is
/// `r_mask·l + l_mask·r + (1 − l_mask − r_mask)·(l + r)/2`: the mean in the middle, and near each
/// border the prediction that saw that border away from its own left edge (where disparity
/// networks show their occlusion artefacts).
pub fn flip_horizontal(map: MapView<'_>) -> Vec<f32> {
    let w = map.width();
    let mut out = Vec::with_capacity(map.data().len());
    for row in map.data().chunks_exact(w) {
        out.extend(row.iter().rev());
    }
    out
}

/// `l_mask` of Monodepth2's post-processing for a width `w`, one weight per column.
fn left_mask(w: usize) -> Vec<f64> {
    // numpy.linspace(0, 1, w): step·j with step = 1/(w − 1), and the last value exactly 1.
    let step = if w > 1 { 1.0 / (w - 1) as f64 } else { 0.0 };
    (0..w)
        .map(|j| {
            let x = if j + 1 == w && w > 1 {
                1.0
            } else {
                j as f64 * step
            };
            1.0 - (20.0 * (x - 0.05)).clamp(0.0, 1.0)
        })
        .collect()
}

/// Monodepth2's `batch_post_process_disparity` for one image. `l` is the disparity predicted for
/// the image; `r_unflipped` is the disparity predicted for its horizontal mirror image, already
/// flipped back to the image's orientation (see [`flip_horizontal`]). Both must have the same size.
pub fn post_process_disparity(
    l: MapView<'_>,
    r_unflipped: MapView<'_>,
) -> Result<Vec<f32>, MetricsError> {
    if (l.width(), l.height()) != (r_unflipped.width(), r_unflipped.height()) {
        return Err(MetricsError::SizeMismatch {
            what: "post_process_disparity",
            left_name: "the disparity of the image",
            left_w: l.width(),
            left_h: l.height(),
            right_name: "the flipped-back disparity of its mirror image",
            right_w: r_unflipped.width(),
            right_h: r_unflipped.height(),
        });
    }
    let w = l.width();
    let l_mask = left_mask(w);
    let mut out = Vec::with_capacity(l.data().len());
    for (row_l, row_r) in l
        .data()
        .chunks_exact(w)
        .zip(r_unflipped.data().chunks_exact(w))
    {
        for (j, (&dl, &dr)) in row_l.iter().zip(row_r).enumerate() {
            let (dl, dr) = (f64::from(dl), f64::from(dr));
            let lm = l_mask[j];
            let rm = l_mask[w - 1 - j];
            let mean = 0.5 * (dl + dr);
            out.push((rm * dl + lm * dr + (1.0 - lm - rm) * mean) as f32);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blend_weights_by_hand_for_width_41() {
        // W = 41: x_j = j/40, 20·(x_j − 0.05) = j/2 − 1, so l_mask = 1 for j ≤ 2, 0.5 at j = 3,
        // 0 from j = 4; r_mask is its mirror (0.5 at j = 37, 1 for j ≥ 38).
        // With l ≡ 1 and r ≡ 3 (mean 2): columns 0..=2 take r = 3; column 3 is 0.5·3 + 0.5·2 = 2.5;
        // columns 4..=36 the mean 2; column 37 is 0.5·1 + 0.5·2 = 1.5; columns 38..=40 take l = 1.
        let l = vec![1.0f32; 41 * 2];
        let r = vec![3.0f32; 41 * 2];
        let out = post_process_disparity(
            MapView::new("l", &l, 41, 2).unwrap(),
            MapView::new("r", &r, 41, 2).unwrap(),
        )
        .unwrap();
        for row in out.chunks_exact(41) {
            for (j, &v) in row.iter().enumerate() {
                let want = match j {
                    0..=2 => 3.0,
                    3 => 2.5,
                    4..=36 => 2.0,
                    37 => 1.5,
                    _ => 1.0,
                };
                assert!((v - want).abs() < 1e-6, "column {j}: got {v}, want {want}");
            }
        }
    }

    #[test]
    fn flip_mirrors_each_row() {
        let m = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        assert_eq!(
            flip_horizontal(MapView::new("m", &m, 3, 2).unwrap()),
            vec![3.0, 2.0, 1.0, 6.0, 5.0, 4.0]
        );
    }

    #[test]
    fn rejects_different_sizes() {
        let a = [1.0; 6];
        let err = post_process_disparity(
            MapView::new("l", &a, 3, 2).unwrap(),
            MapView::new("r", &a, 2, 3).unwrap(),
        )
        .unwrap_err();
        assert!(err.to_string().contains("post_process_disparity"), "{err}");
    }
}
