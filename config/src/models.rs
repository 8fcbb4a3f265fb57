//! The models' hyperparameters: one config struct per model and phase 1's sizes, each field with
//! its default and a one-line meaning. Plain data (serde), so a run config names them without
//! linking the models; `models` builds the networks from them.

use gridworld::task::NUM_ACTIONS;
use serde::{Deserialize, Serialize};

use crate::POSE_DIM;

/// Every world-model hyperparameter, with its default.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WorldModelConfig {
    /// Side of the (square) observation (5, the follower's view).
    pub view_size: i64,
    /// Observation factors C (16) with F classes each (8).
    pub c: i64,
    pub f: i64,
    /// State factors N (8) with K classes each (8), as the predecessor.
    pub n: i64,
    pub k: i64,
    /// Width of the encoder/decoder MLPs (256).
    pub hidden: i64,
    /// Width of the transition's attention (64) and of its output MLP (64; the mean-field kernels
    /// evaluate it B·N·K times per step, so it stays small).
    pub attn_dim: i64,
    pub trans_hidden: i64,
    /// α of the transition's entmax attention (1.5).
    pub alpha: f64,
    /// A per-factor skip term in Ṫ's logits, `logits_j += W_j·s_j` (true): each factor's next value
    /// has a direct path from its own previous value, so the chain can remember (SPEC §3, amended;
    /// without it the 8-step kernel products are rank one, docs/DECISIONS.md).
    pub skip: bool,
    /// W_j's initial value λ·I (2.0: at initialisation a factor stays with probability ≈ 0.5).
    pub skip_init: f64,
    /// Follower actions (4).
    pub num_actions: i64,
    /// Weight β of the KL of q(c|o) and q(s|c) to uniform priors (1e-3).
    pub beta: f64,
    /// Weight of the transition KL (1.0) and of the reconstruction of o_{t+1} from Ṫ (1.0).
    pub trans_weight: f64,
    pub next_recon_weight: f64,
    /// Adam learning rate (1e-3).
    pub lr: f64,
    /// Cosine decay of the learning rate from `lr` to `lr_final` over the first `lr_decay_steps`
    /// updates, constant after (0 = no decay: the online learner's default; `models pretrain`
    /// decays over its whole run).
    pub lr_decay_steps: u64,
    pub lr_final: f64,
    /// Power of the inverse class frequency weighting the reconstruction losses (0: unweighted;
    /// 0.5 weighted by 1/√frequency learned less and collapsed more often, docs/DECISIONS.md).
    pub class_weight_power: f64,
    /// Straight-through (hard) one-hot samples in training (false).
    pub hard: bool,
    /// Gumbel noise in the training samples (false: the tempered softmax itself). With noise from
    /// the first update the latents collapse to a constant code on this data (measured; see
    /// docs/DECISIONS.md), so it is an option, not the default.
    pub noise: bool,
    /// Gumbel temperature τ, annealed 1.0 → 0.5.
    pub tau: TemperatureSchedule,
    /// The temperature of the beliefs at decision time (q(s|o) and Ṫ's predicted beliefs: what
    /// the reference rollout, the bridge, its target and the DQN read); 0 (the default): `tau.end`,
    /// the final training temperature (DECISIONS 59). Not part of the architecture: the same
    /// weights serve either value (issue 28, item 5 measures τ = 1 against 0.5).
    pub decision_tau: f64,
}

impl Default for WorldModelConfig {
    fn default() -> Self {
        WorldModelConfig {
            view_size: 5,
            c: 16,
            f: 8,
            n: 8,
            k: 8,
            hidden: 256,
            attn_dim: 64,
            trans_hidden: 64,
            alpha: 1.5,
            skip: true,
            skip_init: 2.0,
            num_actions: NUM_ACTIONS as i64,
            beta: 1e-3,
            trans_weight: 1.0,
            next_recon_weight: 1.0,
            lr: 1e-3,
            lr_decay_steps: 0,
            lr_final: 1e-4,
            class_weight_power: 0.0,
            hard: false,
            noise: false,
            tau: TemperatureSchedule::default(),
            decision_tau: 0.0,
        }
    }
}

impl WorldModelConfig {
    /// The decision-time temperature: `decision_tau` when positive, else `tau.end`.
    pub fn decision_tau(&self) -> f64 {
        if self.decision_tau > 0.0 { self.decision_tau } else { self.tau.end }
    }

    /// This configuration with each `KEY=VALUE` applied (keys are the field names, `tau.start`
    /// for the nested schedule; values are read as TOML, else taken as a string). Unknown keys and
    /// values of the wrong type are errors.
    pub fn with_overrides(
        self,
        overrides: &[String],
    ) -> Result<WorldModelConfig, crate::overrides::OverrideError> {
        crate::overrides::with_overrides(&self, overrides)
    }

    /// Cells per observation.
    pub fn cells(&self) -> i64 {
        self.view_size * self.view_size
    }

    /// The architecture string hashed into weight files.
    pub fn arch(&self) -> String {
        format!(
            "world_model v2 vs={} C={} F={} N={} K={} hidden={} attn={} trans_hidden={} alpha={} A={} skip={} tau_end={}",
            self.view_size,
            self.c,
            self.f,
            self.n,
            self.k,
            self.hidden,
            self.attn_dim,
            self.trans_hidden,
            self.alpha,
            self.num_actions,
            self.skip,
            self.tau.end
        )
    }
}

/// Exponential temperature annealing: `max(end, start · exp(−rate · step))`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TemperatureSchedule {
    /// Temperature at step 0 (1.0).
    pub start: f64,
    /// Floor (0.5).
    pub end: f64,
    /// Decay per training step (3e-4: the floor is reached after about 2,300 updates).
    pub rate: f64,
}

impl Default for TemperatureSchedule {
    fn default() -> Self {
        TemperatureSchedule { start: 1.0, end: 0.5, rate: 3e-4 }
    }
}

impl TemperatureSchedule {
    /// The temperature at training step `step`.
    pub fn at(&self, step: u64) -> f64 {
        (self.start * (-self.rate * step as f64).exp()).max(self.end)
    }
}

/// Every bridge hyperparameter, with its default.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BridgeConfig {
    /// State factors N and classes K (must match the world model: 8, 8).
    pub n: i64,
    pub k: i64,
    /// Horizon n of the planned action sequence (8, the local planner's H).
    pub horizon: i64,
    /// Follower actions (4).
    pub num_actions: i64,
    /// GRU width per direction (64) and attention width (64).
    pub hidden: i64,
    pub attn_dim: i64,
    /// α of the attention over time (1.5).
    pub alpha: f64,
    /// λ, the weight of the path KL (0.05).
    pub path_weight: f64,
    /// Weight of the distillation to the exact bridge's gauge-fixed log-potentials (0.05).
    pub distill_weight: f64,
    /// Exact-bridge tolerance and iteration cap for the distillation targets (1e-4, 100).
    pub exact_tol: f64,
    pub exact_max_iter: usize,
    /// Solve the exact bridge (the distillation teacher) on every this many updates (4; 1: every
    /// update). The updates in between train on the endpoint and path KLs alone.
    pub teacher_every: usize,
    /// Adam learning rate (1e-3).
    pub lr: f64,
    /// Whether each token carries the leader's observed relative pose x̂ (the paper's
    /// Φ_SB(b_0, x̂, a_{0:n−1}, Ṫ); default on). Off: the plan and b_0 only, the `sb-plan` control
    /// (SPEC §7, amended 2026-12-22), which measures what the transport carries apart from the pose.
    pub pose_tokens: bool,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        BridgeConfig {
            n: 8,
            k: 8,
            horizon: 8,
            num_actions: NUM_ACTIONS as i64,
            hidden: 64,
            attn_dim: 64,
            alpha: 1.5,
            path_weight: 0.05,
            distill_weight: 0.05,
            exact_tol: 1e-4,
            exact_max_iter: 100,
            teacher_every: 4,
            lr: 1e-3,
            pose_tokens: true,
        }
    }
}

impl BridgeConfig {
    /// The architecture string hashed into weight files (`pose=8`, or `pose=0` without pose tokens).
    pub fn arch(&self) -> String {
        format!(
            "bridge v1 N={} K={} H={} A={} hidden={} attn={} alpha={} pose={}",
            self.n,
            self.k,
            self.horizon,
            self.num_actions,
            self.hidden,
            self.attn_dim,
            self.alpha,
            self.pose_width()
        )
    }

    /// Columns of the pose each token carries: [`POSE_DIM`], or 0 without `pose_tokens`.
    pub fn pose_width(&self) -> i64 {
        if self.pose_tokens { POSE_DIM } else { 0 }
    }
}

/// Every DQN hyperparameter, with its default (SPEC §5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DqnConfig {
    /// Feature size D of the input: [`crate::dqn_input_dim`] of the belief and `pose_features`
    /// ([`DqnConfig::input_dim_for`]), 128 for the default N = K = 8 belief (136 with the ablation). The run
    /// config derives it from the world model and `pose_features` unless a file or an override sets it.
    pub input_dim: usize,
    /// Ablation (SPEC §5, amended 2026-12-19): append the leader's observable pose features
    /// (`models::tensors::pose_features`, 8 columns) to [b_0 | b̂]. Off: the paper's input, the beliefs only.
    pub pose_features: bool,
    /// Number of actions A the Q-network scores (the follower's action set).
    pub n_actions: usize,
    /// Hidden layer widths of the MLP, each followed by ReLU (SPEC §5: 2×256).
    pub hidden: Vec<usize>,
    /// Discount γ per environment step (0.9, as the predecessor); n-step batches pass γ^n themselves.
    pub gamma: f64,
    /// Adam learning rate.
    pub lr: f64,
    /// Huber loss threshold δ: quadratic inside |TD| ≤ δ, linear outside.
    pub huber_delta: f64,
    /// Hard target update period, in updates: Q_target ← Q_online after every this many `train_step`s (0 acts as 1).
    /// Used when `target_tau` is 0.
    pub target_period: u64,
    /// Polyak averaging of the target after every update, Q_target ← τ·Q_online + (1 − τ)·Q_target
    /// (0 = off: hard updates every `target_period`).
    pub target_tau: f64,
    /// The networks learn Q in units of `reward_scale` × reward: TD errors of the +100 escort bonus
    /// then fall inside the Huber loss's quadratic zone. Greedy actions do not depend on it; the
    /// reported `mean_q` is converted back to reward units.
    pub reward_scale: f64,
    /// Global L2 norm the gradients are clipped to before each Adam step.
    pub grad_clip_norm: f64,
    /// Ape-X base exploration rate ε (actor 0 uses ε itself).
    pub explore_eps: f64,
    /// Ape-X exponent spread α: the last actor uses ε^{1+α}.
    pub explore_alpha: f64,
}

impl Default for DqnConfig {
    fn default() -> Self {
        Self {
            input_dim: crate::dqn_input_dim(8, 8, false),
            pose_features: false,
            n_actions: 4,
            hidden: vec![256, 256],
            gamma: 0.9,
            lr: 1e-3,
            huber_delta: 1.0,
            target_period: 500,
            target_tau: 0.0,
            reward_scale: 1.0,
            grad_clip_norm: 10.0,
            explore_eps: 0.4,
            explore_alpha: 7.0,
        }
    }
}

impl DqnConfig {
    /// The ε of actor `i` out of `num_actors` under this config's Ape-X schedule.
    pub fn actor_epsilon(&self, i: usize, num_actors: usize) -> f64 {
        apex_epsilon(i, num_actors, self.explore_eps, self.explore_alpha)
    }

    /// The input width D this config needs for an (N, K) belief ([`crate::dqn_input_dim`] under
    /// `pose_features`): what `input_dim` must be.
    pub fn input_dim_for(&self, n: usize, k: usize) -> usize {
        crate::dqn_input_dim(n, k, self.pose_features)
    }

    /// The architecture string hashed into weight files.
    pub fn arch(&self) -> String {
        format!("dqn v1 D={} A={} hidden={:?}", self.input_dim, self.n_actions, self.hidden)
    }
}

/// Ape-X exploration rate of actor `i` of `num_actors`: ε^{1 + α·i/(N−1)}, and ε itself when N = 1
/// (SPEC §5; defaults ε = 0.4, α = 7 in [`DqnConfig`]).
pub fn apex_epsilon(i: usize, num_actors: usize, eps: f64, alpha: f64) -> f64 {
    if num_actors <= 1 {
        return eps;
    }
    eps.powf(1.0 + alpha * i as f64 / (num_actors - 1) as f64)
}

/// How much data and training: `models pretrain`'s flags, and the `[pretrain]` section of a run
/// config (phase 1 of the frozen protocol in the learner).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PretrainSizes {
    /// Training and held-out exploration tuples (40 000 and 8 000).
    pub tuples: usize,
    pub held_out: usize,
    /// Share of scripted-follower moves in the exploration mix (0.5; the rest uniformly random).
    pub expert_frac: f64,
    /// World-model updates (5 000) of `batch` tuples (256): as many tuples seen as the earlier
    /// 20 000 of 64, at about 2.3× the tuples per second (docs/DECISIONS.md 101).
    pub wm_steps: usize,
    pub batch: usize,
    /// Bridge updates (600) of `bridge_batch` tuples (64).
    pub bridge_steps: usize,
    pub bridge_batch: usize,
    /// libtorch intra-op threads while phase 1 runs (0: one per core). Phase 1 runs before any
    /// local actor starts, so it may use every core; the learner restores its own count after.
    pub threads: usize,
}

impl Default for PretrainSizes {
    fn default() -> Self {
        PretrainSizes {
            tuples: 40_000,
            held_out: 8_000,
            expert_frac: 0.5,
            wm_steps: 5_000,
            bridge_steps: 600,
            batch: 256,
            bridge_batch: 64,
            threads: 0,
        }
    }
}

impl PretrainSizes {
    /// `threads`, with 0 resolved to the number of cores.
    pub fn resolved_threads(&self) -> usize {
        match self.threads {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n,
        }
    }
}
