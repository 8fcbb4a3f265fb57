//! Offline rollouts of the person-following task for pre-training (issue 3 §3): half expert moves
//! (the scripted follower, which tracks the leader as the predecessor's expert did), half uniformly
//! random, as the predecessor paper collected them.

use gridworld::task::{
    NUM_ACTIONS, PersonFollowing, PersonFollowingConfig, scripted_follower, write_observation,
};
use obs::{Observations, Tuples};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::Device;

use crate::tensors::{ObsTensors, world_model_batch};
use crate::world_model::WorldModelBatch;

/// Experience tuples (o_t, a_t, r, o_{t+1}) of one seeded stream, in the observation record: the
/// world model reads the follower's views and actions, the bridge the s side (ego view, plan,
/// relative pose, and the privileged leader view as its target).
#[derive(Clone, Debug, Default)]
pub struct Rollouts {
    pub data: Tuples,
}

impl Rollouts {
    /// Number of tuples.
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Collects `tuples` tuples from one seeded stream; each step's follower move is the expert's
    /// with probability `expert_frac`, else random.
    pub fn collect(task: PersonFollowingConfig, tuples: usize, seed: u64, expert_frac: f64) -> Rollouts {
        Rollouts::collect_observed(task, tuples, seed, expert_frac, |_| {})
    }

    /// [`Rollouts::collect`], calling `on_tuple(i)` after each tuple `i` (for progress lines).
    pub fn collect_observed(
        task: PersonFollowingConfig,
        tuples: usize,
        seed: u64,
        expert_frac: f64,
        mut on_tuple: impl FnMut(usize),
    ) -> Rollouts {
        let mut env = PersonFollowing::new(task, seed, 0).expect("valid task config");
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
        let mut data = Tuples::zeroed(tuples, task.view_size, task.horizon);
        let mut first = true;
        for i in 0..tuples {
            let a = if rng.random_bool(expert_frac) {
                scripted_follower(&mut env)
            } else {
                rng.random_range(0..NUM_ACTIONS as u8)
            };
            write_observation(&mut data.s, i, &env, 0, first);
            let s = env.step(a).expect("valid action");
            write_observation(&mut data.next, i, &env, 0, false);
            data.action[i] = a;
            data.reward[i] = s.reward as f32;
            data.terminated[i] = s.end.is_terminal();
            first = s.terminated || s.truncated;
            if first {
                env.reset();
            }
            on_tuple(i);
        }
        Rollouts { data }
    }

    /// The s side of tuples `idx` as model input.
    pub fn tensors(&self, idx: &[usize], device: Device) -> ObsTensors {
        ObsTensors::new(&self.data.s.gather(idx), device)
    }

    /// The world-model batch of tuples `idx`.
    pub fn batch(&self, idx: &[usize], device: Device) -> WorldModelBatch {
        world_model_batch(&self.data.gather(idx), device)
    }

    /// Accuracy on tuples `idx` of predicting every cell of o_t as that cell's most frequent
    /// class over the whole set: what a world model that ignores its latent achieves.
    pub fn constant_accuracy(&self, idx: &[usize]) -> f64 {
        let s: &Observations = &self.data.s;
        let cells = s.cells();
        let ids: Vec<u8> = Observations::object_ids(&s.ego_image).collect();
        let mut counts = vec![[0usize; 11]; cells];
        for (i, &id) in ids.iter().enumerate() {
            counts[i % cells][id as usize] += 1;
        }
        let mode: Vec<u8> = counts.iter().map(|c| (0..11).max_by_key(|&k| c[k]).unwrap() as u8).collect();
        let hits: usize =
            idx.iter().map(|&i| (0..cells).filter(|&c| ids[i * cells + c] == mode[c]).count()).sum();
        hits as f64 / (idx.len() * cells) as f64
    }
}
