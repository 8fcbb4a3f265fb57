//! Offline rollouts of the person-following task for pre-training (issue 3 §3): half expert moves
//! (the scripted follower, which tracks the leader as the predecessor's expert did), half uniformly
//! random, as the predecessor paper collected them.

use gridworld::task::{NUM_ACTIONS, PersonFollowing, PersonFollowingConfig, scripted_follower};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};

use crate::world_model::ObsBatch;

/// Transitions (o_t, a_t, o_{t+1}) with what the bridge needs at time t: the privileged leader
/// view, the local plan, and whether the leader was visible.
#[derive(Clone, Debug, Default)]
pub struct Rollouts {
    pub view_size: usize,
    pub horizon: usize,
    /// [M, vs, vs] object ids of the follower's view at t.
    pub obs: Vec<u8>,
    /// [M] follower action at t.
    pub action: Vec<i64>,
    /// [M, vs, vs] object ids at t + 1.
    pub next_obs: Vec<u8>,
    /// [M, vs, vs] object ids of the leader's view at t (the bridge's target).
    pub leader_obs: Vec<u8>,
    /// [M, H] the local plan at t.
    pub plan: Vec<i64>,
    /// [M] the leader's estimated relative pose at t (SPEC §2): view column, row, heading, age,
    /// and whether it was visible.
    pub rel_vx: Vec<i16>,
    pub rel_vy: Vec<i16>,
    pub rel_heading: Vec<u8>,
    pub age: Vec<u16>,
    pub visible: Vec<bool>,
}

fn ids(image: &[u8]) -> impl Iterator<Item = u8> + '_ {
    image.chunks_exact(3).map(|c| c[0])
}

impl Rollouts {
    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.action.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.action.is_empty()
    }

    /// Collects `transitions` transitions from one seeded stream; each episode's follower is the
    /// expert with probability `expert_frac`, else random (per step).
    pub fn collect(task: PersonFollowingConfig, transitions: usize, seed: u64, expert_frac: f64) -> Rollouts {
        let mut env = PersonFollowing::new(task, seed, 0).expect("valid task config");
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
        let vs = task.view_size;
        let mut r = Rollouts { view_size: vs, horizon: task.horizon, ..Default::default() };
        while r.len() < transitions {
            let a = if rng.random_bool(expert_frac) {
                scripted_follower(&mut env)
            } else {
                rng.random_range(0..NUM_ACTIONS as u8)
            };
            let obs: Vec<u8> = ids(env.ego_image()).collect();
            let leader: Vec<u8> = ids(env.leader_image()).collect();
            let plan = env.plan().to_vec();
            let est = env.leader_estimate();
            let s = env.step(a).expect("valid action");
            r.obs.extend_from_slice(&obs);
            r.leader_obs.extend_from_slice(&leader);
            r.next_obs.extend(ids(env.ego_image()));
            r.action.push(a as i64);
            r.plan.extend(plan.iter().map(|&p| p as i64));
            r.rel_vx.push(est.vx);
            r.rel_vy.push(est.vy);
            r.rel_heading.push(est.heading);
            r.age.push(est.age);
            r.visible.push(est.visible);
            if s.terminated || s.truncated {
                env.reset();
            }
        }
        r
    }

    fn gather_ids(&self, src: &[u8], idx: &[usize], device: Device) -> Tensor {
        let cells = self.view_size * self.view_size;
        let mut out = Vec::with_capacity(idx.len() * cells);
        for &i in idx {
            out.extend_from_slice(&src[i * cells..(i + 1) * cells]);
        }
        let vs = self.view_size as i64;
        Tensor::from_slice(&out).view([idx.len() as i64, vs, vs]).to_kind(Kind::Int64).to_device(device)
    }

    /// The world-model batch of transitions `idx`.
    pub fn batch(&self, idx: &[usize], device: Device) -> ObsBatch {
        let action: Vec<i64> = idx.iter().map(|&i| self.action[i]).collect();
        ObsBatch {
            obs: self.gather_ids(&self.obs, idx, device),
            action: Tensor::from_slice(&action).to_device(device),
            next_obs: self.gather_ids(&self.next_obs, idx, device),
        }
    }

    /// Leader views [B, vs, vs] of transitions `idx`.
    pub fn leader_batch(&self, idx: &[usize], device: Device) -> Tensor {
        self.gather_ids(&self.leader_obs, idx, device)
    }

    /// Accuracy on transitions `idx` of predicting every cell of o_t as that cell's most frequent
    /// class over the whole set: what a world model that ignores its latent achieves.
    pub fn constant_accuracy(&self, idx: &[usize]) -> f64 {
        let cells = self.view_size * self.view_size;
        let mut counts = vec![[0usize; 11]; cells];
        for (i, &id) in self.obs.iter().enumerate() {
            counts[i % cells][id as usize] += 1;
        }
        let mode: Vec<u8> = counts.iter().map(|c| (0..11).max_by_key(|&k| c[k]).unwrap() as u8).collect();
        let hits: usize =
            idx.iter().map(|&i| (0..cells).filter(|&c| self.obs[i * cells + c] == mode[c]).count()).sum();
        hits as f64 / (idx.len() * cells) as f64
    }

    /// Relative-pose features [B, POSE_DIM] of transitions `idx`.
    pub fn pose_batch(&self, idx: &[usize], device: Device) -> Tensor {
        let pick = |v: &[i16]| idx.iter().map(|&i| v[i]).collect::<Vec<_>>();
        let heading: Vec<u8> = idx.iter().map(|&i| self.rel_heading[i]).collect();
        let visible: Vec<bool> = idx.iter().map(|&i| self.visible[i]).collect();
        let age: Vec<u16> = idx.iter().map(|&i| self.age[i]).collect();
        crate::bridge::pose_features(
            &pick(&self.rel_vx),
            &pick(&self.rel_vy),
            &heading,
            &visible,
            &age,
            self.view_size,
        )
        .to_device(device)
    }

    /// Plans [B, H] of transitions `idx`.
    pub fn plan_batch(&self, idx: &[usize], device: Device) -> Tensor {
        let h = self.horizon;
        let mut out = Vec::with_capacity(idx.len() * h);
        for &i in idx {
            out.extend_from_slice(&self.plan[i * h..(i + 1) * h]);
        }
        Tensor::from_slice(&out).view([idx.len() as i64, h as i64]).to_device(device)
    }
}
