//! An experiment's summary (SPEC §7, Fig. 2(b)): the runs `EXPERIMENT/runs/<condition>-s<seed>/`
//! that `scripts/experiment` trains ([`crate::pipeline`]), turned into `summary.csv`, `fig2b.png` and `fig2b.svg`, and a
//! markdown table of each condition's final point (`mbexperiment summarize EXPERIMENT`).
//!
//! Runs of one condition are aligned by evaluation index: the k-th row of every seed's `eval.csv`
//! is one point of the curve. All runs of an experiment share one evaluation schedule (every
//! `learner.eval_every` iterations) and one budget, so the k-th evaluations of two seeds were made
//! at the same learner iteration, while their env steps and DQN updates differ a little (actors
//! run at their own pace); the point's x is the median of those. Only indices every seed has are
//! used. A run resumed from a checkpoint repeats the evaluations made after that checkpoint;
//! [`surviving_timeline`] keeps the repeated ones. Departures from these assumptions are reported
//! as warnings rather than hidden.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use charts::{Band, BandPanel, BandPoint, Format, Reference, band_figure};
use learner::records::{EvalRow, read_eval};
use proto::Condition;
use serde::{Serialize, Serializer};

use crate::arm::Arm;
use crate::stats;

/// `summary.csv`'s columns, in order.
pub const SUMMARY_HEADER: &str = "condition,seeds,env_steps,dqn_updates,median,ci_low,ci_high,escort_rate";
/// The evaluation episodes per point SPEC §7 asks for (returns are bimodal: +100 or ≈ 0).
pub const MIN_EPISODES: usize = 200;

/// One run: its arm, its seed and its evaluations, oldest first.
pub struct Run {
    /// From the directory's name, `<arm>-s<seed>`.
    pub arm: Arm,
    pub seed: u64,
    /// Its `eval.csv`, the surviving timeline only ([`surviving_timeline`]).
    pub evals: Vec<EvalRow>,
}

/// One point of a condition's curve: the k-th evaluation of each of its seeds.
#[derive(Clone, Debug, PartialEq)]
pub struct Point {
    /// Seeds at this point.
    pub seeds: usize,
    /// Median across seeds of the env steps at the evaluation.
    pub env_steps: f64,
    /// Median across seeds of the DQN updates at the evaluation.
    pub dqn_updates: f64,
    /// Median across seeds of each seed's mean greedy return.
    pub median: f64,
    /// Lower end of the 95 % percentile-bootstrap interval of that median.
    pub ci_low: f64,
    /// Upper end of that interval.
    pub ci_high: f64,
    /// Median across seeds of the escort rate.
    pub escort_rate: f64,
    /// Median across seeds of the mean KL(b_n ‖ b̂) to the leader's true belief over the
    /// evaluation's decisions (NaN when a seed's `eval.csv` predates the column).
    pub belief_kl: f64,
}

/// An arm's curve.
pub struct Curve {
    pub arm: Arm,
    /// The seeds it is made of, ascending.
    pub seeds: Vec<u64>,
    /// One per evaluation index every seed has, in order.
    pub points: Vec<Point>,
}

/// The task's exact ceiling over the evaluation episodes (`EXPERIMENT/ceiling.csv`, written by
/// `gridworld ceiling --csv`), as the figure's line and the table's last rows.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CeilingLine {
    pub episodes: usize,
    /// Mean over the episodes of the omniscient follower's best return (a seed's point is a mean
    /// return over the same episodes).
    pub omniscient_return: f64,
    pub omniscient_escort: f64,
    /// Escort rates of the scripted followers (a) true pose, (b) observed, (c) blind.
    pub scripted_escort: [f64; 3],
    pub scripted_return: [f64; 3],
    /// (d) the memoryless reactive follower's escort rate and mean return; `None` for a file
    /// written before it had its columns.
    pub reactive: Option<(f64, f64)>,
}

impl CeilingLine {
    /// Reads a `gridworld ceiling --csv` file.
    pub fn read(path: &Path) -> anyhow::Result<CeilingLine> {
        let mut r = csv::Reader::from_path(path).with_context(|| format!("reading {}", path.display()))?;
        let headers = r.headers()?.clone();
        let col = |name: &str| {
            headers
                .iter()
                .position(|h| h == name)
                .with_context(|| format!("{} has no column {name}", path.display()))
        };
        // The escort and return columns of the omniscient follower, then of (a), (b), (c), and
        // of (d) when the file has them (it is read by name: older files lack the last two).
        let names = &gridworld::task::ceiling::CSV_HEADER[3..];
        let (required, rest) = names.split_at(8);
        let reactive = &rest[..2]; // reactive_escort, reactive_return (task v3's columns follow)
        let mut cols = required.iter().map(|n| col(n)).collect::<anyhow::Result<Vec<_>>>()?;
        let reactive_cols: Option<Vec<usize>> =
            reactive.iter().map(|n| headers.iter().position(|h| h == *n)).collect();
        let has_reactive = reactive_cols.is_some();
        cols.extend(reactive_cols.into_iter().flatten());
        let mut sums = [0.0f64; 10];
        let mut n = 0;
        for row in r.records() {
            let row = row.with_context(|| format!("reading {}", path.display()))?;
            for (sum, &c) in sums.iter_mut().zip(&cols) {
                *sum += row[c]
                    .parse::<f64>()
                    .with_context(|| format!("{}: {:?} is not a number", path.display(), &row[c]))?;
            }
            n += 1;
        }
        anyhow::ensure!(n > 0, "{} has no episodes", path.display());
        let m = sums.map(|v| v / n as f64);
        Ok(CeilingLine {
            episodes: n,
            omniscient_escort: m[0],
            omniscient_return: m[1],
            scripted_escort: [m[2], m[4], m[6]],
            scripted_return: [m[3], m[5], m[7]],
            reactive: has_reactive.then_some((m[8], m[9])),
        })
    }
}

/// An experiment's curves, in [`Arm::order`], and what the reader should know about them.
pub struct Summary {
    /// Conditions without runs have no curve.
    pub curves: Vec<Curve>,
    /// The task's ceiling, when the experiment has its `ceiling.csv`.
    pub ceiling: Option<CeilingLine>,
    /// One sentence each: what was left out, or which assumption of the alignment did not hold.
    pub warnings: Vec<String>,
    /// The paired tests between arms on their per-seed final escort rates (`stats.csv`).
    pub pairs: Vec<crate::paired::PairRow>,
}

/// One row of `summary.csv`. Fields in [`SUMMARY_HEADER`] order.
#[derive(Serialize)]
struct SummaryRow {
    condition: Arm,
    seeds: usize,
    #[serde(serialize_with = "shortest")]
    env_steps: f64,
    #[serde(serialize_with = "shortest")]
    dqn_updates: f64,
    #[serde(serialize_with = "fixed4")]
    median: f64,
    #[serde(serialize_with = "fixed4")]
    ci_low: f64,
    #[serde(serialize_with = "fixed4")]
    ci_high: f64,
    #[serde(serialize_with = "fixed4")]
    escort_rate: f64,
}

/// A count that is a median: `4000`, or `4000.5` between two seeds.
fn shortest<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(v)
}

fn fixed4<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(&format_args!("{v:.4}"))
}

/// `seeds.csv`'s columns: each run's final evaluation (the values the paired tests compare).
pub const SEEDS_HEADER: &str = "condition,seed,env_steps,dqn_updates,mean_return,escort_rate,belief_kl";

/// One row of `seeds.csv`. Fields in [`SEEDS_HEADER`] order.
#[derive(Serialize)]
struct SeedRow {
    condition: Arm,
    seed: u64,
    env_steps: u64,
    dqn_updates: u64,
    #[serde(serialize_with = "fixed4")]
    mean_return: f64,
    #[serde(serialize_with = "fixed4")]
    escort_rate: f64,
    #[serde(serialize_with = "fixed4")]
    belief_kl: f64,
}

/// Writes `seeds.csv` (replaced atomically): the final evaluation of every run, by arm and seed.
fn write_seeds_csv(runs: &[Run], path: &Path) -> anyhow::Result<()> {
    let rows = runs.iter().filter_map(|run| {
        let last = run.evals.last()?;
        Some(SeedRow {
            condition: run.arm,
            seed: run.seed,
            env_steps: last.env_steps,
            dqn_updates: last.dqn_updates,
            mean_return: last.mean_return,
            escort_rate: last.escort_rate,
            belief_kl: last.belief_kl,
        })
    });
    crate::csv_file::write_rows(path, SEEDS_HEADER, rows)
}

/// Each arm's final escort rate per seed (its last evaluation), arms in [`Arm::order`]: what
/// `stats.csv` pairs seed by seed (seed s of two arms shares its phase-1 models and the 200
/// evaluation episodes).
fn final_escort(runs: &[Run]) -> Vec<(Arm, std::collections::BTreeMap<u64, f64>)> {
    let mut arms: Vec<(Arm, std::collections::BTreeMap<u64, f64>)> = Vec::new();
    for run in runs {
        let Some(last) = run.evals.last() else { continue };
        match arms.iter_mut().find(|(a, _)| *a == run.arm) {
            Some((_, seeds)) => {
                seeds.insert(run.seed, last.escort_rate);
            }
            None => arms.push((run.arm, [(run.seed, last.escort_rate)].into())),
        }
    }
    arms.sort_by_key(|(a, _)| a.order());
    arms
}

/// The files [`summarize`] writes.
pub struct Written {
    /// `summary.csv`.
    pub csv: PathBuf,
    /// `seeds.csv`: each run's final evaluation.
    pub seeds: PathBuf,
    /// `stats.csv`: the paired tests between arms on their per-seed final escort rates.
    pub stats: PathBuf,
    /// `fig2b.png`.
    pub png: PathBuf,
    /// `fig2b.svg`.
    pub svg: PathBuf,
}

/// Reads `dir/runs/*/eval.csv` (and `dir/ceiling.csv` when there is one), writes `dir/summary.csv`,
/// `dir/seeds.csv`, `dir/fig2b.png` and `dir/fig2b.svg`.
pub fn summarize(dir: &Path) -> anyhow::Result<(Summary, Written)> {
    let (runs, mut warnings) = read_runs(dir)?;
    if runs.is_empty() {
        anyhow::bail!(
            "no run under {} has evaluations yet ({})",
            dir.join("runs").display(),
            if warnings.is_empty() { "the folder is empty".into() } else { warnings.join("; ") }
        );
    }
    let mut summary = Summary::of(&runs);
    let ceiling = dir.join("ceiling.csv");
    if ceiling.exists() {
        summary.ceiling = Some(CeilingLine::read(&ceiling)?);
    } else {
        warnings.push("no ceiling.csv (gridworld ceiling --csv): the figure has no ceiling line".into());
    }
    warnings.append(&mut summary.warnings);
    summary.warnings = warnings;
    let written = Written {
        csv: dir.join("summary.csv"),
        seeds: dir.join("seeds.csv"),
        stats: dir.join("stats.csv"),
        png: dir.join("fig2b.png"),
        svg: dir.join("fig2b.svg"),
    };
    summary.write_csv(&written.csv)?;
    write_seeds_csv(&runs, &written.seeds)?;
    crate::paired::write_stats_csv(&written.stats, &summary.pairs)?;
    for path in [&written.png, &written.svg] {
        summary.draw(path).with_context(|| format!("drawing {}", path.display()))?;
    }
    Ok((summary, written))
}

/// The folder of one run under `runs/`: `<arm>-s<seed>`, e.g. `sb-s3` or `none-ctx-s3`
/// ([`parse_run_name`] reads it back).
pub fn run_name(arm: Arm, seed: u64) -> String {
    format!("{arm}-s{seed}")
}

/// [`summarize`], then what `mbexperiment summarize` prints: the warnings and the written files on
/// stderr, the final points as a markdown table on stdout.
pub fn summarize_and_report(dir: &Path) -> anyhow::Result<()> {
    let (summary, written) =
        summarize(dir).with_context(|| format!("summarizing the experiment {}", dir.display()))?;
    for warning in &summary.warnings {
        eprintln!("warning: {warning}");
    }
    print!("{}", summary.markdown());
    print!("\n{}", summary.pairs_markdown());
    for path in [&written.csv, &written.seeds, &written.stats, &written.png, &written.svg] {
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

/// `<arm>-s<seed>`, e.g. `sb-s3`, as (arm, seed).
pub fn parse_run_name(name: &str) -> Option<(Arm, u64)> {
    let (arm, seed) = name.rsplit_once("-s")?;
    if !seed.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    Some((arm.parse().ok()?, seed.parse().ok()?))
}

/// The runs under `dir/runs/`, sorted by condition and seed, and warnings about what was left out.
pub fn read_runs(dir: &Path) -> anyhow::Result<(Vec<Run>, Vec<String>)> {
    let runs_dir = dir.join("runs");
    let entries = std::fs::read_dir(&runs_dir).with_context(|| {
        format!(
            "reading {} (an experiment directory holds runs/<condition>-s<seed>/eval.csv)",
            runs_dir.display()
        )
    })?;
    let mut names = Vec::new();
    for entry in entries {
        let entry = entry.with_context(|| format!("reading {}", runs_dir.display()))?;
        if entry.path().is_dir() {
            names.push(entry.file_name().to_string_lossy().into_owned());
        }
    }
    names.sort();
    let (mut runs, mut warnings) = (Vec::new(), Vec::new());
    for name in names {
        let Some((arm, seed)) = parse_run_name(&name) else {
            warnings.push(format!(
                "runs/{name} is not named <condition>-s<seed> (e.g. sb-s1, none-ctx-s1): left out"
            ));
            continue;
        };
        let path = runs_dir.join(&name).join("eval.csv");
        if !path.exists() {
            warnings.push(format!("runs/{name} has no eval.csv yet: left out"));
            continue;
        }
        let read = read_eval(&path)?;
        if read.skipped > 0 {
            warnings
                .push(format!("runs/{name}/eval.csv: {} rows do not parse and were skipped", read.skipped));
        }
        let (evals, superseded) = surviving_timeline(read.rows);
        if superseded > 0 {
            warnings.push(format!(
                "runs/{name}: {superseded} evaluations made after the checkpoint it resumed from were \
                 repeated; the repeats are used"
            ));
        }
        if evals.is_empty() {
            warnings.push(format!("runs/{name} has no evaluations yet: left out"));
            continue;
        }
        runs.push(Run { arm, seed, evals });
    }
    runs.sort_by_key(|r| (r.arm.order(), r.seed));
    Ok((runs, warnings))
}

/// The evaluations of the run's last timeline, and how many were dropped. A learner resumed from a
/// checkpoint counts its iterations from that checkpoint's again, so a row whose iteration is not
/// above the previous row's starts a new timeline, and the earlier rows at or above its iteration
/// (made after the checkpoint, then lost with the process) are dropped.
pub fn surviving_timeline(rows: Vec<EvalRow>) -> (Vec<EvalRow>, usize) {
    let mut kept: Vec<EvalRow> = Vec::with_capacity(rows.len());
    let mut dropped = 0;
    for row in rows {
        while kept.last().is_some_and(|last| last.iteration >= row.iteration) {
            kept.pop();
            dropped += 1;
        }
        kept.push(row);
    }
    (kept, dropped)
}

impl Summary {
    /// The curves of `runs` (sorted by condition and seed, as [`read_runs`] returns them).
    pub fn of(runs: &[Run]) -> Summary {
        let mut warnings = Vec::new();
        for run in runs {
            let fewest = run.evals.iter().map(|e| e.episodes).min().unwrap_or(0);
            if fewest < MIN_EPISODES {
                warnings.push(format!(
                    "{}-s{}: evaluations of {fewest} episodes, fewer than the {MIN_EPISODES} SPEC §7 asks \
                     for (returns are bimodal): pass --set learner.eval_episodes={MIN_EPISODES}",
                    run.arm, run.seed
                ));
            }
        }
        let mut curves = Vec::new();
        let mut arms: Vec<Arm> = Vec::new();
        for run in runs {
            if !arms.contains(&run.arm) {
                arms.push(run.arm);
            }
        }
        arms.sort_by_key(|a| a.order());
        for condition in arms {
            let ordinal = condition.code();
            let runs: Vec<&Run> = runs.iter().filter(|r| r.arm == condition).collect();
            let lengths = runs.iter().map(|r| r.evals.len());
            let (common, most) = (lengths.clone().min().unwrap_or(0), lengths.max().unwrap_or(0));
            if common < most {
                warnings.push(format!(
                    "{condition}: its seeds have {common} to {most} evaluations; the curve stops at {common}, \
                     the most every seed has"
                ));
            }
            if let Some(k) =
                (0..common).find(|&k| runs.iter().any(|r| r.evals[k].iteration != runs[0].evals[k].iteration))
            {
                let at: Vec<String> =
                    runs.iter().map(|r| format!("s{}: {}", r.seed, r.evals[k].iteration)).collect();
                warnings.push(format!(
                    "{condition}: evaluation {k} was made at different learner iterations ({}): the runs do \
                     not share one evaluation schedule, so points of one index are not comparable",
                    at.join(", ")
                ));
            }
            let points = (0..common)
                .map(|k| {
                    let column =
                        |f: fn(&EvalRow) -> f64| runs.iter().map(|r| f(&r.evals[k])).collect::<Vec<_>>();
                    let returns = column(|e| e.mean_return);
                    let stream = (ordinal << 32) | k as u64;
                    let (ci_low, ci_high) = stats::bootstrap_median_ci(
                        &returns,
                        stats::LEVEL,
                        stats::RESAMPLES,
                        &mut stats::rng(stream),
                    );
                    Point {
                        seeds: runs.len(),
                        env_steps: charts::median(&column(|e| e.env_steps as f64)),
                        dqn_updates: charts::median(&column(|e| e.dqn_updates as f64)),
                        median: charts::median(&returns),
                        ci_low,
                        ci_high,
                        escort_rate: charts::median(&column(|e| e.escort_rate)),
                        belief_kl: charts::median(&column(|e| e.belief_kl)),
                    }
                })
                .collect();
            curves.push(Curve { arm: condition, seeds: runs.iter().map(|r| r.seed).collect(), points });
        }
        let pairs = crate::paired::paired_rows(&final_escort(runs));
        Summary { curves, ceiling: None, warnings, pairs }
    }

    /// Writes `summary.csv` (replaced atomically): one row per condition per point.
    pub fn write_csv(&self, path: &Path) -> anyhow::Result<()> {
        let rows = self.curves.iter().flat_map(|curve| {
            curve.points.iter().map(|p| SummaryRow {
                condition: curve.arm,
                seeds: p.seeds,
                env_steps: p.env_steps,
                dqn_updates: p.dqn_updates,
                median: p.median,
                ci_low: p.ci_low,
                ci_high: p.ci_high,
                escort_rate: p.escort_rate,
            })
        });
        crate::csv_file::write_rows(path, SUMMARY_HEADER, rows)
    }

    /// The final point of `arm`'s curve, if it has one.
    pub fn last(&self, arm: Arm) -> Option<&Point> {
        self.curves.iter().find(|c| c.arm == arm).and_then(|c| c.points.last())
    }

    /// Draws Fig. 2(b) at `path` (PNG, or SVG for `.svg`): two panels, x = env steps and x = DQN
    /// updates, a median curve with its shaded interval per condition, and a dashed line at the
    /// final median of `perfect`.
    pub fn draw(&self, path: &Path) -> std::io::Result<()> {
        let labels: Vec<String> =
            self.curves.iter().map(|c| format!("{} ({} seeds)", c.arm, c.seeds.len())).collect();
        let by = |x: fn(&Point) -> f64| -> Vec<Vec<BandPoint>> {
            self.curves
                .iter()
                .map(|c| {
                    c.points
                        .iter()
                        .map(|p| BandPoint { x: x(p), median: p.median, low: p.ci_low, high: p.ci_high })
                        .collect()
                })
                .collect()
        };
        let (steps, updates) = (by(|p| p.env_steps), by(|p| p.dqn_updates));
        let (steps, updates) = (bands(&self.curves, &labels, &steps), bands(&self.curves, &labels, &updates));
        let perfect = Arm::paper(Condition::Perfect);
        let reference_label = self.last(perfect).map(|p| format!("perfect, final median ({:.2})", p.median));
        let mut references: Vec<Reference> = self
            .last(perfect)
            .zip(reference_label.as_deref())
            .map(|(p, label)| Reference { label, y: p.median, rgb: [70, 70, 70] })
            .into_iter()
            .collect();
        let ceiling_label = self
            .ceiling
            .map(|c| format!("ceiling: omniscient follower, mean best return ({:.2})", c.omniscient_return));
        if let (Some(c), Some(label)) = (self.ceiling, ceiling_label.as_deref()) {
            references.push(Reference { label, y: c.omniscient_return, rgb: [200, 30, 30] });
        }
        let panels = [
            BandPanel {
                title: "Fig. 2(b): return vs environment steps",
                x_label: "environment steps",
                bands: &steps,
            },
            BandPanel { title: "Fig. 2(b): return vs DQN updates", x_label: "DQN updates", bands: &updates },
        ];
        let y_label = "greedy return (median over seeds, 95 % CI)";
        let bytes = band_figure(Format::of(path), y_label, &panels, &references, 1600, 560)?;
        fsio::write_atomic(path, &bytes)
    }

    /// The paired tests of `stats.csv` as a markdown table: per pair of arms, the median final
    /// escort rates over the common seeds, the median per-seed difference with its paired
    /// bootstrap interval, the Wilcoxon signed-rank p-value and the rank-biserial effect size.
    pub fn pairs_markdown(&self) -> String {
        let mut out = String::from(
            "| a | b | seeds | escort a | escort b | median diff (95 % CI) | Wilcoxon p | effect size |\n\
             |---|---|---:|---:|---:|---:|---:|---:|\n",
        );
        for r in &self.pairs {
            let _ = writeln!(
                out,
                "| {} | {} | {} | {:.1} % | {:.1} % | {:+.1} [{:+.1}, {:+.1}] | {:.2e} | {:+.2} |",
                r.condition_a,
                r.condition_b,
                r.seeds,
                r.escort_a,
                r.escort_b,
                r.diff,
                r.boot_diff_low,
                r.boot_diff_high,
                r.p_value,
                r.effect_size
            );
        }
        out
    }

    /// The final point of each condition as a markdown table.
    pub fn markdown(&self) -> String {
        let mut out = String::from(
            "| condition | seeds | env steps | DQN updates | median return | 95 % CI | escort rate | KL to the leader's belief |\n\
             |---|---:|---:|---:|---:|---:|---:|---:|\n",
        );
        for curve in &self.curves {
            if let Some(p) = curve.points.last() {
                let _ = writeln!(
                    out,
                    "| {} | {} | {:.0} | {:.0} | {:.2} | [{:.2}, {:.2}] | {:.1} % | {:.3} |",
                    curve.arm,
                    p.seeds,
                    p.env_steps,
                    p.dqn_updates,
                    p.median,
                    p.ci_low,
                    p.ci_high,
                    100.0 * p.escort_rate,
                    p.belief_kl
                );
            }
        }
        if let Some(c) = self.ceiling {
            let _ = writeln!(
                out,
                "| ceiling: omniscient (exhaustive search) | – | – | – | {:.2} (mean) | – | {:.1} % |",
                c.omniscient_return,
                100.0 * c.omniscient_escort
            );
            // (name, escort rate, mean return, whether it is told anything of the leader)
            let (e, r) = (c.scripted_escort, c.scripted_return);
            let mut rows = vec![
                ("(a) scripted, true pose", e[0], r[0], true),
                ("(b) scripted, observed", e[1], r[1], true),
                ("(c) scripted, blind", e[2], r[2], false),
            ];
            if let Some((escort, ret)) = c.reactive {
                rows.push(("(d) scripted, reactive (memoryless)", escort, ret, true));
            }
            for &(name, escort, ret, _) in &rows {
                let _ =
                    writeln!(out, "| {name} | – | – | – | {ret:.2} (mean) | – | {:.1} % |", 100.0 * escort);
            }
            // SPEC §7 (amended 2026-12-22): the headroom is over the best follower without the
            // leader's belief that is told something of the leader; the first of equals wins.
            let best = rows.iter().filter(|row| row.3).fold(None::<(&str, f64)>, |b, row| match b {
                Some(b) if b.1 >= row.1 => Some(b),
                _ => Some((row.0, row.1)),
            });
            if let Some((name, escort)) = best {
                let _ = writeln!(
                    out,
                    "\nbest follower without the leader's belief: {name} at {:.1} %; headroom (ceiling − best) {:.1} points",
                    100.0 * escort,
                    100.0 * (c.omniscient_escort - escort)
                );
            }
        }
        out
    }
}

/// One band per curve, over `points[i]` (curve i's points along one x-axis), labelled `labels[i]`.
fn bands<'a>(curves: &[Curve], labels: &'a [String], points: &'a [Vec<BandPoint>]) -> Vec<Band<'a>> {
    curves
        .iter()
        .zip(points)
        .zip(labels)
        .map(|((c, points), label)| Band { label, points, rgb: colour(c.arm) })
        .collect()
}

/// Each arm's colour in the figure (`sb`, ours, the strongest): the condition's hue, darker with
/// the context block; `sb-plan` purple.
fn colour(arm: Arm) -> [u8; 3] {
    let base = match arm.condition {
        Condition::Sb if arm.plan_bridge => [140, 60, 170],
        Condition::Sb => [31, 90, 200],
        Condition::Perfect => [40, 150, 60],
        Condition::NoBelief => [130, 130, 130],
        Condition::Reference => [230, 120, 20],
    };
    if arm.ctx { base.map(|c| c / 2) } else { base }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One evaluation: `k`-th of a run, 500 iterations apart.
    fn eval(
        k: u64,
        env_steps: u64,
        dqn_updates: u64,
        mean_return: f64,
        escort_rate: f64,
        episodes: usize,
    ) -> EvalRow {
        EvalRow {
            wall_s: k as f64,
            env_steps,
            iteration: 500 * (k + 1),
            dqn_updates,
            version: k,
            episodes,
            mean_return,
            median_return: mean_return,
            escort_rate,
            belief_kl: 1.0 - escort_rate,
        }
    }

    fn write_run(dir: &Path, name: &str, rows: &[EvalRow]) {
        let run = dir.join("runs").join(name);
        std::fs::create_dir_all(&run).unwrap();
        let mut w = csv::Writer::from_path(run.join("eval.csv")).unwrap();
        for row in rows {
            w.serialize(row).unwrap();
        }
        w.flush().unwrap();
    }

    /// sb: three seeds of two evaluations, one seed with a third; perfect: two seeds; none: one seed
    /// evaluated on too few episodes; and two directories that are not runs.
    fn experiment(dir: &Path) {
        write_run(dir, "sb-s1", &[eval(0, 1000, 400, 10.0, 0.1, 200), eval(1, 2000, 900, 50.0, 0.5, 200)]);
        write_run(dir, "sb-s2", &[eval(0, 1100, 410, 20.0, 0.2, 200), eval(1, 2100, 910, 70.0, 0.7, 200)]);
        write_run(
            dir,
            "sb-s3",
            &[
                eval(0, 1200, 420, 60.0, 0.6, 200),
                eval(1, 2200, 920, 80.0, 0.8, 200),
                eval(2, 3200, 1420, 90.0, 0.9, 200),
            ],
        );
        write_run(
            dir,
            "perfect-s1",
            &[eval(0, 1000, 400, 70.0, 0.7, 250), eval(1, 2000, 900, 80.0, 0.8, 250)],
        );
        write_run(
            dir,
            "perfect-s2",
            &[eval(0, 1001, 401, 74.0, 0.74, 250), eval(1, 2001, 901, 90.0, 0.9, 250)],
        );
        write_run(dir, "none-s1", &[eval(0, 1000, 400, 2.0, 0.02, 32)]);
        std::fs::create_dir_all(dir.join("runs/notes")).unwrap();
        std::fs::create_dir_all(dir.join("runs/reference-s1")).unwrap();
    }

    #[test]
    fn run_names_are_condition_dash_s_seed() {
        assert_eq!(parse_run_name("sb-s1"), Some((Arm::paper(Condition::Sb), 1)));
        assert_eq!(parse_run_name("none-s12"), Some((Arm::paper(Condition::NoBelief), 12)));
        assert_eq!(parse_run_name("reference-s3"), Some((Arm::paper(Condition::Reference), 3)));
        let ctx = Arm { condition: Condition::NoBelief, ctx: true, plan_bridge: false };
        assert_eq!(parse_run_name("none-ctx-s4"), Some((ctx, 4)));
        let plan = Arm { condition: Condition::Sb, ctx: false, plan_bridge: true };
        assert_eq!(parse_run_name("sb-plan-s10"), Some((plan, 10)));
        for c in Condition::ALL {
            for arm in [Arm::paper(c), Arm { ctx: true, ..Arm::paper(c) }] {
                assert_eq!(parse_run_name(&run_name(arm, 7)), Some((arm, 7)));
            }
        }
        for bad in ["foo-s1", "sb-1", "sb-sx", "sb-s", "sb-s+1", "sb", "-s1", "none-plan-s1", "sb-ctxs1"] {
            assert_eq!(parse_run_name(bad), None, "{bad}");
        }
    }

    #[test]
    fn a_resumed_run_keeps_its_repeated_evaluations() {
        let iterations = |rows: &[EvalRow]| rows.iter().map(|r| r.iteration).collect::<Vec<_>>();
        let at = |its: &[u64]| {
            its.iter()
                .enumerate()
                .map(|(i, &it)| EvalRow { iteration: it, ..eval(i as u64, 0, 0, i as f64, 0.0, 200) })
                .collect::<Vec<_>>()
        };
        let (kept, dropped) = surviving_timeline(at(&[500, 1000, 1500, 1500, 2000]));
        assert_eq!((iterations(&kept), dropped), (vec![500, 1000, 1500, 2000], 1));
        assert_eq!(kept[2].mean_return, 3.0, "the repeat, made after the resume, is kept");
        let (kept, dropped) = surviving_timeline(at(&[500, 1000, 1500, 1000, 1500]));
        assert_eq!((iterations(&kept), dropped), (vec![500, 1000, 1500], 2));
        assert_eq!(surviving_timeline(at(&[500, 1000])).1, 0);
    }

    #[test]
    fn summarize_writes_the_csv_the_figure_and_the_table() {
        let dir = tempfile::tempdir().unwrap();
        experiment(dir.path());
        let (summary, written) = summarize(dir.path()).unwrap();

        let text = std::fs::read_to_string(&written.csv).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "condition,seeds,env_steps,dqn_updates,median,ci_low,ci_high,escort_rate");
        assert_eq!(lines.len(), 1 + 2 + 2 + 1, "sb and perfect have two common points, none one:\n{text}");
        // sb at its first evaluation: returns 10, 20, 60.
        assert!(lines[1].starts_with("sb,3,1100,410,20.0000,"), "{}", lines[1]);
        assert!(lines[1].ends_with(",0.2000"), "{}", lines[1]);
        assert!(lines[2].starts_with("sb,3,2100,910,70.0000,"), "{}", lines[2]);
        // perfect: two seeds, so medians are midpoints.
        assert!(lines[3].starts_with("perfect,2,1000.5,400.5,72.0000,"), "{}", lines[3]);
        assert!(lines[5].starts_with("none,1,1000,400,2.0000,2.0000,2.0000,0.0200"), "{}", lines[5]);

        let sb = &summary.curves[0];
        assert_eq!((sb.arm, &sb.seeds[..]), (Arm::paper(Condition::Sb), &[1, 2, 3][..]));
        for p in &sb.points {
            assert!(p.ci_low <= p.median && p.median <= p.ci_high, "{p:?}");
        }
        let first = &sb.points[0];
        assert!(first.ci_low >= 10.0 && first.ci_high <= 60.0 && first.ci_low < first.ci_high, "{first:?}");
        assert_eq!(summary.last(Arm::paper(Condition::Perfect)).unwrap().median, 85.0);
        assert!(summary.last(Arm::paper(Condition::Reference)).is_none());

        let warned = |what: &str| summary.warnings.iter().any(|w| w.contains(what));
        assert!(warned("none-s1: evaluations of 32 episodes, fewer than the 200"), "{:?}", summary.warnings);
        assert!(warned("runs/notes is not named"), "{:?}", summary.warnings);
        assert!(warned("runs/reference-s1 has no eval.csv"), "{:?}", summary.warnings);
        assert!(warned("sb: its seeds have 2 to 3 evaluations"), "{:?}", summary.warnings);
        assert!(!warned("sb-s1: evaluations of"), "{:?}", summary.warnings);

        let seeds = std::fs::read_to_string(&written.seeds).unwrap();
        let seeds: Vec<&str> = seeds.lines().collect();
        assert_eq!(seeds[0], SEEDS_HEADER);
        assert_eq!(
            seeds[3], "sb,3,3200,1420,90.0000,0.9000,0.1000",
            "each run's last evaluation:\n{seeds:?}"
        );
        assert_eq!(seeds.len(), 1 + 3 + 2 + 1);

        let stats = std::fs::read_to_string(&written.stats).unwrap();
        let stats: Vec<&str> = stats.lines().collect();
        assert_eq!(stats[0], crate::paired::STATS_HEADER);
        assert_eq!(stats.len(), 1 + 3, "sb–perfect, sb–none, perfect–none:\n{stats:?}");
        assert!(stats[1].starts_with("sb,perfect,"), "{}", stats[1]);
        assert!(stats[3].starts_with("perfect,none,"), "{}", stats[3]);

        let table = summary.markdown();
        assert!(table.starts_with("| condition | seeds |"), "{table}");
        assert!(table.contains("| sb | 3 | 2100 | 910 | 70.00 | ["), "{table}");
        assert!(table.contains("| perfect | 2 | 2000 | 900 | 85.00 | ["), "{table}");
        assert!(table.contains("| none | 1 | 1000 | 400 | 2.00 | [2.00, 2.00] | 2.0 % | 0.980 |"), "{table}");

        // The PNG decodes, at the figure's size; the SVG has both panels and the reference line.
        let file = std::io::BufReader::new(std::fs::File::open(&written.png).unwrap());
        let mut reader = png::Decoder::new(file).read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (1600, 560));
        assert!(
            buf.chunks_exact(3).any(|p| p == colour(Arm::paper(Condition::Sb))),
            "no sb curve in the PNG"
        );
        let svg = std::fs::read_to_string(&written.svg).unwrap();
        for text in ["return vs environment steps", "return vs DQN updates", "perfect, final median (85.00)"]
        {
            assert!(svg.contains(text), "the SVG lacks {text:?}");
        }

        // Reproducible: a second summary writes the same file.
        summarize(dir.path()).unwrap();
        assert_eq!(std::fs::read_to_string(&written.csv).unwrap(), text);
        assert!(warned("no ceiling.csv"), "{:?}", summary.warnings);
    }

    #[test]
    fn the_ceiling_is_a_line_in_the_figure_and_rows_in_the_table_not_in_summary_csv() {
        let dir = tempfile::tempdir().unwrap();
        experiment(dir.path());
        // Two episodes as `gridworld ceiling --csv` writes them.
        std::fs::write(
            dir.path().join("ceiling.csv"),
            "episode,key,d0,omniscient_escort,omniscient_return,true_pose_escort,true_pose_return,\
             observed_escort,observed_return,blind_escort,blind_return\n\
             0,00000000000000a0,2,1,110.0000,1,104.0000,1,100.0000,0,1.0000\n\
             1,00000000000000b0,3,1,114.0000,0,10.0000,0,8.0000,0,3.0000\n",
        )
        .unwrap();
        let (summary, written) = summarize(dir.path()).unwrap();
        let c = summary.ceiling.unwrap();
        assert_eq!((c.episodes, c.omniscient_return, c.omniscient_escort), (2, 112.0, 1.0));
        assert_eq!((c.scripted_escort, c.scripted_return), ([0.5, 0.5, 0.0], [57.0, 54.0, 2.0]));
        assert_eq!(c.reactive, None, "a file from before the reactive follower still reads");
        let table = summary.markdown();
        assert!(!table.contains("(d) scripted"), "{table}");
        assert!(
            table.contains(
                "best follower without the leader's belief: (a) scripted, true pose at 50.0 %; \
                 headroom (ceiling − best) 50.0 points"
            ),
            "{table}"
        );
        assert!(
            table.contains(
                "| ceiling: omniscient (exhaustive search) | – | – | – | 112.00 (mean) | – | 100.0 % |"
            ),
            "{table}"
        );
        assert!(table.contains("| (c) scripted, blind | – | – | – | 2.00 (mean) | – | 0.0 % |"), "{table}");
        let svg = std::fs::read_to_string(&written.svg).unwrap();
        assert!(svg.contains("ceiling: omniscient follower, mean best return (112.00)"), "no ceiling line");
        let csv = std::fs::read_to_string(&written.csv).unwrap();
        assert!(csv.lines().all(|l| !l.starts_with("ceiling")), "summary.csv keeps its columns and rows");
        // A broken ceiling file is an error naming it, not a silent figure without the line.
        std::fs::write(dir.path().join("ceiling.csv"), "episode,key\n0,1\n").unwrap();
        let e = format!("{:#}", summarize(dir.path()).err().unwrap());
        assert!(e.contains("ceiling.csv has no column omniscient_escort"), "{e}");
    }

    #[test]
    fn the_reactive_follower_s_columns_add_its_row_and_can_be_the_best_without_the_leader_s_belief() {
        let dir = tempfile::tempdir().unwrap();
        experiment(dir.path());
        // the columns up to the reactive follower's (a v2 file before task v3's columns)
        let header = gridworld::task::ceiling::CSV_HEADER[..13].join(",");
        std::fs::write(
            dir.path().join("ceiling.csv"),
            format!(
                "{header}\n\
                 0,00000000000000a0,2,1,110.0000,1,104.0000,1,100.0000,0,1.0000,1,103.0000\n\
                 1,00000000000000b0,3,1,114.0000,0,10.0000,0,8.0000,0,3.0000,1,101.0000\n"
            ),
        )
        .unwrap();
        let (summary, _) = summarize(dir.path()).unwrap();
        let c = summary.ceiling.unwrap();
        assert_eq!((c.scripted_escort, c.scripted_return), ([0.5, 0.5, 0.0], [57.0, 54.0, 2.0]));
        assert_eq!(c.reactive, Some((1.0, 102.0)));
        let table = summary.markdown();
        assert!(
            table.contains(
                "| (d) scripted, reactive (memoryless) | – | – | – | 102.00 (mean) | – | 100.0 % |"
            ),
            "{table}"
        );
        assert!(
            table.contains(
                "best follower without the leader's belief: (d) scripted, reactive (memoryless) at \
                 100.0 %; headroom (ceiling − best) 0.0 points"
            ),
            "{table}"
        );
    }

    #[test]
    fn evaluations_at_different_iterations_are_reported() {
        let dir = tempfile::tempdir().unwrap();
        write_run(dir.path(), "sb-s1", &[eval(0, 1000, 400, 10.0, 0.1, 200)]);
        let late = EvalRow { iteration: 1000, ..eval(0, 2000, 800, 20.0, 0.2, 200) };
        write_run(dir.path(), "sb-s2", &[late]);
        let (summary, _) = summarize(dir.path()).unwrap();
        assert!(
            summary
                .warnings
                .iter()
                .any(|w| w.contains("evaluation 0 was made at different learner iterations")),
            "{:?}",
            summary.warnings
        );
    }

    #[test]
    fn an_experiment_without_runs_is_an_error_that_says_what_is_expected() {
        let dir = tempfile::tempdir().unwrap();
        let err = format!("{:#}", summarize(dir.path()).err().unwrap());
        assert!(err.contains("runs/<condition>-s<seed>/eval.csv"), "{err}");
        std::fs::create_dir_all(dir.path().join("runs/sb-s1")).unwrap();
        let err = format!("{:#}", summarize(dir.path()).err().unwrap());
        assert!(err.contains("no run under") && err.contains("sb-s1 has no eval.csv"), "{err}");
    }
}
