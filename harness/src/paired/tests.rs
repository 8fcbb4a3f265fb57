use super::*;

fn close(got: f64, want: f64, rel: f64) -> bool {
    (got - want).abs() <= rel * want.abs().max(f64::MIN_POSITIVE)
}

fn rates(pairs: &[(u64, f64)]) -> BTreeMap<u64, f64> {
    pairs.iter().copied().collect()
}

#[test]
fn hand_computed_small_cases() {
    // W+ = 1 + 2 + 3 = 6, W− = 0; of the 8 sign patterns only "all +" reaches 6: p = 2 · 1/8.
    let w = wilcoxon_signed_rank(&[1.0, 2.0, 3.0]);
    assert_eq!((w.n, w.statistic, w.p_value, w.effect_size, w.method), (3, 0.0, 0.25, 1.0, Method::Exact));
    // The zero is dropped; ranks 1..4, W− = 2; W+ ≤ 2 for {}, {1}, {2}: p = 2 · 3/16.
    let w = wilcoxon_signed_rank(&[1.0, -2.0, 3.0, 4.0, 0.0]);
    assert_eq!((w.n, w.statistic, w.p_value, w.effect_size), (4, 2.0, 0.375, 0.6));
    // Mid-ranks 1.5 1.5 3.5 3.5 5: W− = 3.5, W+ = 11.5; the patterns with W+ ≤ 3.5 are {}, each
    // 1.5 alone, each 3.5 alone and the two 1.5s: p = 2 · 6/32.
    let w = wilcoxon_signed_rank(&[1.0, 1.0, 2.0, -2.0, 3.0]);
    assert_eq!((w.statistic, w.p_value, w.effect_size), (3.5, 0.375, 8.0 / 15.0));
    // The classic table: n = 10, T = 8 has P(W ≤ 8) = 25/1024.
    let mut d: Vec<f64> = (1..=10).map(f64::from).collect();
    d[0] = -1.0;
    d[6] = -7.0;
    let w = wilcoxon_signed_rank(&d);
    assert_eq!((w.statistic, w.p_value, w.method), (8.0, 50.0 / 1024.0, Method::Exact));
    // 14 differences with zeros: normal. n = 1, W+ = 1, mean 1/2, σ² = 1·2·3/24: z = 1, p = 2Φ(−1).
    let mut d = vec![0.0; 13];
    d.push(1.0);
    let w = wilcoxon_signed_rank(&d);
    assert_eq!((w.n, w.statistic, w.method), (1, 0.0, Method::Normal));
    assert!(close(w.p_value, 0.317_310_507_862_914_1, 1e-12), "{w:?}");
    // 14 equal differences: W+ = 14 · 7.5 = 105, mean 52.5, σ² = (14·15·29 − (14³ − 14)/2)/24.
    let w = wilcoxon_signed_rank(&[0.5; 14]);
    let z = 52.5 / (4725.0f64 / 24.0).sqrt();
    assert!(close(w.p_value, libm::erfc(z / 2f64.sqrt()), 1e-12), "{w:?}");
}

#[test]
fn swapping_the_conditions_keeps_the_p_value() {
    let cases: [&[f64]; 4] = [
        &[1.0, -2.0, 3.0, 4.0, 0.0],
        &[0.5, 1.0, -0.5, 1.5, 0.5, 0.0, 1.0, 2.0, -1.0, 0.5],
        &[3.0, -1.0, 2.0, 2.0, -2.0, 5.0, 1.0, 1.0, 4.0, 0.0, 3.0, 6.0, -1.0, 2.0, 7.0, 1.0],
        &[0.25, -0.75, 1.25, 2.5, -3.5, 4.0],
    ];
    for d in cases {
        let negated: Vec<f64> = d.iter().map(|x| -x).collect();
        let (w, v) = (wilcoxon_signed_rank(d), wilcoxon_signed_rank(&negated));
        assert_eq!((w.statistic, w.p_value, w.method), (v.statistic, v.p_value, v.method), "{d:?}");
        assert_eq!(w.effect_size, -v.effect_size, "{d:?}");
    }
    // And through the rows: the same pair's stream, so the bootstrap mirrors too.
    let a = rates(&[(1, 0.60), (2, 0.71), (3, 0.55), (4, 0.80), (5, 0.62)]);
    let b = rates(&[(1, 0.50), (2, 0.72), (3, 0.45), (4, 0.70), (5, 0.66)]);
    let ab = &paired_rows(&[("sb", a.clone()), ("none", b.clone())])[0];
    let ba = &paired_rows(&[("none", b), ("sb", a)])[0];
    assert_eq!((ab.p_value, ab.statistic, ab.boot_p), (ba.p_value, ba.statistic, ba.boot_p));
    assert_eq!((ab.diff, ab.effect_size), (-ba.diff, -ba.effect_size));
    assert_eq!((ab.boot_diff_low, ab.boot_diff_high), (-ba.boot_diff_high, -ba.boot_diff_low));
    assert_eq!((ab.escort_a, ab.escort_b), (ba.escort_b, ba.escort_a));
}

#[test]
fn equal_conditions_give_p_1() {
    for n in [1, 5, 13, 14, 20, 60] {
        let w = wilcoxon_signed_rank(&vec![0.0; n]);
        assert_eq!((w.n, w.statistic, w.p_value, w.effect_size), (0, 0.0, 1.0, 0.0), "n = {n}");
    }
    let a = rates(&[(1, 0.6), (2, 0.7), (3, 0.5)]);
    let row = &paired_rows(&[("perfect", a.clone()), ("reference", a)])[0];
    assert_eq!(
        (row.diff, row.p_value, row.boot_p, row.boot_diff_low, row.boot_diff_high),
        (0.0, 1.0, 1.0, 0.0, 0.0)
    );
    // No differences at all say nothing, as scipy's NaN.
    let w = wilcoxon_signed_rank(&[]);
    assert!(w.p_value.is_nan() && w.statistic.is_nan());
}

#[test]
fn a_large_consistent_shift_gives_a_small_p() {
    let a: BTreeMap<u64, f64> = (0..10).map(|s| (s, 0.5 + 0.02 * s as f64)).collect();
    let b: BTreeMap<u64, f64> = a.iter().map(|(&s, &r)| (s, r - 0.2 - 0.005 * (s % 3) as f64)).collect();
    let row = &paired_rows(&[("sb", a), ("none", b)])[0];
    // every one of 10 differences positive: the most extreme of 2¹⁰ patterns, at either end
    assert_eq!((row.seeds, row.statistic, row.p_value, row.effect_size), (10, 0.0, 2.0 / 1024.0, 1.0));
    assert_eq!(row.boot_p, 0.0);
    assert!(20.0 <= row.boot_diff_low && row.boot_diff_high <= 21.0, "{row:?}");
    // and a shift in one direction far beyond the exact test's reach: the normal path
    let d: Vec<f64> = (0..60).map(|i| 1.0 + (i % 7) as f64).collect();
    let w = wilcoxon_signed_rank(&d);
    assert_eq!(w.method, Method::Normal);
    assert!(w.p_value < 1e-10, "{w:?}");
}

#[test]
fn one_episode_differences_tie_at_any_rate() {
    // 10 seeds, each a one-episode (0.5 pp) difference at its own rate, two of them negative.
    let episodes = |s: u64| 100 + 7 * s as i32;
    let a: BTreeMap<u64, f64> = (0..10).map(|s| (s, f64::from(episodes(s)) / 200.0)).collect();
    let b: BTreeMap<u64, f64> =
        (0..10).map(|s| (s, f64::from(episodes(s) + if s < 2 { 1 } else { -1 }) / 200.0)).collect();
    // unrounded, float noise splits the tie: one 0.5 pp sits below the others
    let raw: Vec<f64> = a.iter().map(|(s, ra)| 100.0 * (ra - b[s])).collect();
    assert_eq!(wilcoxon_signed_rank(&raw).statistic, 12.0, "{raw:?}");
    let row = &paired_rows(&[("sb", a), ("none", b)])[0];
    // one tie group: every rank 5.5, W− = 2 · 5.5
    assert_eq!(row.statistic, 11.0);
    assert_eq!(
        row.p_value,
        wilcoxon_signed_rank(&[0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, -0.5, -0.5]).p_value
    );
    assert_eq!(row.diff, 0.5);
}

#[test]
fn pairs_use_the_common_seeds_and_fewer_than_two_leave_the_test_empty() {
    let conditions = [
        ("sb", rates(&[(1, 0.60), (2, 0.70), (3, 0.80)])),
        ("none-ctx", rates(&[(2, 0.50), (3, 0.65), (4, 0.10)])),
        ("perfect-ctx", rates(&[(3, 0.90)])),
        ("sb-plan", rates(&[])),
    ];
    let rows = paired_rows(&conditions);
    let names: Vec<(&str, &str, usize)> =
        rows.iter().map(|r| (r.condition_a.as_str(), r.condition_b.as_str(), r.seeds)).collect();
    assert_eq!(
        names,
        [
            ("sb", "none-ctx", 2),
            ("sb", "perfect-ctx", 1),
            ("sb", "sb-plan", 0),
            ("none-ctx", "perfect-ctx", 1),
            ("none-ctx", "sb-plan", 0),
            ("perfect-ctx", "sb-plan", 0),
        ]
    );
    // seeds 2 and 3 only: 70 − 50 and 80 − 65
    assert_eq!((rows[0].escort_a, rows[0].escort_b, rows[0].diff), (75.0, 57.5, 17.5));
    assert_eq!((rows[0].p_value, rows[0].method), (0.5, Some(Method::Exact)));
    assert_eq!((rows[1].escort_a, rows[1].escort_b, rows[1].diff, rows[1].method), (80.0, 90.0, -10.0, None));
    assert!(rows[1].p_value.is_nan() && rows[1].boot_p.is_nan() && rows[2].escort_a.is_nan());

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("stats.csv");
    write_stats_csv(&path, &rows[..3]).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], STATS_HEADER);
    assert_eq!(
        lines[1],
        "sb,none-ctx,75.0000,57.5000,17.5000,5.0000e-1,wilcoxon,2,0.0000,1.0000,15.0000,20.0000,0.0000e0,exact"
    );
    assert_eq!(lines[2], "sb,perfect-ctx,80.0000,90.0000,-10.0000,,wilcoxon,1,,,,,,");
    assert_eq!(lines[3], "sb,sb-plan,,,,,wilcoxon,0,,,,,,");
    // No rows: the header alone.
    write_stats_csv(&path, &[]).unwrap();
    assert_eq!(std::fs::read_to_string(&path).unwrap(), format!("{STATS_HEADER}\n"));
}

#[test]
fn the_header_names_the_fields_in_order() {
    let row = paired_rows(&[("a", rates(&[(1, 0.5)])), ("b", rates(&[(1, 0.5)]))]).remove(0);
    let mut w = csv::Writer::from_writer(Vec::new());
    w.serialize(&row).unwrap();
    let text = String::from_utf8(w.into_inner().unwrap()).unwrap();
    assert_eq!(text.lines().next(), Some(STATS_HEADER));
}

#[test]
fn the_bootstrap_p_value_reads_which_side_of_0_the_medians_fall() {
    let boot = |d: &[f64]| paired_bootstrap(d, stats::RESAMPLES, &mut stats::rng(pair_stream(0, 1)));
    let all_up = boot(&[1.0, 2.0, 3.0, 4.0, 5.0]);
    assert_eq!((all_up.median, all_up.p_value), (3.0, 0.0));
    assert!(1.0 <= all_up.ci_low && all_up.ci_low <= 3.0 && 3.0 <= all_up.ci_high && all_up.ci_high <= 5.0);
    // symmetric about 0 with 0 in the middle: every resample median lands on both sides often
    let even = boot(&[-2.0, -1.0, 0.0, 1.0, 2.0]);
    assert_eq!(even.p_value, 1.0);
    // three negatives of nine: a median at or below 0 takes five of nine draws from them, which
    // happens (p well inside (0, 1)); and the same numbers every time
    let mixed = [3.0, 1.0, -4.0, 2.0, 5.0, -1.5, 2.5, -0.5, 6.0];
    let p = boot(&mixed).p_value;
    assert!(0.05 < p && p < 0.8, "{p}");
    assert_eq!(boot(&mixed), boot(&mixed));
    assert!(boot(&[]).p_value.is_nan());
}

/// Data sets for the differential test: differences whose |d| are distinct (the exact path up to
/// 50), tied or with zeros (exact up to 13, normal above), and escort-rate differences.
fn scipy_cases() -> Vec<Vec<f64>> {
    fn signed(magnitude: f64, rng: &mut impl Rng) -> f64 {
        if rng.random_bool(0.3) { -magnitude } else { magnitude }
    }
    let mut rng = stats::rng(0x5c1);
    let mut cases = Vec::new();
    for n in (3..=12).chain([14, 17, 20, 30, 50, 51, 60]) {
        // distinct magnitudes
        cases.push((0..n).map(|_| signed(rng.random_range(0.01..5.0), &mut rng)).collect());
        // ties: magnitudes on a coarse grid
        cases.push((0..n).map(|_| signed(0.5 * rng.random_range(1..5) as f64, &mut rng)).collect());
        // ties and zeros
        cases.push((0..n).map(|_| signed(0.5 * rng.random_range(0..4) as f64, &mut rng)).collect());
        // distinct magnitudes and one zero
        let mut d: Vec<f64> = (0..n).map(|_| signed(rng.random_range(0.01..5.0), &mut rng)).collect();
        d[n / 2] = 0.0;
        cases.push(d);
    }
    // n = 10 final escort rates out of 200 episodes: a − b in 0.5 pp steps, through the rows' rounding
    for shift in [0, 2, 8] {
        let diffs = (0..10)
            .map(|_| {
                let a = rng.random_range(80..160);
                let b: i32 = a - shift + rng.random_range(-6..=6);
                to_grid(100.0 * (f64::from(a) / 200.0 - f64::from(b) / 200.0))
            })
            .collect();
        cases.push(diffs);
    }
    cases.push(vec![0.5, 1.0, -0.5, 1.5, 0.5, 0.0, 1.0, 2.0, -1.0, 0.5]);
    cases.push(vec![1.0, 1.0, 2.0, -2.0, 3.0]);
    cases
}

#[test]
fn matches_scipy_wilcoxon() {
    let cases = scipy_cases();
    let out = gridworld::reference::run_script(
        "wilcoxon_ref.py",
        &[],
        serde_json::to_vec(&serde_json::json!({ "cases": cases })).unwrap(),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let out: serde_json::Value = serde_json::from_slice(&out).unwrap();
    assert_eq!(
        out["scipy"], "1.17.1",
        "the rules followed are scipy 1.17's: check them before moving the pin"
    );
    let results = out["results"].as_array().unwrap();
    assert_eq!(results.len(), cases.len());
    let mut paths = [0, 0];
    for (d, want) in cases.iter().zip(results) {
        let got = wilcoxon_signed_rank(d);
        let rel = match got.method {
            Method::Exact => 1e-9,
            Method::Normal => 1e-6,
        };
        paths[got.method as usize] += 1;
        let (statistic, p) = (want["statistic"].as_f64().unwrap(), want["p_value"].as_f64().unwrap());
        assert!(
            close(got.statistic, statistic, rel),
            "{d:?}: statistic {} vs scipy {statistic}",
            got.statistic
        );
        assert!(close(got.p_value, p, rel), "{d:?}: p {} ({:?}) vs scipy {p}", got.p_value, got.method);
    }
    assert!(paths[0] >= 40 && paths[1] >= 15, "exact and normal cases: {paths:?}");

    // The one documented departure: more than 13 differences, all zero.
    let out = gridworld::reference::run_script(
        "wilcoxon_ref.py",
        &[],
        br#"{"cases": [[0,0,0,0,0,0,0,0,0,0,0,0,0,0]]}"#.to_vec(),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let out: serde_json::Value = serde_json::from_slice(&out).unwrap();
    assert!(out["results"][0]["p_value"].is_null(), "scipy now gives {}: follow it", out["results"][0]);
    assert_eq!(wilcoxon_signed_rank(&[0.0; 14]).p_value, 1.0);
}
