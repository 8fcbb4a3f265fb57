//! The policy: double DQN over beliefs (SPEC §5).
//!
//! The input is the paper's π_DQN(b_0, b̂_i) of [`crate::policy::dqn_input`]: the ego belief b_0 and the
//! perspective-shifted estimate b̂_i of the leader's belief, nothing else (SPEC §5, amended 2026-12-19). The
//! leader's observable pose features (relative position and heading, visibility, observation age) are an
//! ablation, [`DqnConfig::pose_features`], off by default. [`QNetwork`] is a plain ReLU MLP; [`Dqn`] owns an online and a target copy of it, an Adam
//! optimiser and the update counter, and [`Dqn::train_step`] does one double-DQN update on a [`DqnBatch`].
//!
//! Why the batch carries `terminated` and never `done`: an episode cut by the step limit (truncation) did
//! not end in the MDP, so its last transition must still bootstrap from Q_target(s'). Passing truncation as
//! `terminated` would teach the network that the world ends at the time limit. Replay with n-step returns
//! passes the per-sample discount γ^n (0 steps left after a terminal are folded in by `terminated`);
//! prioritised replay passes importance weights and reads back [`DqnStats::td_abs`] as new priorities.
//!
//! The features, the action choice and the exploration schedule live in [`crate::policy`].

use tch::nn::{self, Module};

use crate::flat_mlp::{FlatAdam, FlatParams};
pub use config::DqnConfig;
use tch::{Device, Kind, Reduction, Tensor};

/// The Q-network: an MLP with ReLU between layers, scoring every action at once.
#[derive(Debug)]
pub struct QNetwork {
    layers: Vec<nn::Linear>,
}

impl QNetwork {
    /// Builds the layers under `p` (variables `l0`, `l1`, … ; the last one outputs A values).
    pub fn new(p: &nn::Path, config: &DqnConfig) -> Self {
        let mut dims = vec![config.input_dim as i64];
        dims.extend(config.hidden.iter().map(|&h| h as i64));
        dims.push(config.n_actions as i64);
        let layers = dims
            .windows(2)
            .enumerate()
            .map(|(i, w)| nn::linear(p / format!("l{i}"), w[0], w[1], Default::default()))
            .collect();
        Self { layers }
    }

    /// Q-values of every action: `x` [B, D] → [B, A].
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let last = self.layers.len() - 1;
        let mut h = x.shallow_clone(); // [B, D]
        for (i, layer) in self.layers.iter().enumerate() {
            h = layer.forward(&h); // [B, H_i]
            if i < last {
                h = h.relu();
            }
        }
        h // [B, A]
    }
}

/// A batch of experience tuples (s, a, r, s', terminated) for one update; tensors on any device.
#[derive(Debug)]
pub struct DqnBatch {
    /// Features of s: [B, D] f32.
    pub obs: Tensor,
    /// Action taken in s: [B] i64 in 0..A.
    pub action: Tensor,
    /// Reward (the n-step discounted sum under n-step replay): [B] f32.
    pub reward: Tensor,
    /// Features of s' (s_{t+n} under n-step replay): [B, D] f32.
    pub next_obs: Tensor,
    /// 1 where the episode *terminated* within the step (no bootstrap), else 0: [B] f32 or bool.
    /// Truncation (the step limit) is not termination: pass 0 there so the target bootstraps.
    pub terminated: Tensor,
    /// Per-sample discount of the bootstrap term, γ^n for n-step returns: [B] f32; `None` = `config.gamma`.
    pub discount: Option<Tensor>,
    /// Importance-sampling weights of prioritised replay: [B] f32; `None` = all 1.
    pub weights: Option<Tensor>,
}

/// What one update measured.
#[derive(Debug, Clone)]
pub struct DqnStats {
    /// The (weighted) mean Huber loss that was minimised.
    pub loss: f64,
    /// Mean Q_online(s, a) over the batch, before the update.
    pub mean_q: f64,
    /// |Q_online(s, a) − target| per sample, before the update (new priorities): length B.
    pub td_abs: Vec<f32>,
    /// Global gradient L2 norm before clipping.
    pub grad_norm: f64,
    /// Updates done so far, this one included.
    pub updates: u64,
    /// Whether this update ended with a hard target update.
    pub target_updated: bool,
}

/// Double DQN learner state: online and target networks, optimiser and update counter.
pub struct Dqn {
    config: DqnConfig,
    device: Device,
    online_vs: nn::VarStore,
    online: QNetwork,
    target_vs: nn::VarStore,
    target: QNetwork,
    /// The online and target parameters as views of one buffer each, and the gradient's buffer.
    online_flat: FlatParams,
    target_flat: FlatParams,
    grad: FlatParams,
    opt: FlatAdam,
    updates: u64,
}

impl std::fmt::Debug for Dqn {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Dqn")
            .field("config", &self.config)
            .field("device", &self.device)
            .field("updates", &self.updates)
            .finish_non_exhaustive()
    }
}

impl Dqn {
    /// Fresh online network (random init) on `device`, the target a hard copy of it, Adam at `config.lr`.
    pub fn new(config: DqnConfig, device: Device) -> Result<Self, tch::TchError> {
        let online_vs = nn::VarStore::new(device);
        let online = QNetwork::new(&(online_vs.root() / "q"), &config);
        let mut target_vs = nn::VarStore::new(device);
        let target = QNetwork::new(&(target_vs.root() / "q"), &config);
        target_vs.copy(&online_vs)?;
        target_vs.freeze();
        let n_layers = config.hidden.len() + 1;
        let online_flat = FlatParams::adopt(&online_vs, "q", n_layers);
        let target_flat = FlatParams::adopt(&target_vs, "q", n_layers);
        let grad = online_flat.zeros_like();
        let opt = FlatAdam::new(&online_flat.flat, config.lr);
        Ok(Self {
            config,
            device,
            online_vs,
            online,
            target_vs,
            target,
            online_flat,
            target_flat,
            grad,
            opt,
            updates: 0,
        })
    }

    /// The configuration this learner was built with.
    pub fn config(&self) -> &DqnConfig {
        &self.config
    }

    /// The device every tensor of this learner lives on.
    pub fn device(&self) -> Device {
        self.device
    }

    /// Updates done so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Sets the update counter (resuming from a checkpoint keeps the target-update phase).
    pub fn set_updates(&mut self, updates: u64) {
        self.updates = updates;
    }

    /// The online network's variables (what is broadcast to actors and checkpointed).
    pub fn online_vs(&self) -> &nn::VarStore {
        &self.online_vs
    }

    /// Mutable online variables, e.g. to load weights; call [`Dqn::update_target`] afterwards.
    pub fn online_vs_mut(&mut self) -> &mut nn::VarStore {
        &mut self.online_vs
    }

    /// The target network's variables.
    pub fn target_vs(&self) -> &nn::VarStore {
        &self.target_vs
    }

    /// Hard target update: Q_target ← Q_online, exactly.
    pub fn update_target(&mut self) {
        // both buffers hold the same layers in the same order (`FlatParams::adopt`)
        tch::no_grad(|| self.target_flat.flat.shallow_clone().copy_(&self.online_flat.flat));
    }

    /// Polyak target update: Q_target ← τ·Q_online + (1 − τ)·Q_target.
    pub fn soft_update_target(&mut self, tau: f64) {
        tch::no_grad(|| {
            let _ = self.target_flat.flat.shallow_clone().lerp_(&self.online_flat.flat, tau);
        });
    }

    /// Online Q-values without gradient: `obs` [B, D] → [B, A].
    pub fn q_values(&self, obs: &Tensor) -> Tensor {
        tch::no_grad(|| self.online.forward(&self.to_input(obs)))
    }

    /// argmax_a Q_online(s, a): `obs` [B, D] → [B] i64 (on this learner's device). How the policy
    /// acts on it (greedy or ε-greedy) is [`crate::policy`]'s.
    pub fn argmax_q(&self, obs: &Tensor) -> Tensor {
        self.q_values(obs).argmax(1, false) // [B]
    }

    /// The double-DQN target, without gradient (SPEC §5), in the networks' units (r scaled by
    /// `reward_scale`): y = r + discount · (1 − terminated) · Q_target(s', argmax_a Q_online(s', a)), [B].
    pub fn td_target(&self, batch: &DqnBatch) -> Tensor {
        tch::no_grad(|| {
            let next_obs = self.to_input(&batch.next_obs); // [B, D]
            self.target_from(batch, &next_obs, &self.online.forward(&next_obs))
        })
    }

    /// The double-DQN target of [`Dqn::td_target`] from Q_online(s′) [B, A], already computed:
    /// a′ = argmax Q_online(s′), valued by Q_target(s′, a′) (SPEC §5). `next_obs`: [B, D].
    fn target_from(&self, batch: &DqnBatch, next_obs: &Tensor, q_next: &Tensor) -> Tensor {
        let reward = batch.reward.to_device(self.device).to_kind(Kind::Float) * self.config.reward_scale; // [B]
        let not_done = 1.0 - batch.terminated.to_device(self.device).to_kind(Kind::Float); // [B]
        let next_a = q_next.argmax(1, true); // [B, 1]
        let next_q = self.target.forward(next_obs).gather(1, &next_a, false).squeeze_dim(1); // [B]
        let bootstrap = not_done * next_q; // [B]
        let bootstrap = match &batch.discount {
            Some(d) => bootstrap * d.to_device(self.device).to_kind(Kind::Float),
            None => bootstrap * self.config.gamma,
        };
        reward + bootstrap // [B]
    }

    /// One double-DQN update on `batch`: weighted Huber loss on Q_online(s, a) against the
    /// [`Dqn::td_target`] value, gradient norm clipped, one Adam step, and a hard target update
    /// every `target_period` updates. Computed by hand ([`crate::flat_mlp`]): one online forward
    /// over [s; s′], the target forward on s′, the MLP's backward pass into one flat gradient.
    pub fn train_step(&mut self, batch: &DqnBatch) -> DqnStats {
        let (loss, q_sa, td_abs, grad_norm) = tch::no_grad(|| {
            let obs = self.to_input(&batch.obs); // [B, D]
            let rows = obs.size()[0];
            let both = Tensor::cat(&[obs, self.to_input(&batch.next_obs)], 0); // [2B, D]
            let acts = self.online_flat.forward_keep(&both);
            let q_all = acts.last().expect("at least one layer"); // [2B, A]
            let (q_s, q_next) = (q_all.narrow(0, 0, rows), q_all.narrow(0, rows, rows)); // [B, A] each
            let target = self.target_from(batch, &both.narrow(0, rows, rows), &q_next); // [B]
            let action = batch.action.to_device(self.device).to_kind(Kind::Int64).unsqueeze(1); // [B, 1]
            let q_sa = q_s.gather(1, &action, false).squeeze_dim(1); // [B]
            let delta = self.config.huber_delta;
            let per_sample = q_sa.huber_loss(&target, Reduction::None, delta); // [B]
            let diff = &q_sa - &target; // [B]
            // dHuber/dq = clamp(q − y, −δ, δ); the mean divides by B
            let mut d_qsa = diff.clamp(-delta, delta) / rows as f64; // [B]
            let loss = match &batch.weights {
                Some(w) => {
                    let w = w.to_device(self.device).to_kind(Kind::Float); // [B]
                    d_qsa *= &w;
                    (per_sample * w).mean(Kind::Float)
                }
                None => per_sample.mean(Kind::Float),
            };
            let d_q = q_s.zeros_like().scatter(1, &action, &d_qsa.unsqueeze(1)); // [B, A]
            self.online_flat.backward_into(&acts, &d_q, rows, &self.grad);
            let grad_norm = self.grad.flat.norm().double_value(&[]);
            let coef = self.config.grad_clip_norm / (grad_norm + 1e-6);
            if coef < 1.0 {
                let _ = self.grad.flat.g_mul_scalar_(coef);
            }
            (loss, q_sa, diff.abs(), grad_norm)
        });
        self.opt.step(&self.online_flat.flat, &self.grad.flat);

        self.updates += 1;
        let tau = self.config.target_tau;
        let target_updated = if tau > 0.0 {
            self.soft_update_target(tau);
            true
        } else if self.updates.is_multiple_of(self.config.target_period.max(1)) {
            self.update_target();
            true
        } else {
            false
        };
        DqnStats {
            loss: loss.double_value(&[]),
            mean_q: q_sa.mean(Kind::Float).double_value(&[]) / self.config.reward_scale,
            td_abs: Vec::<f32>::try_from(td_abs.to_device(Device::Cpu)).expect("a 1-D f32 tensor"),
            grad_norm,
            updates: self.updates,
            target_updated,
        }
    }

    fn to_input(&self, x: &Tensor) -> Tensor {
        x.to_device(self.device).to_kind(Kind::Float)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn small_config(input_dim: usize, n_actions: usize) -> DqnConfig {
        DqnConfig { input_dim, n_actions, hidden: vec![16, 16], ..DqnConfig::default() }
    }

    /// Sets the last layer of `vs`'s Q-network to output `bias` whatever the input.
    fn set_constant_output(vs: &nn::VarStore, bias: &[f32]) {
        let vars = vs.variables();
        let last =
            (0..).map(|i| format!("q.l{i}")).take_while(|p| vars.contains_key(&format!("{p}.weight"))).last();
        let last = last.unwrap();
        tch::no_grad(|| {
            let _ = vars[&format!("{last}.weight")].shallow_clone().zero_();
            vars[&format!("{last}.bias")].shallow_clone().copy_(&Tensor::from_slice(bias));
        });
    }

    fn batch(obs: Tensor, action: &[i64], reward: &[f32], next_obs: Tensor, terminated: &[f32]) -> DqnBatch {
        DqnBatch {
            obs,
            action: Tensor::from_slice(action),
            reward: Tensor::from_slice(reward),
            next_obs,
            terminated: Tensor::from_slice(terminated),
            discount: None,
            weights: None,
        }
    }

    /// A deterministic random MDP (S states, A actions, some terminal steps) learned from uniformly
    /// sampled tuples with one-hot states converges to Q* from value iteration.
    #[test]
    fn learns_q_star_of_a_small_mdp() {
        let _rng = crate::pyref::torch_rng();
        const S: usize = 6;
        const A: usize = 3;
        let gamma = 0.9;
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let next: Vec<usize> = (0..S * A).map(|_| rng.random_range(0..S)).collect();
        let reward: Vec<f64> = (0..S * A).map(|_| rng.random_range(-1.0..1.0)).collect();
        let terminal: Vec<bool> = (0..S * A).map(|_| rng.random::<f64>() < 0.2).collect();

        // Value iteration: Q(s,a) = r + γ(1 − term) max_a' Q(s', a').
        let mut q_star = vec![0.0f64; S * A];
        for _ in 0..2000 {
            let v: Vec<f64> =
                (0..S).map(|s| (0..A).map(|a| q_star[s * A + a]).fold(f64::NEG_INFINITY, f64::max)).collect();
            q_star =
                (0..S * A).map(|i| reward[i] + if terminal[i] { 0.0 } else { gamma * v[next[i]] }).collect();
        }
        let q_max = q_star.iter().fold(0.0f64, |m, q| m.max(q.abs()));

        tch::manual_seed(0);
        let config =
            DqnConfig { hidden: vec![32, 32], gamma, lr: 3e-3, target_period: 50, ..small_config(S, A) };
        let mut dqn = Dqn::new(config, Device::Cpu).unwrap();
        let eye = Tensor::eye(S as i64, (Kind::Float, Device::Cpu)); // [S, S]
        let t0 = std::time::Instant::now();
        for _ in 0..2000 {
            let idx: Vec<usize> = (0..32).map(|_| rng.random_range(0..S * A)).collect();
            let s: Vec<i64> = idx.iter().map(|&i| (i / A) as i64).collect();
            let s2: Vec<i64> = idx.iter().map(|&i| next[i] as i64).collect();
            let a: Vec<i64> = idx.iter().map(|&i| (i % A) as i64).collect();
            let r: Vec<f32> = idx.iter().map(|&i| reward[i] as f32).collect();
            let t: Vec<f32> = idx.iter().map(|&i| terminal[i] as u8 as f32).collect();
            let b = batch(
                eye.index_select(0, &Tensor::from_slice(&s)),
                &a,
                &r,
                eye.index_select(0, &Tensor::from_slice(&s2)),
                &t,
            );
            dqn.train_step(&b);
        }
        let q = Vec::<f64>::try_from(dqn.q_values(&eye).to_kind(Kind::Double).reshape([-1])).unwrap();
        let err = q.iter().zip(&q_star).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        eprintln!("MDP: max |Q − Q*| = {err:.5}, max |Q*| = {q_max:.4}, {:?}", t0.elapsed());
        assert!(
            err < 0.05 * q_max,
            "max |Q − Q*| = {err} ≥ 5% of max |Q*| = {q_max}\nQ  = {q:?}\nQ* = {q_star:?}"
        );
        // The greedy policy is optimal wherever Q* separates the actions by more than twice the tolerance.
        let greedy = Vec::<i64>::try_from(dqn.argmax_q(&eye)).unwrap();
        for s in 0..S {
            let row = &q_star[s * A..(s + 1) * A];
            let best = (0..A).max_by(|&a, &b| row[a].total_cmp(&row[b])).unwrap();
            if row.iter().enumerate().all(|(a, q)| a == best || row[best] - q > 0.1 * q_max) {
                assert_eq!(greedy[s], best as i64, "state {s}: Q* row {row:?}");
            }
        }
    }

    #[test]
    fn terminal_steps_are_not_bootstrapped_truncated_ones_are() {
        let _rng = crate::pyref::torch_rng();
        let dqn = Dqn::new(small_config(3, 2), Device::Cpu).unwrap();
        set_constant_output(dqn.online_vs(), &[1000.0, 1000.0]);
        set_constant_output(dqn.target_vs(), &[1000.0, 1000.0]);
        let obs = Tensor::rand([3, 3], (Kind::Float, Device::Cpu));
        let b = batch(obs.copy(), &[0, 1, 0], &[0.5, -1.0, 2.0], obs, &[1.0, 0.0, 1.0]);
        let y = Vec::<f32>::try_from(dqn.td_target(&b)).unwrap();
        assert_eq!(y[0], 0.5);
        assert_eq!(y[2], 2.0);
        // Not terminated (e.g. truncated by the step limit): bootstraps with γ = 0.9.
        assert!((y[1] - (-1.0 + 0.9 * 1000.0)).abs() < 1e-3, "{y:?}");
        // A bool `terminated` works the same, and a per-sample discount replaces γ.
        let mut b = b;
        b.terminated = Tensor::from_slice(&[true, false, false]);
        b.discount = Some(Tensor::from_slice(&[0.5f32, 0.25, 0.0]));
        let y = Vec::<f32>::try_from(dqn.td_target(&b)).unwrap();
        assert_eq!(y, vec![0.5, -1.0 + 250.0, 2.0]);
    }

    #[test]
    fn double_dqn_takes_the_online_argmax_and_the_target_value() {
        let _rng = crate::pyref::torch_rng();
        let dqn = Dqn::new(small_config(3, 4), Device::Cpu).unwrap();
        // Online prefers action 1; the target would prefer action 0 (vanilla DQN: γ·100).
        set_constant_output(dqn.online_vs(), &[0.0, 5.0, 0.0, 0.0]);
        set_constant_output(dqn.target_vs(), &[100.0, 7.0, 3.0, -1.0]);
        let obs = Tensor::rand([2, 3], (Kind::Float, Device::Cpu));
        let b = batch(obs.copy(), &[2, 3], &[1.0, 0.0], obs.copy(), &[0.0, 0.0]);
        let y = Vec::<f32>::try_from(dqn.td_target(&b)).unwrap();
        for (got, want) in y.iter().zip([1.0 + 0.9 * 7.0, 0.9 * 7.0]) {
            assert!((got - want as f32).abs() < 1e-4, "target {got}, want {want}");
        }
        assert_eq!(Vec::<i64>::try_from(dqn.argmax_q(&obs)).unwrap(), vec![1, 1]);
    }

    #[test]
    fn target_is_a_hard_copy_every_target_period_updates() {
        let _rng = crate::pyref::torch_rng();
        let config = DqnConfig { target_period: 3, lr: 1e-2, ..small_config(5, 4) };
        let mut dqn = Dqn::new(config, Device::Cpu).unwrap();
        let snapshot = |vs: &nn::VarStore| {
            let mut v: Vec<(String, Tensor)> =
                vs.variables().into_iter().map(|(k, t)| (k, t.copy())).collect();
            v.sort_by(|a, b| a.0.cmp(&b.0));
            v
        };
        let same = |a: &[(String, Tensor)], b: &[(String, Tensor)]| {
            a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.0 == y.0 && x.1.equal(&y.1))
        };
        assert!(same(&snapshot(dqn.online_vs()), &snapshot(dqn.target_vs())), "target starts as a copy");
        let initial = snapshot(dqn.target_vs());
        let obs = Tensor::rand([8, 5], (Kind::Float, Device::Cpu));
        let b = batch(obs.copy(), &[0, 1, 2, 3, 0, 1, 2, 3], &[1.0; 8], obs.rand_like(), &[0.0; 8]);
        for u in 1..=2 {
            let stats = dqn.train_step(&b);
            assert!(!stats.target_updated);
            assert_eq!(stats.td_abs.len(), 8);
            assert!(same(&snapshot(dqn.target_vs()), &initial), "target moved after update {u}");
            assert!(!same(&snapshot(dqn.online_vs()), &initial), "online did not move after update {u}");
        }
        let stats = dqn.train_step(&b);
        assert!(stats.target_updated && stats.updates == 3);
        let at3 = snapshot(dqn.online_vs());
        assert!(same(&snapshot(dqn.target_vs()), &at3), "target is not an exact copy after update 3");
        dqn.train_step(&b);
        assert!(same(&snapshot(dqn.target_vs()), &at3), "target moved after update 4");
        assert!(!same(&snapshot(dqn.online_vs()), &at3));
    }

    #[test]
    fn polyak_moves_the_target_by_tau_and_reward_scale_scales_the_target() {
        let _rng = crate::pyref::torch_rng();
        let mut dqn = Dqn::new(DqnConfig { target_tau: 0.25, ..small_config(5, 4) }, Device::Cpu).unwrap();
        let flat = |vs: &nn::VarStore| {
            let mut v: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
            v.sort_by(|a, b| a.0.cmp(&b.0));
            Tensor::cat(&v.iter().map(|(_, t)| t.flatten(0, -1)).collect::<Vec<_>>(), 0)
        };
        let obs = Tensor::rand([8, 5], (Kind::Float, Device::Cpu));
        let b = batch(obs.copy(), &[0, 1, 2, 3, 0, 1, 2, 3], &[1.0; 8], obs.rand_like(), &[0.0; 8]);
        let before = flat(dqn.target_vs());
        let stats = dqn.train_step(&b);
        assert!(stats.target_updated, "Polyak updates the target after every update");
        let want = &before * 0.75 + flat(dqn.online_vs()) * 0.25;
        let err = (flat(dqn.target_vs()) - want).abs().max().double_value(&[]);
        assert!(err < 1e-6, "target is not 0.75·old + 0.25·online (off by {err})");

        // y = scale·r + γ·Q_target(s', ·): the same network, rewards ×0.01
        let plain = Dqn::new(small_config(5, 4), Device::Cpu).unwrap();
        let mut scaled =
            Dqn::new(DqnConfig { reward_scale: 0.01, ..small_config(5, 4) }, Device::Cpu).unwrap();
        scaled.online_vs_mut().copy(plain.online_vs()).unwrap();
        scaled.update_target();
        let terminal = batch(obs.copy(), &[0; 8], &[100.0; 8], obs.rand_like(), &[1.0; 8]);
        let (y_plain, y_scaled) = (plain.td_target(&terminal), scaled.td_target(&terminal));
        assert!(y_plain.allclose(&Tensor::full([8], 100.0, (Kind::Float, Device::Cpu)), 1e-6, 1e-6, false));
        assert!(y_scaled.allclose(&Tensor::full([8], 1.0, (Kind::Float, Device::Cpu)), 1e-6, 1e-6, false));
    }

    #[test]
    fn importance_weights_scale_the_loss_and_td_abs_is_per_sample() {
        let _rng = crate::pyref::torch_rng();
        let mut dqn = Dqn::new(DqnConfig { lr: 0.0, ..small_config(3, 2) }, Device::Cpu).unwrap();
        set_constant_output(dqn.online_vs(), &[0.0, 0.0]);
        set_constant_output(dqn.target_vs(), &[0.0, 0.0]);
        let obs = Tensor::rand([2, 3], (Kind::Float, Device::Cpu));
        // TD errors −0.5 (quadratic: 0.125) and −3 (linear: 2.5) under δ = 1.
        let mut b = batch(obs.copy(), &[0, 1], &[0.5, 3.0], obs, &[1.0, 1.0]);
        let plain = dqn.train_step(&b);
        assert_eq!(plain.td_abs, vec![0.5, 3.0]);
        assert!((plain.loss - (0.125 + 2.5) / 2.0).abs() < 1e-6, "{}", plain.loss);
        b.weights = Some(Tensor::from_slice(&[1.0f32, 0.0]));
        let weighted = dqn.train_step(&b);
        assert!((weighted.loss - 0.125 / 2.0).abs() < 1e-6, "{}", weighted.loss);
    }

    /// The update as autograd, `clip_grad_norm` and tch's Adam compute it (the code `train_step`
    /// ran before the hand-written update): the reference the flat update must match.
    struct AutogradDqn {
        config: DqnConfig,
        vs: nn::VarStore,
        online: QNetwork,
        target: QNetwork,
        opt: nn::Optimizer,
    }

    impl AutogradDqn {
        fn like(dqn: &Dqn) -> AutogradDqn {
            use tch::nn::OptimizerConfig;
            let config = dqn.config().clone();
            let mut vs = nn::VarStore::new(Device::Cpu);
            let online = QNetwork::new(&(vs.root() / "q"), &config);
            vs.copy(dqn.online_vs()).unwrap();
            let mut target_vs = nn::VarStore::new(Device::Cpu);
            let target = QNetwork::new(&(target_vs.root() / "q"), &config);
            target_vs.copy(dqn.target_vs()).unwrap();
            target_vs.freeze();
            std::mem::forget(target_vs); // `target` keeps its tensors; the store is not needed again
            let opt = nn::Adam::default().build(&vs, config.lr).unwrap();
            AutogradDqn { config, vs, online, target, opt }
        }

        /// Returns (loss, |td| per sample, grad norm before clipping).
        fn step(&mut self, b: &DqnBatch) -> (f64, Vec<f32>, f64) {
            let c = &self.config;
            let target = tch::no_grad(|| {
                let next_a = self.online.forward(&b.next_obs).argmax(1, true);
                let next_q = self.target.forward(&b.next_obs).gather(1, &next_a, false).squeeze_dim(1);
                let disc = b
                    .discount
                    .as_ref()
                    .map(|d| d.shallow_clone())
                    .unwrap_or_else(|| next_q.ones_like() * c.gamma);
                &b.reward * c.reward_scale + (1.0 - &b.terminated) * next_q * disc
            });
            let q_sa = self.online.forward(&b.obs).gather(1, &b.action.unsqueeze(1), false).squeeze_dim(1);
            let per = q_sa.huber_loss(&target, Reduction::None, c.huber_delta);
            let loss = match &b.weights {
                Some(w) => (per * w).mean(Kind::Float),
                None => per.mean(Kind::Float),
            };
            self.opt.zero_grad();
            loss.backward();
            let grads: Vec<Tensor> = self.vs.trainable_variables().iter().map(|v| v.grad()).collect();
            let norm = tch::no_grad(|| {
                let norms: Vec<Tensor> = grads.iter().map(|g| g.norm()).collect();
                let total = Tensor::stack(&norms, 0).norm().double_value(&[]);
                let coef = c.grad_clip_norm / (total + 1e-6);
                if coef < 1.0 {
                    for mut g in grads {
                        let _ = g.g_mul_scalar_(coef);
                    }
                }
                total
            });
            self.opt.step();
            let td = Vec::<f32>::try_from((q_sa.detach() - target).abs()).unwrap();
            (loss.double_value(&[]), td, norm)
        }
    }

    /// The hand-written update (one forward over [s; s′], the MLP's backward pass, flat Adam)
    /// follows autograd + `clip_grad_norm` + tch's Adam step for step: the same loss, |TD|,
    /// gradient norm and parameters after 40 updates, with and without clipping, importance
    /// weights, per-sample discounts and terminals.
    #[test]
    fn hand_written_update_matches_autograd_and_adam() {
        let _rng = crate::pyref::torch_rng();
        tch::manual_seed(11);
        for (clip, weighted) in [(10.0, false), (0.05, true)] {
            let config = DqnConfig {
                input_dim: 12,
                hidden: vec![32, 24],
                grad_clip_norm: clip,
                target_period: 1_000,
                ..DqnConfig::default()
            };
            let mut dqn = Dqn::new(config, Device::Cpu).unwrap();
            let mut reference = AutogradDqn::like(&dqn);
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            let mut clipped = 0;
            for u in 0..40 {
                let n = 16;
                let b = DqnBatch {
                    obs: Tensor::randn([n, 12], (Kind::Float, Device::Cpu)),
                    action: Tensor::from_slice(
                        &(0..n).map(|_| rng.random_range(0..4i64)).collect::<Vec<_>>(),
                    ),
                    reward: Tensor::randn([n], (Kind::Float, Device::Cpu)) * 3.0,
                    next_obs: Tensor::randn([n, 12], (Kind::Float, Device::Cpu)),
                    terminated: Tensor::from_slice(
                        &(0..n).map(|i| (i % 5 == 0) as i32 as f32).collect::<Vec<_>>(),
                    ),
                    discount: weighted.then(|| Tensor::rand([n], (Kind::Float, Device::Cpu))),
                    weights: weighted.then(|| Tensor::rand([n], (Kind::Float, Device::Cpu)) + 0.5),
                };
                let (loss, td, norm) = reference.step(&b);
                let s = dqn.train_step(&b);
                clipped += (norm > clip) as usize;
                assert!(
                    (s.loss - loss).abs() <= 1e-5 * (1.0 + loss.abs()),
                    "update {u}: loss {} vs {loss}",
                    s.loss
                );
                assert!(
                    (s.grad_norm - norm).abs() <= 1e-4 * (1.0 + norm),
                    "update {u}: grad norm {} vs {norm}",
                    s.grad_norm
                );
                assert!(
                    s.td_abs.iter().zip(&td).all(|(a, b)| (a - b).abs() <= 1e-4 * (1.0 + b.abs())),
                    "update {u}: |td|"
                );
                let ours = dqn.online_vs().variables();
                for (name, t) in reference.vs.variables() {
                    let diff = (&ours[&name] - &t).abs().max().double_value(&[]);
                    assert!(diff <= 1e-5, "update {u}: {name} differs by {diff}");
                }
            }
            assert!(clip > 1.0 || clipped > 30, "the small clip norm must clip most updates ({clipped})");
        }
    }

    #[test]
    fn act_on_batched_features() {
        let _rng = crate::pyref::torch_rng();
        let config = DqnConfig::default();
        let dqn = Dqn::new(config.clone(), Device::Cpu).unwrap();
        let x = Tensor::rand([5, config.input_dim as i64], (Kind::Float, Device::Cpu));
        assert_eq!(dqn.q_values(&x).size(), vec![5, 4]);
        let best = Vec::<i64>::try_from(dqn.argmax_q(&x)).unwrap();
        let q = Vec::<Vec<f32>>::try_from(dqn.q_values(&x)).unwrap();
        for (row, a) in q.iter().zip(best) {
            assert!(row.iter().all(|&v| v <= row[a as usize]), "{row:?} {a}");
        }
    }
}
