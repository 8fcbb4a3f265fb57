//! The policy (SPEC §5): what turns a batch of observations into actions. The actor's decision,
//! the learner's DQN targets and its greedy evaluation all go through here, so the three cannot
//! drift apart:
//!
//! 1. [`features`]: b_0 = q(s | ego view) from the world model, b̂ from the run's belief provider,
//!    and the DQN input of [`belief_features`];
//! 2. [`Policy::act`]: greedy actions of the Q-network, then [`epsilon_greedy`] with the actor's
//!    Ape-X ε ([`apex_epsilon`]).

use std::time::{Duration, Instant};

use obs::{Observations, flags};
use rand::Rng;
use tch::{Device, Kind, Tensor};

use crate::belief::{BeliefProvider, Models, ProviderError};
use crate::dqn::Dqn;
use crate::tensors::ObsTensors;

/// Number of relative-heading classes in the features (MiniGrid's four directions).
pub const HEADINGS: usize = 4;

/// Observation age that means "never seen" (the actor stores ages as `u16`).
pub const AGE_NEVER: f64 = u16::MAX as f64;

/// The DQN input of every row of `obs`, [B, 2NK + 6] on `device`, and the time the perspective
/// shift (the provider's estimate) took.
pub fn features(
    models: &Models,
    provider: &dyn BeliefProvider,
    obs: &Observations,
    age_cap: f64,
    device: Device,
) -> Result<(Tensor, Duration), ProviderError> {
    tch::no_grad(|| {
        let x = ObsTensors::new(obs, device);
        let b0 = models.world_model.belief(&x.ego); // [B, N, K]
        let t0 = Instant::now();
        let bhat = provider.estimate(models, &x)?; // [B, N, K]
        let shift = t0.elapsed();
        let heading = Tensor::from_slice(&obs.leader.heading).to_kind(Kind::Int64); // [B]
        let visible: Vec<u8> = (0..obs.len()).map(|i| obs.flag(i, flags::VISIBLE) as u8).collect();
        let visible = Tensor::from_slice(&visible); // [B]
        let age: Vec<i32> = obs.leader.age.iter().map(|&a| a as i32).collect();
        let age = Tensor::from_slice(&age); // [B]
        Ok((belief_features(&b0, &bhat, &heading, &visible, &age, age_cap), shift))
    })
}

/// Greedy actions of `dqn` for features [B, D], as action codes.
pub fn greedy(dqn: &Dqn, features: &Tensor) -> Vec<u8> {
    let best = dqn.greedy(features).to_device(Device::Cpu).to_kind(Kind::Uint8);
    Vec::<u8>::try_from(best).expect("greedy actions are a [B] tensor")
}

/// What one decision took.
#[derive(Clone, Copy, Debug, Default)]
pub struct Timing {
    /// The whole batched inference: features, perspective shift, Q-network.
    pub inference: Duration,
    /// The perspective shift within it.
    pub shift: Duration,
}

/// The policy of one run: the models, the belief provider of its condition and the DQN.
pub struct Policy<'a> {
    pub models: Models<'a>,
    pub provider: &'a dyn BeliefProvider,
    pub dqn: &'a Dqn,
    /// Cap of the observation age in the features (`actor.age_cap`).
    pub age_cap: f64,
    pub device: Device,
}

impl Policy<'_> {
    /// The DQN input of `obs` (see [`features`]).
    pub fn features(&self, obs: &Observations) -> Result<(Tensor, Duration), ProviderError> {
        features(&self.models, self.provider, obs, self.age_cap, self.device)
    }

    /// The greedy action of every row of `obs` (how evaluation acts).
    pub fn greedy(&self, obs: &Observations) -> Result<Vec<u8>, ProviderError> {
        Ok(greedy(self.dqn, &self.features(obs)?.0))
    }

    /// One action per row of `obs` into `actions`: greedy, then [`epsilon_greedy`] with `epsilon`
    /// (how an actor acts).
    pub fn act<R: Rng + ?Sized>(
        &self,
        obs: &Observations,
        epsilon: f64,
        rng: &mut R,
        actions: &mut [u8],
    ) -> Result<Timing, ProviderError> {
        let t0 = Instant::now();
        let (f, shift) = self.features(obs)?;
        let best: Vec<i64> = greedy(self.dqn, &f).into_iter().map(i64::from).collect();
        let chosen = epsilon_greedy(&best, epsilon, self.dqn.config().n_actions, rng);
        for (a, c) in actions.iter_mut().zip(chosen) {
            *a = c as u8;
        }
        Ok(Timing { inference: t0.elapsed(), shift })
    }
}

/// Size of the [`belief_features`] vector for an (N, K) belief: 2·N·K + 4 + 1 + 1.
pub fn feature_dim(n: usize, k: usize) -> usize {
    2 * n * k + HEADINGS + 2
}

/// The DQN input of SPEC §5, [B, 2NK + 6] f32 on `b0`'s device, laid out as
///
/// | columns            | content                                                              |
/// |--------------------|----------------------------------------------------------------------|
/// | `0 .. NK`          | b_0 flattened factor-major (factor j, class c at `j·K + c`)          |
/// | `NK .. 2NK`        | b̂_i flattened the same way                                           |
/// | `2NK .. 2NK+4`     | one-hot of the leader's relative heading (0..4)                      |
/// | `2NK+4`            | 1 if the leader is visible now, else 0                               |
/// | `2NK+5`            | observation age min(age, cap)/cap; `age ≥ u16::MAX` (never seen) → 1 |
///
/// Inputs: `b0`, `bhat` [B, N, K]; `rel_heading` [B] integer; `visible` [B] bool or number; `age` [B]
/// steps since the leader was last seen (any numeric kind); `age_cap` > 0.
pub fn belief_features(
    b0: &Tensor,
    bhat: &Tensor,
    rel_heading: &Tensor,
    visible: &Tensor,
    age: &Tensor,
    age_cap: f64,
) -> Tensor {
    assert!(age_cap > 0.0, "age_cap must be positive, got {age_cap}");
    let device = b0.device();
    let b = b0.size()[0];
    let b0 = b0.to_kind(Kind::Float).reshape([b, -1]); // [B, NK]
    let bhat = bhat.to_device(device).to_kind(Kind::Float).reshape([b, -1]); // [B, NK]
    let heading =
        rel_heading.to_device(device).to_kind(Kind::Int64).one_hot(HEADINGS as i64).to_kind(Kind::Float); // [B, 4]
    let visible = visible.to_device(device).to_kind(Kind::Float).reshape([b, 1]); // [B, 1]
    let age = age.to_device(device).to_kind(Kind::Double).reshape([b, 1]); // [B, 1]
    let age_norm = age.clamp_max(age_cap) / age_cap; // [B, 1]
    let age_norm = age_norm.where_self(&age.lt(AGE_NEVER), &age_norm.ones_like()).to_kind(Kind::Float); // [B, 1]
    Tensor::cat(&[b0, bhat, heading, visible, age_norm], 1) // [B, 2NK + 6]
}

/// Ape-X exploration rate of actor `i` of `num_actors`: ε^{1 + α·i/(N−1)}, and ε itself when N = 1
/// (SPEC §5; defaults ε = 0.4, α = 7 in [`DqnConfig`]).
pub fn apex_epsilon(i: usize, num_actors: usize, eps: f64, alpha: f64) -> f64 {
    if num_actors <= 1 {
        return eps;
    }
    eps.powf(1.0 + alpha * i as f64 / (num_actors - 1) as f64)
}

/// ε-greedy: each greedy action is replaced, with probability ε, by one drawn uniformly from 0..A
/// (which may be the greedy one again).
pub fn epsilon_greedy<R: Rng + ?Sized>(
    greedy: &[i64],
    epsilon: f64,
    n_actions: usize,
    rng: &mut R,
) -> Vec<i64> {
    greedy
        .iter()
        .map(|&a| if rng.random::<f64>() < epsilon { rng.random_range(0..n_actions as i64) } else { a })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dqn::DqnConfig;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn apex_epsilons() {
        let _rng = crate::pyref::torch_rng();
        assert_eq!(apex_epsilon(0, 8, 0.4, 7.0), 0.4);
        assert!((apex_epsilon(7, 8, 0.4, 7.0) - 0.4f64.powi(8)).abs() < 1e-15);
        assert!((apex_epsilon(1, 3, 0.4, 7.0) - 0.4f64.powf(4.5)).abs() < 1e-15);
        assert_eq!(apex_epsilon(0, 1, 0.4, 7.0), 0.4);
        assert_eq!(DqnConfig::default().actor_epsilon(3, 4), 0.4f64.powi(8));
        let eps: Vec<f64> = (0..16).map(|i| apex_epsilon(i, 16, 0.4, 7.0)).collect();
        assert!(eps.windows(2).all(|w| w[1] < w[0]), "decreasing in i: {eps:?}");

        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let greedy = vec![2i64; 10_000];
        assert_eq!(epsilon_greedy(&greedy, 0.0, 4, &mut rng), greedy);
        let acts = epsilon_greedy(&greedy, 1.0, 4, &mut rng);
        let counts: Vec<usize> = (0..4).map(|a| acts.iter().filter(|&&x| x == a).count()).collect();
        assert!(counts.iter().all(|&c| (2200..2800).contains(&c)), "uniform under ε = 1: {counts:?}");
        let changed = epsilon_greedy(&greedy, 0.4, 4, &mut rng).iter().filter(|&&a| a != 2).count();
        assert!((2700..3300).contains(&changed), "0.4 · 3/4 of actions change: {changed}");
    }

    #[test]
    fn feature_layout() {
        let _rng = crate::pyref::torch_rng();
        let (n, k) = (3usize, 2usize);
        assert_eq!(feature_dim(n, k), 2 * 6 + 6);
        assert_eq!(feature_dim(8, 8), DqnConfig::default().input_dim);
        let b0 = Tensor::arange(2 * 6, (Kind::Float, Device::Cpu)).reshape([2, 3, 2]);
        let bhat = -Tensor::arange(2 * 6, (Kind::Float, Device::Cpu)).reshape([2, 3, 2]);
        let heading = Tensor::from_slice(&[3i64, 0]);
        let visible = Tensor::from_slice(&[true, false]);
        let age = Tensor::from_slice(&[5.0f32, u16::MAX as f32]);
        let f = belief_features(&b0, &bhat, &heading, &visible, &age, 20.0);
        assert_eq!(f.size(), vec![2, feature_dim(n, k) as i64]);
        assert_eq!(f.kind(), Kind::Float);
        let rows: Vec<Vec<f32>> = (0..2).map(|i| Vec::<f32>::try_from(f.get(i)).unwrap()).collect();
        #[rustfmt::skip]
        assert_eq!(rows[0], vec![
            0., 1., 2., 3., 4., 5., // b0: factor 0 classes 0,1, factor 1, factor 2
            -0., -1., -2., -3., -4., -5., // b̂
            0., 0., 0., 1., // heading 3
            1., // visible
            0.25, // age 5 / cap 20
        ]);
        assert_eq!(rows[1][..6], [6., 7., 8., 9., 10., 11.]);
        assert_eq!(rows[1][12..], [1., 0., 0., 0., 0., 1.]);
        // Ages past the cap saturate at 1.
        let f = belief_features(&b0, &bhat, &heading, &visible, &Tensor::from_slice(&[40i64, 20]), 20.0);
        assert_eq!(Vec::<f32>::try_from(f.select(1, 17)).unwrap(), vec![1.0, 1.0]);
    }

    #[test]
    fn act_is_greedy_at_epsilon_zero_and_matches_the_features() {
        let _rng = crate::pyref::torch_rng();
        tch::manual_seed(5);
        let wm = crate::world_model::WorldModelTrainer::new(
            &crate::world_model::WorldModelConfig {
                hidden: 32,
                attn_dim: 8,
                trans_hidden: 16,
                ..Default::default()
            },
            Device::Cpu,
        )
        .unwrap();
        let dqn = Dqn::new(DqnConfig::default(), Device::Cpu).unwrap();
        let r =
            crate::rollouts::Rollouts::collect(gridworld::task::PersonFollowingConfig::default(), 40, 3, 0.5);
        let obs = r.data.s.gather(&(0..40).collect::<Vec<_>>());
        let provider = crate::belief::Condition::Reference.provider();
        let p = Policy {
            models: Models { world_model: &wm.model, bridge: None },
            provider: &*provider,
            dqn: &dqn,
            age_cap: 16.0,
            device: Device::Cpu,
        };
        let (f, _) = p.features(&obs).unwrap();
        assert_eq!(f.size(), vec![40, feature_dim(8, 8) as i64]);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut a = vec![9u8; 40];
        p.act(&obs, 0.0, &mut rng, &mut a).unwrap();
        assert_eq!(a, greedy(&dqn, &f));
        assert_eq!(p.greedy(&obs).unwrap(), a);
        let mut b = vec![9u8; 40];
        p.act(&obs, 1.0, &mut rng, &mut b).unwrap();
        assert!(b.iter().all(|&x| x < 4) && b != a, "ε = 1 acts uniformly");
    }
}
