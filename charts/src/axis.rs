//! An axis: bounds rounded outwards to 1, 2 or 5 × 10^k ticks, short k/M/G labels, and what can be
//! placed on it at all.

use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint};
use plotters::prelude::Ranged;

use crate::BandPoint;

/// Intervals per axis the tick step aims for.
pub(crate) const TARGET_TICKS: usize = 5;

/// An axis: its bounds, rounded outwards to multiples of `step`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Ticks {
    pub(crate) lo: f64,
    pub(crate) hi: f64,
    pub(crate) step: f64,
}

impl Ticks {
    /// The tick values `lo, lo + step, …, hi`, each computed as k·step so no error accumulates.
    pub(crate) fn values(&self) -> Vec<f64> {
        let (first, last) = ((self.lo / self.step).round() as i64, (self.hi / self.step).round() as i64);
        (first..=last).map(|k| k as f64 * self.step).collect()
    }

    /// The label of tick value `v`: scaled to a k/M/G unit chosen from the axis' magnitude, with as many
    /// decimals as the step needs.
    pub(crate) fn label(&self, v: f64) -> String {
        let magnitude = self.lo.abs().max(self.hi.abs());
        let (unit, suffix) = [(1e9, "G"), (1e6, "M"), (1e4, "k")]
            .into_iter()
            .find(|&(unit, _)| magnitude >= unit)
            .map_or((1.0, ""), |(unit, suffix)| (if suffix == "k" { 1e3 } else { unit }, suffix));
        let decimals = (-(self.step / unit).log10().floor()).clamp(0.0, 12.0) as usize;
        if v.abs() < self.step * 1e-6 {
            "0".to_string()
        } else {
            format!("{:.*}{suffix}", decimals, v / unit)
        }
    }

    pub(crate) fn labels(&self) -> Vec<String> {
        self.values().into_iter().map(|v| self.label(v)).collect()
    }
}

/// An axis as plotters' coordinate: linear from `lo` to `hi`, grid lines and labels at our ticks only.
impl Ranged for Ticks {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, v: &f64, (from, to): (i32, i32)) -> i32 {
        let f = (v - self.lo) / (self.hi - self.lo);
        (f64::from(from) + f * f64::from(to - from)).round() as i32
    }

    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        if hint.weight().allow_light_points() { Vec::new() } else { self.values() }
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.lo..self.hi
    }
}

/// Ticks for an axis spanning `lo..=hi` (finite, `lo < hi`): the step of 1, 2 or 5 × 10^k nearest to
/// span/`target`, and the bounds rounded outwards to it.
pub(crate) fn nice_ticks((lo, hi): (f64, f64), target: usize) -> Ticks {
    const EPS: f64 = 1e-9;
    let raw = (hi - lo) / target.max(1) as f64;
    let magnitude = 10f64.powf(raw.log10().floor());
    // Round the mantissa to the nearest of 1, 2, 5, 10 on a log scale (thresholds are geometric midpoints).
    let norm = raw / magnitude;
    let mantissa = [(50f64.sqrt(), 10.0), (10f64.sqrt(), 5.0), (2f64.sqrt(), 2.0)]
        .into_iter()
        .find(|&(threshold, _)| norm >= threshold)
        .map_or(1.0, |(_, m)| m);
    let step = mantissa * magnitude;
    Ticks { lo: (lo / step + EPS).floor() * step, hi: (hi / step - EPS).ceil() * step, step }
}

/// Whether a point can be placed on the axes.
pub(crate) fn drawable((x, y): (f64, f64)) -> bool {
    let ok = |v: f64| v.is_finite() && v.abs() <= 1e300;
    ok(x) && ok(y)
}

/// Whether a band point can be placed on the axes: its median and both ends.
pub(crate) fn band_drawable(p: &BandPoint) -> bool {
    drawable((p.x, p.median)) && drawable((p.low, p.high))
}

/// The span of the `values` (of drawable points): 0..1 when there are none, ±10 % around the value when
/// they are all (nearly) equal, so that ticks stay readable and the step never underflows.
pub(crate) fn data_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if lo > hi {
        return (0.0, 1.0);
    }
    let mid = lo + (hi - lo) / 2.0;
    if hi - lo > (mid.abs() * 1e-12).max(1e-300) {
        (lo, hi)
    } else {
        let pad = if mid.abs() < 1e-300 { 1.0 } else { mid.abs() * 0.1 };
        (mid - pad, mid + pad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_ticks_use_1_2_5_steps_and_round_outwards() {
        let t = |lo, hi| nice_ticks((lo, hi), 5);
        assert_eq!(t(0.0, 97.0), Ticks { lo: 0.0, hi: 100.0, step: 20.0 });
        assert_eq!(t(-3.2, 7.9), Ticks { lo: -4.0, hi: 8.0, step: 2.0 });
        assert_eq!(t(0.0, 1e6), Ticks { lo: 0.0, hi: 1e6, step: 2e5 });
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs();
        assert!(close(t(3.0, 4.0).step, 0.2));
        assert!(close(t(0.0, 0.011).step, 0.002));
        assert!(close(t(0.0, 0.016).step, 0.005));
        assert!(close(t(-1.0, -0.9).step, 0.02));
        assert!(close(t(0.0, 24.0).step, 5.0));
        for (lo, hi) in [(0.0, 1.0), (-17.3, 4.1), (1e-7, 3e-7), (12345.0, 98765.0), (-5e9, 5e9)] {
            let ticks = t(lo, hi);
            let mantissa = ticks.step / 10f64.powf(ticks.step.log10().floor());
            assert!([1.0, 2.0, 5.0].iter().any(|m| (mantissa - m).abs() < 1e-6), "step {}", ticks.step);
            let slack = ticks.step * 1e-6;
            assert!(ticks.lo <= lo + slack && ticks.hi >= hi - slack, "{ticks:?} misses {lo}..{hi}");
            assert!((4..=11).contains(&ticks.values().len()), "{ticks:?}");
        }
    }

    #[test]
    fn tick_labels_are_short() {
        let labels = |lo, hi| nice_ticks((lo, hi), 5).labels();
        assert_eq!(labels(0.0, 1.0), ["0", "0.2", "0.4", "0.6", "0.8", "1.0"]);
        assert_eq!(labels(0.0, 1e6), ["0", "0.2M", "0.4M", "0.6M", "0.8M", "1.0M"]);
        assert_eq!(labels(0.0, 3e6), ["0", "0.5M", "1.0M", "1.5M", "2.0M", "2.5M", "3.0M"]);
        assert_eq!(labels(0.0, 8000.0), ["0", "2000", "4000", "6000", "8000"]);
        assert_eq!(labels(-1.0, 1.0), ["-1.0", "-0.5", "0", "0.5", "1.0"]);
        assert_eq!(labels(0.0, 5000.0), ["0", "1000", "2000", "3000", "4000", "5000"]);
        assert_eq!(labels(0.0, 12000.0), ["0", "2k", "4k", "6k", "8k", "10k", "12k"]);
        assert_eq!(labels(0.0, 0.05), ["0", "0.01", "0.02", "0.03", "0.04", "0.05"]);
    }
}
