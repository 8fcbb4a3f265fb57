//! The learner's state and one step of its work, free of network I/O so that the distributed
//! process (`run`) and serial mode drive the same code: accept a batch (validate, count, insert),
//! do one training iteration under the rate limiter, export weights when a broadcast is due.

use std::collections::BTreeMap;
use std::time::Instant;

use node::RunConfig;
use proto::{ExperienceBatch, Reject, WeightsMessage};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::Device;

use crate::metrics::LearnerMetrics;
use crate::replay::{RateLimiter, Replay};
use crate::trainer::Trainers;

/// Counters that survive a restart (the checkpoint sidecar).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Counters {
    /// Weights version last broadcast (all models share it).
    pub version: u64,
    /// Learner iterations done.
    pub iterations: u64,
    pub wm_updates: u64,
    pub bridge_updates: u64,
    pub dqn_updates: u64,
    /// Tuples accepted (one per environment step).
    pub env_steps: u64,
    pub batches: u64,
    pub batches_lost: u64,
    pub episodes: u64,
    pub rejected: BTreeMap<String, u64>,
    /// Samples drawn by the DQN (the rate limiter's state).
    pub drawn: u64,
    /// Tuples inserted (the rate limiter's clock).
    pub inserted: u64,
}

/// Why a batch was turned away, beyond what `proto` checks.
pub fn reject_label(r: &Reject) -> &'static str {
    r.reason()
}

/// The learner.
pub struct Learner {
    pub cfg: RunConfig,
    pub trainers: Trainers,
    pub replay: Replay,
    pub limiter: RateLimiter,
    pub counters: Counters,
    pub metrics: LearnerMetrics,
    rng: ChaCha8Rng,
    /// Last sequence number per actor.
    last_seq: BTreeMap<u32, u64>,
    /// Last losses, for the progress line.
    pub last_loss: [f64; 3],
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
            replay: Replay::new(l.replay_capacity, cfg.task.view_size, cfg.task.horizon),
            limiter: RateLimiter {
                samples_per_insert: l.samples_per_insert,
                tolerance: l.spi_tolerance,
                min_size: l.min_replay.max(l.batch_size),
                drawn: 0,
            },
            counters: Counters::default(),
            metrics: LearnerMetrics::new(),
            rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x1ea2_4e20),
            last_seq: BTreeMap::new(),
            last_loss: [f64::NAN; 3],
            cfg: cfg.clone(),
        })
    }

    /// Counts a rejection by reason.
    pub fn reject(&mut self, reason: &str) {
        self.metrics.rejected.with_label_values(&[reason]).inc();
        *self.counters.rejected.entry(reason.to_string()).or_default() += 1;
    }

    /// Decodes, validates and inserts one experience message published on `key_actor`'s key.
    /// Returns the rejection reason (already counted) on failure.
    pub fn accept(&mut self, bytes: &[u8], key_actor: Option<u32>) -> Result<usize, String> {
        self.metrics.batch_bytes.observe(bytes.len() as f64);
        let batch = match proto::decode_experience(bytes, &proto::Limits::default()) {
            Ok(b) => b,
            Err(e) => {
                self.reject(e.reason());
                return Err(format!("{}: {e}", e.reason()));
            }
        };
        self.insert(batch, key_actor)
    }

    /// Checks a decoded batch against the run and inserts it.
    pub fn insert(&mut self, batch: ExperienceBatch, key_actor: Option<u32>) -> Result<usize, String> {
        if batch.run_id != self.cfg.run_id {
            self.reject("wrong_run");
            return Err(format!("wrong_run: batch of run {:?}, this is {:?}", batch.run_id, self.cfg.run_id));
        }
        if key_actor != Some(batch.actor_id) || batch.actor_id > self.cfg.learner.max_actor_id {
            self.reject("unknown_actor");
            return Err(format!("unknown_actor: actor {} on key of {key_actor:?}", batch.actor_id));
        }
        let t = self.cfg.task;
        if batch.view_size as usize != t.view_size || batch.horizon as usize != t.horizon {
            self.reject("invalid");
            return Err(format!(
                "invalid: view {} / horizon {} but the run has {} / {}",
                batch.view_size, batch.horizon, t.view_size, t.horizon
            ));
        }
        // sequence numbers: count gaps; a restarted actor starts again from 0
        match self.last_seq.get(&batch.actor_id) {
            Some(&last) if batch.seq > last + 1 => {
                let gap = batch.seq - last - 1;
                self.counters.batches_lost += gap;
                self.metrics.lost.inc_by(gap);
            }
            Some(&last) if batch.seq <= last => {
                tracing::info!(actor = batch.actor_id, seq = batch.seq, "actor restarted its sequence");
            }
            _ => {}
        }
        self.last_seq.insert(batch.actor_id, batch.seq);
        if batch.behaviour.dqn > 0 {
            self.metrics.policy_lag.observe(self.counters.version.saturating_sub(batch.behaviour.dqn) as f64);
        }
        let n = self.replay.insert_batch(&batch);
        self.counters.inserted = self.replay.inserted;
        self.counters.env_steps += n as u64;
        self.counters.batches += 1;
        self.metrics.received.inc_by(n as u64);
        self.metrics.env_steps.inc_by(n as u64);
        self.metrics.batches.inc();
        self.metrics.replay_size.set(self.replay.len() as i64);
        Ok(n)
    }

    /// One iteration: updates at the configured ratios, if the data and the rate limiter allow.
    pub fn iterate(&mut self) -> anyhow::Result<Iteration> {
        let l = self.cfg.learner.clone();
        let bs = l.batch_size;
        let warm = self.counters.wm_updates >= l.wm_warmup;
        let i = self.counters.iterations;
        let dqn_due = warm && i.is_multiple_of(l.dqn_every);
        // the limiter paces the RL consumer; the world-model warm-up only needs min_replay
        if self.replay.len() < self.limiter.min_size
            || (dqn_due && !self.limiter.may_sample(&self.replay, bs))
        {
            return Ok(Iteration::default());
        }
        let sample = self.replay.sample(bs, &mut self.rng);
        if i.is_multiple_of(l.wm_every) {
            let t0 = Instant::now();
            let s = self.trainers.wm_step(&sample);
            self.record_update(0, s.loss, t0);
            self.counters.wm_updates += 1;
        }
        if warm && i.is_multiple_of(l.bridge_every) {
            let t0 = Instant::now();
            let s = self.trainers.bridge_step(&sample);
            self.record_update(1, s.loss, t0);
            self.counters.bridge_updates += 1;
        }
        if dqn_due {
            let t0 = Instant::now();
            let s = self.trainers.dqn_step(&sample)?;
            self.record_update(2, s.loss, t0);
            self.counters.dqn_updates += 1;
            self.limiter.record(bs);
            self.counters.drawn = self.limiter.drawn;
        }
        self.counters.iterations += 1;
        let broadcast = self.counters.iterations.is_multiple_of(l.broadcast_every);
        Ok(Iteration { worked: true, broadcast })
    }

    fn record_update(&mut self, model: usize, loss: f64, t0: Instant) {
        let name = proto::MODELS[model];
        self.metrics.updates.with_label_values(&[name]).inc();
        self.metrics.update_duration.with_label_values(&[name]).observe(t0.elapsed().as_secs_f64());
        if loss.is_finite() {
            self.metrics.loss.with_label_values(&[name]).set(loss);
        } else {
            tracing::warn!(model = name, "non-finite training loss");
        }
        self.last_loss[model] = loss;
    }

    /// Bumps the version and returns the weights messages of all three models.
    pub fn broadcast(&mut self) -> anyhow::Result<Vec<WeightsMessage>> {
        self.counters.version += 1;
        let v = self.counters.version;
        let mut out = Vec::with_capacity(3);
        for model in proto::MODELS {
            out.push(self.trainers.message(model, v)?);
            self.metrics.version.with_label_values(&[model]).set(v as i64);
        }
        Ok(out)
    }

    /// Restores counters from a checkpoint sidecar.
    pub fn restore(&mut self, counters: Counters) {
        self.limiter.drawn = counters.drawn;
        self.replay.inserted = counters.inserted;
        self.trainers.dqn.set_updates(counters.dqn_updates);
        // the process's counters continue where the checkpoint left them
        let m = &self.metrics;
        for model in proto::MODELS {
            m.version.with_label_values(&[model]).set(counters.version as i64);
        }
        m.updates.with_label_values(&["world_model"]).inc_by(counters.wm_updates);
        m.updates.with_label_values(&["bridge"]).inc_by(counters.bridge_updates);
        m.updates.with_label_values(&["dqn"]).inc_by(counters.dqn_updates);
        m.received.inc_by(counters.env_steps);
        m.env_steps.inc_by(counters.env_steps);
        m.batches.inc_by(counters.batches);
        m.lost.inc_by(counters.batches_lost);
        m.episodes.inc_by(counters.episodes);
        for (reason, n) in &counters.rejected {
            m.rejected.with_label_values(&[reason.as_str()]).inc_by(*n);
        }
        self.counters = counters;
    }
}
