//! The amortized Schrödinger bridge Φ_SB (SPEC §4, paper §3.2): the perspective-shift operator
//! b̂_i = Φ_SB(b_0, x̂_i, a_{0:n−1}, Ṫ).
//!
//! The reference rollout b_{t+1} = b_t·K_t over Ṫ's mean-field kernels is the bridge's prior. A
//! bidirectional GRU reads the rollout history (beliefs, planned actions, the leader's relative
//! pose); α-entmax attention over time picks, sparsely, which steps matter (the d-separating set
//! D_{t+1}); heads give log ψ̂_t, log φ̂_t per factor and a per-factor gate in [0, 1]. The tilt is
//! the self-normalised Doob form T̄_t(y|x) ∝ K_t(x, y)·ψ̂_{t+1}(y)^gate, row-stochastic for any
//! ψ̂, and b̂ is b_0 pushed through T̄. Training uses epistemic counterfactuals: the target
//! b_n = q(s | leader_image) is what the follower's own model would believe from the leader's view.

use tch::nn::{self, Module, OptimizerConfig, RNN};
use tch::{Device, Kind, Tensor};

use crate::entmax::entmax;
use crate::sinkhorn::{self, gauge_fixed, path_kl};
use crate::tensors::{ObsTensors, POSE_DIM};
use crate::world_model::WorldModel;
pub use config::BridgeConfig;

/// What the bridge reads and tilts: the reference rollout of one batch.
pub struct Rollout {
    /// n kernels K_t [B, N, K, K].
    pub kernels: Vec<Tensor>,
    /// n + 1 reference beliefs b_0..b_n [B, N, K].
    pub beliefs: Vec<Tensor>,
}

/// The reference rollout (SPEC §4): K_t = Ṫ's mean-field kernels at b_t under a_t, b_{t+1} = b_t·K_t.
/// `b0`: [B, N, K]; `plan`: [B, n] i64.
pub fn reference_rollout(wm: &WorldModel, b0: &Tensor, plan: &Tensor) -> Rollout {
    let n = plan.size()[1];
    let mut kernels = Vec::with_capacity(n as usize);
    let mut beliefs = vec![b0.shallow_clone()];
    let consts = wm.transition.kernel_consts();
    for t in 0..n {
        let kt = wm.transition.kernels_with(&consts, beliefs.last().unwrap(), &plan.select(1, t)); // [B, N, K, K]
        let next = beliefs.last().unwrap().unsqueeze(-2).matmul(&kt).squeeze_dim(-2); // [B, N, K]
        kernels.push(kt);
        beliefs.push(next);
    }
    Rollout { kernels, beliefs }
}

/// The bridge's outputs for one batch.
pub struct Potentials {
    /// log ψ̂_t, t = 0..n: [B, n+1, N, K].
    pub log_psi: Tensor,
    /// log φ̂_t: [B, n+1, N, K].
    pub log_phi: Tensor,
    /// Per-factor tilt gate in [0, 1]: [B, N].
    pub gate: Tensor,
    /// Attention over time: [B, n+1, n+1] (rows sum to 1, exact zeros).
    pub time_attention: Tensor,
}

/// Φ_SB's networks.
#[derive(Debug)]
pub struct AmortizedBridge {
    pub cfg: BridgeConfig,
    input: nn::Linear,
    gru: nn::GRU,
    query: nn::Linear,
    key: nn::Linear,
    value: nn::Linear,
    psi: nn::Linear,
    phi: nn::Linear,
    gate: nn::Linear,
}

impl AmortizedBridge {
    /// The networks under `p`.
    pub fn new(p: &nn::Path, cfg: &BridgeConfig) -> AmortizedBridge {
        let (h, d) = (cfg.hidden, cfg.attn_dim);
        let token = cfg.n * cfg.k + cfg.num_actions + cfg.pose_width();
        let rnn = nn::RNNConfig { bidirectional: true, batch_first: true, ..Default::default() };
        AmortizedBridge {
            cfg: cfg.clone(),
            input: nn::linear(p / "input", token, h, Default::default()),
            gru: nn::gru(p / "gru", h, h, rnn),
            query: nn::linear(p / "query", 2 * h, d, Default::default()),
            key: nn::linear(p / "key", 2 * h, d, Default::default()),
            value: nn::linear(p / "value", 2 * h, d, Default::default()),
            psi: nn::linear(p / "psi", 2 * h + d, cfg.n * cfg.k, Default::default()),
            phi: nn::linear(p / "phi", 2 * h + d, cfg.n * cfg.k, Default::default()),
            gate: nn::linear(p / "gate", 2 * h + d, cfg.n, Default::default()),
        }
    }

    /// Potentials for a rollout. `plan`: [B, n] i64; `pose`: [B, POSE_DIM] (not read without
    /// [`BridgeConfig::pose_tokens`]).
    pub fn forward(&self, rollout: &Rollout, plan: &Tensor, pose: &Tensor) -> Potentials {
        let (n_f, k) = (self.cfg.n, self.cfg.k);
        let b = plan.size()[0];
        let steps = rollout.beliefs.len() as i64; // n + 1
        let beliefs = Tensor::stack(&rollout.beliefs, 1).view([b, steps, n_f * k]); // [B, n+1, NK]
        // a_t for t < n; the last token has no action
        let acts = plan.one_hot(self.cfg.num_actions).to_kind(Kind::Float); // [B, n, A]
        let acts = Tensor::cat(
            &[acts, Tensor::zeros([b, 1, self.cfg.num_actions], (Kind::Float, plan.device()))],
            1,
        );
        let mut parts = vec![beliefs, acts];
        if self.cfg.pose_tokens {
            parts.push(pose.unsqueeze(1).expand([b, steps, POSE_DIM], false)); // [B, n+1, P]
        }
        let tokens = self.input.forward(&Tensor::cat(&parts, -1)).relu(); // [B, n+1, H]
        let (hs, _) = self.gru.seq(&tokens); // [B, n+1, 2H]
        let q = self.query.forward(&hs);
        let kk = self.key.forward(&hs);
        let scores = q.matmul(&kk.transpose(1, 2)) / (self.cfg.attn_dim as f64).sqrt(); // [B, n+1, n+1]
        let attn = entmax(&scores, self.cfg.alpha, -1); // the sparse selector D_{t+1}
        let ctx = attn.matmul(&self.value.forward(&hs)); // [B, n+1, d]
        let feat = Tensor::cat(&[&hs, &ctx], -1); // [B, n+1, 2H + d]
        let log_psi = self.psi.forward(&feat).view([b, steps, n_f, k]).log_softmax(-1, Kind::Float);
        let log_phi = self.phi.forward(&feat).view([b, steps, n_f, k]).log_softmax(-1, Kind::Float);
        let gate = self.gate.forward(&feat.mean_dim(1, false, Kind::Float)).sigmoid(); // [B, N]
        Potentials { log_psi, log_phi, gate, time_attention: attn }
    }
}

/// The Doob tilt of SPEC §4: T̄_t(y|x) ∝ K_t(x, y)·ψ̂_{t+1}(y)^gate, and b̂ pushed through it.
/// Returns the tilted kernels (n × [B, N, K, K]) and marginals b̂_0..b̂_n (n+1 × [B, N, K]).
pub fn tilt(rollout: &Rollout, pot: &Potentials) -> (Vec<Tensor>, Vec<Tensor>) {
    let n = rollout.kernels.len() as i64;
    if n == 0 {
        return (Vec::new(), vec![rollout.beliefs[0].shallow_clone()]);
    }
    // every step's tilted kernel in one batched expression (they do not depend on each other;
    // only the marginals are sequential)
    let gate = pot.gate.unsqueeze(1).unsqueeze(-1).unsqueeze(-1); // [B, 1, N, 1, 1]
    let log_psi = pot.log_psi.narrow(1, 1, n).unsqueeze(-2); // ψ̂_{t+1}: [B, n, N, 1, K]
    let kernels = Tensor::stack(&rollout.kernels, 1); // [B, n, N, K, K]
    let tilted = ((kernels + 1e-30).log() + gate * log_psi).softmax(-1, rollout.kernels[0].kind()); // [B, n, N, K, K]
    let tilted: Vec<Tensor> = tilted.unbind(1);
    let mut marginals = vec![rollout.beliefs[0].shallow_clone()];
    for tb in &tilted {
        let next = marginals.last().unwrap().unsqueeze(-2).matmul(tb).squeeze_dim(-2); // [B, N, K]
        marginals.push(next);
    }
    (tilted, marginals)
}

/// Mean over factors and batch of KL(p ‖ q) for per-factor categoricals [B, N, K].
pub fn factor_kl(p: &Tensor, q: &Tensor) -> Tensor {
    per_factor_kl(p, q).mean(Kind::Float)
}

/// KL(p ‖ q) per row, averaged over the factors: [B] for per-factor categoricals [B, N, K] (the
/// rows of [`factor_kl`]).
pub fn factor_kl_rows(p: &Tensor, q: &Tensor) -> Tensor {
    per_factor_kl(p, q).mean_dim(-1, false, Kind::Float)
}

/// KL(p ‖ q) of each factor of each row: [B, N].
fn per_factor_kl(p: &Tensor, q: &Tensor) -> Tensor {
    (p * ((p + 1e-10).log() - (q + 1e-10).log())).sum_dim_intlist(-1, false, Kind::Float)
}

/// Losses of one bridge update.
#[derive(Clone, Copy, Debug, Default)]
pub struct BridgeStats {
    pub loss: f64,
    pub endpoint_kl: f64,
    pub path_kl: f64,
    pub distill: f64,
    /// Fraction of (problem, factor) pairs whose exact solve converged (the confidence gate; NaN
    /// on an update without the teacher, see `BridgeConfig::teacher_every`).
    pub exact_converged: f64,
}

/// The bridge with its variables and optimiser.
pub struct BridgeTrainer {
    pub vs: nn::VarStore,
    pub bridge: AmortizedBridge,
    opt: nn::Optimizer,
    pub step: u64,
}

impl BridgeTrainer {
    /// A fresh bridge on `device`.
    pub fn new(cfg: &BridgeConfig, device: Device) -> Result<BridgeTrainer, tch::TchError> {
        let vs = nn::VarStore::new(device);
        let bridge = AmortizedBridge::new(&vs.root(), cfg);
        let opt = nn::Adam::default().build(&vs, cfg.lr)?;
        Ok(BridgeTrainer { vs, bridge, opt, step: 0 })
    }

    /// One update with epistemic counterfactuals (SPEC §4 training): KL(b_n ‖ b̂_n) + λ·path KL
    /// + distillation to the exact bridge's gauge-fixed log ψ where the exact solve converged.
    pub fn train_step(&mut self, wm: &WorldModel, batch: &ObsTensors) -> BridgeStats {
        let cfg = self.bridge.cfg.clone();
        let (rollout, bn) = tch::no_grad(|| {
            let b0 = wm.belief(&batch.ego);
            (reference_rollout(wm, &b0, &batch.plan), wm.belief(&batch.leader))
        });
        let pot = self.bridge.forward(&rollout, &batch.plan, &batch.pose);
        let (tilted, marginals) = tilt(&rollout, &pot);
        let endpoint = factor_kl(&bn, marginals.last().unwrap());
        let path = path_kl(&marginals, &tilted, &rollout.kernels).mean(Kind::Float);
        // teacher: the exact bridge between b_0 and b_n on the same kernels, every
        // `teacher_every` updates (the first one included)
        let teach = self.step.is_multiple_of(cfg.teacher_every.max(1) as u64);
        let exact = tch::no_grad(|| {
            teach.then(|| {
                sinkhorn::solve(&rollout.kernels, &rollout.beliefs[0], &bn, cfg.exact_tol, cfg.exact_max_iter)
                    .ok()
            })
        });
        let (distill, converged) = match exact {
            Some(Some(sol)) => {
                let mask = sol.converged.to_kind(Kind::Float).unsqueeze(-1); // [B, N, 1]
                let targets = gauge_fixed(&sol.log_psi[1..]);
                let preds: Vec<Tensor> =
                    (1..marginals.len() as i64).map(|t| pot.log_psi.select(1, t)).collect();
                let preds = gauge_fixed(&preds);
                let mut total = Tensor::zeros([], (Kind::Float, batch.plan.device()));
                for (p, t) in preds.iter().zip(&targets) {
                    let t = t.to_kind(Kind::Float).detach();
                    let ok = t.isfinite().to_kind(Kind::Float) * &mask;
                    let diff = (p - t.nan_to_num(0.0, 0.0, 0.0)) * &ok;
                    total += diff.square().sum(Kind::Float) / ok.sum(Kind::Float).clamp_min(1.0);
                }
                (
                    total / preds.len() as f64,
                    sol.converged.to_kind(Kind::Float).mean(Kind::Float).double_value(&[]),
                )
            }
            Some(None) => (Tensor::zeros([], (Kind::Float, batch.plan.device())), 0.0),
            None => (Tensor::zeros([], (Kind::Float, batch.plan.device())), f64::NAN),
        };
        let loss = &endpoint + cfg.path_weight * &path + cfg.distill_weight * &distill;
        self.opt.backward_step_clip_norm(&loss, 10.0);
        self.step += 1;
        BridgeStats {
            loss: loss.double_value(&[]),
            endpoint_kl: endpoint.double_value(&[]),
            path_kl: path.double_value(&[]),
            distill: distill.double_value(&[]),
            exact_converged: converged,
        }
    }
}

/// Every intermediate of one batch of perspective shifts, as [`perspective_shift_trace`] computes
/// them: what Fig. 2(a) draws.
pub struct ShiftTrace {
    /// The reference rollout: kernels K_t and beliefs b_0..b_n, b_0 = q(s | ego view) [B, N, K].
    pub rollout: Rollout,
    /// Φ_SB's outputs on it.
    pub potentials: Potentials,
    /// The tilted kernels T̄_t, n × [B, N, K, K].
    pub kernels: Vec<Tensor>,
    /// b̂_0..b̂_n, n+1 × [B, N, K]: b̂_0 = b_0 and b̂_n the estimate b̂_i.
    pub marginals: Vec<Tensor>,
}

/// Φ_SB at decision time with every intermediate (no gradient). `ego`: [B, vs, vs] i64 ids;
/// `plan`: [B, n] i64; `pose`: [B, POSE_DIM].
pub fn perspective_shift_trace(
    wm: &WorldModel,
    bridge: &AmortizedBridge,
    ego: &Tensor,
    plan: &Tensor,
    pose: &Tensor,
) -> ShiftTrace {
    tch::no_grad(|| {
        let b0 = wm.belief(ego); // [B, N, K]
        let rollout = reference_rollout(wm, &b0, plan);
        let potentials = bridge.forward(&rollout, plan, pose);
        let (kernels, marginals) = tilt(&rollout, &potentials);
        ShiftTrace { rollout, potentials, kernels, marginals }
    })
}

/// Φ_SB at decision time: b̂_n for a batch (no gradient).
pub fn perspective_shift(
    wm: &WorldModel,
    bridge: &AmortizedBridge,
    ego: &Tensor,
    plan: &Tensor,
    pose: &Tensor,
) -> Tensor {
    perspective_shift_trace(wm, bridge, ego, plan, pose).marginals.pop().expect("b̂_0 at least")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rollouts::Rollouts;
    use crate::world_model::{WorldModelConfig, WorldModelTrainer};

    const CPU: Device = Device::Cpu;

    fn wm_config() -> WorldModelConfig {
        WorldModelConfig { hidden: 64, attn_dim: 16, trans_hidden: 32, ..Default::default() }
    }

    fn bridge_config() -> BridgeConfig {
        BridgeConfig { hidden: 32, attn_dim: 16, ..Default::default() }
    }

    /// `m` experience tuples of the default person-following task.
    fn data(m: usize, seed: u64) -> Rollouts {
        Rollouts::collect(gridworld::task::PersonFollowingConfig::default(), m, seed, 0.5)
    }

    fn max_abs(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    /// Asserts `p` is non-negative and sums to one along its last dim.
    fn assert_distributions(p: &Tensor, what: &str) {
        assert!(p.min().double_value(&[]) >= 0.0, "{what} has negative entries");
        let sums = p.sum_dim_intlist(-1, false, p.kind());
        let err = (sums - 1.0).abs().max().double_value(&[]);
        assert!(err < 1e-5, "{what} does not sum to 1 (off by {err})");
    }

    /// Potentials with given log ψ̂ and gate (φ̂ and the attention are not read by `tilt`).
    fn potentials(log_psi: Tensor, gate: Tensor) -> Potentials {
        let (b, steps) = (log_psi.size()[0], log_psi.size()[1]);
        let opts = (log_psi.kind(), log_psi.device());
        Potentials {
            log_phi: log_psi.zeros_like(),
            log_psi,
            gate,
            time_attention: Tensor::full([b, steps, steps], 1.0 / steps as f64, opts),
        }
    }

    #[test]
    fn tilt_is_row_stochastic_reduces_to_the_reference_and_follows_the_doob_formula() {
        let _rng = crate::pyref::torch_rng();
        tch::manual_seed(1);
        let wm = WorldModelTrainer::new(&wm_config(), CPU).unwrap();
        let r = data(64, 1);
        let idx: Vec<usize> = (0..6).collect();
        let bb = r.tensors(&idx, CPU);
        let rollout = tch::no_grad(|| reference_rollout(&wm.model, &wm.model.belief(&bb.ego), &bb.plan));
        let (b, n, nf, k) = (6, 8, 8, 8);
        let opts = (Kind::Float, CPU);

        // any ψ̂ and gate: row-stochastic kernels, marginals are distributions starting at b_0
        let pot = potentials(Tensor::randn([b, n + 1, nf, k], opts) * 3.0, Tensor::rand([b, nf], opts));
        let (kernels, marginals) = tilt(&rollout, &pot);
        assert_eq!((kernels.len(), marginals.len()), (n as usize, n as usize + 1));
        for (t, (tk, m)) in kernels.iter().zip(&marginals[1..]).enumerate() {
            assert_eq!(tk.size(), vec![b, nf, k, k]);
            assert_eq!(m.size(), vec![b, nf, k]);
            assert_distributions(tk, &format!("tilted kernel {t}"));
            assert_distributions(m, &format!("marginal {}", t + 1));
        }
        assert!(marginals[0].equal(&rollout.beliefs[0]));

        // gate 0: no tilt at all, whatever ψ̂
        let pot0 = potentials(pot.log_psi.shallow_clone(), Tensor::zeros([b, nf], opts));
        let (k0, m0) = tilt(&rollout, &pot0);
        assert_eq!((k0.len(), m0.len()), (rollout.kernels.len(), rollout.beliefs.len()));
        for (t, (got, want)) in k0.iter().zip(&rollout.kernels).enumerate() {
            let err = max_abs(got, want);
            assert!(err < 1e-6, "gate 0: kernel {t} differs from the reference by {err}");
        }
        for (t, (got, want)) in m0.iter().zip(&rollout.beliefs).enumerate() {
            let err = max_abs(got, want);
            assert!(err < 1e-6, "gate 0: marginal {t} differs from the reference rollout by {err}");
        }

        // gate 1, ψ̂_s = v^s with v_y = y + 1: step t must use ψ̂_{t+1} (not ψ̂_t)
        let v: Vec<f64> = (1..=k).map(|y| y as f64).collect();
        let log_v = Tensor::from_slice(&v).log().to_kind(Kind::Float); // [K]
        let s = Tensor::arange(n + 1, opts).view([1, n + 1, 1, 1]);
        let pot1 =
            potentials((s * log_v).expand([b, n + 1, nf, k], false).contiguous(), pot0.gate.ones_like());
        let (k1, _) = tilt(&rollout, &pot1);
        let (t, bi, j, x) = (2usize, 3, 4, 5);
        let row: Vec<f64> =
            Vec::try_from(rollout.kernels[t].get(bi).get(j).get(x).to_kind(Kind::Double)).unwrap();
        let got: Vec<f64> = Vec::try_from(k1[t].get(bi).get(j).get(x).to_kind(Kind::Double)).unwrap();
        let psi: Vec<f64> = v.iter().map(|vy| vy.powi(t as i32 + 1)).collect();
        let z: f64 = row.iter().zip(&psi).map(|(kxy, p)| kxy * p).sum();
        for y in 0..k as usize {
            let want = row[y] * psi[y] / z;
            assert!((got[y] - want).abs() < 1e-6, "T̄_{t}({y}|{x}) = {}, by hand {want}", got[y]);
        }
    }

    #[test]
    fn tilt_with_the_exact_potentials_hits_the_endpoint() {
        let _rng = crate::pyref::torch_rng();
        tch::manual_seed(2);
        let wm = WorldModelTrainer::new(&wm_config(), CPU).unwrap();
        let r = data(200, 2);
        let idx: Vec<usize> = (0..200).step_by(25).collect();
        let bb = r.tensors(&idx, CPU);
        let (rollout, bn) = tch::no_grad(|| {
            (reference_rollout(&wm.model, &wm.model.belief(&bb.ego), &bb.plan), wm.model.belief(&bb.leader))
        });
        // the untrained kernels' rows barely depend on x, so K_0⋯K_7 is nearly rank one and the
        // exact solve would be done after one iteration: perturb them per row
        let noise: Vec<Tensor> =
            rollout.kernels.iter().map(|kt| Tensor::randn(kt.size(), (Kind::Float, CPU)) * 3.0).collect();
        for (kind, tol, bound) in [(Kind::Float, 1e-6, 1e-4), (Kind::Double, 1e-12, 1e-9)] {
            let kernels: Vec<Tensor> = rollout
                .kernels
                .iter()
                .zip(&noise)
                .map(|(kt, e)| (kt.to_kind(kind).log() + e.to_kind(kind)).softmax(-1, kind))
                .collect();
            // renormalised in this precision: the solver rescales b_n to b_0's mass, so f32 softmax
            // round-off would otherwise show up as an endpoint error of ~1e-7
            let unit = |b: &Tensor| {
                let b = b.to_kind(kind);
                &b / b.sum_dim_intlist(-1, true, kind)
            };
            let (b0, bn) = (unit(&rollout.beliefs[0]), unit(&bn));
            let sol = sinkhorn::solve(&kernels, &b0, &bn, tol, 10_000).unwrap();
            assert!(sol.converged.all().int64_value(&[]) == 1, "{kind:?}: residual {}", sol.residual);
            let exact = Rollout { beliefs: sinkhorn::push_forward(&kernels, &b0), kernels };
            let gap = max_abs(exact.beliefs.last().unwrap(), &bn);
            assert!(gap > 0.1, "the reference rollout already ends near b_n ({gap}): the test is vacuous");
            let gate = Tensor::ones([idx.len() as i64, 8], (kind, CPU));
            let pot = potentials(Tensor::stack(&sol.log_psi, 1), gate); // [B, n+1, N, K]
            let (tilted, marginals) = tilt(&exact, &pot);
            assert_eq!(marginals.last().unwrap().kind(), kind);
            let err = max_abs(marginals.last().unwrap(), &bn);
            assert!(err < bound, "{kind:?}: the tilt with exact ψ ends {err} away from b_n");
            for t in 0..tilted.len() {
                let err = max_abs(&tilted[t], &sol.kernels[t]);
                assert!(err < bound, "{kind:?}: tilted kernel {t} is {err} from the Doob transform");
                let err = max_abs(&marginals[t + 1], &sol.marginals[t + 1]);
                assert!(err < bound, "{kind:?}: marginal {} is {err} from the bridge's", t + 1);
            }
        }
    }

    #[test]
    fn without_pose_tokens_the_bridge_reads_the_plan_and_b0_only() {
        let _rng = crate::pyref::torch_rng();
        tch::manual_seed(4);
        let wm = WorldModelTrainer::new(&wm_config(), CPU).unwrap();
        let r = data(64, 4);
        let bb = r.tensors(&(0..6).collect::<Vec<_>>(), CPU);
        let rollout = tch::no_grad(|| reference_rollout(&wm.model, &wm.model.belief(&bb.ego), &bb.plan));
        let moved = bb.pose.flip([0]); // other rows' poses
        assert!(!moved.equal(&bb.pose), "the test needs poses that differ");
        let psi = |cfg: &BridgeConfig, pose: &Tensor| {
            tch::manual_seed(5);
            let bridge = BridgeTrainer::new(cfg, CPU).unwrap();
            tch::no_grad(|| bridge.bridge.forward(&rollout, &bb.plan, pose).log_psi)
        };
        let with = bridge_config();
        let without = BridgeConfig { pose_tokens: false, ..bridge_config() };
        assert!(!psi(&with, &bb.pose).equal(&psi(&with, &moved)), "pose tokens: the pose must matter");
        assert!(
            psi(&without, &bb.pose).equal(&psi(&without, &moved)),
            "no pose tokens: the pose must not matter"
        );
        assert_ne!(with.arch(), without.arch(), "the two are different architectures");
        assert!(with.arch().ends_with("pose=8") && without.arch().ends_with("pose=0"));
    }

    #[test]
    fn forward_gives_log_potentials_gates_and_attention_of_the_right_shapes() {
        let _rng = crate::pyref::torch_rng();
        tch::manual_seed(3);
        let wm = WorldModelTrainer::new(&wm_config(), CPU).unwrap();
        let bridge = BridgeTrainer::new(&bridge_config(), CPU).unwrap();
        let r = data(64, 3);
        let idx: Vec<usize> = (0..5).collect();
        let bb = r.tensors(&idx, CPU);
        // the configured horizon (8) and a shorter plan (3)
        for n in [8, 3] {
            let plan = bb.plan.narrow(1, 0, n);
            let rollout = tch::no_grad(|| reference_rollout(&wm.model, &wm.model.belief(&bb.ego), &plan));
            let pot = bridge.bridge.forward(&rollout, &plan, &bb.pose);
            for (name, lp) in [("log ψ̂", &pot.log_psi), ("log φ̂", &pot.log_phi)] {
                assert_eq!(lp.size(), vec![5, n + 1, 8, 8], "{name}");
                assert!(lp.isfinite().all().int64_value(&[]) == 1, "{name} is not finite");
                assert_distributions(&lp.exp(), name);
            }
            assert_eq!(pot.gate.size(), vec![5, 8]);
            let (lo, hi) = (pot.gate.min().double_value(&[]), pot.gate.max().double_value(&[]));
            assert!((0.0..=1.0).contains(&lo) && (0.0..=1.0).contains(&hi), "gate in [{lo}, {hi}]");
            assert_eq!(pot.time_attention.size(), vec![5, n + 1, n + 1]);
            assert_distributions(&pot.time_attention, "time attention");
            assert!(pot.log_psi.requires_grad() && pot.gate.requires_grad(), "forward must be trainable");
        }
    }

    #[test]
    fn training_on_a_fixed_batch_reduces_the_endpoint_kl() {
        let _rng = crate::pyref::torch_rng();
        tch::manual_seed(4);
        let wm = WorldModelTrainer::new(&wm_config(), CPU).unwrap();
        let r = data(300, 4);
        let idx: Vec<usize> = (0..300).step_by(20).collect();
        let bb = r.tensors(&idx, CPU);
        // the teacher on every third update (the first one included)
        let cfg = BridgeConfig { teacher_every: 3, ..bridge_config() };
        let mut bridge = BridgeTrainer::new(&cfg, CPU).unwrap();
        let stats: Vec<BridgeStats> = (0..100).map(|_| bridge.train_step(&wm.model, &bb)).collect();
        assert_eq!(bridge.step, 100);
        for (i, s) in stats.iter().enumerate() {
            assert!(
                s.loss.is_finite() && s.endpoint_kl >= 0.0 && s.path_kl >= -1e-6 && s.distill >= 0.0,
                "{s:?}"
            );
            if i % 3 == 0 {
                assert!((0.0..=1.0).contains(&s.exact_converged), "update {i}: {s:?}");
            } else {
                assert!(s.exact_converged.is_nan() && s.distill == 0.0, "update {i} has no teacher: {s:?}");
            }
        }
        let first = stats[0].endpoint_kl;
        let last: f64 = stats[90..].iter().map(|s| s.endpoint_kl).sum::<f64>() / 10.0;
        assert!(last < 0.25 * first, "endpoint KL {first} -> {last} (mean of the last 10)");
    }

    #[test]
    fn perspective_shift_is_the_last_tilted_marginal_without_gradient() {
        let _rng = crate::pyref::torch_rng();
        tch::manual_seed(5);
        let wm = WorldModelTrainer::new(&wm_config(), CPU).unwrap();
        let bridge = BridgeTrainer::new(&bridge_config(), CPU).unwrap();
        let r = data(64, 5);
        let idx: Vec<usize> = (10..17).collect();
        let bb = r.tensors(&idx, CPU);
        let got = perspective_shift(&wm.model, &bridge.bridge, &bb.ego, &bb.plan, &bb.pose);
        let rollout = reference_rollout(&wm.model, &wm.model.belief(&bb.ego), &bb.plan);
        let (_, marginals) = tilt(&rollout, &bridge.bridge.forward(&rollout, &bb.plan, &bb.pose));
        let want = marginals.last().unwrap();
        assert!(want.requires_grad(), "the comparison path should carry a gradient");
        assert!(!got.requires_grad(), "perspective_shift must not build a graph");
        assert_eq!(got.size(), vec![7, 8, 8]);
        let err = max_abs(&got, want);
        assert!(err < 1e-6, "perspective_shift differs from tilt(reference_rollout, forward) by {err}");
        // and it is not the untilted reference endpoint
        assert!(max_abs(&got, rollout.beliefs.last().unwrap()) > 1e-6);
    }
}
