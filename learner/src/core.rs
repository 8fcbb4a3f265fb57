//! The learner's state and one step of its work, free of network I/O so that the distributed
//! process (`run`) and serial mode (the `harness` crate) drive the same code: accept a batch
//! (validate, count, insert), do one training iteration under the rate limiter, export weights
//! when a broadcast is due, and follow one schedule for what happens between iterations
//! (episode counting, greedy evaluations, checkpoints and their retention, curve refreshes,
//! TensorBoard's training scalars), so that the two drivers cannot drift apart.

use std::path::{Path, PathBuf};
use std::time::Instant;

use config::{Protocol, RunConfig};
use proto::{EpisodeSummary, ExperienceBatch, ExperienceView, ModelId, PerModel, Reject, WeightsMessage};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::Device;

use crate::checkpoint::{self, Counters};
use crate::delivery::Arrival;
use crate::eval::{EvalResult, evaluate};
use crate::metrics::LearnerMetrics;
use crate::records::Records;
use crate::replay::{RateLimiter, Replay};
use crate::replay_log::{self, ReplayLog};
use crate::tensorboard::{LossSums, Mark, training_scalars};
use crate::trainer::Trainers;

/// The learner.
pub struct Learner {
    pub cfg: RunConfig,
    pub trainers: Trainers,
    pub replay: Replay,
    pub limiter: RateLimiter,
    pub counters: Counters,
    pub metrics: LearnerMetrics,
    rng: ChaCha8Rng,
    /// Last losses, for the progress line.
    pub last_loss: PerModel<f64>,
    /// Finite losses since TensorBoard's last training scalars.
    loss_sums: LossSums,
    schedule: Schedule,
    /// Frozen protocol: whether this process has broadcast the frozen world model and bridge
    /// (once; later broadcasts carry the DQN only, the latest-weights queryable keeps the rest).
    frozen_sent: bool,
    /// The replay log, when the distributed driver opened one ([`Learner::open_replay_log`]).
    log: Option<ReplayLog>,
    /// Without a replay log: each actor's sequence as of the last checkpoint, the most a crash
    /// keeps, and so the most the acknowledgements may claim.
    checkpointed: std::collections::BTreeMap<u32, u64>,
    /// When the last replay-log write failure was logged.
    log_warned: Option<Instant>,
}

/// What [`Learner::open_replay_log`] found.
#[derive(Clone, Copy, Debug, Default)]
pub struct LogLoad {
    /// Records read, and of them those after the checkpoint (taken in as new arrivals).
    pub records: u64,
    pub after_checkpoint: u64,
    pub bytes: u64,
    /// Records skipped: a bad frame or CRC, or a payload that is no valid batch.
    pub corrupt: u64,
}

/// When the schedule last did each of its things.
#[derive(Clone, Copy, Debug, Default)]
struct Schedule {
    /// Iteration of the last greedy evaluation.
    eval_iteration: u64,
    /// Wall seconds of the last checkpoint and curve refresh.
    checkpoint_s: f64,
    plot_s: f64,
    /// The counters when TensorBoard's training scalars were last written.
    scalars: Mark,
}

/// What [`Learner::housekeeping`] did.
#[derive(Debug, Default)]
pub struct Housekeeping {
    /// A greedy evaluation ran, with this result.
    pub evaluation: Option<EvalResult>,
    /// A checkpoint was written here.
    pub checkpoint: Option<PathBuf>,
}

/// What one iteration did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Iteration {
    /// Whether any update ran (false: waiting for data or the rate limiter).
    pub worked: bool,
    /// Whether a broadcast is due now.
    pub broadcast: bool,
}

impl Learner {
    pub fn new(cfg: &RunConfig, device: Device) -> anyhow::Result<Learner> {
        tch::manual_seed(cfg.seed as i64);
        let l = &cfg.learner;
        Ok(Learner {
            trainers: Trainers::new(cfg, device)?,
            replay: Replay::new(l.replay_capacity, cfg.task.view_size, cfg.task.horizon, cfg.belief_dim()),
            limiter: RateLimiter {
                samples_per_insert: l.samples_per_insert,
                tolerance: l.spi_tolerance,
                min_size: l.min_replay.max(l.batch_size),
                drawn: 0,
            },
            counters: Counters::default(),
            metrics: LearnerMetrics::new(),
            rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x1ea2_4e20),
            last_loss: PerModel([f64::NAN; 3]),
            loss_sums: LossSums::default(),
            schedule: Schedule::default(),
            frozen_sent: false,
            log: None,
            checkpointed: Default::default(),
            log_warned: None,
            cfg: cfg.clone(),
        })
    }

    /// Phase 1 of the frozen protocol ([`crate::phase1`]): loads (or first trains into
    /// `run_dir/pretrained/`) the world model and bridge, which stay fixed from then on. Does
    /// nothing under the joint protocol. Both drivers call it right after [`Learner::new`].
    pub fn prepare_models(&mut self, run_dir: &Path) -> anyhow::Result<()> {
        if self.cfg.protocol != Protocol::Frozen {
            return Ok(());
        }
        let dir = crate::phase1::prepare(&self.cfg, run_dir, self.trainers.device)?;
        self.trainers.load_pretrained(&dir)?;
        tracing::info!(from = %dir.display(), "world model and bridge frozen");
        Ok(())
    }

    /// Whether the rate limiter lets the actors insert more experience now (see
    /// [`RateLimiter::may_insert`]); both drivers hold the actors while it says no.
    pub fn inserts_allowed(&self) -> bool {
        self.limiter.may_insert(&self.replay)
    }

    /// Counts a rejection by reason.
    pub fn reject(&mut self, r: &Reject) {
        let label = r.reason().label();
        self.metrics.rejected.with_label_values(&[label]).inc();
        *self.counters.rejected.entry(label.to_string()).or_default() += 1;
    }

    /// Decodes, validates and inserts one experience message published on `key_actor`'s key.
    /// Returns the rejection (already counted) on failure.
    pub fn accept(&mut self, bytes: &[u8], key_actor: Option<u32>) -> Result<usize, Reject> {
        self.metrics.batch_bytes.observe(bytes.len() as f64);
        // read where it lies: validated, then its rows copied once into the replay
        let batch =
            proto::parse_experience(bytes, &proto::Limits::default()).inspect_err(|e| self.reject(e))?;
        self.insert_view(&batch, key_actor, Some(bytes))
    }

    /// Checks a decoded batch against the run and inserts it.
    pub fn insert(&mut self, batch: ExperienceBatch, key_actor: Option<u32>) -> Result<usize, Reject> {
        self.insert_view(&batch.view(), key_actor, None)
    }

    /// Checks a validated batch against the run and takes it in once: a batch already held (a
    /// re-send) is counted as a duplicate and dropped; a new one goes to the replay log first
    /// (`encoded`: the batch as it arrived, else encoded here), then into the replay. Returns the
    /// tuples inserted (0 for a duplicate, or when the log could not be written: the batch is then
    /// not acknowledged, and its actor sends it again).
    fn insert_view(
        &mut self,
        batch: &ExperienceView<'_>,
        key_actor: Option<u32>,
        encoded: Option<&[u8]>,
    ) -> Result<usize, Reject> {
        self.check(batch, key_actor).inspect_err(|e| self.reject(e))?;
        if self.counters.sequences.get(&batch.actor_id).is_some_and(|s| s.holds(batch.seq)) {
            self.counters.duplicates += 1;
            self.metrics.duplicates.inc();
            return Ok(0);
        }
        if let Some(log) = &mut self.log {
            let owned;
            let bytes = match encoded {
                Some(b) => b,
                None => {
                    owned = proto::encode(&batch.to_owned());
                    &owned
                }
            };
            if let Err(e) = log.append(bytes) {
                self.metrics.replay_log.with_label_values(&["write_failed"]).inc();
                if self.log_warned.is_none_or(|t| t.elapsed().as_secs() >= 60) {
                    tracing::error!(
                        "the replay log cannot be written; batches are not acknowledged until it can: {e:#}"
                    );
                    self.log_warned = Some(Instant::now());
                }
                return Ok(0);
            }
            self.metrics.replay_log.with_label_values(&["written"]).inc();
        }
        let n = self.take_in(batch);
        if let Some(log) = &mut self.log {
            log.inserted(self.replay.written());
            log.retire(self.replay.live_rows_from(), self.counters.replay_log_next);
            self.metrics.replay_log_bytes.set(log.bytes() as i64);
        }
        Ok(n)
    }

    /// Notes a new batch's sequence number and inserts its tuples; returns how many.
    fn take_in(&mut self, batch: &ExperienceView<'_>) -> usize {
        let seq = self.counters.sequences.entry(batch.actor_id).or_default();
        let missing_before = seq.missing() as i64;
        let arrival = seq.arrive(batch.seq);
        // only this actor's gaps changed: the gauge moves by them (a sum over every actor per
        // batch would be the same number, computed on the hot path)
        self.metrics.missing.add(seq.missing() as i64 - missing_before);
        if let Arrival::New { lost } = arrival
            && lost > 0
        {
            tracing::warn!(actor = batch.actor_id, lost, "a gap never filled: given up as lost");
            self.counters.batches_lost += lost;
            self.metrics.lost.inc_by(lost);
        }
        if batch.behaviour[ModelId::Dqn] > 0 {
            self.metrics
                .policy_lag
                .observe(self.counters.version.saturating_sub(batch.behaviour[ModelId::Dqn]) as f64);
        }
        let n = self.replay.insert_batch(batch);
        self.counters.inserted = self.replay.inserted;
        self.counters.env_steps += n as u64;
        self.counters.batches += 1;
        self.metrics.received.inc_by(n as u64);
        self.metrics.env_steps.inc_by(n as u64);
        self.metrics.batches.inc();
        self.metrics.replay_size.set(self.replay.len() as i64);
        n
    }

    /// Actor `actor` will send nothing below `resend_from` again (`Stats::resend_from`): what is
    /// missing below it is counted dropped.
    pub fn actor_floor(&mut self, actor: u32, resend_from: u64) {
        if actor > self.cfg.learner.max_actor_id {
            return;
        }
        let given = self.counters.sequences.entry(actor).or_default().give_up_below(resend_from);
        if given.dropped > 0 {
            tracing::warn!(
                actor,
                dropped = given.dropped,
                "an actor dropped unacknowledged batches (its outbox was full)"
            );
            self.counters.batches_dropped += given.dropped;
            self.metrics.dropped.inc_by(given.dropped);
            self.metrics.missing.set(self.counters.missing() as i64);
        }
    }

    /// Actor `actor` (re)started and its next new batch is `next_seq` (`Hello::next_seq`): if that
    /// is below what the learner holds, it lost its ledger, and what is missing is lost.
    pub fn actor_started(&mut self, actor: u32, next_seq: u64) {
        let Some(given) = self.counters.sequences.get_mut(&actor).and_then(|s| s.actor_started(next_seq))
        else {
            return;
        };
        tracing::info!(actor, next_seq, lost = given.lost, "actor started its sequence again (no ledger)");
        self.counters.batches_lost += given.lost;
        self.metrics.lost.inc_by(given.lost);
        self.metrics.missing.set(self.counters.missing() as i64);
    }

    /// What to acknowledge to each actor: every batch below the number is held durably (in the
    /// replay log; without one, in the last checkpoint).
    pub fn acknowledgements(&self) -> Vec<(u32, u64)> {
        if self.log.is_some() {
            self.counters.sequences.iter().map(|(&a, s)| (a, s.next)).collect()
        } else {
            self.counters
                .sequences
                .keys()
                .map(|&a| (a, self.checkpointed.get(&a).copied().unwrap_or(0)))
                .collect()
        }
    }

    /// Opens the replay log in `run_dir/replay/` (`learner.replay_log`) and loads it: the records
    /// before the checkpoint's mark refill the ring, the later ones are taken in as arrivals (the
    /// learner that wrote them had acknowledged them). Call after [`Learner::resume`], if any.
    pub fn open_replay_log(&mut self, run_dir: &Path) -> anyhow::Result<LogLoad> {
        if !self.cfg.learner.replay_log {
            return Ok(LogLoad::default());
        }
        let mark = self.counters.replay_log_next;
        let mut load = LogLoad::default();
        let mut past_mark = false;
        let limits = proto::Limits::default();
        let segment = (self.cfg.learner.replay_log_segment_mib as u64) << 20;
        let (log, loaded) =
            ReplayLog::open(&run_dir.join(replay_log::DIR), segment, mark, |index, bytes| {
                let Ok(batch) = proto::parse_experience(bytes, &limits) else {
                    load.corrupt += 1;
                    return Ok(self.replay.written());
                };
                if self.check(&batch, Some(batch.actor_id)).is_err() {
                    load.corrupt += 1;
                } else if index < mark {
                    self.replay.insert_batch(&batch);
                } else {
                    if !past_mark {
                        // the checkpoint's clock already counts the refill
                        self.replay.inserted = self.counters.inserted;
                        past_mark = true;
                    }
                    if !self.counters.sequences.get(&batch.actor_id).is_some_and(|s| s.holds(batch.seq)) {
                        self.take_in(&batch);
                        load.after_checkpoint += 1;
                    }
                }
                Ok(self.replay.written())
            })?;
        if !past_mark {
            self.replay.inserted = self.counters.inserted;
        }
        (load.records, load.bytes) = (loaded.records, loaded.bytes);
        load.corrupt += loaded.corrupt;
        let m = &self.metrics;
        m.replay_log.with_label_values(&["corrupt"]).inc_by(load.corrupt);
        m.replay_log_bytes.set(log.bytes() as i64);
        m.replay_size.set(self.replay.len() as i64);
        self.log = Some(log);
        Ok(load)
    }

    /// What `proto` cannot check: the batch is this run's, from the actor whose key it came on,
    /// and shaped as this run's task.
    fn check(&self, batch: &ExperienceView<'_>, key_actor: Option<u32>) -> Result<(), Reject> {
        if batch.run_id != self.cfg.run_id {
            return Err(Reject::WrongRun { got: batch.run_id.to_owned(), want: self.cfg.run_id.clone() });
        }
        let max = self.cfg.learner.max_actor_id;
        if key_actor != Some(batch.actor_id) || batch.actor_id > max {
            return Err(Reject::UnknownActor { actor: batch.actor_id, key: key_actor, max });
        }
        let t = self.cfg.task;
        let o = &batch.obs;
        let want = self.cfg.belief_dim();
        if o.belief_dim as usize != want {
            return Err(Reject::invalid(
                "belief_dim",
                format!(
                    "{} but the run ({} protocol) wants {want}: is the actor's config the run's?",
                    o.belief_dim,
                    self.cfg.protocol.as_str()
                ),
            ));
        }
        if want > 0
            && let Some(i) = (0..o.len()).find(|&i| !o.flag(i, obs::flags::BELIEFS))
        {
            return Err(Reject::invalid(
                "belief",
                format!("observation {i} carries no beliefs (frozen protocol)"),
            ));
        }
        if o.view_size as usize != t.view_size || o.horizon as usize != t.horizon {
            return Err(Reject::invalid(
                "view_size",
                format!(
                    "view {} / horizon {} but the run has {} / {}",
                    o.view_size, o.horizon, t.view_size, t.horizon
                ),
            ));
        }
        Ok(())
    }

    /// One iteration: updates at the configured ratios, if the data and the rate limiter allow.
    pub fn iterate(&mut self) -> anyhow::Result<Iteration> {
        let l = self.cfg.learner.clone();
        let bs = l.batch_size;
        let frozen = self.cfg.protocol == Protocol::Frozen;
        let warm = self.warm();
        let i = self.counters.iterations;
        let dqn_due = warm && i.is_multiple_of(l.dqn_every);
        // the limiter paces the RL consumer; the world-model warm-up only needs min_replay
        if self.replay.len() < self.limiter.min_size
            || (dqn_due && !self.limiter.may_sample(&self.replay, bs))
        {
            return Ok(Iteration::default());
        }
        let pairs = self.replay.sample_pairs(bs, &mut self.rng);
        // the DQN reads what it needs straight from the ring; the joint protocol's world model
        // and bridge need the rows gathered
        let sample = (!frozen).then(|| pairs.gather(self.replay.rows()));
        if let Some(sample) = &sample
            && i.is_multiple_of(l.wm_every)
        {
            let t0 = Instant::now();
            let s = self.trainers.wm_step(sample);
            self.record_update(ModelId::WorldModel, s.loss, t0);
            self.counters.wm_updates += 1;
        }
        if let Some(sample) = &sample
            && warm
            && i.is_multiple_of(l.bridge_every)
        {
            let t0 = Instant::now();
            let s = self.trainers.bridge_step(sample);
            self.record_update(ModelId::Bridge, s.loss, t0);
            self.counters.bridge_updates += 1;
        }
        if dqn_due {
            let t0 = Instant::now();
            let s = self.trainers.dqn_step_at(self.replay.rows(), &pairs)?;
            self.record_update(ModelId::Dqn, s.loss, t0);
            self.counters.dqn_updates += 1;
            self.limiter.record(bs);
            self.counters.drawn = self.limiter.drawn;
        }
        self.counters.iterations += 1;
        let broadcast = self.counters.iterations.is_multiple_of(l.broadcast_every);
        Ok(Iteration { worked: true, broadcast })
    }

    fn record_update(&mut self, model: ModelId, loss: f64, t0: Instant) {
        let name = model.as_str();
        self.metrics.updates.with_label_values(&[name]).inc();
        self.metrics.update_duration.with_label_values(&[name]).observe(t0.elapsed().as_secs_f64());
        if loss.is_finite() {
            self.metrics.loss.with_label_values(&[name]).set(loss);
            let (sum, n) = &mut self.loss_sums[model];
            (*sum, *n) = (*sum + loss, *n + 1);
        } else {
            tracing::warn!(model = name, "non-finite training loss");
        }
        self.last_loss[model] = loss;
    }

    /// Bumps the version and returns the weights messages to send: all three models, except
    /// that under the frozen protocol the world model and bridge go out only in this process's
    /// first broadcast.
    pub fn broadcast(&mut self) -> anyhow::Result<Vec<WeightsMessage>> {
        self.counters.version += 1;
        let v = self.counters.version;
        let frozen = self.cfg.protocol == Protocol::Frozen;
        let mut out = Vec::with_capacity(ModelId::ALL.len());
        for model in ModelId::ALL {
            if frozen && self.frozen_sent && model != ModelId::Dqn {
                continue;
            }
            out.push(self.trainers.message(model, v)?);
            self.metrics.version.with_label_values(&[model.as_str()]).set(v as i64);
        }
        self.frozen_sent = true;
        Ok(out)
    }

    /// Takes note of the weights versions an actor reports using. A learner resumed from a
    /// checkpoint may be behind what its lost incarnation broadcast since; actors refuse older
    /// versions, so it continues above theirs (its next broadcast is newer than anything they hold).
    pub fn actor_versions(&mut self, actor: u32, v: &proto::WeightVersions) {
        /// More than this above the learner's version is no resume gap but a broken or hostile
        /// report (an actor login may send stats): ignored, so nobody can push versions to overflow.
        const MAX_JUMP: u64 = 1 << 20;
        let top = ModelId::ALL.into_iter().map(|m| v[m]).max().unwrap_or(0);
        if top > self.counters.version.saturating_add(MAX_JUMP) {
            tracing::warn!(
                actor,
                actor_version = top,
                version = self.counters.version,
                "implausible weights version in a stats report; ignored"
            );
        } else if top > self.counters.version {
            tracing::info!(
                actor,
                actor_version = top,
                version = self.counters.version,
                "an actor holds newer weights than this learner's checkpoint: versions continue above them"
            );
            self.counters.version = top;
        }
    }

    /// Counts and records the episodes actor `actor` reported finished: the one place episodes are
    /// counted.
    pub fn record_episodes(
        &mut self,
        records: &mut Records,
        wall_s: f64,
        actor: u32,
        finished: &[EpisodeSummary],
    ) -> anyhow::Result<()> {
        for e in finished {
            self.counters.episodes += 1;
            self.metrics.episodes.inc();
            self.metrics.episode_return.observe(e.episode_return as f64);
        }
        records.episodes_reported(wall_s, self.counters.env_steps, actor, finished)
    }

    /// Whether the world model has had its warm-up updates (the bridge and the DQN train, and
    /// evaluations run, only after it); always under the frozen protocol.
    pub fn warm(&self) -> bool {
        self.cfg.protocol == Protocol::Frozen || self.counters.wm_updates >= self.cfg.learner.wm_warmup
    }

    /// One greedy evaluation under the current models, into `eval.csv` and the `eval_return` gauge.
    pub fn evaluate(&mut self, records: &mut Records, wall_s: f64) -> anyhow::Result<EvalResult> {
        let r = evaluate(&self.trainers, &self.cfg, self.cfg.learner.eval_episodes)?;
        self.metrics.eval_return.set(r.mean_return);
        if let Some((rows, stats)) = self.trainers.eval_cache_stats() {
            let m = &self.metrics.eval_cache;
            m.with_label_values(&["rows"]).set(rows as i64);
            m.with_label_values(&["hit"]).set(stats.hits as i64);
            m.with_label_values(&["miss"]).set(stats.misses as i64);
        }
        let c = &self.counters;
        records.eval(wall_s, c.env_steps, c.iterations, c.dqn_updates, c.version, &r)?;
        self.schedule.eval_iteration = c.iterations;
        Ok(r)
    }

    /// TensorBoard's training scalars (`crate::tensorboard`): losses, rates, version and policy
    /// lag since the last ones.
    fn write_scalars(&mut self, records: &mut Records, wall_s: f64) {
        let (c, lag) = (&self.counters, &self.metrics.policy_lag);
        let now = Mark {
            wall_s,
            env_steps: c.env_steps,
            dqn_updates: c.dqn_updates,
            lag_sum: lag.get_sample_sum(),
            lag_count: lag.get_sample_count(),
        };
        let scalars = training_scalars(&self.schedule.scalars, &now, c.version, &self.loss_sums);
        records.training_scalars(c.env_steps, scalars);
        (self.schedule.scalars, self.loss_sums) = (now, LossSums::default());
        let errors = &self.metrics.tensorboard_errors;
        errors.inc_by(records.tensorboard_errors().saturating_sub(errors.get()));
    }

    /// A checkpoint under `run_dir`, keeping the newest `learner.checkpoints_kept`.
    pub fn checkpoint(&mut self, run_dir: &Path, wall_s: f64) -> anyhow::Result<PathBuf> {
        self.schedule.checkpoint_s = wall_s;
        if let Some(log) = &self.log {
            // what the checkpoint's mark names is on disk before the checkpoint is
            log.sync()?;
            self.counters.replay_log_next = log.next_index();
        }
        let dir = checkpoint::save(
            &self.trainers,
            &self.counters,
            &self.cfg,
            run_dir,
            wall_s,
            self.cfg.learner.checkpoints_kept,
        )?;
        self.checkpointed = self.counters.sequences.iter().map(|(&a, s)| (a, s.next)).collect();
        Ok(dir)
    }

    /// Does whatever the schedule says is due at wall time `wall_s` (seconds of the whole run,
    /// across resumes): a greedy evaluation every `eval_every` iterations once the world model is
    /// warm, a checkpoint every `checkpoint_every_s`, a refresh of the curves every
    /// `plot_every_s`, TensorBoard's training scalars every `progress_every_s`. Both drivers call
    /// it after every iteration.
    pub fn housekeeping(
        &mut self,
        records: &mut Records,
        run_dir: &Path,
        wall_s: f64,
    ) -> anyhow::Result<Housekeeping> {
        let (eval_every, plot_every, checkpoint_every) =
            (self.cfg.learner.eval_every, self.cfg.learner.plot_every_s, self.cfg.learner.checkpoint_every_s);
        let mut done = Housekeeping::default();
        if self.evaluation_due(eval_every) {
            done.evaluation = Some(self.evaluate(records, wall_s)?);
        }
        if wall_s - self.schedule.plot_s >= plot_every {
            records.refresh()?;
            self.schedule.plot_s = wall_s;
        }
        if wall_s - self.schedule.scalars.wall_s >= self.cfg.learner.progress_every_s {
            self.write_scalars(records, wall_s);
        }
        if wall_s - self.schedule.checkpoint_s >= checkpoint_every {
            done.checkpoint = Some(self.checkpoint(run_dir, wall_s)?);
        }
        Ok(done)
    }

    /// The end of a run: a last evaluation if iterations ran since the previous one (once warm),
    /// the training scalars, the curves, a last checkpoint (always `Some` in the result).
    pub fn finish(
        &mut self,
        records: &mut Records,
        run_dir: &Path,
        wall_s: f64,
    ) -> anyhow::Result<Housekeeping> {
        let evaluation = if self.evaluation_due(1) { Some(self.evaluate(records, wall_s)?) } else { None };
        self.write_scalars(records, wall_s);
        let checkpoint = Some(self.checkpoint(run_dir, wall_s)?);
        records.refresh()?;
        Ok(Housekeeping { evaluation, checkpoint })
    }

    /// Whether evaluations are on (`eval_every` > 0), the world model is warm, and at least `gap`
    /// iterations ran since the last evaluation.
    fn evaluation_due(&self, gap: u64) -> bool {
        self.cfg.learner.eval_every > 0
            && self.warm()
            && self.counters.iterations >= self.schedule.eval_iteration + gap
    }

    /// Resumes from the checkpoint in `dir` (its weights and counters); returns the wall seconds
    /// the run had already spent.
    pub fn resume(&mut self, dir: &std::path::Path) -> anyhow::Result<f64> {
        let state = checkpoint::restore(&mut self.trainers, &self.cfg.run_id, dir)?;
        self.restore(state.counters, state.wall_seconds);
        Ok(state.wall_seconds)
    }

    /// Restores counters from a checkpoint sidecar written at wall time `wall_s`.
    pub fn restore(&mut self, counters: Counters, wall_s: f64) {
        self.limiter.drawn = counters.drawn;
        self.replay.inserted = counters.inserted;
        self.trainers.dqn.set_updates(counters.dqn_updates);
        // this process's policy-lag histogram starts empty, so the mark's lag does too
        let scalars = Mark {
            wall_s,
            env_steps: counters.env_steps,
            dqn_updates: counters.dqn_updates,
            ..Mark::default()
        };
        self.schedule =
            Schedule { eval_iteration: counters.iterations, checkpoint_s: wall_s, plot_s: wall_s, scalars };
        // the process's counters continue where the checkpoint left them
        let m = &self.metrics;
        for model in ModelId::ALL {
            m.version.with_label_values(&[model.as_str()]).set(counters.version as i64);
        }
        m.updates.with_label_values(&[ModelId::WorldModel.as_str()]).inc_by(counters.wm_updates);
        m.updates.with_label_values(&[ModelId::Bridge.as_str()]).inc_by(counters.bridge_updates);
        m.updates.with_label_values(&[ModelId::Dqn.as_str()]).inc_by(counters.dqn_updates);
        m.received.inc_by(counters.env_steps);
        m.env_steps.inc_by(counters.env_steps);
        m.batches.inc_by(counters.batches);
        m.lost.inc_by(counters.batches_lost);
        m.dropped.inc_by(counters.batches_dropped);
        m.duplicates.inc_by(counters.duplicates);
        m.missing.set(counters.missing() as i64);
        m.episodes.inc_by(counters.episodes);
        for (label, n) in &counters.rejected {
            if let Some(reason) = proto::RejectReason::parse(label) {
                m.rejected.with_label_values(&[reason.label()]).inc_by(*n);
            }
        }
        self.checkpointed = counters.sequences.iter().map(|(&a, s)| (a, s.next)).collect();
        self.counters = counters;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_models() -> config::RunConfig {
        config::RunConfig::load(
            None,
            &["world_model.hidden=32".into(), "bridge.hidden=16".into(), "dqn.hidden=[16]".into()],
        )
        .unwrap()
    }

    /// A batch shaped for `cfg`'s task and protocol, from actor `actor` with sequence number `seq`.
    fn batch(cfg: &config::RunConfig, actor: u32, seq: u64) -> Vec<u8> {
        let t = cfg.task;
        let shape = proto::BatchShape {
            num_envs: 4,
            steps: 4,
            view_size: t.view_size as u8,
            horizon: t.horizon as u8,
            belief_dim: cfg.belief_dim() as u16,
        };
        let mut b = proto::sample::experience(shape, seq * 31 + actor as u64);
        (b.run_id, b.actor_id, b.seq) = (cfg.run_id.clone(), actor, seq);
        proto::encode(&b)
    }

    /// Every tuple the replay holds, oldest first.
    fn tuples(l: &Learner) -> obs::Tuples {
        l.replay.pairs(&(0..l.replay.len()).collect::<Vec<_>>()).gather(l.replay.rows())
    }

    #[test]
    fn a_killed_learner_resumes_on_its_replay_and_takes_each_batch_once() {
        let mut cfg = small_models();
        cfg.learner.replay_capacity = 100; // the ring wraps
        cfg.learner.replay_log_segment_mib = 1;
        let dir = tempfile::tempdir().unwrap();
        let mut a = Learner::new(&cfg, tch::Device::Cpu).unwrap();
        a.open_replay_log(dir.path()).unwrap();
        for seq in 0..10 {
            assert!(a.accept(&batch(&cfg, 1, seq), Some(1)).unwrap() > 0);
        }
        a.checkpoint(dir.path(), 1.0).unwrap();
        // after the checkpoint: batch 11 before 10 (a gap, then its re-send), and a duplicate
        a.accept(&batch(&cfg, 1, 11), Some(1)).unwrap();
        assert_eq!(a.counters.missing(), 1);
        a.accept(&batch(&cfg, 1, 10), Some(1)).unwrap();
        assert_eq!(a.accept(&batch(&cfg, 1, 4), Some(1)).unwrap(), 0, "a duplicate inserts nothing");
        a.accept(&batch(&cfg, 2, 0), Some(2)).unwrap();
        assert_eq!(a.acknowledgements(), [(1, 12), (2, 1)]);
        let (held, counters) = (tuples(&a), a.counters.clone());
        drop(a); // as if killed: nothing written after the checkpoint but the log

        let mut b = Learner::new(&cfg, tch::Device::Cpu).unwrap();
        b.resume(&checkpoint::latest(dir.path()).unwrap()).unwrap();
        assert_eq!(b.counters.batches, 10, "the checkpoint's count");
        let load = b.open_replay_log(dir.path()).unwrap();
        assert_eq!((load.after_checkpoint, load.corrupt), (3, 0));
        assert_eq!(tuples(&b), held, "the same tuples, oldest first");
        let c = &b.counters;
        assert_eq!(
            (c.batches, c.env_steps, c.inserted, &c.sequences),
            (counters.batches, counters.env_steps, counters.inserted, &counters.sequences)
        );
        assert_eq!(c.duplicates, counters.duplicates - 1, "the duplicate was never logged");
        assert_eq!(b.acknowledgements(), [(1, 12), (2, 1)]);
        // the actor's re-sends after the restart are taken once
        assert_eq!(b.accept(&batch(&cfg, 1, 11), Some(1)).unwrap(), 0);
        assert!(b.accept(&batch(&cfg, 1, 12), Some(1)).unwrap() > 0);
        // a floor past a gap counts it dropped; a ledger-less restart counts it lost
        b.accept(&batch(&cfg, 2, 2), Some(2)).unwrap();
        b.actor_floor(2, 2);
        b.accept(&batch(&cfg, 1, 14), Some(1)).unwrap();
        b.actor_started(1, 0);
        let c = &b.counters;
        assert_eq!((c.batches_dropped, c.batches_lost, c.missing()), (1, 1, 0));
    }

    #[test]
    fn save_then_restore_gives_the_same_weights_and_counters() {
        let cfg = small_models();
        let dir = std::env::temp_dir().join(format!("mb-ckpt-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut a = Learner::new(&cfg, tch::Device::Cpu).unwrap();
        a.counters.version = 7;
        a.counters.env_steps = 1234;
        a.counters.rejected.insert("malformed".into(), 2);
        for k in 0..5 {
            a.counters.iterations = k;
            checkpoint::save(&a.trainers, &a.counters, &a.cfg, &dir, 1.5, 3).unwrap();
        }
        // only the newest 3 are kept, and LATEST names the newest
        let kept = std::fs::read_dir(dir.join("checkpoints"))
            .unwrap()
            .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().starts_with('v'));
        assert_eq!(kept.count(), 3);
        let latest = checkpoint::latest(&dir).unwrap();
        assert!(latest.ends_with("v00000007-i0000000004"), "{}", latest.display());

        tch::manual_seed(99); // a different initialisation
        let mut b = Learner::new(&cfg, tch::Device::Cpu).unwrap();
        assert_eq!(b.resume(&latest).unwrap(), 1.5);
        assert_eq!(b.counters, a.counters);
        for model in proto::ModelId::ALL {
            let (x, _) = a.trainers.export(model, 7).unwrap();
            let (y, _) = b.trainers.export(model, 7).unwrap();
            let (px, py) = (
                safetensors::SafeTensors::deserialize(&x).unwrap(),
                safetensors::SafeTensors::deserialize(&y).unwrap(),
            );
            for (name, t) in px.tensors() {
                assert_eq!(
                    t.data(),
                    py.tensor(&name).unwrap().data(),
                    "{model}/{name} differs after restore"
                );
            }
        }
        // another run's checkpoint is refused
        let mut other = small_models();
        other.run_id = "other".into();
        let mut c = Learner::new(&other, tch::Device::Cpu).unwrap();
        assert!(c.resume(&latest).unwrap_err().to_string().contains("belongs to run"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
