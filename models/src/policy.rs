//! The policy (SPEC §5): what turns a batch of observations into actions. The actor's decision,
//! the learner's DQN targets and its greedy evaluation all go through here, so the three cannot
//! drift apart:
//!
//! 1. [`beliefs`]: b_0 = q(s | ego view) from the world model and b̂ from the run's belief
//!    provider, one `[B, 2NK]` row each: what actors ship with frozen models (SPEC §7) and the
//!    learner reads back from the replay ([`stored_dqn_input`]);
//! 2. [`dqn_input`]: the paper's input π_DQN(b_0, b̂) = [b_0 | b̂] and nothing else, for every
//!    condition (SPEC §5, amended 2026-12-19): the conditions differ only in b̂, the one channel
//!    through which the leader reaches the policy. The observable pose features are an ablation
//!    (`dqn.pose_features`, default off), appended after the beliefs; [`dqn_input_dim`] is the
//!    one rule for the width either way;
//! 3. [`Policy::act`]: greedy actions of the Q-network, then [`epsilon_greedy`] with the actor's
//!    Ape-X ε ([`apex_epsilon`]).

use std::cell::RefCell;
use std::time::{Duration, Instant};

use obs::{Observations, flags};
use rand::Rng;
use tch::{Device, Kind, Tensor};

use crate::belief::{BeliefProvider, Models, ProviderError};
use crate::cache::BeliefCache;
use crate::dqn::Dqn;
use crate::tensors::{self, ObsTensors, pose_row};
pub use config::{apex_epsilon, belief_dim, dqn_input_dim, pose_dim};

/// The beliefs of every row of `obs`, [B, 2NK] on `device` (b_0 flattened factor-major, then b̂),
/// and the time the perspective shift (the provider's estimate) took. With a `cache` (valid for
/// these models: see [`BeliefCache::sync`]) only the rows it does not hold are shifted.
pub fn beliefs(
    models: &Models,
    provider: &dyn BeliefProvider,
    obs: &Observations,
    device: Device,
    cache: Option<&mut BeliefCache>,
) -> Result<(Tensor, Duration), ProviderError> {
    tch::no_grad(|| {
        let x = ObsTensors::new(obs, device);
        let b = obs.len() as i64;
        let b0 = models.world_model.belief(&x.ego); // [B, N, K]
        let t0 = Instant::now();
        let bhat = match cache {
            Some(c) => c.estimate(provider, models, obs, &x)?,
            None => provider.estimate(models, &x)?,
        }; // [B, N, K]
        let shift = t0.elapsed();
        let both = Tensor::cat(&[b0.reshape([b, -1]), bhat.to_kind(Kind::Float).reshape([b, -1])], 1);
        Ok((both, shift))
    })
}

/// The [`dqn_input`] of rows `rows` of `obs` from the beliefs they carry ([`flags::BELIEFS`]),
/// [rows.len(), [`dqn_input_dim`]] f32 on `device`; `None` unless each of those rows has them.
/// Written in one pass straight from `obs` (the replay's ring: no gathered copy of the rows first,
/// only the belief columns, and the pose columns under `pose_features`, are read).
pub fn stored_dqn_input(
    obs: &Observations,
    rows: &[usize],
    pose_features: bool,
    device: Device,
) -> Option<Tensor> {
    let d = obs.belief_dim as usize;
    if d == 0 || !rows.iter().all(|&i| obs.flag(i, flags::BELIEFS)) {
        return None;
    }
    let width = d + pose_dim(pose_features);
    let mut out = Vec::with_capacity(rows.len() * width);
    for &i in rows {
        out.extend_from_slice(obs.belief_row(i));
        if pose_features {
            out.extend_from_slice(&pose_row(obs, i));
        }
    }
    Some(Tensor::from_slice(&out).view([rows.len() as i64, width as i64]).to_device(device))
}

/// The DQN input of SPEC §5 (amended 2026-12-19), [B, [`dqn_input_dim`]] f32 on `beliefs`' device:
/// the paper's π_DQN(b_0, b̂), the beliefs [B, 2NK] of [`beliefs`] and nothing else, for every
/// condition. With `pose_features` (the `dqn.pose_features` ablation, off by default) the
/// observable pose features of `obs` follow ([`tensors::pose_features`]: the leader's last-seen
/// relative position and heading carried by odometry, visibility, observation age). They hand
/// every condition the leader's location and so make b̂ redundant, which is why they are not the
/// paper's input.
///
/// | columns          | input    | content                                                         |
/// |------------------|----------|-----------------------------------------------------------------|
/// | `0 .. NK`        | always   | b_0 flattened factor-major (factor j, class c at `j·K + c`)     |
/// | `NK .. 2NK`      | always   | b̂_i flattened the same way                                      |
/// | `2NK .. 2NK+2`   | ablation | leader's relative view column and row, divided by the view size |
/// | `2NK+2 .. 2NK+6` | ablation | one-hot of the leader's relative heading (0..4)                 |
/// | `2NK+6`          | ablation | 1 if the leader is visible now, else 0                          |
/// | `2NK+7`          | ablation | observation age min(age, 16)/16; never seen → 1                 |
///
/// (*always*: the paper's input; *ablation*: only with `pose_features`.)
pub fn dqn_input(beliefs: &Tensor, obs: &Observations, pose_features: bool) -> Tensor {
    let beliefs = beliefs.to_kind(Kind::Float); // [B, 2NK]
    if !pose_features {
        return beliefs;
    }
    let pose = tensors::pose_features(obs).to_device(beliefs.device()); // [B, POSE_DIM]
    Tensor::cat(&[beliefs, pose], 1) // [B, 2NK + POSE_DIM]
}

/// The DQN input of every row of `obs` under the current models (see [`beliefs`] and
/// [`dqn_input`]), and the perspective shift's time.
pub fn dqn_input_of(
    models: &Models,
    provider: &dyn BeliefProvider,
    obs: &Observations,
    pose_features: bool,
    device: Device,
) -> Result<(Tensor, Duration), ProviderError> {
    let (b, shift) = beliefs(models, provider, obs, device, None)?;
    Ok((dqn_input(&b, obs, pose_features), shift))
}

/// The greedy action of each row of a DQN input [B, D], as action codes.
pub fn greedy_actions(dqn: &Dqn, input: &Tensor) -> Vec<u8> {
    let best = dqn.argmax_q(input).to_device(Device::Cpu).to_kind(Kind::Uint8);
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

/// The policy of one run: the models, the belief provider of its condition and the DQN, and
/// optionally a cache of perspective shifts valid for these models (decisions only: the joint
/// protocol's DQN targets go through [`features`] uncached).
pub struct Policy<'a> {
    pub models: Models<'a>,
    pub provider: &'a dyn BeliefProvider,
    pub dqn: &'a Dqn,
    pub device: Device,
    pub cache: Option<&'a RefCell<BeliefCache>>,
}

impl Policy<'_> {
    /// The DQN input of `obs` (see [`dqn_input_of`]), uncached.
    pub fn dqn_input_of(&self, obs: &Observations) -> Result<(Tensor, Duration), ProviderError> {
        dqn_input_of(&self.models, self.provider, obs, self.pose_features(), self.device)
    }

    /// Whether the DQN's input carries the pose ablation: the DQN's own config decides, so the
    /// input always fits the network it feeds.
    pub fn pose_features(&self) -> bool {
        self.dqn.config().pose_features
    }

    /// The DQN input of `beliefs` (of [`Policy::beliefs`]) and `obs` (see [`dqn_input`]).
    pub fn dqn_input(&self, beliefs: &Tensor, obs: &Observations) -> Tensor {
        dqn_input(beliefs, obs, self.pose_features())
    }

    /// The beliefs of `obs` (see [`beliefs`]), through the cache when there is one.
    pub fn beliefs(&self, obs: &Observations) -> Result<(Tensor, Duration), ProviderError> {
        let mut cache = self.cache.map(RefCell::borrow_mut);
        beliefs(&self.models, self.provider, obs, self.device, cache.as_deref_mut())
    }

    /// The greedy action of every row of `obs` (how evaluation acts).
    pub fn greedy(&self, obs: &Observations) -> Result<Vec<u8>, ProviderError> {
        let (b, _) = self.beliefs(obs)?;
        Ok(greedy_actions(self.dqn, &self.dqn_input(&b, obs)))
    }

    /// The greedy action of every row of `obs` and how far the b̂ it acted on is from the
    /// leader's true belief ([`kl_to_leader`]), one value per row (how evaluation acts and
    /// measures).
    pub fn greedy_and_kl(&self, obs: &Observations) -> Result<(Vec<u8>, Vec<f64>), ProviderError> {
        let (b, _) = self.beliefs(obs)?;
        let kl = kl_to_leader(self.models.world_model, &b, obs);
        Ok((greedy_actions(self.dqn, &self.dqn_input(&b, obs)), kl))
    }

    /// One action per row of `obs` into `actions`: greedy, then [`epsilon_greedy`] with `epsilon`
    /// (how an actor acts). Returns the time it took and the beliefs it acted on ([`beliefs`]),
    /// which the actor ships with the experience.
    pub fn act<R: Rng + ?Sized>(
        &self,
        obs: &Observations,
        epsilon: f64,
        rng: &mut R,
        actions: &mut [u8],
    ) -> Result<(Timing, Tensor), ProviderError> {
        let t0 = Instant::now();
        let (b, shift) = self.beliefs(obs)?;
        let best: Vec<i64> =
            greedy_actions(self.dqn, &self.dqn_input(&b, obs)).into_iter().map(i64::from).collect();
        let chosen = epsilon_greedy(&best, epsilon, self.dqn.config().n_actions, rng);
        for (a, c) in actions.iter_mut().zip(chosen) {
            *a = c as u8;
        }
        Ok((Timing { inference: t0.elapsed(), shift }, b))
    }
}

/// Per row of `obs`: KL(b_n ‖ b̂) between the leader's true belief b_n = q(s | leader_image) (the
/// privileged view, seen with the follower's model) and the b̂ in `beliefs` (of [`beliefs`]),
/// averaged over the N factors: the measure of the pre-training report, per row
/// ([`crate::bridge::factor_kl_rows`]). `perfect` scores 0, up to float rounding.
pub fn kl_to_leader(
    world_model: &crate::world_model::WorldModel,
    beliefs: &Tensor,
    obs: &Observations,
) -> Vec<f64> {
    tch::no_grad(|| {
        let (n, k) = (world_model.cfg.n, world_model.cfg.k);
        let leader = tensors::object_ids(&obs.leader_image, obs, beliefs.device());
        let target = world_model.belief(&leader); // [B, N, K]
        let bhat = beliefs.narrow(1, n * k, n * k).to_kind(Kind::Float).view([obs.len() as i64, n, k]);
        let per_row =
            crate::bridge::factor_kl_rows(&target, &bhat).to_kind(Kind::Double).to_device(Device::Cpu);
        Vec::<f64>::try_from(per_row).expect("a [B] tensor")
    })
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

    /// Two rows with (N, K) = (3, 2) beliefs 0..24 and a leader seen (row 0) and never seen (row 1).
    fn two_rows() -> (Observations, Tensor) {
        let mut obs = Observations::zeroed(2, 5, 2);
        obs.leader.vx[0] = 2;
        obs.leader.vy[0] = -5;
        obs.leader.heading[0] = 3;
        obs.leader.age[0] = 4;
        obs.flags[0] = flags::VISIBLE | flags::KNOWN;
        obs.leader.age[1] = u16::MAX;
        let b = Tensor::arange(2 * 12, (Kind::Float, Device::Cpu)).reshape([2, 12]); // [B, 2NK]
        (obs, b)
    }

    #[test]
    fn feature_widths_follow_the_pose_flag() {
        assert_eq!(dqn_input_dim(3, 2, false), 2 * 6);
        assert_eq!(dqn_input_dim(3, 2, true), 2 * 6 + 8);
        let paper = DqnConfig::default();
        assert!(!paper.pose_features, "the paper's input is the default");
        assert_eq!(paper.input_dim, 2 * 8 * 8);
        assert_eq!(paper.input_dim, paper.input_dim_for(8, 8));
        let ablation = DqnConfig { pose_features: true, ..DqnConfig::default() };
        assert_eq!(ablation.input_dim_for(8, 8), 2 * 8 * 8 + 8);
    }

    #[test]
    fn the_paper_input_is_exactly_the_beliefs() {
        let _rng = crate::pyref::torch_rng();
        let (obs, b) = two_rows();
        let f = dqn_input(&b, &obs, false);
        assert_eq!(f.size(), vec![2, dqn_input_dim(3, 2, false) as i64]);
        assert_eq!(f.kind(), Kind::Float);
        assert!(f.equal(&b), "[b_0 | b̂] column for column, nothing else");
        // whatever the pose, the input does not change: the leader reaches it only through b̂
        let mut moved = obs.clone();
        moved.leader.vx[0] = -1;
        moved.flags[0] = 0;
        assert!(dqn_input(&b, &moved, false).equal(&f));
    }

    #[test]
    fn the_pose_ablation_appends_the_pose_features() {
        let _rng = crate::pyref::torch_rng();
        let (obs, b) = two_rows();
        let f = dqn_input(&b, &obs, true);
        assert_eq!(f.size(), vec![2, dqn_input_dim(3, 2, true) as i64]);
        assert!(f.narrow(1, 0, 12).equal(&b), "the beliefs first");
        assert!(f.narrow(1, 12, config::POSE_DIM).equal(&tensors::pose_features(&obs)), "then the pose");
        let rows: Vec<Vec<f32>> = (0..2).map(|i| Vec::<f32>::try_from(f.get(i)).unwrap()).collect();
        #[rustfmt::skip]
        assert_eq!(rows[0][12..], [
            0.4, -1.0, // relative position / view size
            0., 0., 0., 1., // heading 3
            1., // visible
            0.25, // age 4 / 16
        ]);
        assert_eq!(rows[1][12..], [0., 0., 1., 0., 0., 0., 0., 1.]); // never seen: age 1
    }

    #[test]
    fn stored_input_agrees_with_dqn_input_in_both_modes() {
        let _rng = crate::pyref::torch_rng();
        let (obs, b) = two_rows();
        let mut stored = Observations::zeroed_with_beliefs(2, 5, 2, 12);
        for i in 0..2 {
            stored.copy_row(i, &obs, i);
        }
        stored.belief.copy_from_slice(&Vec::<f32>::try_from(b.flatten(0, -1)).unwrap());
        for pose in [false, true] {
            let f = dqn_input(&b, &obs, pose);
            let mut stored = stored.clone();
            // stored beliefs come back only when every row asked for has them
            assert!(stored_dqn_input(&stored, &[0, 1], pose, Device::Cpu).is_none());
            stored.flags[1] |= flags::BELIEFS;
            assert!(stored_dqn_input(&stored, &[0, 1], pose, Device::Cpu).is_none());
            let one = stored_dqn_input(&stored, &[1, 1], pose, Device::Cpu).unwrap();
            assert!(one.equal(&Tensor::stack(&[f.get(1), f.get(1)], 0)), "rows as asked for, repeated");
            stored.flags[0] |= flags::BELIEFS;
            let all = stored_dqn_input(&stored, &[0, 1], pose, Device::Cpu).unwrap();
            assert!(all.equal(&f), "= dqn_input (pose_features = {pose})");
        }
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
        let r =
            crate::rollouts::Rollouts::collect(gridworld::task::PersonFollowingConfig::default(), 40, 3, 0.5);
        let obs = r.data.s.gather(&(0..40).collect::<Vec<_>>());
        let provider = crate::belief::provider(proto::Condition::Reference);
        for pose in [false, true] {
            let cfg = DqnConfig { pose_features: pose, ..DqnConfig::default() };
            let cfg = DqnConfig { input_dim: cfg.input_dim_for(8, 8), ..cfg };
            let dqn = Dqn::new(cfg, Device::Cpu).unwrap();
            let p = Policy {
                models: Models { world_model: &wm.model, bridge: None },
                provider: &*provider,
                dqn: &dqn,
                device: Device::Cpu,
                cache: None,
            };
            assert_eq!(p.pose_features(), pose, "the DQN's config decides");
            let (f, _) = p.dqn_input_of(&obs).unwrap();
            assert_eq!(f.size(), vec![40, dqn_input_dim(8, 8, pose) as i64]);
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            let mut a = vec![9u8; 40];
            let (_, b) = p.act(&obs, 0.0, &mut rng, &mut a).unwrap();
            assert_eq!(a, greedy_actions(&dqn, &f));
            assert_eq!(b.size(), vec![40, belief_dim(8, 8) as i64], "act returns the beliefs alone");
            assert!(dqn_input(&b, &obs, pose).equal(&f), "act returns the beliefs it acted on");
            assert_eq!(p.greedy(&obs).unwrap(), a);
            let mut b = vec![9u8; 40];
            let _ = p.act(&obs, 1.0, &mut rng, &mut b).unwrap();
            assert!(b.iter().all(|&x| x < 4) && b != a, "ε = 1 acts uniformly");
        }
    }

    #[test]
    fn the_evaluation_kl_is_the_report_s_per_row_and_zero_for_perfect() {
        let _rng = crate::pyref::torch_rng();
        tch::manual_seed(6);
        let cfg = crate::world_model::WorldModelConfig {
            hidden: 32,
            attn_dim: 8,
            trans_hidden: 16,
            ..Default::default()
        };
        let wm = crate::world_model::WorldModelTrainer::new(&cfg, Device::Cpu).unwrap();
        let r =
            crate::rollouts::Rollouts::collect(gridworld::task::PersonFollowingConfig::default(), 30, 4, 0.5);
        let obs = r.data.s.gather(&(0..30).collect::<Vec<_>>());
        let models = Models { world_model: &wm.model, bridge: None };
        let x = ObsTensors::new(&obs, Device::Cpu);
        let target = wm.model.belief(&x.leader);
        for condition in [proto::Condition::Perfect, proto::Condition::NoBelief, proto::Condition::Reference]
        {
            let provider = crate::belief::provider(condition);
            let (b, _) = beliefs(&models, &*provider, &obs, Device::Cpu, None).unwrap();
            let kl = kl_to_leader(&wm.model, &b, &obs);
            assert_eq!(kl.len(), 30);
            let bhat = provider.estimate(&models, &x).unwrap();
            let report = crate::bridge::factor_kl(&target, &bhat).double_value(&[]);
            let mean = kl.iter().sum::<f64>() / 30.0;
            assert!((mean - report).abs() < 1e-5, "{condition}: rows {mean} against the report's {report}");
            if condition == proto::Condition::Perfect {
                assert!(kl.iter().all(|k| k.abs() < 1e-5), "perfect: {kl:?}");
            } else {
                assert!(kl.iter().all(|&k| k > 1e-4), "{condition}: {kl:?}");
            }
        }
    }
}
