//! One actor's work, free of I/O: B environments in lockstep, one batched inference per step,
//! ε-greedy with the actor's Ape-X ε, and the experience batch being filled. The network loop
//! (`run`) and the learner's serial mode both drive this same type, which is what makes serial mode
//! a faithful debugging twin of the distributed run.

use std::time::Duration;

use gridworld::task::{BatchEnv, BatchObs, EndReason};
use models::belief::{self, BeliefProvider, Models};
use node::RunConfig;
use proto::{EpisodeSummary, ExperienceBatch, SCHEMA_VERSION, WeightVersions, flags};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::Device;

use crate::inference::{ObsSlices, object_ids, policy_features};
use crate::model_set::ModelSet;

/// Bits of an episode id above the stream's episode number: id = env << 40 | episode.
const EPISODE_BITS: u32 = 40;

/// What one step produced.
pub struct StepOutput {
    /// A full experience batch, every `send_every` steps.
    pub batch: Option<ExperienceBatch>,
    /// Time spent in the batched inference, and in the perspective shift within it (None when the
    /// actor acted randomly for lack of weights).
    pub inference: Option<(Duration, Duration)>,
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
    ids: Vec<u8>,
    leader_ids: Vec<u8>,
    actions: Vec<u8>,
}

impl ActorCore {
    /// Actor `id` of `num_actors`: environments seeded `cfg.seed + id`, ε from the Ape-X schedule.
    pub fn new(cfg: &RunConfig, id: u32, num_actors: usize, device: Device) -> anyhow::Result<ActorCore> {
        let b = cfg.actor.num_envs;
        let env = BatchEnv::new(cfg.task, b, cfg.seed + id as u64)?;
        let mut obs = BatchObs::new(&cfg.task, b);
        env.observe(&mut obs);
        let models = ModelSet::new(&cfg.world_model, &cfg.bridge, &cfg.dqn, device)?;
        let provider = belief::provider(&cfg.belief)?;
        let epsilon = cfg.dqn.actor_epsilon(id as usize, num_actors.max(1));
        let rng = ChaCha8Rng::seed_from_u64((cfg.seed + id as u64) ^ 0xac70_0000);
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
            ids: Vec::new(),
            leader_ids: Vec::new(),
            actions: vec![0; b],
        };
        core.record_obs();
        Ok(core)
    }

    /// Takes one batched step: choose actions, step, record. Returns a batch every `send_every` steps.
    pub fn step(&mut self) -> anyhow::Result<StepOutput> {
        let inference = self.choose_actions()?;
        let t = self.filled - 1; // index of the observation the actions were taken at
        let steps = self.cfg.actor.send_every;
        for e in 0..self.actions.len() {
            self.batch.action[e * steps + t] = self.actions[e];
        }
        self.env.step(&self.actions, &mut self.obs)?;
        self.env_steps += self.actions.len() as u64;
        self.record_obs();
        self.track_episodes();
        let batch = if self.filled == steps + 1 { Some(self.finish_batch()) } else { None };
        Ok(StepOutput { batch, inference })
    }

    /// Episodes finished since the last call.
    pub fn take_finished(&mut self) -> Vec<EpisodeSummary> {
        std::mem::take(&mut self.finished)
    }

    /// Versions of the weights the actor acts with now.
    pub fn versions(&self) -> WeightVersions {
        self.models.versions
    }

    fn choose_actions(&mut self) -> anyhow::Result<Option<(Duration, Duration)>> {
        if !self.models.ready(&self.cfg.belief) {
            for a in self.actions.iter_mut() {
                *a = self.rng.random_range(0..4u8);
            }
            return Ok(None);
        }
        let t0 = std::time::Instant::now();
        self.ids.clear();
        object_ids(&self.obs.ego_image, &mut self.ids);
        self.leader_ids.clear();
        object_ids(&self.obs.leader_image, &mut self.leader_ids);
        let x = ObsSlices::of_batch(&self.obs, &self.ids, &self.leader_ids);
        let m = Models { world_model: &self.models.wm, bridge: Some(&self.models.bridge) };
        let (features, shift) =
            policy_features(&m, &*self.provider, &x, self.cfg.actor.age_cap, self.device)?;
        let greedy: Vec<i64> =
            Vec::<i64>::try_from(self.models.dqn.greedy(&features).to_device(Device::Cpu))?;
        let acts = models::dqn::epsilon_greedy(&greedy, self.epsilon, 4, &mut self.rng);
        for (a, g) in self.actions.iter_mut().zip(acts) {
            *a = g as u8;
        }
        Ok(Some((t0.elapsed(), shift)))
    }

    /// Copies the current observation of every stream into slot `filled` of the batch.
    fn record_obs(&mut self) {
        let t = self.filled;
        let tp1 = self.cfg.actor.send_every + 1;
        let (img, h) = (self.obs.image_len(), self.obs.horizon);
        let o = &self.obs;
        let b = &mut self.batch;
        for e in 0..o.num_envs {
            let i = e * tp1 + t;
            b.episode[i] = ((e as u64) << EPISODE_BITS) | o.episode[e];
            b.ego_image[i * img..(i + 1) * img].copy_from_slice(&o.ego_image[e * img..(e + 1) * img]);
            b.leader_image[i * img..(i + 1) * img].copy_from_slice(&o.leader_image[e * img..(e + 1) * img]);
            b.direction[i] = o.direction[e];
            b.reward[i] = o.reward[e];
            b.flags[i] = (o.terminated[e] as u8 * flags::TERMINATED)
                | (o.truncated[e] as u8 * flags::TRUNCATED)
                | (o.is_first[e] as u8 * flags::IS_FIRST)
                | (o.leader_visible[e] as u8 * flags::VISIBLE)
                | (o.leader_known[e] as u8 * flags::KNOWN);
            b.leader_vx[i] = o.leader_vx[e];
            b.leader_vy[i] = o.leader_vy[e];
            b.leader_heading[i] = o.leader_heading[e];
            b.leader_age[i] = o.leader_age[e];
            b.plan[i * h..(i + 1) * h].copy_from_slice(&o.plan[e * h..(e + 1) * h]);
            b.leader_pose[i * 3..i * 3 + 3].copy_from_slice(&o.leader_pose[e * 3..e * 3 + 3]);
        }
        self.filled += 1;
    }

    fn track_episodes(&mut self) {
        let o = &self.obs;
        for e in 0..o.num_envs {
            if o.is_first[e] {
                self.lengths[e] = 0;
                continue;
            }
            self.lengths[e] += 1;
            if o.terminated[e] || o.truncated[e] {
                self.episodes += 1;
                self.finished.push(EpisodeSummary {
                    env: e as u16,
                    episode: ((e as u64) << EPISODE_BITS) | o.episode[e],
                    episode_return: o.episode_return[e],
                    length: self.lengths[e],
                    end: end_code(o.end[e]),
                    behaviour: self.models.versions,
                });
            }
        }
    }

    /// Seals the full batch and starts the next one with its last observation.
    fn finish_batch(&mut self) -> ExperienceBatch {
        let mut next = empty_batch(&self.cfg, self.id, self.seq + 1);
        let tp1 = self.cfg.actor.send_every + 1;
        let last = tp1 - 1;
        copy_obs(&self.batch, last, &mut next, 0, tp1, self.obs.image_len(), self.obs.horizon);
        let mut done = std::mem::replace(&mut self.batch, next);
        done.behaviour = self.models.versions;
        self.seq += 1;
        self.filled = 1;
        done
    }
}

/// The `end` code of an episode summary: the index into `proto::END_REASONS`.
pub fn end_code(end: EndReason) -> u8 {
    match end {
        EndReason::Escorted => 0,
        EndReason::Lost => 1,
        EndReason::Unescorted => 2,
        EndReason::FollowerGoal => 3,
        EndReason::FollowerLava => 4,
        // a finished episode is never Running
        EndReason::MaxSteps | EndReason::Running => 5,
    }
}

/// An all-zero batch shaped for `cfg`.
fn empty_batch(cfg: &RunConfig, actor: u32, seq: u64) -> ExperienceBatch {
    let (e, t) = (cfg.actor.num_envs, cfg.actor.send_every);
    let n = e * (t + 1);
    let img = cfg.task.view_size * cfg.task.view_size * 3;
    ExperienceBatch {
        schema: SCHEMA_VERSION,
        run_id: cfg.run_id.clone(),
        actor_id: actor,
        seq,
        behaviour: WeightVersions::default(),
        num_envs: e as u16,
        steps: t as u16,
        view_size: cfg.task.view_size as u8,
        horizon: cfg.task.horizon as u8,
        episode: vec![0; n],
        ego_image: vec![0; n * img],
        direction: vec![0; n],
        reward: vec![0.0; n],
        flags: vec![0; n],
        leader_vx: vec![0; n],
        leader_vy: vec![0; n],
        leader_heading: vec![0; n],
        leader_age: vec![0; n],
        plan: vec![0; n * cfg.task.horizon],
        leader_image: vec![0; n * img],
        leader_pose: vec![0; n * 3],
        action: vec![0; e * t],
    }
}

/// Copies observation `from_t` of every env of `src` into slot `to_t` of `dst`.
fn copy_obs(
    src: &ExperienceBatch,
    from_t: usize,
    dst: &mut ExperienceBatch,
    to_t: usize,
    tp1: usize,
    img: usize,
    h: usize,
) {
    for e in 0..src.num_envs as usize {
        let (i, j) = (e * tp1 + from_t, e * tp1 + to_t);
        dst.episode[j] = src.episode[i];
        dst.ego_image[j * img..(j + 1) * img].copy_from_slice(&src.ego_image[i * img..(i + 1) * img]);
        dst.leader_image[j * img..(j + 1) * img].copy_from_slice(&src.leader_image[i * img..(i + 1) * img]);
        dst.direction[j] = src.direction[i];
        dst.reward[j] = src.reward[i];
        dst.flags[j] = src.flags[i];
        dst.leader_vx[j] = src.leader_vx[i];
        dst.leader_vy[j] = src.leader_vy[i];
        dst.leader_heading[j] = src.leader_heading[i];
        dst.leader_age[j] = src.leader_age[i];
        dst.plan[j * h..(j + 1) * h].copy_from_slice(&src.plan[i * h..(i + 1) * h]);
        dst.leader_pose[j * 3..j * 3 + 3].copy_from_slice(&src.leader_pose[i * 3..i * 3 + 3]);
    }
}
