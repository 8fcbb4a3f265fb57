//! The run directory's result files: `returns.csv` (every episode the actors report),
//! `eval.csv` (every greedy evaluation) and `returns.png` (the return curve, refreshed while
//! training). On resume the CSVs are appended to and the curve is rebuilt from them.

use std::collections::VecDeque;
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use anyhow::Context;
use proto::EpisodeSummary;

use crate::eval::{EvalResult, median};
use crate::plot::{Series, line_chart, running_median};

const RETURNS_HEADER: &str = "wall_s,env_steps,actor,env,episode,return,length,end,dqn_version";
const EVAL_HEADER: &str = "wall_s,env_steps,iteration,version,episodes,mean_return,median_return,escort_rate";

/// Mean of `ys` over a trailing window of `window` points.
pub fn running_mean(points: &[(f64, f64)], window: usize) -> Vec<(f64, f64)> {
    let w = window.max(1);
    let mut sum = 0.0;
    let mut out = Vec::with_capacity(points.len());
    for (i, &(x, y)) in points.iter().enumerate() {
        sum += y;
        if i >= w {
            sum -= points[i - w].1;
        }
        out.push((x, sum / (i + 1).min(w) as f64));
    }
    out
}

/// Open result files and the points of the curve.
pub struct Records {
    dir: PathBuf,
    returns: File,
    eval: File,
    points: Vec<(f64, f64)>,
    eval_points: Vec<(f64, f64)>,
    recent: VecDeque<f64>,
    title: String,
}

fn open_csv(path: &Path, header: &str) -> anyhow::Result<(File, Vec<Vec<String>>)> {
    let mut rows = Vec::new();
    if path.exists() {
        let f = File::open(path).with_context(|| format!("reading {}", path.display()))?;
        for line in BufReader::new(f).lines().skip(1) {
            rows.push(line?.split(',').map(str::to_string).collect());
        }
    }
    let new = !path.exists();
    let mut f = OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("opening {}", path.display()))?;
    if new {
        writeln!(f, "{header}")?;
    }
    Ok((f, rows))
}

impl Records {
    /// Opens (or reopens, on resume) the files under `dir`.
    pub fn open(dir: &Path, title: &str) -> anyhow::Result<Records> {
        let (returns, rows) = open_csv(&dir.join("returns.csv"), RETURNS_HEADER)?;
        let points: Vec<(f64, f64)> =
            rows.iter().filter_map(|r| Some((r.get(1)?.parse().ok()?, r.get(5)?.parse().ok()?))).collect();
        let (eval, rows) = open_csv(&dir.join("eval.csv"), EVAL_HEADER)?;
        let eval_points =
            rows.iter().filter_map(|r| Some((r.get(1)?.parse().ok()?, r.get(5)?.parse().ok()?))).collect();
        let recent = points.iter().rev().take(100).map(|p| p.1).collect();
        Ok(Records { dir: dir.into(), returns, eval, points, eval_points, recent, title: title.into() })
    }

    /// Records one reported episode.
    pub fn episode(
        &mut self,
        wall_s: f64,
        env_steps: u64,
        actor: u32,
        e: &EpisodeSummary,
    ) -> anyhow::Result<()> {
        writeln!(
            self.returns,
            "{wall_s:.2},{env_steps},{actor},{},{},{},{},{},{}",
            e.env, e.episode, e.episode_return, e.length, e.end, e.behaviour.dqn
        )?;
        self.points.push((env_steps as f64, e.episode_return as f64));
        self.recent.push_back(e.episode_return as f64);
        if self.recent.len() > 100 {
            self.recent.pop_front();
        }
        Ok(())
    }

    /// Records one evaluation.
    pub fn eval(
        &mut self,
        wall_s: f64,
        env_steps: u64,
        iteration: u64,
        version: u64,
        r: &EvalResult,
    ) -> anyhow::Result<()> {
        writeln!(
            self.eval,
            "{wall_s:.2},{env_steps},{iteration},{version},{},{:.4},{:.4},{:.4}",
            r.episodes, r.mean_return, r.median_return, r.escort_rate
        )?;
        self.eval_points.push((env_steps as f64, r.mean_return));
        Ok(())
    }

    /// Median of the last 100 reported returns.
    pub fn median_recent(&self) -> f64 {
        let mut v: Vec<f64> = self.recent.iter().copied().collect();
        v.sort_by(|a, b| a.total_cmp(b));
        median(&v)
    }

    /// Episodes recorded so far.
    pub fn episodes(&self) -> usize {
        self.points.len()
    }

    /// Flushes the CSVs and redraws `returns.png`.
    pub fn refresh(&mut self) -> anyhow::Result<()> {
        self.returns.flush()?;
        self.eval.flush()?;
        let smooth = running_median(&self.points, 100);
        let mean = running_mean(&self.points, 1000);
        let series = [
            Series { label: "episode return", points: &self.points, rgb: [200, 200, 215], dashed: false },
            Series { label: "running median (100)", points: &smooth, rgb: [30, 90, 200], dashed: false },
            Series { label: "running mean (1000)", points: &mean, rgb: [20, 150, 60], dashed: false },
            Series {
                label: "greedy eval (mean)",
                points: &self.eval_points,
                rgb: [220, 60, 30],
                dashed: true,
            },
        ];
        let path = self.dir.join("returns.png");
        line_chart(&path, &self.title, "environment steps", "return", &series, 900, 520)
            .with_context(|| format!("drawing {}", path.display()))
    }
}
