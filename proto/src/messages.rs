//! Every message the actor–learner system sends (SPEC §6), as plain structs.
//!
//! The types carry data only; their layout on the wire is whatever field order says (bincode legacy
//! format, see [`crate::codec`]), so **reordering, adding or retyping a field is a wire change** and
//! must bump [`crate::SCHEMA_VERSION`]. Every message starts with its `schema` field (for
//! [`ActorReport`], right after the variant tag) so a receiver can tell a version mismatch from
//! corruption before decoding the rest.
//!
//! Experience travels struct-of-arrays: the observation record [`obs::Observations`] (one flat
//! vector per column, rows laid out env-major `[env][t]`), so an actor copies rows straight from
//! the batched environment and the learner's replay copies them out, with the one row routine.

use obs::{Observations, ObservationsView};
use wincode::{SchemaRead, SchemaWrite};

use crate::model::{ModelId, PerModel};

/// Versions of the three models an actor acted with (0 = no weights yet), by model.
pub type WeightVersions = PerModel<u64>;

/// k steps of E environment streams of one actor, struct-of-arrays. Each stream carries T+1 consecutive
/// observations (T = `steps`) and the T actions taken between them, so every batch is self-contained:
/// the last observation of batch s is the first of batch s+1. Per-observation arrays are laid out
/// `[env][t]` (env-major), images `[env][t][vs][vs][3]` (MiniGrid (object, colour, state) triples).
/// reward/flags at observation t are what arriving at t reported (BatchEnv semantics: next-step auto-reset;
/// an observation with IS_FIRST starts a new episode, the tuple into it is not a real one).
///
/// Observation (env e, t) sits at flat index `e * (T + 1) + t`; action (e, t), taken at observation
/// t and leading to t + 1, at `e * T + t`.
#[derive(Clone, Debug, PartialEq, SchemaWrite, SchemaRead)]
pub struct ExperienceBatch {
    /// Wire schema version, [`crate::SCHEMA_VERSION`].
    pub schema: u16,
    /// Run id (1..=64 chars of `[A-Za-z0-9_-]`), equal to the run in the key expression.
    pub run_id: String,
    /// Sending actor's index.
    pub actor_id: u32,
    /// Per-actor batch sequence number, starts at 0, +1 per batch (gaps = lost batches).
    pub seq: u64,
    /// Weight versions the actor acted with for this whole batch.
    pub behaviour: WeightVersions,
    /// E, number of environment streams (1..=limits.max_envs).
    pub num_envs: u16,
    /// T, number of steps (1..=limits.max_steps); each stream carries T+1 observations.
    pub steps: u16,
    /// `[E, T+1]` observations (rows `e * (T + 1) + t`), with the view side vs (odd,
    /// 3..=limits.max_view) and the plan length H (1..=limits.max_horizon). Episode ids are
    /// actor-unique and change exactly at `IS_FIRST`; x, y of `leader_pose` lie in
    /// 0..=limits.max_grid.
    pub obs: Observations,
    /// `[E, T]` action taken at observation t (leading to t+1), 0..4.
    pub action: Vec<u8>,
}

/// The four numbers that fix every array length of an [`ExperienceBatch`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BatchShape {
    /// E, environment streams.
    pub num_envs: u16,
    /// T, steps per stream (T+1 observations).
    pub steps: u16,
    /// vs, view side.
    pub view_size: u8,
    /// H, plan length.
    pub horizon: u8,
    /// D, width of each observation's beliefs (0: none carried).
    pub belief_dim: u16,
}

impl ExperienceBatch {
    /// A batch of the given shape with every array allocated and zero-filled (a valid batch: one
    /// episode 0 per stream, no flags), for an actor to fill in place.
    pub fn zeroed(run_id: &str, actor_id: u32, shape: BatchShape) -> ExperienceBatch {
        let rows = shape.num_envs as usize * (shape.steps as usize + 1);
        ExperienceBatch {
            schema: crate::SCHEMA_VERSION,
            run_id: run_id.to_owned(),
            actor_id,
            seq: 0,
            behaviour: WeightVersions::default(),
            num_envs: shape.num_envs,
            steps: shape.steps,
            obs: Observations::zeroed_with_beliefs(
                rows,
                shape.view_size as usize,
                shape.horizon as usize,
                shape.belief_dim as usize,
            ),
            action: vec![0; shape.num_envs as usize * shape.steps as usize],
        }
    }

    /// The batch's declared shape (E, T, vs, H).
    pub fn shape(&self) -> BatchShape {
        BatchShape {
            num_envs: self.num_envs,
            steps: self.steps,
            view_size: self.obs.view_size,
            horizon: self.obs.horizon,
            belief_dim: self.obs.belief_dim,
        }
    }

    /// Number of observations the header declares, E·(T+1).
    pub fn obs_len(&self) -> usize {
        self.view().obs_len()
    }

    /// Number of actions, E·T: the length of `action`.
    pub fn action_len(&self) -> usize {
        self.view().action_len()
    }

    /// Row of observation `t` (0..=T) of stream `env` in `obs`.
    pub fn obs_index(&self, env: usize, t: usize) -> usize {
        self.view().obs_index(env, t)
    }

    /// The batch's fields borrowed (no copy), as a received one is read where it lies.
    #[inline]
    pub fn view(&self) -> ExperienceView<'_> {
        ExperienceView {
            schema: self.schema,
            run_id: &self.run_id,
            actor_id: self.actor_id,
            seq: self.seq,
            behaviour: self.behaviour,
            num_envs: self.num_envs,
            steps: self.steps,
            obs: self.obs.view(),
            action: &self.action,
        }
    }
}

/// An [`ExperienceBatch`] borrowed, field for field: from an owned batch
/// ([`ExperienceBatch::view`]) or straight from its encoding where it arrived
/// ([`crate::parse_experience`], which validates it): the learner checks and stores a received
/// batch without decoding its columns into vectors first.
#[derive(Clone, Copy, Debug)]
pub struct ExperienceView<'a> {
    pub schema: u16,
    pub run_id: &'a str,
    pub actor_id: u32,
    pub seq: u64,
    pub behaviour: WeightVersions,
    pub num_envs: u16,
    pub steps: u16,
    pub obs: ObservationsView<'a>,
    pub action: &'a [u8],
}

impl ExperienceView<'_> {
    /// Number of observations the header declares, E·(T+1).
    pub fn obs_len(&self) -> usize {
        self.num_envs as usize * (self.steps as usize + 1)
    }

    /// Number of actions, E·T: the length of `action`.
    pub fn action_len(&self) -> usize {
        self.num_envs as usize * self.steps as usize
    }

    /// Row of observation `t` (0..=T) of stream `env` in `obs`.
    pub fn obs_index(&self, env: usize, t: usize) -> usize {
        env * (self.steps as usize + 1) + t
    }

    /// The batch as an owned value.
    pub fn to_owned(&self) -> ExperienceBatch {
        ExperienceBatch {
            schema: self.schema,
            run_id: self.run_id.to_owned(),
            actor_id: self.actor_id,
            seq: self.seq,
            behaviour: self.behaviour,
            num_envs: self.num_envs,
            steps: self.steps,
            obs: self.obs.to_owned(),
            action: self.action.to_vec(),
        }
    }
}

/// Learner → actors: one model's weights. `safetensors` is a complete safetensors file (its own metadata
/// carries format/model/version/step/arch hash; Python can read it); the header fields repeat what
/// routing and validation need without parsing it.
#[derive(Clone, Debug, PartialEq, SchemaWrite, SchemaRead)]
pub struct WeightsMessage {
    /// Wire schema version, [`crate::SCHEMA_VERSION`].
    pub schema: u16,
    /// Run id, equal to the run in the key expression.
    pub run_id: String,
    /// Which model.
    pub model: ModelId,
    /// Weight version, >= 1, increasing per model.
    pub version: u64,
    /// Learner update step these weights come from.
    pub step: u64,
    /// Architecture hash; an actor loads the weights only into a model with the same hash.
    pub arch_hash: String,
    /// A complete safetensors file: 8-byte little-endian header length n, n bytes of JSON, tensors.
    pub safetensors: Vec<u8>,
}

/// One finished episode, as an actor saw it.
#[derive(Clone, Copy, Debug, PartialEq, SchemaWrite, SchemaRead)]
pub struct EpisodeSummary {
    /// Stream index within the actor (< the actor's num_envs).
    pub env: u16,
    /// Episode id (as in `ExperienceBatch::episode`).
    pub episode: u64,
    /// Undiscounted return; finite.
    pub episode_return: f32,
    /// Number of steps, >= 1.
    pub length: u32,
    /// Why it ended: an [`obs::End`] code other than `Running` (1..=6).
    pub end: u8,
    /// Weight versions in use when the episode ended.
    pub behaviour: WeightVersions,
}

/// Actor → learner on `stats/<actor>`.
#[derive(Clone, Debug, PartialEq, SchemaWrite, SchemaRead)]
pub enum ActorReport {
    /// Sent once when an actor starts (and again after it reconnects).
    Hello {
        /// Wire schema version, [`crate::SCHEMA_VERSION`].
        schema: u16,
        /// Run id.
        run_id: String,
        /// Actor index.
        actor_id: u32,
        /// OS process id (for logs).
        pid: u32,
        /// Number of environment streams it steps, 1..=limits.max_envs.
        num_envs: u16,
        /// The belief condition it acts under.
        condition: crate::Condition,
        /// Its environment seed (`config::actor_seed` of the run seed and its id).
        seed: u64,
        /// The sequence number its next new batch carries: below what the learner holds from this
        /// actor, the actor lost its ledger and started its sequence again.
        next_seq: u64,
    },
    /// Periodic counters and the episodes finished since the last report.
    Stats {
        /// Wire schema version, [`crate::SCHEMA_VERSION`].
        schema: u16,
        /// Run id.
        run_id: String,
        /// Actor index.
        actor_id: u32,
        /// Per-actor report sequence number (its own counter, separate from batch `seq`).
        seq: u64,
        /// Environment steps since the actor started (all streams).
        env_steps: u64,
        /// Episodes finished since the actor started.
        episodes: u64,
        /// Weight versions in use now.
        weights: WeightVersions,
        /// Recent throughput, environment steps per second (finite, >= 0).
        steps_per_second: f32,
        /// Episodes finished since the previous report (at most limits.max_finished).
        finished: Vec<EpisodeSummary>,
        /// The oldest sequence number it may still send (re-send) a batch under: its outbox's
        /// oldest unacknowledged batch, or its next new one when the outbox is empty. A batch
        /// below it that the learner does not hold will never come: the actor dropped it (its
        /// outbox bound reached) before the learner acknowledged it.
        resend_from: u64,
    },
}

impl ActorReport {
    /// The report's schema version.
    pub fn schema(&self) -> u16 {
        match self {
            ActorReport::Hello { schema, .. } | ActorReport::Stats { schema, .. } => *schema,
        }
    }

    /// The report's run id.
    pub fn run_id(&self) -> &str {
        match self {
            ActorReport::Hello { run_id, .. } | ActorReport::Stats { run_id, .. } => run_id,
        }
    }

    /// The sending actor's index.
    pub fn actor_id(&self) -> u32 {
        match self {
            ActorReport::Hello { actor_id, .. } | ActorReport::Stats { actor_id, .. } => *actor_id,
        }
    }
}

/// Learner → actor on `ack/<actor>`: how far the learner holds the actor's experience durably
/// (written to its replay log, which survives a `kill -9`), so the actor may forget those batches
/// and re-send the rest. Sent every few hundred milliseconds to every actor the learner knows.
#[derive(Clone, Debug, PartialEq, SchemaWrite, SchemaRead)]
pub struct Ack {
    /// Wire schema version, [`crate::SCHEMA_VERSION`].
    pub schema: u16,
    /// Run id.
    pub run_id: String,
    /// The acknowledged actor (equal to the id in the key expression).
    pub actor_id: u32,
    /// A random number per learner process: a new one tells the actor that a learner (re)started,
    /// and it re-sends what it holds at once.
    pub learner: u64,
    /// Every batch of the actor with a sequence number below this one is held durably (or was
    /// given up: see `ActorReport::Stats::resend_from`).
    pub next: u64,
}

impl Ack {
    /// `learner`'s acknowledgement of actor `actor_id`'s batches below `next`, for run `run_id`
    /// at this schema version.
    pub fn new(run_id: &str, actor_id: u32, learner: u64, next: u64) -> Ack {
        Ack { schema: crate::SCHEMA_VERSION, run_id: run_id.to_owned(), actor_id, learner, next }
    }
}

/// What a [`Control`] message asks of its targets. A user sends the first three
/// (`learner --send-ctl stop|pause|resume`); the rate limiter's two are the learner's own.
#[derive(Clone, Copy, Debug, PartialEq, Eq, SchemaWrite, SchemaRead, clap::ValueEnum)]
pub enum ControlCommand {
    /// Finish the current batch, send it, and exit.
    Stop,
    /// Stop stepping (keep the session and weights) until `Resume`.
    Pause,
    /// Continue after `Pause`.
    Resume,
    /// The learner's rate limiter: inserts run ahead of sampling, stop stepping until `Release`
    /// (independent of a user's `Pause`).
    #[value(skip)]
    Hold,
    /// The learner's rate limiter: step again.
    #[value(skip)]
    Release,
}

/// On `ctl/<target>`; target "all" or an actor id.
#[derive(Clone, Debug, PartialEq, SchemaWrite, SchemaRead)]
pub struct Control {
    /// Wire schema version, [`crate::SCHEMA_VERSION`].
    pub schema: u16,
    /// Run id.
    pub run_id: String,
    /// What to do.
    pub command: ControlCommand,
}

impl Control {
    /// `command` for run `run_id` at this schema version.
    pub fn new(run_id: &str, command: ControlCommand) -> Control {
        Control { schema: crate::SCHEMA_VERSION, run_id: run_id.to_owned(), command }
    }
}
