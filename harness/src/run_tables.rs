//! One run directory's tables (`mbexperiment summarize-run RUN`, `scripts/summarize-run`): the
//! behaviour episodes of `returns.csv` binned by the env step at which they were reported, the
//! episodes by end reason, and the greedy evaluations of `eval.csv`, as markdown (docs/RESULTS.md).
//!
//! `returns.csv`'s `end` is read by [`obs::End`], the one home of end reasons: its name
//! (`escorted`, …, `max_steps`), or for files of older learners its code 1..=6. A value that is no
//! ending is an error that names the row, never a silently wrong table.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Context;
use learner::records::{EvalRow, read_eval};
use obs::End;

/// Bin edges of the behaviour table (env steps); episodes past the last edge get one more bin.
pub const BINS: [u64; 8] = [0, 25_000, 50_000, 100_000, 150_000, 200_000, 250_000, 300_000];

/// How an episode ended, as `returns.csv` spells it ([`End`]'s `FromStr`: a name or an old code);
/// `running` is no ending.
pub fn ending(cell: &str) -> Result<End, String> {
    match cell.parse::<End>() {
        Ok(end) if end != End::Running => Ok(end),
        Ok(_) => Err(format!("{cell:?} (running) is no ending")),
        Err(e) => Err(e.to_string()),
    }
}

/// The columns of `returns.csv` these tables need (the learner's `learner::records` writes it).
#[derive(serde::Deserialize)]
struct Episode {
    env_steps: u64,
    #[serde(rename = "return")]
    episode_return: f64,
    end: String,
}

/// One behaviour episode: when it was reported, its return, how it ended.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeRow {
    pub env_steps: u64,
    pub episode_return: f64,
    pub end: End,
}

/// Reads `returns.csv` (by column name).
pub fn read_returns(path: &Path) -> anyhow::Result<Vec<EpisodeRow>> {
    let mut reader = csv::Reader::from_path(path).with_context(|| format!("reading {}", path.display()))?;
    let mut rows = Vec::new();
    for (i, row) in reader.deserialize::<Episode>().enumerate() {
        let e = row.with_context(|| format!("{}: row {}", path.display(), i + 2))?;
        let end =
            ending(&e.end).map_err(|why| anyhow::anyhow!("{}: row {}: {why}", path.display(), i + 2))?;
        rows.push(EpisodeRow { env_steps: e.env_steps, episode_return: e.episode_return, end });
    }
    Ok(rows)
}

/// `0`, `25 k`.
fn fmt_steps(n: u64) -> String {
    if n == 0 { "0".into() } else { format!("{} k", n / 1000) }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 { s[n / 2] } else { (s[n / 2 - 1] + s[n / 2]) / 2.0 }
}

/// The behaviour table: episodes, mean and median return, escorted share per bin of env steps.
pub fn returns_table(rows: &[EpisodeRow]) -> String {
    let mut out = String::from(
        "| env steps | episodes | mean return | median return | escorted |\n|---|---:|---:|---:|---:|\n",
    );
    let top = rows.iter().map(|r| r.env_steps).max().unwrap_or(0).max(BINS[BINS.len() - 1]);
    let mut edges = BINS.to_vec();
    if top > BINS[BINS.len() - 1] {
        edges.push(top + 1);
    }
    for w in edges.windows(2) {
        let sel: Vec<&EpisodeRow> =
            rows.iter().filter(|r| w[0] <= r.env_steps && r.env_steps < w[1]).collect();
        if sel.is_empty() {
            continue;
        }
        let returns: Vec<f64> = sel.iter().map(|r| r.episode_return).collect();
        let escorted = sel.iter().filter(|r| r.end == End::Escorted).count() as f64 / sel.len() as f64;
        let _ = writeln!(
            out,
            "| {}–{} | {} | {:.2} | {:.2} | {:.1} % |",
            fmt_steps(w[0]),
            fmt_steps(w[1]),
            sel.len(),
            mean(&returns),
            median(&returns),
            100.0 * escorted
        );
    }
    out
}

/// Episodes by end reason over the whole run: count and share, every reason listed.
pub fn ends_table(rows: &[EpisodeRow]) -> String {
    let mut out = String::from("| end | episodes | share |\n|---|---:|---:|\n");
    for end in End::ENDINGS {
        let n = rows.iter().filter(|r| r.end == end).count();
        let share = if rows.is_empty() { 0.0 } else { 100.0 * n as f64 / rows.len() as f64 };
        let _ = writeln!(out, "| {end} | {n} | {share:.1} % |");
    }
    out
}

/// The evaluation table, one row per `eval.csv` row.
pub fn eval_table(evals: &[EvalRow]) -> String {
    let mut out = String::from(
        "| learner iteration | env steps | mean return | median return | escorted |\n|---:|---:|---:|---:|---:|\n",
    );
    for r in evals {
        let _ = writeln!(
            out,
            "| {} | {} | {:.2} | {:.2} | {:.1} % |",
            r.iteration,
            r.env_steps,
            r.mean_return,
            r.median_return,
            100.0 * r.escort_rate
        );
    }
    out
}

/// The run's tables: behaviour by env steps, episodes by end, and (when there is an `eval.csv`)
/// the evaluations, separated by blank lines.
pub fn tables(run_dir: &Path) -> anyhow::Result<String> {
    let rows = read_returns(&run_dir.join("returns.csv"))?;
    let mut out = returns_table(&rows);
    out.push('\n');
    out.push_str(&ends_table(&rows));
    let eval = run_dir.join("eval.csv");
    if eval.exists() {
        out.push('\n');
        out.push_str(&eval_table(&read_eval(&eval)?.rows));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One episode of each end, by name, then the same six by code (a file of an older learner).
    const RETURNS: &str = "\
wall_s,env_steps,actor,env,episode,return,length,end,dqn_version
1.00,100,0,0,1,100.0,12,escorted,1
1.10,200,0,1,1,-1.0,30,lost,1
1.20,300,1,0,1,0.0,20,unescorted,1
1.30,400,1,1,1,-2.0,8,follower_goal,1
1.40,500,0,0,2,-3.0,5,follower_lava,1
1.50,600,0,1,2,0.5,100,max_steps,1
2.00,30000,0,0,3,100.0,12,1,2
2.10,30100,0,1,3,-1.0,30,2,2
2.20,30200,1,0,3,0.0,20,3,2
2.30,30300,1,1,3,-2.0,8,4,2
2.40,30400,0,0,4,-3.0,5,5,2
2.50,30500,0,1,4,0.5,100,6,2
";

    #[test]
    fn every_ending_is_read_by_name_and_by_code() {
        for end in End::ENDINGS {
            assert_eq!(ending(end.name()), Ok(end));
            assert_eq!(ending(&end.code().to_string()), Ok(end));
        }
        for bad in ["0", "7", "running", "", "-1", "Escorted"] {
            assert!(ending(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn every_end_reason_is_counted_and_the_escorted_share_is_right() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("returns.csv"), RETURNS).unwrap();
        let rows = read_returns(&dir.path().join("returns.csv")).unwrap();
        let ends: Vec<End> = rows.iter().map(|r| r.end).collect();
        assert_eq!(ends, [End::ENDINGS, End::ENDINGS].concat());
        let six = ["escorted", "lost", "unescorted", "follower_goal", "follower_lava", "max_steps"];

        let table = tables(dir.path()).unwrap();
        // each bin holds one episode of each end: 1 of 6 escorted
        assert!(table.contains("| 0–25 k | 6 | 15.75 | -0.50 | 16.7 % |"), "{table}");
        assert!(table.contains("| 25 k–50 k | 6 | 15.75 | -0.50 | 16.7 % |"), "{table}");
        for name in six {
            assert!(table.contains(&format!("| {name} | 2 | 16.7 % |")), "{table}");
        }
        assert!(!table.contains("learner iteration"), "no eval.csv, no evaluation table");
    }

    #[test]
    fn an_unknown_end_names_its_row() {
        let dir = tempfile::tempdir().unwrap();
        let text = RETURNS.replace("1.50,600,0,1,2,0.5,100,max_steps,1", "1.50,600,0,1,2,0.5,100,7,1");
        std::fs::write(dir.path().join("returns.csv"), text).unwrap();
        let err = format!("{:#}", tables(dir.path()).unwrap_err());
        assert!(err.contains("row 7") && err.contains("\"7\""), "{err}");
    }

    #[test]
    fn episodes_past_the_last_edge_get_their_own_bin() {
        let rows = [
            EpisodeRow { env_steps: 299_999, episode_return: 1.0, end: End::Lost },
            EpisodeRow { env_steps: 410_000, episode_return: 100.0, end: End::Escorted },
            EpisodeRow { env_steps: 420_000, episode_return: 0.0, end: End::Escorted },
        ];
        let table = returns_table(&rows);
        assert!(table.contains("| 250 k–300 k | 1 | 1.00 | 1.00 | 0.0 % |"), "{table}");
        assert!(table.contains("| 300 k–420 k | 2 | 50.00 | 50.00 | 100.0 % |"), "{table}");
    }
}
