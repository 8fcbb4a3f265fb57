//! B person-following streams stepped in lockstep, writing into caller-provided buffers.
//!
//! Auto-reset is "next step": a stream that ended on step t reports its terminal reward and flags
//! at t; at t + 1 its action is ignored and it reports the first observation of its next episode
//! with `is_first` set and reward 0. Every (o_t, a_t, r_t, o_{t+1}) pair the caller forms from
//! consecutive outputs is therefore a real experience tuple unless `is_first` is set at t + 1.
//! Stream i is seeded with (seed, i), so the same seed gives the same episodes on every machine.

use obs::{End, Observations, episode_id, flags};

use super::config::PersonFollowingConfig;
use super::person_following::{PersonFollowing, TaskError};
use super::split::Split;

/// Per-stream outputs of one batched step: the observation record the agent (and the experience)
/// sees, plus what only the simulation knows, row i = stream i.
#[derive(Clone, Debug)]
pub struct BatchObs {
    pub num_envs: usize,
    /// What each stream shows, one row per stream. Episode ids are [`episode_id`]`(stream,
    /// episode number)`, the number 1-based; reward and flags are this step's.
    pub obs: Observations,
    /// `[B, 3]` follower pose (x, y, dir).
    pub follower_pose: Vec<i32>,
    /// `[B]` plan distance to the leader.
    pub distance: Vec<u16>,
    /// `[B]` return of the episode so far (at its end: the episode's return).
    pub episode_return: Vec<f32>,
}

impl BatchObs {
    /// Buffers for `num_envs` streams of `cfg`.
    pub fn new(cfg: &PersonFollowingConfig, num_envs: usize) -> BatchObs {
        BatchObs {
            num_envs,
            obs: Observations::zeroed(num_envs, cfg.view_size, cfg.horizon),
            follower_pose: vec![0; num_envs * 3],
            distance: vec![0; num_envs],
            episode_return: vec![0.0; num_envs],
        }
    }

    /// Whether stream `i`'s episode ended on this step (terminated or truncated).
    pub fn ended(&self, i: usize) -> bool {
        self.obs.flag(i, flags::TERMINATED | flags::TRUNCATED)
    }

    fn write(&mut self, i: usize, env: &PersonFollowing, is_first: bool) {
        write_observation(&mut self.obs, i, env, i, is_first);
        let f = env.follower();
        self.follower_pose[i * 3..i * 3 + 3].copy_from_slice(&[f.x, f.y, f.dir as i32]);
        let s = env.last_step();
        self.distance[i] = s.distance;
        self.episode_return[i] = env.episode_return() as f32;
    }
}

/// Writes what `env` (stream `stream` of its batch) shows now into row `row` of `out`; `is_first`
/// marks the first observation of an episode. The one place a task state becomes a record row.
pub fn write_observation(
    out: &mut Observations,
    row: usize,
    env: &PersonFollowing,
    stream: usize,
    is_first: bool,
) {
    let (img, h) = (out.image_len(), out.horizon as usize);
    let l = env.leader();
    let e = env.leader_estimate();
    let s = env.last_step();
    out.episode[row] = episode_id(stream, env.episode());
    out.ego_image[row * img..(row + 1) * img].copy_from_slice(env.ego_image());
    out.direction[row] = env.follower().dir;
    out.reward[row] = s.reward as f32;
    out.flags[row] = (s.terminated as u8 * flags::TERMINATED)
        | (s.truncated as u8 * flags::TRUNCATED)
        | (is_first as u8 * flags::IS_FIRST)
        | (e.visible as u8 * flags::VISIBLE)
        | (e.known as u8 * flags::KNOWN);
    out.end[row] = if is_first { End::Running } else { s.end }.code();
    out.leader.vx[row] = e.vx;
    out.leader.vy[row] = e.vy;
    out.leader.heading[row] = e.heading;
    out.leader.age[row] = e.age;
    out.plan[row * h..(row + 1) * h].copy_from_slice(env.plan());
    out.leader_image[row * img..(row + 1) * img].copy_from_slice(env.leader_image());
    out.leader_pose[row * 3..row * 3 + 3].copy_from_slice(&[l.x, l.y, l.dir as i32]);
}

/// B person-following streams in lockstep.
#[derive(Clone, Debug)]
pub struct BatchEnv {
    envs: Vec<PersonFollowing>,
    done: Vec<bool>,
}

impl BatchEnv {
    /// `num_envs` training streams ([`Split::Train`]) seeded `(seed, 0..num_envs)`.
    pub fn new(cfg: PersonFollowingConfig, num_envs: usize, seed: u64) -> Result<BatchEnv, TaskError> {
        BatchEnv::with_split(cfg, num_envs, seed, Split::Train)
    }

    /// `num_envs` streams of `split` seeded `(seed, 0..num_envs)`; [`Split::Eval`] streams are the
    /// evaluation episodes (their first episodes: [`super::ceiling::evaluation_episodes`]).
    pub fn with_split(
        cfg: PersonFollowingConfig,
        num_envs: usize,
        seed: u64,
        split: Split,
    ) -> Result<BatchEnv, TaskError> {
        let envs = (0..num_envs)
            .map(|i| PersonFollowing::with_split(cfg, seed, i as u64, split))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(BatchEnv { envs, done: vec![false; num_envs] })
    }

    /// The streams themselves, each at the start of its first episode after construction.
    pub fn into_envs(self) -> Vec<PersonFollowing> {
        self.envs
    }

    /// Number of streams.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Whether there are no streams.
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// The streams, for inspection and rendering.
    pub fn envs(&self) -> &[PersonFollowing] {
        &self.envs
    }

    /// Writes every stream's current observation (after construction: the first one).
    pub fn observe(&self, out: &mut BatchObs) {
        assert_eq!(out.num_envs, self.envs.len(), "BatchObs sized for another batch");
        for (i, env) in self.envs.iter().enumerate() {
            out.write(i, env, env.step_count() == 0);
        }
    }

    /// Steps every stream with its action (0–3) and writes the results. Checks every action
    /// before stepping any stream, so a bad action changes nothing.
    pub fn step(&mut self, actions: &[u8], out: &mut BatchObs) -> Result<(), TaskError> {
        assert_eq!(actions.len(), self.envs.len(), "one action per stream");
        assert_eq!(out.num_envs, self.envs.len(), "BatchObs sized for another batch");
        if let Some(&a) = actions.iter().find(|&&a| a as usize >= super::NUM_ACTIONS) {
            return Err(TaskError::BadAction(a));
        }
        for (i, env) in self.envs.iter_mut().enumerate() {
            if self.done[i] {
                env.reset();
                self.done[i] = false;
                out.write(i, env, true);
            } else {
                let s = env.step(actions[i])?;
                self.done[i] = s.terminated || s.truncated;
                out.write(i, env, false);
            }
        }
        Ok(())
    }
}
