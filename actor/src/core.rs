//! One actor's work, free of I/O: B environments in lockstep, one batched inference per step,
//! ε-greedy with the actor's Ape-X ε, and the experience batch being filled. The network loop
//! (`run`) and the learner's serial mode both drive this same type, which is what makes serial mode
//! a faithful debugging twin of the distributed run.

use gridworld::task::{BatchEnv, BatchObs};
use std::cell::RefCell;
use std::num::NonZeroUsize;

use config::{Protocol, RunConfig};
use models::belief::BeliefProvider;
use models::cache::{BeliefCache, CacheStats};
use models::policy::{Policy, Timing};
use proto::{BatchShape, EpisodeSummary, ExperienceBatch, ModelId, WeightVersions};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::Device;

use crate::model_set::ModelSet;

/// What one step produced.
pub struct StepOutput {
    /// A full experience batch, every `send_every` steps.
    pub batch: Option<ExperienceBatch>,
    /// Time spent in the batched inference, and in the perspective shift within it (None when the
    /// actor acted randomly for lack of weights).
    pub timing: Option<Timing>,
    /// Whether the environments stepped: under the frozen protocol an actor waits, without
    /// stepping, until it has the frozen models its beliefs need.
    pub stepped: bool,
}

/// An actor's environments, models and pending batch.
pub struct ActorCore {
    pub id: u32,
    pub epsilon: f64,
    pub models: ModelSet,
    provider: Box<dyn BeliefProvider>,
    cfg: RunConfig,
    device: Device,
    env: BatchEnv,
    obs: BatchObs,
    rng: ChaCha8Rng,
    batch: ExperienceBatch,
    /// Observations already in `batch` per environment (1 ..= T + 1).
    filled: usize,
    seq: u64,
    /// Environment steps taken (B per batched step).
    pub env_steps: u64,
    pub episodes: u64,
    lengths: Vec<u32>,
    finished: Vec<EpisodeSummary>,
    actions: Vec<u8>,
    /// The perspective shifts of the current (world model, bridge) weights (`actor.belief_cache`).
    cache: Option<RefCell<BeliefCache>>,
}

impl ActorCore {
    /// Actor `id` of `num_actors`: environments and action draws seeded [`config::actor_seed`] of
    /// (`cfg.seed`, `id`), ε from the Ape-X schedule.
    pub fn new(cfg: &RunConfig, id: u32, num_actors: usize, device: Device) -> anyhow::Result<ActorCore> {
        let b = cfg.actor.num_envs;
        let seed = config::actor_seed(cfg.seed, id);
        let env = BatchEnv::new(cfg.task, b, seed)?;
        let mut obs = BatchObs::new(&cfg.task, b);
        env.observe(&mut obs);
        let models = ModelSet::new(&cfg.world_model, &cfg.bridge, &cfg.dqn, device)?;
        let provider = models::belief::provider(cfg.condition);
        let epsilon = cfg.dqn.actor_epsilon(id as usize, num_actors.max(1));
        let rng = ChaCha8Rng::seed_from_u64(seed ^ 0xac70_0000);
        let batch = empty_batch(cfg, id, 0);
        let mut core = ActorCore {
            id,
            epsilon,
            models,
            provider,
            cfg: cfg.clone(),
            device,
            env,
            obs,
            rng,
            batch,
            filled: 0,
            seq: 0,
            env_steps: 0,
            episodes: 0,
            lengths: vec![0; b],
            finished: Vec::new(),
            actions: vec![0; b],
            cache: NonZeroUsize::new(cfg.actor.belief_cache).map(|c| RefCell::new(BeliefCache::new(c))),
        };
        core.record_obs();
        Ok(core)
    }

    /// Takes one batched step: choose actions (computing the current observation's beliefs),
    /// seal the batch if its last observation has them now, step, record. Returns a batch every
    /// `send_every` steps.
    pub fn step(&mut self) -> anyhow::Result<StepOutput> {
        if self.cfg.protocol == Protocol::Frozen && !self.models.beliefs_ready(self.cfg.condition) {
            return Ok(StepOutput { batch: None, timing: None, stepped: false });
        }
        let timing = self.choose_actions()?;
        let steps = self.cfg.actor.send_every;
        let batch = if self.filled == steps + 1 { Some(self.finish_batch()) } else { None };
        let t = self.filled - 1; // index of the observation the actions were taken at
        for e in 0..self.actions.len() {
            self.batch.action[e * steps + t] = self.actions[e];
        }
        self.env.step(&self.actions, &mut self.obs)?;
        self.env_steps += self.actions.len() as u64;
        self.record_obs();
        self.track_episodes();
        Ok(StepOutput { batch, timing, stepped: true })
    }

    /// Episodes finished since the last call.
    pub fn take_finished(&mut self) -> Vec<EpisodeSummary> {
        std::mem::take(&mut self.finished)
    }

    /// What the perspective-shift cache has answered (`None` when it is off).
    pub fn cache_stats(&self) -> Option<CacheStats> {
        self.cache.as_ref().map(|c| c.borrow().stats)
    }

    /// Versions of the weights the actor acts with now.
    pub fn versions(&self) -> WeightVersions {
        self.models.versions
    }

    /// Actions for the current observations. Uniformly random while the DQN is untrained (no
    /// weights, or weights from 0 updates: the warm-up explores instead of acting greedily on a
    /// random network), ε-greedy after. Under the frozen protocol the beliefs are computed and
    /// stored in the batch either way.
    fn choose_actions(&mut self) -> anyhow::Result<Option<Timing>> {
        let frozen = self.cfg.protocol == Protocol::Frozen;
        let explore = !self.models.ready(self.cfg.condition) || self.models.dqn_updates == 0;
        if explore && !frozen {
            for a in self.actions.iter_mut() {
                *a = self.rng.random_range(0..obs::NUM_ACTIONS as u8);
            }
            return Ok(None);
        }
        let v = self.models.versions;
        if let Some(c) = &self.cache {
            c.borrow_mut().sync(v[ModelId::WorldModel], v[ModelId::Bridge]);
        }
        let policy = Policy {
            models: self.models.models(),
            provider: &*self.provider,
            dqn: &self.models.dqn,
            device: self.device,
            cache: self.cache.as_ref(),
        };
        let epsilon = if explore { 1.0 } else { self.epsilon };
        let (timing, beliefs) = policy.act(&self.obs.obs, epsilon, &mut self.rng, &mut self.actions)?;
        if frozen {
            let beliefs = Vec::<f32>::try_from(beliefs.to_device(Device::Cpu).flatten(0, -1))?;
            let (t, d) = (self.filled - 1, self.batch.obs.belief_dim as usize);
            for (e, row) in beliefs.chunks_exact(d).enumerate() {
                let i = self.batch.obs_index(e, t);
                self.batch.obs.belief[i * d..(i + 1) * d].copy_from_slice(row);
                self.batch.obs.flags[i] |= obs::flags::BELIEFS;
            }
        }
        Ok(Some(timing))
    }

    /// Copies the current observation of every stream into slot `filled` of the batch.
    fn record_obs(&mut self) {
        let t = self.filled;
        for e in 0..self.obs.num_envs {
            let row = self.batch.obs_index(e, t);
            self.batch.obs.copy_row(row, &self.obs.obs, e);
        }
        self.filled += 1;
    }

    fn track_episodes(&mut self) {
        let o = &self.obs;
        for e in 0..o.num_envs {
            if o.obs.flag(e, obs::flags::IS_FIRST) {
                self.lengths[e] = 0;
                continue;
            }
            self.lengths[e] += 1;
            if o.ended(e) {
                self.episodes += 1;
                self.finished.push(EpisodeSummary {
                    env: e as u16,
                    episode: o.obs.episode[e],
                    episode_return: o.episode_return[e],
                    length: self.lengths[e],
                    end: o.obs.end[e],
                    behaviour: self.models.versions,
                });
            }
        }
    }

    /// Makes the next batch carry sequence number `next` (a restarted actor continues its
    /// ledger's sequence, [`crate::ledger`]).
    pub fn continue_sequence(&mut self, next: u64) {
        self.seq = next;
        self.batch.seq = next;
    }

    /// The sequence number the next batch carries.
    pub fn next_seq(&self) -> u64 {
        self.seq
    }

    /// Seals the full batch and starts the next one with its last observation.
    fn finish_batch(&mut self) -> ExperienceBatch {
        let mut next = empty_batch(&self.cfg, self.id, self.seq + 1);
        let last = self.cfg.actor.send_every;
        for e in 0..self.obs.num_envs {
            next.obs.copy_row(next.obs_index(e, 0), &self.batch.obs, self.batch.obs_index(e, last));
        }
        let mut done = std::mem::replace(&mut self.batch, next);
        done.behaviour = self.models.versions;
        self.seq += 1;
        self.filled = 1;
        done
    }
}

/// An all-zero batch shaped for `cfg`.
fn empty_batch(cfg: &RunConfig, actor: u32, seq: u64) -> ExperienceBatch {
    let shape = BatchShape {
        num_envs: cfg.actor.num_envs as u16,
        steps: cfg.actor.send_every as u16,
        view_size: cfg.task.view_size as u8,
        horizon: cfg.task.horizon as u8,
        belief_dim: cfg.belief_dim() as u16,
    };
    let mut b = ExperienceBatch::zeroed(&cfg.run_id, actor, shape);
    b.seq = seq;
    b
}
