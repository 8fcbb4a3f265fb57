//! Paired tests between conditions (issue 28): does condition A escort the leader more often than
//! condition B, seed for seed? `stats.csv` holds one row per pair of conditions.
//!
//! **The pairing.** Seed s of condition A and seed s of condition B share their phase-1 models and
//! are evaluated on the same 200 episodes, so their difference of final escort rates is one paired
//! observation, with what the two runs share (the models, the episodes) taken out. Only the seeds
//! both conditions have are paired. Differences are taken in percentage points and rounded to
//! 1/[`DIFF_STEPS_PER_PP`] of a point: rates are whole episodes out of 200, and `0.615 − 0.61` and `0.5 − 0.495` differ
//! in their last bits, which would split a tie of "one episode better" into distinct ranks.
//!
//! **The primary test** is the two-sided Wilcoxon signed-rank test, [`wilcoxon_signed_rank`],
//! which reproduces `scipy.stats.wilcoxon(x, y)` with scipy 1.17's defaults (the rules are on the
//! function). A rank test, because a handful of seeds of an RL run is a small, often skewed
//! sample (the reason [`crate::stats`] uses the median). Beside it, [`paired_bootstrap`] resamples
//! the pairs for an interval of the median difference and a bootstrap p-value, on the RNG rule
//! of [`crate::stats`] (one fixed stream per pair, [`pair_stream`]).
//!
//! **The tests** below check hand-computed small cases, the symmetry p(a, b) = p(b, a), that equal
//! conditions give p = 1 and a large consistent shift a small p, and, differentially, the
//! statistic and p-value against scipy itself in the reference venv (`python/wilcoxon_ref.py`) on
//! fixed data sets with and without ties and zeros, n = 3 to 60, both the exact and the normal path.

use std::collections::BTreeMap;
use std::fmt::Display;
use std::path::Path;

use charts::median;
use rand::Rng;
use serde::{Serialize, Serializer};

use crate::stats;

/// `stats.csv`'s columns, in order.
pub const STATS_HEADER: &str = "condition_a,condition_b,escort_a,escort_b,diff,p_value,test,\
                                seeds,statistic,effect_size,boot_diff_low,boot_diff_high,boot_p,method";
/// Per-seed differences are rounded to 1/this of a percentage point before they are ranked.
pub const DIFF_STEPS_PER_PP: f64 = 1e9;
/// scipy's method "auto" uses the exact distribution up to this many differences (zeros included)
/// when there are no ties and no zeros, the normal approximation above it.
pub const EXACT_MAX: usize = 50;
/// With ties or zeros, scipy's method "auto" runs an exhaustive permutation test (every sign
/// pattern: 2¹³ is below its 9 999 resamples) up to this many differences (zeros included), the
/// normal approximation above it.
pub const PERMUTATION_MAX: usize = 13;
/// The first bootstrap stream of the pairs ([`pair_stream`]): above every stream
/// [`crate::experiment`] draws (condition ordinal << 32 | point index).
pub const PAIR_STREAMS: u64 = 1 << 63;

/// How a [`Wilcoxon`] p-value was computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// The exact null distribution of W+ over the 2ⁿ equally likely sign patterns of the ranks
    /// (mid-ranks included): scipy's "exact" and, with ties or zeros, its exhaustive permutation
    /// test, which is the same distribution.
    Exact,
    /// The normal approximation of W+ with the tie correction and no continuity correction.
    Normal,
}

/// A two-sided Wilcoxon signed-rank test of paired differences.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Wilcoxon {
    /// The non-zero differences, the ones ranked (zero differences are dropped).
    pub n: usize,
    /// min(W+, W−), scipy's two-sided statistic: W+ (W−) is the sum of the ranks of |d| over the
    /// positive (negative) differences.
    pub statistic: f64,
    /// The two-sided p-value.
    pub p_value: f64,
    /// The matched-pairs rank-biserial correlation (W+ − W−)/(W+ + W−), in [−1, 1]: +1 when every
    /// non-zero difference is positive; 0 when none is non-zero.
    pub effect_size: f64,
    /// Which null distribution gave the p-value.
    pub method: Method,
}

/// The two-sided Wilcoxon signed-rank test of `diffs` (a − b per pair), as
/// `scipy.stats.wilcoxon(x, y)` with its defaults in scipy 1.17 (`zero_method="wilcox"`,
/// `correction=False`, `method="auto"`):
///
/// * zero differences are dropped; |d| is ranked with mid-ranks for ties;
/// * the p-value is [`Method::Exact`] when there are at most [`EXACT_MAX`] differences with no
///   ties and no zeros, or at most [`PERMUTATION_MAX`] differences (zeros counted) with some;
///   p = 2 · min(P(W+ ≤ w), P(W+ ≥ w)), capped at 1;
/// * otherwise it is [`Method::Normal`]: z = (W+ − n(n+1)/4) / σ with
///   σ² = (n(n+1)(2n+1) − Σ(t³ − t)/2) / 24 over the tie groups t of the non-zero |d|, and
///   p = 2 · Φ(−|z|), no continuity correction.
///
/// Every difference zero gives statistic 0 and p = 1, as scipy does for at most 13 of them; above
/// 13 scipy's normal approximation divides 0 by 0 and says NaN, where this says 1 (no evidence of
/// a difference). No differences, or a NaN among them, give NaN, as scipy does.
pub fn wilcoxon_signed_rank(diffs: &[f64]) -> Wilcoxon {
    if diffs.is_empty() || diffs.iter().any(|d| d.is_nan()) {
        let nan = f64::NAN;
        return Wilcoxon { n: 0, statistic: nan, p_value: nan, effect_size: nan, method: Method::Exact };
    }
    let mut nonzero: Vec<f64> = diffs.iter().copied().filter(|&d| d != 0.0).collect();
    nonzero.sort_unstable_by(|a, b| a.abs().total_cmp(&b.abs()));
    let n = nonzero.len();
    let ranks = TwiceRanks::of_sorted(&nonzero);
    let twice_plus: u64 = nonzero.iter().zip(&ranks.twice).filter(|(d, _)| **d > 0.0).map(|(_, r)| r).sum();
    let twice_minus = (n * (n + 1)) as u64 - twice_plus;
    let (w_plus, w_minus) = (twice_plus as f64 / 2.0, twice_minus as f64 / 2.0);
    let tied = ranks.tie_term > 0;
    let exact =
        (diffs.len() <= EXACT_MAX && !tied && n == diffs.len()) || diffs.len() <= PERMUTATION_MAX || n == 0;
    let (p_value, method) = if exact {
        (exact_p(&ranks.twice, twice_plus), Method::Exact)
    } else {
        let nf = n as f64;
        let sigma = ((nf * (nf + 1.0) * (2.0 * nf + 1.0) - ranks.tie_term as f64 / 2.0) / 24.0).sqrt();
        let z = (w_plus - nf * (nf + 1.0) / 4.0) / sigma;
        // 2 · Φ(−|z|)
        (libm::erfc(z.abs() / std::f64::consts::SQRT_2), Method::Normal)
    };
    let effect_size = if n == 0 { 0.0 } else { (w_plus - w_minus) / (w_plus + w_minus) };
    Wilcoxon { n, statistic: w_plus.min(w_minus), p_value, effect_size, method }
}

/// The mid-ranks of |d| for differences sorted by |d|, doubled so that they are integers
/// (a tie group over positions i+1..=j has mid-rank (i + 1 + j)/2), and Σ(t³ − t) over its tie groups.
struct TwiceRanks {
    twice: Vec<u64>,
    tie_term: u64,
}

impl TwiceRanks {
    fn of_sorted(sorted: &[f64]) -> TwiceRanks {
        let mut twice = vec![0; sorted.len()];
        let mut tie_term = 0;
        let mut start = 0;
        while start < sorted.len() {
            let end = start + sorted[start..].iter().take_while(|d| d.abs() == sorted[start].abs()).count();
            twice[start..end].fill((start + 1 + end) as u64);
            let t = (end - start) as u64;
            tie_term += t * t * t - t;
            start = end;
        }
        TwiceRanks { twice, tie_term }
    }
}

/// 2 · min(P(W+ ≤ w), P(W+ ≥ w)), capped at 1, under the 2ⁿ equally likely sign patterns of the
/// (doubled) ranks `twice`, for the observed doubled W+ `twice_plus`. The counts are exact integers
/// (at most 2⁵⁰ patterns), so the p-value is one rounding away from the true fraction.
fn exact_p(twice: &[u64], twice_plus: u64) -> f64 {
    let total: u64 = twice.iter().sum();
    // counts[s]: the sign patterns whose doubled W+ is s
    let mut counts = vec![0u64; total as usize + 1];
    counts[0] = 1;
    let mut reach = 0;
    for &r in twice {
        let r = r as usize;
        reach += r;
        for s in (r..=reach).rev() {
            counts[s] += counts[s - r];
        }
    }
    let w = twice_plus as usize;
    let below: u64 = counts[..=w].iter().sum();
    let above: u64 = counts[w..].iter().sum();
    let patterns = 2f64.powi(twice.len() as i32);
    (2.0 * below.min(above) as f64 / patterns).min(1.0)
}

/// A paired bootstrap of the median difference ([`paired_bootstrap`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairedBootstrap {
    /// The median of the differences themselves.
    pub median: f64,
    /// The 95 % percentile interval ([`stats::LEVEL`]) of the resampled medians.
    pub ci_low: f64,
    /// Its upper end.
    pub ci_high: f64,
    /// 2 · min(share of resampled medians ≤ 0, share ≥ 0), capped at 1. Its resolution is
    /// 1/resamples: 0 means no resample's median fell on the other side of 0.
    pub p_value: f64,
}

/// Resamples the pairs (their differences `diffs`) with replacement `resamples` times
/// ([`stats::bootstrap_medians`]): the median difference, the percentile interval of its resampled
/// medians at [`stats::LEVEL`] and the two-sided bootstrap p-value of "the median difference is 0"
/// ([`PairedBootstrap::p_value`]). All NaN when `diffs` is empty or `resamples` is 0.
pub fn paired_bootstrap(diffs: &[f64], resamples: usize, rng: &mut impl Rng) -> PairedBootstrap {
    let medians = stats::bootstrap_medians(diffs, resamples, rng);
    if medians.is_empty() {
        let nan = f64::NAN;
        return PairedBootstrap { median: nan, ci_low: nan, ci_high: nan, p_value: nan };
    }
    let (ci_low, ci_high) = stats::percentile_interval(&medians, stats::LEVEL);
    let share = |count: usize| count as f64 / medians.len() as f64;
    let at_most_0 = share(medians.partition_point(|&m| m <= 0.0));
    let at_least_0 = share(medians.len() - medians.partition_point(|&m| m < 0.0));
    PairedBootstrap {
        median: median(diffs),
        ci_low,
        ci_high,
        p_value: (2.0 * at_most_0.min(at_least_0)).min(1.0),
    }
}

/// The bootstrap stream of the pair of the `a`-th and `b`-th conditions given to [`paired_rows`].
pub fn pair_stream(a: usize, b: usize) -> u64 {
    PAIR_STREAMS | ((a as u64) << 32) | b as u64
}

/// The primary test named in `stats.csv`'s `test` column.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Test {
    /// [`wilcoxon_signed_rank`].
    Wilcoxon,
}

/// One row of `stats.csv`: condition a against condition b over their common seeds. Fields in
/// [`STATS_HEADER`] order. Rates and differences are in percent (percentage points); a NaN is
/// written as an empty field.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PairRow {
    /// The earlier condition of the pair, in the order given.
    pub condition_a: String,
    /// The later one.
    pub condition_b: String,
    /// a's median final escort rate over the paired seeds, percent.
    #[serde(serialize_with = "fixed4")]
    pub escort_a: f64,
    /// b's, percent.
    #[serde(serialize_with = "fixed4")]
    pub escort_b: f64,
    /// The median of the per-seed differences a − b, percentage points (not escort_a − escort_b).
    #[serde(serialize_with = "fixed4")]
    pub diff: f64,
    /// The primary test's two-sided p-value ([`Wilcoxon::p_value`]).
    #[serde(serialize_with = "scientific4")]
    pub p_value: f64,
    /// The primary test.
    pub test: Test,
    /// The paired seeds: those both conditions have.
    pub seeds: usize,
    /// [`Wilcoxon::statistic`].
    #[serde(serialize_with = "fixed4")]
    pub statistic: f64,
    /// [`Wilcoxon::effect_size`], the rank-biserial correlation.
    #[serde(serialize_with = "fixed4")]
    pub effect_size: f64,
    /// [`PairedBootstrap::ci_low`] of the differences, percentage points.
    #[serde(serialize_with = "fixed4")]
    pub boot_diff_low: f64,
    /// [`PairedBootstrap::ci_high`].
    #[serde(serialize_with = "fixed4")]
    pub boot_diff_high: f64,
    /// [`PairedBootstrap::p_value`].
    #[serde(serialize_with = "scientific4")]
    pub boot_p: f64,
    /// [`Wilcoxon::method`]; none (empty) with fewer than 2 seeds.
    pub method: Option<Method>,
}

/// Rates, differences, statistics: `12.5000`; NaN: empty.
fn fixed4<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    if v.is_nan() { s.serialize_str("") } else { s.collect_str(&format_args!("{v:.4}")) }
}

/// p-values, which can be far below 1e-4: `1.9531e-3`; NaN: empty.
fn scientific4<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    if v.is_nan() { s.serialize_str("") } else { s.collect_str(&format_args!("{v:.4e}")) }
}

/// One row per unordered pair of `conditions`, in the order given: (0, 1), (0, 2), …, (1, 2), …
/// Each condition maps seed → final escort rate as a fraction in [0, 1] (eval.csv's
/// `escort_rate`). A pair uses the seeds both have; with fewer than 2 of them its test and
/// bootstrap columns are NaN (empty in the CSV) and its method is none. The bootstrap draws
/// [`stats::RESAMPLES`] resamples from [`stats::rng`]`(`[`pair_stream`]`(a, b))`.
pub fn paired_rows<L: Display>(conditions: &[(L, BTreeMap<u64, f64>)]) -> Vec<PairRow> {
    let mut rows = Vec::new();
    for (a, (label_a, rates_a)) in conditions.iter().enumerate() {
        for (b, (label_b, rates_b)) in conditions.iter().enumerate().skip(a + 1) {
            let paired: Vec<(f64, f64)> =
                rates_a.iter().filter_map(|(seed, &ra)| rates_b.get(seed).map(|&rb| (ra, rb))).collect();
            let diffs: Vec<f64> = paired.iter().map(|&(ra, rb)| to_grid(100.0 * (ra - rb))).collect();
            let tested = paired.len() >= 2;
            let nan = f64::NAN;
            let test = tested.then(|| wilcoxon_signed_rank(&diffs));
            let boot = if tested {
                paired_bootstrap(&diffs, stats::RESAMPLES, &mut stats::rng(pair_stream(a, b)))
            } else {
                PairedBootstrap { median: nan, ci_low: nan, ci_high: nan, p_value: nan }
            };
            rows.push(PairRow {
                condition_a: label_a.to_string(),
                condition_b: label_b.to_string(),
                escort_a: median(&paired.iter().map(|p| 100.0 * p.0).collect::<Vec<_>>()),
                escort_b: median(&paired.iter().map(|p| 100.0 * p.1).collect::<Vec<_>>()),
                diff: median(&diffs),
                p_value: test.map_or(nan, |t| t.p_value),
                test: Test::Wilcoxon,
                seeds: paired.len(),
                statistic: test.map_or(nan, |t| t.statistic),
                effect_size: test.map_or(nan, |t| t.effect_size),
                boot_diff_low: boot.ci_low,
                boot_diff_high: boot.ci_high,
                boot_p: boot.p_value,
                method: test.map(|t| t.method),
            });
        }
    }
    rows
}

/// `pp` rounded to the nearest 1/[`DIFF_STEPS_PER_PP`]: equal numbers of steps, equal floats.
fn to_grid(pp: f64) -> f64 {
    (pp * DIFF_STEPS_PER_PP).round() / DIFF_STEPS_PER_PP
}

/// Writes `stats.csv` (replaced atomically): [`STATS_HEADER`], then `rows`.
pub fn write_stats_csv(path: &Path, rows: &[PairRow]) -> anyhow::Result<()> {
    crate::csv_file::write_rows(path, STATS_HEADER, rows)
}

#[cfg(test)]
mod tests;
