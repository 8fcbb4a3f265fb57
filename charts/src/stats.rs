//! The median and the quantile, one of each for the workspace: the learner's evaluation and its curve,
//! the harness's summaries across seeds, the charts' smoothing.
//!
//! The median of an even count is the mean of the two middle values, `0.5 · (a + b)`: what every caller
//! computed before these were one. [`quantile`] interpolates between order statistics (numpy's default,
//! Hyndman–Fan type 7); at q = 0.5 it equals the median in exact arithmetic, but `a + 0.5 · (b − a)` can
//! differ from `0.5 · (a + b)` in the last bit, so the median is not written as `quantile(·, 0.5)`.
//! Values are ordered by `f64::total_cmp`, so a NaN sorts above every number instead of making the
//! order undefined.

/// The median of `values` in any order (the mean of the middle two for an even count); NaN when empty.
pub fn median(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_unstable_by(f64::total_cmp);
    median_of_sorted(&sorted)
}

/// The median of `sorted` (ascending; the mean of the middle two for an even count); NaN when empty.
pub fn median_of_sorted(sorted: &[f64]) -> f64 {
    match sorted.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => sorted[n / 2],
        n => 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]),
    }
}

/// The `q`-quantile (0 ≤ q ≤ 1) of `sorted` (ascending, non-empty), linearly interpolated between
/// order statistics (numpy's default, Hyndman–Fan type 7).
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    let h = (sorted.len() - 1) as f64 * q.clamp(0.0, 1.0);
    let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}

/// Running median of `ys` over a trailing window of `window` points (for smoothing noisy returns).
///
/// Output point `i` keeps `points[i].0` as x; its y is the median of the finite ys among points
/// `i + 1 - window ..= i` (fewer at the start; `window` 0 counts as 1), or NaN when none is finite.
pub fn running_median(points: &[(f64, f64)], window: usize) -> Vec<(f64, f64)> {
    let window = window.max(1);
    let mut ys = Vec::with_capacity(window);
    points
        .iter()
        .enumerate()
        .map(|(i, &(x, _))| {
            ys.clear();
            let start = (i + 1).saturating_sub(window);
            ys.extend(points[start..=i].iter().map(|p| p.1).filter(|y| y.is_finite()));
            ys.sort_unstable_by(f64::total_cmp);
            (x, median_of_sorted(&ys))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_even_and_empty_samples() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(median(&[7.0]), 7.0);
        assert!(median(&[]).is_nan());
        assert_eq!(median_of_sorted(&[1.0, 2.0, 3.0, 4.0]), 2.5);
        assert!(median_of_sorted(&[]).is_nan());
    }

    #[test]
    fn the_median_of_an_even_count_is_the_mean_of_the_middle_two_to_the_bit() {
        // 0.5·(a + b), not a + 0.5·(b − a): the two differ in the last bit for these.
        let (a, b) = (0.1, 0.7);
        assert_ne!(0.5 * (a + b), a + 0.5 * (b - a));
        assert_eq!(median(&[b, a]).to_bits(), (0.5 * (a + b)).to_bits());
        assert_eq!(median_of_sorted(&[a, b]).to_bits(), (0.5 * (a + b)).to_bits());
        // Halving by multiplication is halving by division, subnormals included.
        for (a, b) in [(5e-324, 5e-324), (1e-310, 3e-310), (f64::MAX, -f64::MAX), (1.0, 2.0 + f64::EPSILON)] {
            assert_eq!(median_of_sorted(&[a, b]).to_bits(), ((a + b) / 2.0).to_bits(), "{a} {b}");
        }
    }

    #[test]
    fn quantiles_interpolate_between_order_statistics() {
        let sorted = [0.0, 10.0, 20.0, 30.0, 40.0];
        assert_eq!(quantile(&sorted, 0.0), 0.0);
        assert_eq!(quantile(&sorted, 1.0), 40.0);
        assert_eq!(quantile(&sorted, 0.5), 20.0);
        assert_eq!(quantile(&sorted, 0.125), 5.0);
        assert_eq!(quantile(&[3.0], 0.975), 3.0);
    }

    #[test]
    fn running_median_over_trailing_window() {
        let pts: Vec<(f64, f64)> =
            [5.0, 1.0, 4.0, 2.0, 3.0, 100.0].iter().enumerate().map(|(i, &y)| (i as f64, y)).collect();
        let ys = |w| running_median(&pts, w).into_iter().map(|p| p.1).collect::<Vec<_>>();
        assert_eq!(ys(3), [5.0, 3.0, 4.0, 2.0, 3.0, 3.0]);
        assert_eq!(ys(2), [5.0, 3.0, 2.5, 3.0, 2.5, 51.5]);
        assert_eq!(ys(1), pts.iter().map(|p| p.1).collect::<Vec<_>>());
        assert_eq!(ys(0), ys(1));
        assert_eq!(ys(100), [5.0, 3.0, 4.0, 3.0, 3.0, 3.5]);
        let xs: Vec<f64> = running_median(&pts, 3).iter().map(|p| p.0).collect();
        assert_eq!(xs, [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
        assert!(running_median(&[], 5).is_empty());
    }

    #[test]
    fn running_median_skips_non_finite_values() {
        let pts = [(0.0, f64::NAN), (1.0, 2.0), (2.0, f64::INFINITY), (3.0, 4.0)];
        let out = running_median(&pts, 2);
        assert!(out[0].1.is_nan());
        assert_eq!(out[1..].iter().map(|p| p.1).collect::<Vec<_>>(), [2.0, 2.0, 4.0]);
    }
}
