//! A borrowed row-major 2-D map (depth, disparity, uncertainty) with its size checked once.

use super::error::MetricsError;

/// A row-major `height × width` map of `f32` values borrowed from the caller.
#[derive(Debug, Clone, Copy)]
pub struct MapView<'a> {
    data: &'a [f32],
    width: usize,
    height: usize,
}

impl<'a> MapView<'a> {
    /// Checks that `data` holds exactly `width · height` values, both at least 1.
    /// `what` names the map in the error ("ground truth", "predicted disparity", …).
    pub fn new(
        what: &'static str,
        data: &'a [f32],
        width: usize,
        height: usize,
    ) -> Result<Self, MetricsError> {
        if width == 0 || height == 0 {
            return Err(MetricsError::ZeroSize {
                what,
                width,
                height,
            });
        }
        let expected = width.checked_mul(height).ok_or(MetricsError::Shape {
            what,
            width,
            height,
            expected: usize::MAX,
            actual: data.len(),
        })?;
        if data.len() != expected {
            return Err(MetricsError::Shape {
                what,
                width,
                height,
                expected,
                actual: data.len(),
            });
        }
        Ok(Self {
            data,
            width,
            height,
        })
    }

    /// The values, row-major.
    pub fn data(&self) -> &'a [f32] {
        self.data
    }

    /// Number of columns.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Number of rows.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The value at row `y`, column `x` (both in range by the caller's loop bounds).
    pub fn at(&self, y: usize, x: usize) -> f32 {
        self.data[y * self.width + x]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_matching_size_and_indexes_row_major() {
        let data = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let m = MapView::new("m", &data, 3, 2).expect("3x2 holds 6 values");
        assert_eq!(m.at(0, 2), 3.0);
        assert_eq!(m.at(1, 0), 4.0);
        assert_eq!((m.width(), m.height()), (3, 2));
    }

    #[test]
    fn rejects_wrong_count_and_zero_size_with_the_map_named() {
        let data = [0.0; 5];
        let err = MapView::new("ground truth", &data, 3, 2).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("ground truth") && msg.contains("3x2") && msg.contains('5'),
            "{msg}"
        );
        assert!(matches!(
            MapView::new("pred", &[], 0, 4),
            Err(MetricsError::ZeroSize { .. })
        ));
    }
}
