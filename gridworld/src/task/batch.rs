//! B person-following streams stepped in lockstep, writing into caller-provided buffers.
//!
//! Auto-reset is "next step": a stream that ended on step t reports its terminal reward and flags
//! at t; at t + 1 its action is ignored and it reports the first observation of its next episode
//! with `is_first` set and reward 0. Every (o_t, a_t, r_t, o_{t+1}) pair the caller forms from
//! consecutive outputs is therefore a real experience tuple unless `is_first` is set at t + 1.
//! Stream i is seeded with (seed, i), so the same seed gives the same episodes on every machine.

use super::config::PersonFollowingConfig;
use super::person_following::{EndReason, PersonFollowing, TaskError};

/// Per-stream outputs of one batched step, laid out `[stream][…]` in flat buffers.
#[derive(Clone, Debug)]
pub struct BatchObs {
    pub num_envs: usize,
    pub view_size: usize,
    pub horizon: usize,
    /// `[B, vs, vs, 3]` follower views, leader removed.
    pub ego_image: Vec<u8>,
    /// `[B]` follower global direction.
    pub direction: Vec<u8>,
    /// `[B]` leader seen at least once this episode.
    pub leader_known: Vec<bool>,
    /// `[B]` leader visible now.
    pub leader_visible: Vec<bool>,
    /// `[B]` leader's relative view column / row (odometry-carried when not visible).
    pub leader_vx: Vec<i16>,
    pub leader_vy: Vec<i16>,
    /// `[B]` leader heading relative to the follower's.
    pub leader_heading: Vec<u8>,
    /// `[B]` steps since the leader was last seen (`u16::MAX`: never).
    pub leader_age: Vec<u16>,
    /// `[B, H]` local planner actions, padded with stay.
    pub plan: Vec<u8>,
    /// `[B, vs, vs, 3]` privileged leader views, follower removed.
    pub leader_image: Vec<u8>,
    /// `[B, 3]` privileged leader pose (x, y, dir).
    pub leader_pose: Vec<i32>,
    /// `[B, 3]` follower pose (x, y, dir).
    pub follower_pose: Vec<i32>,
    /// `[B]` reward of this step.
    pub reward: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    /// `[B]` this is the first observation of an episode.
    pub is_first: Vec<bool>,
    /// `[B]` why the episode ended (`Running` while it goes on).
    pub end: Vec<EndReason>,
    /// `[B]` plan distance to the leader.
    pub distance: Vec<u16>,
    /// `[B]` episode number of the stream (1-based).
    pub episode: Vec<u64>,
    /// `[B]` return of the episode so far (at its end: the episode's return).
    pub episode_return: Vec<f32>,
}

impl BatchObs {
    /// Buffers for `num_envs` streams of `cfg`.
    pub fn new(cfg: &PersonFollowingConfig, num_envs: usize) -> BatchObs {
        let img = cfg.view_size * cfg.view_size * 3;
        BatchObs {
            num_envs,
            view_size: cfg.view_size,
            horizon: cfg.horizon,
            ego_image: vec![0; num_envs * img],
            direction: vec![0; num_envs],
            leader_known: vec![false; num_envs],
            leader_visible: vec![false; num_envs],
            leader_vx: vec![0; num_envs],
            leader_vy: vec![0; num_envs],
            leader_heading: vec![0; num_envs],
            leader_age: vec![0; num_envs],
            plan: vec![0; num_envs * cfg.horizon],
            leader_image: vec![0; num_envs * img],
            leader_pose: vec![0; num_envs * 3],
            follower_pose: vec![0; num_envs * 3],
            reward: vec![0.0; num_envs],
            terminated: vec![false; num_envs],
            truncated: vec![false; num_envs],
            is_first: vec![false; num_envs],
            end: vec![EndReason::Running; num_envs],
            distance: vec![0; num_envs],
            episode: vec![0; num_envs],
            episode_return: vec![0.0; num_envs],
        }
    }

    /// Bytes in one view image.
    pub fn image_len(&self) -> usize {
        self.view_size * self.view_size * 3
    }

    fn write(&mut self, i: usize, env: &PersonFollowing, is_first: bool) {
        let img = self.image_len();
        self.ego_image[i * img..(i + 1) * img].copy_from_slice(env.ego_image());
        self.leader_image[i * img..(i + 1) * img].copy_from_slice(env.leader_image());
        let f = env.follower();
        let l = env.leader();
        self.direction[i] = f.dir;
        self.follower_pose[i * 3..i * 3 + 3].copy_from_slice(&[f.x, f.y, f.dir as i32]);
        self.leader_pose[i * 3..i * 3 + 3].copy_from_slice(&[l.x, l.y, l.dir as i32]);
        let e = env.leader_estimate();
        self.leader_known[i] = e.known;
        self.leader_visible[i] = e.visible;
        self.leader_vx[i] = e.vx;
        self.leader_vy[i] = e.vy;
        self.leader_heading[i] = e.heading;
        self.leader_age[i] = e.age;
        let h = self.horizon;
        self.plan[i * h..(i + 1) * h].copy_from_slice(env.plan());
        let s = env.last_step();
        self.reward[i] = s.reward as f32;
        self.terminated[i] = s.terminated;
        self.truncated[i] = s.truncated;
        self.end[i] = s.end;
        self.distance[i] = s.distance;
        self.is_first[i] = is_first;
        self.episode[i] = env.episode();
        self.episode_return[i] = env.episode_return() as f32;
    }
}

/// B person-following streams in lockstep.
#[derive(Clone, Debug)]
pub struct BatchEnv {
    envs: Vec<PersonFollowing>,
    done: Vec<bool>,
}

impl BatchEnv {
    /// `num_envs` streams seeded `(seed, 0..num_envs)`.
    pub fn new(cfg: PersonFollowingConfig, num_envs: usize, seed: u64) -> Result<BatchEnv, TaskError> {
        let envs = (0..num_envs)
            .map(|i| PersonFollowing::new(cfg, seed, i as u64))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(BatchEnv { envs, done: vec![false; num_envs] })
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
