//! The run directory's result files: `returns.csv` (every episode the actors report),
//! `eval.csv` (every greedy evaluation), and `returns.png` and `returns.svg` (the return curve,
//! refreshed while training). One serde row struct per CSV fixes its columns; on resume the CSVs
//! are read back by column name, appended to, and the curve is rebuilt from them. A file whose
//! columns are not this version's (an `eval.csv` from before `dqn_updates`, say) is refused rather
//! than appended to, since its rows could not be read back beside the new ones. The same
//! episodes and evaluations, and the training scalars, also go to TensorBoard's event files in
//! `tb/` ([`crate::tensorboard`]).

use std::collections::VecDeque;
use std::fs::{File, OpenOptions};
use std::io::{self, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use anyhow::Context;
use charts::{Format, Series, line_chart};
use obs::End;
use proto::EpisodeSummary;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize, Serializer};

use crate::eval::EvalResult;
use crate::tensorboard::{Tag, TensorBoard};

/// `returns.csv`'s columns, in order (scripts/summarize-run and docs/RESULTS.md read them by name).
const RETURNS_HEADER: &str = "wall_s,env_steps,actor,env,episode,return,length,end,dqn_version";
/// `eval.csv`'s columns, in order (`harness`'s `mbexperiment summarize` reads them by name too).
const EVAL_HEADER: &str = "wall_s,env_steps,iteration,dqn_updates,version,episodes,mean_return,median_return,\
     escort_rate,belief_kl";
/// `eval.csv`'s columns before `belief_kl` (2026-12-22): [`read_eval`] still reads such files, with
/// `belief_kl` NaN; a learner does not resume on one.
const EVAL_HEADER_BEFORE_KL: &str =
    "wall_s,env_steps,iteration,dqn_updates,version,episodes,mean_return,median_return,escort_rate";

/// One row of `returns.csv`: an episode an actor reported. Fields in [`RETURNS_HEADER`] order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct ReturnRow {
    #[serde(serialize_with = "fixed::<2, _>")]
    wall_s: f64,
    env_steps: u64,
    actor: u32,
    env: u16,
    episode: u64,
    #[serde(rename = "return")]
    episode_return: f32,
    length: u32,
    /// Why it ended, by name ([`End::name`]; files from before the names hold its code).
    #[serde(serialize_with = "end_name", deserialize_with = "end_from_text")]
    end: End,
    dqn_version: u64,
}

/// One row of `eval.csv`: a greedy evaluation. Fields in [`EVAL_HEADER`] order; [`read_eval`]
/// reads a run's rows back.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalRow {
    /// Seconds of the run, across resumes, when the evaluation was recorded.
    #[serde(serialize_with = "fixed::<2, _>")]
    pub wall_s: f64,
    /// Environment steps the learner had accepted.
    pub env_steps: u64,
    /// Learner iterations done.
    pub iteration: u64,
    /// DQN updates done.
    pub dqn_updates: u64,
    /// Weight version broadcast last.
    pub version: u64,
    /// Greedy episodes the evaluation ran.
    pub episodes: usize,
    /// Mean return over those episodes.
    #[serde(serialize_with = "fixed::<4, _>")]
    pub mean_return: f64,
    /// Median return over those episodes.
    #[serde(serialize_with = "fixed::<4, _>")]
    pub median_return: f64,
    /// Fraction of those episodes in which the leader was escorted.
    #[serde(serialize_with = "fixed::<4, _>")]
    pub escort_rate: f64,
    /// Mean KL(b_n ‖ b̂) to the leader's true belief over the evaluation's decisions
    /// ([`EvalResult::belief_kl`]); NaN in a file written before the column existed.
    #[serde(serialize_with = "fixed::<4, _>", default = "not_measured")]
    pub belief_kl: f64,
}

/// A value of a column the file did not have.
fn not_measured() -> f64 {
    f64::NAN
}

/// Writes a float with `N` decimals, as the files always had them.
fn fixed<const N: usize, S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(&format_args!("{:.*}", N, v))
}

/// An end reason as its name.
fn end_name<S: Serializer>(e: &End, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(e.name())
}

/// An end reason from its name or, in older files, its code.
fn end_from_text<'de, D: serde::Deserializer<'de>>(d: D) -> Result<End, D::Error> {
    let text = String::deserialize(d)?;
    text.parse().map_err(serde::de::Error::custom)
}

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
    returns: csv::Writer<File>,
    eval: csv::Writer<File>,
    curve: Curve,
    eval_points: Vec<(f64, f64)>,
    /// The last 100 episodes' returns and whether each ended escorted.
    recent: VecDeque<(f64, bool)>,
    /// Episodes recorded (returns.csv's rows).
    episodes: usize,
    title: String,
    tb: TensorBoard,
}

/// Most points a series of the returns chart keeps.
const CURVE_POINTS: usize = 4096;

/// The returns chart's three series, bounded however long the run: the raw returns, their running
/// median over 100 episodes and their running mean over 1000 (the windows kept here, so each value
/// is exact), recorded at every `stride`-th episode. When a series reaches [`CURVE_POINTS`], every
/// other point goes and the stride doubles. Before, every episode stayed in memory and all of them
/// were smoothed again at every refresh (every 15 s): memory and time that grew with the run
/// (DECISIONS 88). returns.csv keeps every episode.
#[derive(Debug, Default)]
struct Curve {
    raw: Vec<(f64, f64)>,
    median: Vec<(f64, f64)>,
    mean: Vec<(f64, f64)>,
    last100: VecDeque<f64>,
    last1000: VecDeque<f64>,
    sum1000: f64,
    stride: usize,
    count: usize,
}

impl Curve {
    fn push(&mut self, x: f64, y: f64) {
        self.last100.push_back(y);
        if self.last100.len() > 100 {
            self.last100.pop_front();
        }
        self.last1000.push_back(y);
        self.sum1000 += y;
        if self.last1000.len() > 1000 {
            self.sum1000 -= self.last1000.pop_front().unwrap_or(0.0);
        }
        let stride = self.stride.max(1);
        if self.count.is_multiple_of(stride) {
            let mut finite: Vec<f64> = self.last100.iter().copied().filter(|v| v.is_finite()).collect();
            finite.sort_by(f64::total_cmp);
            self.raw.push((x, y));
            self.median.push((x, charts::median_of_sorted(&finite)));
            self.mean.push((x, self.sum1000 / self.last1000.len() as f64));
            if self.raw.len() >= CURVE_POINTS {
                for series in [&mut self.raw, &mut self.median, &mut self.mean] {
                    let mut i = 0;
                    series.retain(|_| {
                        i += 1;
                        i % 2 == 1
                    });
                }
                self.stride = stride * 2;
            }
        }
        self.count += 1;
    }
}

/// The rows of a CSV file read by column name.
pub struct CsvRows<Row> {
    /// The rows that parse, in file order.
    pub rows: Vec<Row>,
    /// Lines that do not parse (a crash can cut the last one short).
    pub skipped: usize,
}

/// Reads a run's `eval.csv` by column name; an error when it cannot be read or its columns are
/// not [`EvalRow`]'s.
pub fn read_eval(path: &Path) -> anyhow::Result<CsvRows<EvalRow>> {
    read_csv(path, EVAL_HEADER)
        .or_else(|e| read_csv(path, EVAL_HEADER_BEFORE_KL).map_err(|_| e))
        .map(|(rows, _)| rows)
}

/// Reads the rows of the non-empty file at `path` by column name, after checking that its header
/// names exactly `header`'s columns, in any order. Also says whether they are in `header`'s order.
fn read_csv<Row: DeserializeOwned>(path: &Path, header: &str) -> anyhow::Result<(CsvRows<Row>, bool)> {
    let mut reader = csv::Reader::from_path(path).with_context(|| format!("reading {}", path.display()))?;
    let found = reader.headers().with_context(|| format!("reading the header of {}", path.display()))?;
    let ours: Vec<&str> = header.split(',').collect();
    let missing: Vec<&str> = ours.iter().copied().filter(|c| !found.iter().any(|f| f == *c)).collect();
    let unknown: Vec<&str> = found.iter().filter(|f| !ours.contains(f)).collect();
    if !missing.is_empty() || !unknown.is_empty() || found.len() != ours.len() {
        anyhow::bail!(
            "{} has the columns {:?}, not this version's {header:?} (missing {missing:?}, unknown \
             {unknown:?}): it was written by another version of the learner. Move it aside to \
             start a new one, or use a new run directory",
            path.display(),
            found.iter().collect::<Vec<_>>().join(","),
        );
    }
    let in_order = found.iter().eq(ours.iter().copied());
    let mut rows = CsvRows { rows: Vec::new(), skipped: 0 };
    for row in reader.deserialize() {
        match row {
            Ok(row) => rows.rows.push(row),
            Err(_) => rows.skipped += 1,
        }
    }
    Ok((rows, in_order))
}

/// Opens `path` for appending rows of `header`'s columns, and reads the rows it already holds by
/// column name. A new or empty file gets the header; rows that do not parse are skipped with a
/// warning; a file with other columns is an error ([`read_csv`]); a file whose columns were
/// reordered is first rewritten in `header`'s order, so that appended rows line up.
fn open_csv<Row: Serialize + DeserializeOwned>(
    path: &Path,
    header: &str,
) -> anyhow::Result<(csv::Writer<File>, Vec<Row>)> {
    let mut size = match std::fs::metadata(path) {
        Ok(m) => m.len(),
        Err(e) if e.kind() == io::ErrorKind::NotFound => 0,
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let mut rows = Vec::new();
    if size > 0 {
        let (read, in_order) = read_csv::<Row>(path, header)?;
        if read.skipped > 0 {
            tracing::warn!(file = %path.display(), skipped = read.skipped, "skipped rows that do not parse");
        }
        rows = read.rows;
        if !in_order {
            let mut w = csv::WriterBuilder::new().has_headers(false).from_writer(Vec::new());
            w.write_record(header.split(','))?;
            for row in &rows {
                w.serialize(row)?;
            }
            let bytes = w.into_inner().context("encoding rows")?;
            fsio::write_atomic(path, &bytes)
                .with_context(|| format!("rewriting {} in column order {header}", path.display()))?;
            tracing::warn!(file = %path.display(), "rewrote the file with its columns in the usual order");
            size = bytes.len() as u64;
        }
    }
    let mut file = OpenOptions::new()
        .create(true)
        .append(true)
        .read(true)
        .open(path)
        .with_context(|| format!("opening {}", path.display()))?;
    if size > 0 && !ends_with_newline(&mut file, size)? {
        file.write_all(b"\n")?; // the next row starts on a line of its own
    }
    let mut writer = csv::WriterBuilder::new().has_headers(false).from_writer(file);
    if size == 0 {
        writer.write_record(header.split(','))?;
        writer.flush()?;
    }
    Ok((writer, rows))
}

fn ends_with_newline(file: &mut File, size: u64) -> io::Result<bool> {
    let mut last = [0u8];
    file.seek(SeekFrom::Start(size - 1))?;
    file.read_exact(&mut last)?;
    Ok(last[0] == b'\n')
}

impl Records {
    /// Opens (or reopens, on resume) the files under `dir`.
    pub fn open(dir: &Path, title: &str) -> anyhow::Result<Records> {
        let (returns, rows) = open_csv::<ReturnRow>(&dir.join("returns.csv"), RETURNS_HEADER)?;
        let mut curve = Curve::default();
        for r in &rows {
            curve.push(r.env_steps as f64, r.episode_return.into());
        }
        let recent = rows
            .iter()
            .rev()
            .take(100)
            .rev()
            .map(|r| (r.episode_return.into(), r.end == End::Escorted))
            .collect();
        let episodes = rows.len();
        drop(rows);
        let (eval, rows) = open_csv::<EvalRow>(&dir.join("eval.csv"), EVAL_HEADER)?;
        let eval_points = rows.iter().map(|r| (r.env_steps as f64, r.mean_return)).collect();
        Ok(Records {
            dir: dir.into(),
            returns,
            eval,
            curve,
            eval_points,
            recent,
            episodes,
            title: title.into(),
            tb: TensorBoard::new(dir),
        })
    }

    /// Records one reported episode.
    pub fn episode(
        &mut self,
        wall_s: f64,
        env_steps: u64,
        actor: u32,
        e: &EpisodeSummary,
    ) -> anyhow::Result<()> {
        self.episodes_reported(wall_s, env_steps, actor, std::slice::from_ref(e))
    }

    /// Records the episodes of one actor report: their rows, then one flush of `returns.csv` and
    /// one TensorBoard batch for all of them (not one write per episode).
    pub fn episodes_reported(
        &mut self,
        wall_s: f64,
        env_steps: u64,
        actor: u32,
        finished: &[EpisodeSummary],
    ) -> anyhow::Result<()> {
        if finished.is_empty() {
            return Ok(());
        }
        for e in finished {
            self.returns.serialize(ReturnRow {
                wall_s,
                env_steps,
                actor,
                env: e.env,
                episode: e.episode,
                episode_return: e.episode_return,
                length: e.length,
                end: End::from_code(e.end).context("an episode summary's end code (validated on arrival)")?,
                dqn_version: e.behaviour[proto::ModelId::Dqn],
            })?;
            self.curve.push(env_steps as f64, e.episode_return as f64);
            self.episodes += 1;
            self.recent.push_back((e.episode_return as f64, e.end == End::Escorted.code()));
            if self.recent.len() > 100 {
                self.recent.pop_front();
            }
        }
        self.returns.flush()?;
        let returns: Vec<(Tag, f64)> =
            finished.iter().map(|e| (Tag::TrainReturn, e.episode_return as f64)).collect();
        self.tb.write(env_steps, &returns);
        Ok(())
    }

    /// Records one evaluation, made after `iteration` learner iterations and `dqn_updates` DQN
    /// updates.
    pub fn eval(
        &mut self,
        wall_s: f64,
        env_steps: u64,
        iteration: u64,
        dqn_updates: u64,
        version: u64,
        r: &EvalResult,
    ) -> anyhow::Result<()> {
        self.eval.serialize(EvalRow {
            wall_s,
            env_steps,
            iteration,
            dqn_updates,
            version,
            episodes: r.episodes,
            mean_return: r.mean_return,
            median_return: r.median_return,
            escort_rate: r.escort_rate,
            belief_kl: r.belief_kl,
        })?;
        self.eval.flush()?;
        self.eval_points.push((env_steps as f64, r.mean_return));
        self.tb.write(
            env_steps,
            &[
                (Tag::EvalMeanReturn, r.mean_return),
                (Tag::EvalMedianReturn, r.median_return),
                (Tag::EvalEscortRate, r.escort_rate),
            ],
        );
        Ok(())
    }

    /// Writes the training scalars at env step `env_steps` to TensorBoard
    /// ([`crate::tensorboard::training_scalars`]), with the median return and the escort rate of
    /// the last 100 reported episodes.
    pub fn training_scalars(&mut self, env_steps: u64, mut scalars: Vec<(Tag, f64)>) {
        if !self.recent.is_empty() {
            let escorted = self.recent.iter().filter(|r| r.1).count();
            scalars.push((Tag::TrainMedianReturn, self.median_recent()));
            scalars.push((Tag::TrainEscortRate, escorted as f64 / self.recent.len() as f64));
        }
        self.tb.write(env_steps, &scalars);
    }

    /// TensorBoard batches this process could not write.
    pub fn tensorboard_errors(&self) -> u64 {
        self.tb.errors()
    }

    /// Median of the last 100 reported returns.
    pub fn median_recent(&self) -> f64 {
        let v: Vec<f64> = self.recent.iter().map(|r| r.0).collect();
        charts::median(&v)
    }

    /// Episodes recorded so far.
    pub fn episodes(&self) -> usize {
        self.episodes
    }

    /// Flushes the CSVs and redraws `returns.png` and `returns.svg`.
    pub fn refresh(&mut self) -> anyhow::Result<()> {
        self.returns.flush()?;
        self.eval.flush()?;
        let c = &self.curve;
        let series = [
            Series { label: "episode return", points: &c.raw, rgb: [200, 200, 215], dashed: false },
            Series { label: "running median (100)", points: &c.median, rgb: [30, 90, 200], dashed: false },
            Series { label: "running mean (1000)", points: &c.mean, rgb: [20, 150, 60], dashed: false },
            Series {
                label: "greedy eval (mean)",
                points: &self.eval_points,
                rgb: [220, 60, 30],
                dashed: true,
            },
        ];
        for name in ["returns.png", "returns.svg"] {
            let path = self.dir.join(name);
            let chart =
                line_chart(Format::of(&path), &self.title, "environment steps", "return", &series, 900, 520)
                    .with_context(|| format!("drawing {}", path.display()))?;
            fsio::write_atomic(&path, &chart).with_context(|| format!("writing {}", path.display()))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(k: u64, ret: f32) -> EpisodeSummary {
        EpisodeSummary {
            env: 1,
            episode: k,
            episode_return: ret,
            length: 10 + k as u32,
            end: 2,
            behaviour: proto::PerModel([0, 0, 4]),
        }
    }

    #[test]
    fn header_constants_match_the_row_structs() {
        let mut w = csv::Writer::from_writer(vec![]);
        w.serialize(ReturnRow {
            wall_s: 1.234,
            env_steps: 5,
            actor: 0,
            env: 1,
            episode: 2,
            episode_return: -0.5,
            length: 3,
            end: End::FollowerGoal,
            dqn_version: 6,
        })
        .unwrap();
        let text = String::from_utf8(w.into_inner().unwrap()).unwrap();
        assert_eq!(text, format!("{RETURNS_HEADER}\n1.23,5,0,1,2,-0.5,3,follower_goal,6\n"));
        let mut w = csv::Writer::from_writer(vec![]);
        let r = EvalRow {
            wall_s: 2.0,
            env_steps: 7,
            iteration: 8,
            dqn_updates: 40,
            version: 9,
            episodes: 32,
            mean_return: 1.0 / 3.0,
            median_return: 0.5,
            escort_rate: 0.25,
            belief_kl: 0.125,
        };
        w.serialize(r).unwrap();
        let text = String::from_utf8(w.into_inner().unwrap()).unwrap();
        assert_eq!(text, format!("{EVAL_HEADER}\n2.00,7,8,40,9,32,0.3333,0.5000,0.2500,0.1250\n"));
    }

    #[test]
    fn resume_appends_below_the_header_and_reads_the_rows_back() {
        let dir = tempfile::tempdir().unwrap();
        let mut r = Records::open(dir.path(), "t").unwrap();
        r.episode(0.5, 100, 0, &episode(0, 1.5)).unwrap();
        r.episode(1.0, 200, 1, &episode(1, -2.0)).unwrap();
        let eval = EvalResult {
            episodes: 4,
            mean_return: 3.0,
            median_return: 2.0,
            escort_rate: 0.5,
            belief_kl: 0.25,
        };
        r.eval(1.5, 200, 10, 6, 2, &eval).unwrap();
        drop(r);
        let mut r = Records::open(dir.path(), "t").unwrap();
        assert_eq!(r.curve.raw, [(100.0, 1.5), (200.0, -2.0)]);
        assert_eq!(r.eval_points, [(200.0, 3.0)]);
        assert_eq!(r.median_recent(), -0.25);
        r.episode(2.0, 300, 0, &episode(2, 4.0)).unwrap();
        let text = std::fs::read_to_string(dir.path().join("returns.csv")).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines,
            [
                RETURNS_HEADER,
                "0.50,100,0,1,0,1.5,10,lost,4",
                "1.00,200,1,1,1,-2.0,11,lost,4",
                "2.00,300,0,1,2,4.0,12,lost,4"
            ]
        );
        let eval_text = std::fs::read_to_string(dir.path().join("eval.csv")).unwrap();
        assert_eq!(eval_text, format!("{EVAL_HEADER}\n1.50,200,10,6,2,4,3.0000,2.0000,0.5000,0.2500\n"));
        let back = read_eval(&dir.path().join("eval.csv")).unwrap();
        assert_eq!((back.rows.len(), back.skipped), (1, 0));
        assert_eq!((back.rows[0].iteration, back.rows[0].dqn_updates, back.rows[0].episodes), (10, 6, 4));
        r.refresh().unwrap();
        for name in ["returns.png", "returns.svg"] {
            assert!(std::fs::metadata(dir.path().join(name)).unwrap().len() > 1000, "{name}");
        }
        // the same episodes went to TensorBoard: one event file per opening that wrote
        let tb = dir.path().join(crate::tensorboard::DIR);
        assert_eq!(std::fs::read_dir(&tb).unwrap().count(), 2, "a resumed run starts a new event file");
        assert_eq!(r.tensorboard_errors(), 0);
    }

    #[test]
    fn returns_csv_names_every_end_reason_and_reads_it_back() {
        let dir = tempfile::tempdir().unwrap();
        let mut r = Records::open(dir.path(), "t").unwrap();
        for (k, end) in End::ENDINGS.into_iter().enumerate() {
            r.episode(
                k as f64,
                10 * k as u64,
                0,
                &EpisodeSummary { end: end.code(), ..episode(k as u64, 1.0) },
            )
            .unwrap();
        }
        drop(r);
        let text = std::fs::read_to_string(dir.path().join("returns.csv")).unwrap();
        let ends: Vec<&str> = text.lines().skip(1).map(|l| l.split(',').nth(7).unwrap()).collect();
        assert_eq!(ends, ["escorted", "lost", "unescorted", "follower_goal", "follower_lava", "max_steps"]);
        let mut rows = csv::Reader::from_path(dir.path().join("returns.csv")).unwrap();
        let back: Vec<End> = rows.deserialize::<ReturnRow>().map(|row| row.unwrap().end).collect();
        assert_eq!(back, End::ENDINGS);
    }

    #[test]
    fn resume_reads_columns_by_name_whatever_their_order() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("returns.csv"),
            "return,env_steps,dqn_version,end,length,episode,env,actor,wall_s\n\
             7.5,1000,3,6,20,5,1,0,12.00\n\
             -1,2000,3,1,9,6,1,0,13.00\n",
        )
        .unwrap();
        std::fs::write(
            dir.path().join("eval.csv"),
            "mean_return,escort_rate,belief_kl,median_return,episodes,version,dqn_updates,iteration,env_steps,wall_s\n\
             42.5,0.5,0.75,40,32,7,450,500,1500,12.5\n",
        )
        .unwrap();
        let mut r = Records::open(dir.path(), "t").unwrap();
        assert_eq!(r.curve.raw, [(1000.0, 7.5), (2000.0, -1.0)]);
        assert_eq!(r.eval_points, [(1500.0, 42.5)]);
        // The reordered files were rewritten in our order, so appended rows line up with the header.
        r.episode(14.0, 3000, 0, &episode(7, 2.0)).unwrap();
        let text = std::fs::read_to_string(dir.path().join("returns.csv")).unwrap();
        assert_eq!(
            text,
            format!(
                "{RETURNS_HEADER}\n12.00,1000,0,1,5,7.5,20,max_steps,3\n13.00,2000,0,1,6,-1.0,9,escorted,3\n14.00,3000,0,1,7,2.0,17,lost,4\n"
            )
        );
        let text = std::fs::read_to_string(dir.path().join("eval.csv")).unwrap();
        assert_eq!(text, format!("{EVAL_HEADER}\n12.50,1500,500,450,7,32,42.5000,40.0000,0.5000,0.7500\n"));
    }

    #[test]
    fn a_file_with_other_columns_is_refused_not_appended_to() {
        // eval.csv as the learner wrote it before the dqn_updates column.
        let dir = tempfile::tempdir().unwrap();
        let old = "wall_s,env_steps,iteration,version,episodes,mean_return,median_return,escort_rate\n\
                   1.50,200,10,2,4,3.0000,2.0000,0.5000\n";
        let path = dir.path().join("eval.csv");
        std::fs::write(&path, old).unwrap();
        let err = format!("{:#}", Records::open(dir.path(), "t").err().expect("an old eval.csv is refused"));
        assert!(
            err.contains("eval.csv") && err.contains("dqn_updates") && err.contains("Move it aside"),
            "{err}"
        );
        assert!(read_eval(&path).is_err());
        assert_eq!(std::fs::read_to_string(&path).unwrap(), old, "the old file is left as it was");
        // The columns before belief_kl are still read (belief_kl NaN), but not resumed on.
        std::fs::write(&path, format!("{EVAL_HEADER_BEFORE_KL}\n1.50,200,10,6,2,4,3.0000,2.0000,0.5000\n"))
            .unwrap();
        let rows = read_eval(&path).unwrap().rows;
        assert_eq!((rows.len(), rows[0].escort_rate), (1, 0.5));
        assert!(rows[0].belief_kl.is_nan());
        assert!(Records::open(dir.path(), "t").is_err());
        // An extra column is refused as well.
        std::fs::write(&path, format!("{EVAL_HEADER},extra\n")).unwrap();
        assert!(read_eval(&path).is_err());
    }

    #[test]
    fn a_row_cut_short_by_a_crash_is_skipped_and_the_next_row_starts_a_new_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("returns.csv");
        std::fs::write(&path, format!("{RETURNS_HEADER}\n0.50,100,0,1,0,1.5,10,2,4\n1.00,200,1")).unwrap();
        let mut r = Records::open(dir.path(), "t").unwrap();
        assert_eq!(r.curve.raw, [(100.0, 1.5)]);
        r.episode(2.0, 300, 0, &episode(2, 4.0)).unwrap();
        drop(r);
        let r = Records::open(dir.path(), "t").unwrap();
        assert_eq!(r.curve.raw, [(100.0, 1.5), (300.0, 4.0)]);
    }

    #[test]
    fn the_curve_stays_bounded_and_keeps_exact_values() {
        let n = 3 * CURVE_POINTS + 17;
        let pts: Vec<(f64, f64)> = (0..n).map(|i| (i as f64, ((i * 7919) % 101) as f64 - 50.0)).collect();
        let mut c = Curve::default();
        for &(x, y) in &pts {
            c.push(x, y);
        }
        assert!(c.raw.len() < CURVE_POINTS && c.raw.len() > CURVE_POINTS / 4, "{} points", c.raw.len());
        let (median, mean) = (charts::running_median(&pts, 100), running_mean(&pts, 1000));
        for ((r, m), a) in c.raw.iter().zip(&c.median).zip(&c.mean) {
            let i = r.0 as usize;
            assert_eq!(i % c.stride, 0);
            assert!(r.1.total_cmp(&pts[i].1).is_eq());
            assert_eq!(m.1, median[i].1, "median at {i}");
            assert!((a.1 - mean[i].1).abs() < 1e-9, "mean at {i}");
        }
        assert_eq!(c.raw.last().unwrap().0 as usize % c.stride, 0);
    }

    #[test]
    fn running_mean_over_trailing_window() {
        let pts: Vec<(f64, f64)> =
            [1.0, 3.0, 5.0, 7.0].iter().enumerate().map(|(i, &y)| (i as f64, y)).collect();
        let ys: Vec<f64> = running_mean(&pts, 2).into_iter().map(|p| p.1).collect();
        assert_eq!(ys, [1.0, 2.0, 4.0, 6.0]);
        assert_eq!(running_mean(&pts, 0).len(), 4);
    }
}
