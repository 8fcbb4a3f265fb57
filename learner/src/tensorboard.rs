//! The learner's scalars as TensorBoard event files in `RUN/tb/` (`tblog`), so that
//! `tensorboard --logdir RUN` (or an experiment's folder, one run per condition and seed) shows
//! them beside other runs. The x axis of every tag is the environment steps the learner had
//! accepted, as in `returns.csv` and `eval.csv`.
//!
//! Three batches, each one event written and flushed at once (`tblog`'s flush rule): the episodes
//! of one actor report (`train/return`, one value each), a greedy evaluation (`eval/*`), and every
//! `learner.progress_every_s` of wall time and at the end, the training scalars ([`Tag`]'s
//! others). A resumed learner starts a new event file in the same directory; TensorBoard merges
//! them.
//!
//! TensorBoard is a view, not a record the run depends on (the CSVs are): a batch that cannot be
//! written is counted (`mindbridge_tensorboard_errors_total`), warned about once, and training
//! goes on; the next batch after a pause tries a new file.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use proto::{ModelId, PerModel};
use strum::VariantArray;
use tblog::EventWriter;

/// The run directory's folder of event files.
pub const DIR: &str = "tb";

/// Every scalar the learner writes: the tag TensorBoard shows (its strum name), grouped by its
/// part before `/`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, strum::VariantArray, strum::IntoStaticStr)]
pub enum Tag {
    /// An episode's return, as an actor reported it (every episode).
    #[strum(serialize = "train/return")]
    TrainReturn,
    /// Median return of the last 100 reported episodes.
    #[strum(serialize = "train/median_return")]
    TrainMedianReturn,
    /// Fraction of the last 100 reported episodes that ended escorted.
    #[strum(serialize = "train/escort_rate")]
    TrainEscortRate,
    /// A greedy evaluation's mean return on the held-out episodes.
    #[strum(serialize = "eval/mean_return")]
    EvalMeanReturn,
    /// Its median return.
    #[strum(serialize = "eval/median_return")]
    EvalMedianReturn,
    /// Its fraction of escorted episodes.
    #[strum(serialize = "eval/escort_rate")]
    EvalEscortRate,
    /// The DQN's Huber TD loss, mean over the updates since the last training scalars.
    #[strum(serialize = "loss/td")]
    LossTd,
    /// The world model's loss, likewise (only when it trains: the joint protocol).
    #[strum(serialize = "loss/world_model")]
    LossWorldModel,
    /// The bridge's loss, likewise (only when it trains: the joint protocol).
    #[strum(serialize = "loss/bridge")]
    LossBridge,
    /// Environment steps accepted per second of wall time since the last training scalars.
    #[strum(serialize = "rate/env_steps_per_s")]
    EnvStepsPerS,
    /// DQN updates per second, likewise.
    #[strum(serialize = "rate/dqn_updates_per_s")]
    DqnUpdatesPerS,
    /// The weights version broadcast last.
    #[strum(serialize = "weights/version")]
    WeightsVersion,
    /// Mean policy lag of the batches accepted since the last training scalars: the learner's
    /// DQN version minus the batch's behaviour version.
    #[strum(serialize = "actors/policy_lag")]
    PolicyLag,
}

impl Tag {
    /// The tag's name in the event files.
    pub fn as_str(self) -> &'static str {
        self.into()
    }

    /// The loss tag of `model`.
    pub fn loss(model: ModelId) -> Tag {
        match model {
            ModelId::WorldModel => Tag::LossWorldModel,
            ModelId::Bridge => Tag::LossBridge,
            ModelId::Dqn => Tag::LossTd,
        }
    }
}

/// How long after a failed batch the next one is tried (those between are counted as lost).
const RETRY: Duration = Duration::from_secs(10);

/// The open event file of this process, or the reason there is none.
pub struct TensorBoard {
    dir: PathBuf,
    writer: Option<EventWriter>,
    /// Batches not written (failed, or dropped while waiting to retry).
    errors: u64,
    warned: bool,
    retry_at: Option<Instant>,
}

impl TensorBoard {
    /// A new event file in `run_dir/tb/`, made at the first batch.
    pub fn new(run_dir: &Path) -> TensorBoard {
        TensorBoard { dir: run_dir.join(DIR), writer: None, errors: 0, warned: false, retry_at: None }
    }

    /// Writes one batch at env step `step`; non-finite values are left out (a model that has not
    /// trained has no loss). Never fails: see the module doc.
    pub fn write(&mut self, step: u64, scalars: &[(Tag, f64)]) {
        let batch: Vec<(&str, f32)> =
            scalars.iter().filter(|(_, v)| v.is_finite()).map(|&(tag, v)| (tag.as_str(), v as f32)).collect();
        if batch.is_empty() {
            return;
        }
        if self.retry_at.is_some_and(|t| Instant::now() < t) {
            self.errors += 1;
            return;
        }
        let written = match self.writer.as_mut() {
            Some(w) => w.scalars(step as i64, &batch),
            None => EventWriter::create(&self.dir)
                .and_then(|w| self.writer.insert(w).scalars(step as i64, &batch)),
        };
        self.retry_at = None;
        if let Err(e) = written {
            // a file whose last record may be cut short gets nothing more: the next batch, after
            // the pause, starts a new one
            self.writer = None;
            self.errors += 1;
            self.retry_at = Some(Instant::now() + RETRY);
            if !std::mem::replace(&mut self.warned, true) {
                tracing::warn!(
                    "{e}; training goes on, and TensorBoard misses these scalars (counted in \
                     mindbridge_tensorboard_errors_total; warned once)"
                );
            }
        }
    }

    /// Batches not written so far by this process.
    pub fn errors(&self) -> u64 {
        self.errors
    }
}

/// The counters the training scalars are differences of, as they were when they were last
/// written.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Mark {
    /// Seconds of the run (across resumes).
    pub wall_s: f64,
    pub env_steps: u64,
    pub dqn_updates: u64,
    /// The policy-lag histogram's sum and count (this process's).
    pub lag_sum: f64,
    pub lag_count: u64,
}

/// Sum and count of the finite losses of each model since the last training scalars.
pub type LossSums = PerModel<(f64, u64)>;

/// The training scalars between the marks `before` and `now`: losses, rates, version, lag. A rate
/// needs time to have passed, a mean something to average; what has neither is left out.
pub fn training_scalars(before: &Mark, now: &Mark, version: u64, losses: &LossSums) -> Vec<(Tag, f64)> {
    let mut out = Vec::with_capacity(Tag::VARIANTS.len());
    for (model, &(sum, n)) in losses.iter() {
        if n > 0 {
            out.push((Tag::loss(model), sum / n as f64));
        }
    }
    let dt = now.wall_s - before.wall_s;
    if dt > 0.0 {
        out.push((Tag::EnvStepsPerS, now.env_steps.saturating_sub(before.env_steps) as f64 / dt));
        out.push((Tag::DqnUpdatesPerS, now.dqn_updates.saturating_sub(before.dqn_updates) as f64 / dt));
    }
    out.push((Tag::WeightsVersion, version as f64));
    let lagged = now.lag_count.saturating_sub(before.lag_count);
    if lagged > 0 {
        out.push((Tag::PolicyLag, (now.lag_sum - before.lag_sum) / lagged as f64));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tags_are_unique_and_grouped() {
        let names: std::collections::BTreeSet<&str> = Tag::VARIANTS.iter().map(|t| t.as_str()).collect();
        assert_eq!(names.len(), Tag::VARIANTS.len());
        assert!(names.iter().all(|n| n.split_once('/').is_some_and(|(g, t)| !g.is_empty() && !t.is_empty())));
    }

    #[test]
    fn training_scalars_are_differences_since_the_last_mark() {
        let before = Mark { wall_s: 10.0, env_steps: 1_000, dqn_updates: 50, lag_sum: 4.0, lag_count: 2 };
        let now = Mark { wall_s: 15.0, env_steps: 6_000, dqn_updates: 300, lag_sum: 10.0, lag_count: 5 };
        let mut losses = LossSums::default();
        losses[ModelId::Dqn] = (3.0, 4);
        let got = training_scalars(&before, &now, 7, &losses);
        assert_eq!(
            got,
            [
                (Tag::LossTd, 0.75),
                (Tag::EnvStepsPerS, 1_000.0),
                (Tag::DqnUpdatesPerS, 50.0),
                (Tag::WeightsVersion, 7.0),
                (Tag::PolicyLag, 2.0)
            ]
        );
        // no time, no updates, no batches: only the version
        assert_eq!(training_scalars(&now, &now, 7, &LossSums::default()), [(Tag::WeightsVersion, 7.0)]);
    }

    #[test]
    fn a_directory_that_cannot_be_written_is_counted_not_fatal() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join(DIR), b"a file where the folder should be").unwrap();
        let mut tb = TensorBoard::new(dir.path());
        tb.write(1, &[(Tag::TrainReturn, 1.0)]);
        tb.write(2, &[(Tag::TrainReturn, 2.0)]);
        tb.write(3, &[(Tag::LossTd, f64::NAN)]); // nothing to write: not an error
        assert_eq!(tb.errors(), 2);
        // once the folder can be made, the next batch after the pause goes to a new file
        std::fs::remove_file(dir.path().join(DIR)).unwrap();
        tb.retry_at = None;
        tb.write(4, &[(Tag::TrainReturn, 4.0)]);
        assert_eq!(tb.errors(), 2);
        assert_eq!(std::fs::read_dir(dir.path().join(DIR)).unwrap().count(), 1);
    }
}
