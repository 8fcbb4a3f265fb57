//! The statistics of an experiment across seeds (SPEC §7, Fig. 2(b)): the 95 % percentile-bootstrap
//! confidence interval of the median (the median and the quantile themselves are `charts::stats`'s).
//!
//! Why these: a handful of seeds (5) of an RL run is a small, often skewed sample, so the centre
//! is the median rather than the mean, and its interval comes from resampling the seeds rather
//! than from a normal approximation. The resampling RNG is a ChaCha8 with a fixed seed, so the
//! same eval.csv files always give the same summary.csv. With few seeds the bootstrap
//! distribution of the median takes few distinct values: the interval is coarse, as it should be.

use charts::{median, quantile};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Bootstrap resamples per interval.
pub const RESAMPLES: usize = 10_000;
/// Coverage of the interval.
pub const LEVEL: f64 = 0.95;
/// The resampling RNG's seed; [`rng`] derives one stream per interval from it.
pub const SEED: u64 = u64::from_be_bytes(*b"mbexp-2b");

/// The resampling RNG for interval number `stream` (a fresh, fixed sequence for each, so one
/// interval does not depend on which others were computed before it).
pub fn rng(stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    rng.set_stream(stream);
    rng
}

/// The medians of `resamples` resamples of `values` with replacement, each as large as `values`,
/// sorted: the bootstrap distribution of the median that [`bootstrap_median_ci`] and
/// [`crate::paired::paired_bootstrap`] read. Empty when `values` is.
pub fn bootstrap_medians(values: &[f64], resamples: usize, rng: &mut impl Rng) -> Vec<f64> {
    if values.is_empty() {
        return Vec::new();
    }
    let mut sample = vec![0.0; values.len()];
    let mut medians: Vec<f64> = (0..resamples)
        .map(|_| {
            for v in sample.iter_mut() {
                *v = values[rng.random_range(0..values.len())];
            }
            median(&sample)
        })
        .collect();
    medians.sort_unstable_by(f64::total_cmp);
    medians
}

/// The `(1 − level)/2` and `(1 + level)/2` quantiles (`charts::quantile`, type 7) of the sorted
/// bootstrap `medians`: the percentile interval at coverage `level`. `(NaN, NaN)` when empty.
pub fn percentile_interval(medians: &[f64], level: f64) -> (f64, f64) {
    if medians.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let tail = (1.0 - level) / 2.0;
    (quantile(medians, tail), quantile(medians, 1.0 - tail))
}

/// The percentile-bootstrap interval at coverage `level` of the median of `values`: the
/// [`percentile_interval`] of its [`bootstrap_medians`]. `(NaN, NaN)` when `values` is empty.
pub fn bootstrap_median_ci(values: &[f64], level: f64, resamples: usize, rng: &mut impl Rng) -> (f64, f64) {
    percentile_interval(&bootstrap_medians(values, resamples, rng), level)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ci(values: &[f64], stream: u64) -> (f64, f64) {
        bootstrap_median_ci(values, LEVEL, RESAMPLES, &mut rng(stream))
    }

    /// `n` points spread evenly over the quantiles of one fixed skewed distribution (exponential,
    /// mean 20), so samples of different sizes come from the same distribution.
    fn spread(n: usize) -> Vec<f64> {
        (0..n).map(|i| -20.0 * (1.0 - (i as f64 + 0.5) / n as f64).ln()).collect()
    }

    #[test]
    fn the_interval_of_identical_values_is_that_value() {
        assert_eq!(ci(&[42.5; 5], 0), (42.5, 42.5));
        assert_eq!(ci(&[-1.0], 0), (-1.0, -1.0));
        let (lo, hi) = ci(&[], 0);
        assert!(lo.is_nan() && hi.is_nan());
    }

    #[test]
    fn the_interval_contains_the_median() {
        let samples: [&[f64]; 5] = [
            &[0.0, 100.0, 100.0, 0.0, 100.0],
            &[1.5, 7.5, 5.2, 3.0, 9.9],
            &[-3.0, 2.0],
            &[10.0, 10.0, 10.0, 90.0, 10.0, 10.0],
            &spread(9),
        ];
        for (stream, values) in samples.into_iter().enumerate() {
            let m = median(values);
            let (lo, hi) = ci(values, stream as u64);
            assert!(lo <= m && m <= hi, "{values:?}: median {m} outside [{lo}, {hi}]");
            let (min, max) = values.iter().fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
            assert!(min <= lo && hi <= max, "{values:?}: [{lo}, {hi}] leaves the sample's range");
        }
    }

    #[test]
    fn more_seeds_give_a_narrower_interval() {
        let width = |n| {
            let (lo, hi) = ci(&spread(n), 0);
            hi - lo
        };
        let (w5, w20, w80) = (width(5), width(20), width(80));
        assert!(w5 > w20 && w20 > w80, "widths {w5} {w20} {w80}");
    }

    #[test]
    fn the_interval_is_deterministic_under_the_fixed_seed() {
        let values = [1.5, 7.5, 5.2, 3.0, 9.9];
        assert_eq!(ci(&values, 3), ci(&values, 3));
        // Streams are independent sequences: the same RNG draws differ between them.
        assert_ne!(rng(0).random::<u64>(), rng(1).random::<u64>());
        // And the level widens the interval.
        let narrow = bootstrap_median_ci(&values, 0.5, RESAMPLES, &mut rng(3));
        let wide = ci(&values, 3);
        assert!(wide.0 <= narrow.0 && narrow.1 <= wide.1, "{narrow:?} vs {wide:?}");
    }
}
