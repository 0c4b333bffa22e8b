//! Percentiles and medians with numpy's semantics.

use super::error::MetricsError;

fn check_values(what: &'static str, values: &[f64]) -> Result<(), MetricsError> {
    if values.is_empty() {
        return Err(MetricsError::Empty { what });
    }
    if let Some((index, &value)) = values.iter().enumerate().find(|(_, v)| v.is_nan()) {
        return Err(MetricsError::InvalidValue {
            what,
            index,
            value,
            rule: "NaN has no order",
        });
    }
    Ok(())
}

fn check_q(q: f64) -> Result<(), MetricsError> {
    if (0.0..=100.0).contains(&q) {
        Ok(())
    } else {
        Err(MetricsError::Percentile { q })
    }
}

/// numpy's linear interpolation between `a` and `b` at `t ∈ [0, 1]`.
fn numpy_lerp(a: f64, b: f64, t: f64) -> f64 {
    let diff = b - a;
    if t >= 0.5 {
        b - diff * (1.0 - t)
    } else {
        a + diff * t
    }
}

/// `numpy.percentile(sorted, q)` for values already sorted ascending (no NaN, at least one value).
/// `q` is in percent, in [0, 100].
///
/// `numpy.percentile(a, q)` with its default `method="linear"` sorts `a`, puts the virtual index at
/// `(n − 1)·q/100`, and interpolates linearly between the two neighbouring order statistics; an
/// index at or beyond `n − 1` takes the last value. Its interpolation is numpy's `_lerp`:
/// `a + (b − a)·t` for `t < 0.5` and `b − (b − a)·(1 − t)` otherwise, which is reproduced here so
/// that thresholds land on the same side of tied values. `numpy.median` takes the middle value for
/// an odd count and the mean of the two middle values for an even one.
pub fn percentile_of_sorted(sorted: &[f64], q: f64) -> Result<f64, MetricsError> {
    check_q(q)?;
    if sorted.is_empty() {
        return Err(MetricsError::Empty { what: "percentile" });
    }
    let n = sorted.len();
    let virtual_index = (n - 1) as f64 * (q / 100.0);
    if virtual_index >= (n - 1) as f64 {
        return Ok(sorted[n - 1]);
    }
    let previous = virtual_index.floor();
    let gamma = virtual_index - previous;
    let i = previous as usize;
    Ok(numpy_lerp(sorted[i], sorted[i + 1], gamma))
}

/// Returns a sorted copy of `values`, rejecting an empty slice and NaN.
pub fn sorted_copy(what: &'static str, values: &[f64]) -> Result<Vec<f64>, MetricsError> {
    check_values(what, values)?;
    let mut sorted = values.to_vec();
    sorted.sort_unstable_by(f64::total_cmp);
    Ok(sorted)
}

/// `numpy.percentile(values, q)` with the default linear method; `q` in percent.
pub fn percentile(values: &[f64], q: f64) -> Result<f64, MetricsError> {
    check_q(q)?;
    let sorted = sorted_copy("percentile", values)?;
    percentile_of_sorted(&sorted, q)
}

/// `numpy.median(values)`: the middle value, or the mean of the two middle values for an even count.
pub fn median(values: &[f64]) -> Result<f64, MetricsError> {
    check_values("median", values)?;
    let mut work = values.to_vec();
    let n = work.len();
    let mid = n / 2;
    let (lower, &mut upper_mid, _) = work.select_nth_unstable_by(mid, f64::total_cmp);
    if n % 2 == 1 {
        return Ok(upper_mid);
    }
    // The largest value below the upper middle one is the lower middle one.
    let lower_mid = lower
        .iter()
        .copied()
        .max_by(f64::total_cmp)
        .expect("an even count of at least 2 leaves at least one value below the middle");
    Ok((lower_mid + upper_mid) / 2.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * b.abs().max(1.0)
    }

    #[test]
    fn percentile_matches_numpy_linear_by_hand() {
        // numpy.percentile([1, 2, 3, 4], 50): index 3·0.5 = 1.5 → 2 + 0.5·(3 − 2) = 2.5.
        assert!(close(percentile(&[4.0, 1.0, 3.0, 2.0], 50.0).unwrap(), 2.5));
        // q = 2: index 3·0.02 = 0.06 → 1 + 0.06·1 = 1.06.
        assert!(close(percentile(&[1.0, 2.0, 3.0, 4.0], 2.0).unwrap(), 1.06));
        // [-5, -1, 0, 7, 10], q = 98: index 4·0.98 = 3.92 → 7 + 0.92·(10 − 7) = 9.76.
        assert!(close(
            percentile(&[10.0, -1.0, 7.0, -5.0, 0.0], 98.0).unwrap(),
            9.76
        ));
        // q = 0 and q = 100 are the minimum and the maximum.
        assert_eq!(percentile(&[3.0, 1.0, 2.0], 0.0).unwrap(), 1.0);
        assert_eq!(percentile(&[3.0, 1.0, 2.0], 100.0).unwrap(), 3.0);
        // Ties: [1, 1, 1, 2], q = 50: index 1.5 between two 1s → exactly 1.
        assert_eq!(percentile(&[1.0, 2.0, 1.0, 1.0], 50.0).unwrap(), 1.0);
        // [0, 10], q = 95: index 0.95 → 10 − 10·0.05 = 9.5 (the t ≥ 0.5 branch of numpy's lerp).
        assert!(close(percentile(&[0.0, 10.0], 95.0).unwrap(), 9.5));
        // A single value is every percentile.
        assert_eq!(percentile(&[7.0], 37.0).unwrap(), 7.0);
    }

    #[test]
    fn median_matches_numpy_for_odd_and_even_counts() {
        assert_eq!(median(&[5.0, 1.0, 3.0]).unwrap(), 3.0);
        // Even: mean of the two middle values, (2 + 3)/2.
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]).unwrap(), 2.5);
        assert_eq!(median(&[2.0, 2.0]).unwrap(), 2.0);
        assert_eq!(median(&[9.0]).unwrap(), 9.0);
        // Even with ties around the middle: [1, 5, 5, 7] → (5 + 5)/2.
        assert_eq!(median(&[5.0, 7.0, 1.0, 5.0]).unwrap(), 5.0);
    }

    #[test]
    fn rejects_empty_nan_and_out_of_range_q() {
        assert!(matches!(median(&[]), Err(MetricsError::Empty { .. })));
        assert!(matches!(
            percentile(&[1.0, f64::NAN], 10.0),
            Err(MetricsError::InvalidValue { index: 1, .. })
        ));
        assert!(matches!(
            percentile(&[1.0], 100.5),
            Err(MetricsError::Percentile { .. })
        ));
    }
}
