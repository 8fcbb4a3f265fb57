//! The influence-augmented local model as discrete VAEs (SPEC §3, paper §3.1).
//!
//! ```text
//! o (ego ids, one-hot 11/cell) ─q(c|o)→ c (C×F) ─q(s|c)→ s (N×K) ─p(o|s)→ ô (per-cell id logits)
//!                                                     s, a ─Ṫ→ s' (N×K logits)
//! ```
//!
//! Ṫ is "local, influence-naive": N learned next-factor queries cross-attend, with α-entmax
//! (α = 1.5), over the N input-factor embeddings and one action embedding. Entmax gives exact zeros,
//! so the attention matrix (N × (N+1)) reads as the parent sets of a factored 2DBN.
//! `WorldModel` is the networks; `WorldModelTrainer` owns the variables, the optimiser and the
//! temperature schedule, and runs one update per `train_step`.

use tch::nn::{self, Module, OptimizerConfig};
use tch::{Device, Kind, Tensor};

use crate::entmax::entmax;
use crate::gumbel::{gumbel_softmax, kl_to_uniform, one_hot_argmax};
pub use config::WorldModelConfig;

/// Object classes per cell (MiniGrid ids 0..=10), as a tensor dimension.
const NUM_KINDS: i64 = obs::NUM_KINDS as i64;

/// Two-hidden-layer ReLU MLP (variables `l1`, `l2`, `l3` under its path).
#[derive(Debug)]
pub struct Mlp {
    l1: nn::Linear,
    l2: nn::Linear,
    l3: nn::Linear,
}

impl nn::Module for Mlp {
    fn forward(&self, x: &Tensor) -> Tensor {
        self.l3.forward(&self.l2.forward(&self.l1.forward(x).relu()).relu())
    }
}

fn mlp(p: nn::Path, i: i64, h: i64, o: i64) -> Mlp {
    Mlp {
        l1: nn::linear(&p / "l1", i, h, Default::default()),
        l2: nn::linear(&p / "l2", h, h, Default::default()),
        l3: nn::linear(&p / "l3", h, o, Default::default()),
    }
}

/// The belief-independent parts of Ṫ's kernels ([`TransitionModel::kernel_consts`]); H is
/// `trans_hidden`, A the number of actions.
#[derive(Debug)]
pub struct KernelConsts {
    /// A factor token's key and W_1c·value per unit of belief on class x: [K, d + H].
    m_ku: Tensor,
    /// The same for factor j's token without belief (bias and position): [N, d + H].
    c_ku: Tensor,
    /// The action token's key and W_1c·value per action: [A, d + H].
    a_ku: Tensor,
    /// Queries / √d: [N, d].
    q_scaled: Tensor,
    /// own[j, x] (query j against factor j set to class x) at m = j, else 0: [1, N, K, N+1].
    own_diag: Tensor,
    /// 1 at m = j, else 0, and its complement: [1, N, 1, N+1].
    diag: Tensor,
    not_diag: Tensor,
    /// W_1c·value of factor j set to class x: [1, N, K, H].
    rep_u: Tensor,
    /// W_1q q_j + b_1: [1, N, 1, H].
    out_q: Tensor,
}

/// The local transition Ṫ(s' | s, a) with entmax cross-attention.
#[derive(Debug)]
pub struct TransitionModel {
    factor_in: nn::Linear,
    factor_pos: Tensor,
    action: nn::Embedding,
    queries: Tensor,
    key: nn::Linear,
    value: nn::Linear,
    out: Mlp,
    /// W [N, K, K] of the skip term, when on.
    skip: Option<Tensor>,
    n: i64,
    k: i64,
    d: i64,
    alpha: f64,
    /// Temperature of the beliefs Ṫ's predictions are turned into (the decision-time τ: the
    /// final training τ unless `decision_tau` says otherwise).
    tau: f64,
}

impl TransitionModel {
    fn new(p: nn::Path, cfg: &WorldModelConfig) -> TransitionModel {
        let d = cfg.attn_dim;
        let init = nn::Init::Randn { mean: 0.0, stdev: 0.1 };
        TransitionModel {
            factor_in: nn::linear(&p / "factor_in", cfg.k, d, Default::default()),
            factor_pos: p.var("factor_pos", &[cfg.n, d], init),
            action: nn::embedding(&p / "action", cfg.num_actions, d, Default::default()),
            queries: p.var("queries", &[cfg.n, d], init),
            key: nn::linear(&p / "key", d, d, Default::default()),
            value: nn::linear(&p / "value", d, d, Default::default()),
            out: mlp(&p / "out", 2 * d, cfg.trans_hidden, cfg.k),
            skip: cfg.skip.then(|| {
                let eye = Tensor::eye(cfg.k, (Kind::Float, p.device())) * cfg.skip_init;
                p.var_copy("skip", &eye.unsqueeze(0).repeat([cfg.n, 1, 1]))
            }),
            n: cfg.n,
            k: cfg.k,
            d,
            alpha: cfg.alpha,
            tau: cfg.decision_tau(),
        }
    }

    /// The belief of Ṫ's prediction from its logits [..., K]: the tempered, uniform-mixed softmax
    /// the training samples and the encoder's beliefs are (see [`belief_of_logits`]).
    pub fn predicted(&self, logits: &Tensor) -> Tensor {
        belief_of_logits(logits, self.tau)
    }

    /// Next-state logits and the attention matrix (the learned 2DBN parents; column N is the
    /// action). `s`: [B, N, K] (samples or beliefs), `a`: [B] i64.
    pub fn forward(&self, s: &Tensor, a: &Tensor) -> (Tensor, Tensor) {
        let b = s.size()[0];
        let tokens = self.factor_in.forward(s) + &self.factor_pos; // [B, N, d]
        let act = self.action.forward(a).unsqueeze(1); // [B, 1, d]
        let tokens = Tensor::cat(&[tokens, act], 1); // [B, N+1, d]
        let keys = self.key.forward(&tokens); // [B, N+1, d]
        let values = self.value.forward(&tokens); // [B, N+1, d]
        let q = self.queries.unsqueeze(0).expand([b, self.n, self.d], false); // [B, N, d]
        let scores = q.matmul(&keys.transpose(1, 2)) / (self.d as f64).sqrt(); // [B, N, N+1]
        let attn = entmax(&scores, self.alpha, -1); // [B, N, N+1], exact zeros
        let ctx = attn.matmul(&values); // [B, N, d]
        let mut logits = self.out.forward(&Tensor::cat(&[q, ctx], -1)); // [B, N, K]
        if let Some(w) = &self.skip {
            // Σ_x s_j(x)·W_j[x, ·]. The input is detached: through the skip path alone the
            // transition loss would pull the code towards a constant (which "persists" perfectly;
            // measured: short runs collapsed), so only W learns from it.
            logits += s.detach().unsqueeze(-2).matmul(&w.unsqueeze(0)).squeeze_dim(-2);
        }
        (logits, attn)
    }

    /// Mean-field reference kernels (SPEC §4): `K[b, j, x, y]` = Ṫ's predicted belief of factor j
    /// (as [`TransitionModel::predicted`]) when factor j is x and every other factor is at the
    /// belief `belief[b]`. `belief`: [B, N, K]; `a`: [B]. Returns [B, N, K, K], rows summing to one.
    /// With the skip term, row x of factor j adds W_j[x, ·] to its logits.
    ///
    /// Only query j's output is needed for factor j, and replacing input factor j changes only key
    /// and value j, so this evaluates B·N·K query outputs instead of B·N·K full Ṫ outputs.
    pub fn kernels(&self, belief: &Tensor, a: &Tensor) -> Tensor {
        self.kernels_with(&self.kernel_consts(), belief, a)
    }

    /// What [`TransitionModel::kernels`] needs that does not depend on the belief or the action:
    /// compute it once per rollout ([`crate::bridge::reference_rollout`]) and pass it to
    /// [`TransitionModel::kernels_with`] at every step.
    ///
    /// Everything from a factor's belief to its key and to its value's contribution to the first
    /// layer of `out` is affine: token_j = W_f b_j + b_f + pos_j, key = W_k token + b_k, and the
    /// context enters `out`'s first layer only through W_1c·ctx = Σ_m attn_m · W_1c v_m. So the
    /// products W_k W_f and W_1c W_v W_f are folded here, the query half of `out`'s first layer
    /// (W_1q q_j + b_1, no batch dependence) is precomputed, and a step does one small matmul from
    /// the belief instead of three linears over [B, N, K, 2d] (the same function up to float
    /// rounding; tested against the literal Ṫ).
    pub fn kernel_consts(&self) -> KernelConsts {
        let (n, k, d) = (self.n, self.k, self.d);
        let opts = (self.queries.kind(), self.queries.device());
        let (wf, bf) = (&self.factor_in.ws, self.factor_in.bs.as_ref().expect("factor_in has a bias")); // [d, K], [d]
        let (wk, bk) = (&self.key.ws, self.key.bs.as_ref().expect("key has a bias")); // [d, d], [d]
        let (wv, bv) = (&self.value.ws, self.value.bs.as_ref().expect("value has a bias"));
        let w1 = &self.out.l1.ws; // [H, 2d]: the query half, then the context half
        let b1 = self.out.l1.bs.as_ref().expect("out.l1 has a bias"); // [H]
        let (w1q, w1c) = (w1.narrow(1, 0, d), w1.narrow(1, d, d)); // [H, d] each
        let tok0 = bf + &self.factor_pos; // [N, d]: a factor token without its belief
        let to_ku = |t: &Tensor| {
            // a token's key and W_1c·value: [.., d + H]
            Tensor::cat(&[t.matmul(&wk.tr()) + bk, (t.matmul(&wv.tr()) + bv).matmul(&w1c.tr())], -1)
        };
        let lin_k = wf.tr().matmul(&wk.tr()); // [K, d]
        let lin_u = wf.tr().matmul(&wv.tr()).matmul(&w1c.tr()); // [K, H]
        let m_ku = Tensor::cat(&[lin_k, lin_u], -1); // [K, d + H]
        let c_ku = to_ku(&tok0); // [N, d + H]
        let a_ku = to_ku(&self.action.ws); // [A, d + H]
        let rep = m_ku.unsqueeze(0) + c_ku.unsqueeze(1); // [N, K, d + H]: factor j set to class x
        let q_scaled = &self.queries / (d as f64).sqrt(); // [N, d]
        let own = (q_scaled.unsqueeze(1) * rep.narrow(-1, 0, d)).sum_dim_intlist(-1, false, Kind::Float); // [N, K]
        let diag =
            Tensor::cat(&[Tensor::eye(n, opts), Tensor::zeros([n, 1], opts)], -1).view([1, n, 1, n + 1]); // m = j
        KernelConsts {
            own_diag: own.view([1, n, k, 1]) * &diag, // [1, N, K, N+1]
            not_diag: 1.0 - &diag,
            diag,
            rep_u: rep.narrow(-1, d, w1.size()[0]).unsqueeze(0), // [1, N, K, H]
            out_q: (self.queries.matmul(&w1q.tr()) + b1).view([1, n, 1, -1]), // [1, N, 1, H]
            m_ku,
            c_ku,
            a_ku,
            q_scaled,
        }
    }

    /// [`TransitionModel::kernels`] with the belief-independent parts given.
    pub fn kernels_with(&self, c: &KernelConsts, belief: &Tensor, a: &Tensor) -> Tensor {
        let (b, n, k, d) = (belief.size()[0], self.n, self.k, self.d);
        let ku = belief.matmul(&c.m_ku) + &c.c_ku; // [B, N, d + H]
        let ku_a = c.a_ku.index_select(0, a).unsqueeze(1); // [B, 1, d + H]
        let ku = Tensor::cat(&[ku, ku_a], 1); // [B, N+1, d + H]
        let h = ku.size()[2] - d;
        let (keys, u) = (ku.narrow(2, 0, d), ku.narrow(2, d, h)); // [B, N+1, d], [B, N+1, H]
        let base = c.q_scaled.matmul(&keys.transpose(1, 2)); // [B, N, N+1]
        // scores[b, j, x, m]: base[b, j, m], except m = j where it is own[j, x]
        let scores = c.own_diag.addcmul(&base.unsqueeze(2), &c.not_diag); // [B, N, K, N+1]
        let attn = entmax(&scores, self.alpha, -1); // [B, N, K, N+1]
        // out's first layer: W_1q q_j + b_1 + Σ_{m≠j} attn_m W_1c v_m + attn_jj W_1c v_rep(j, x)
        let off = (&attn * &c.not_diag).view([b, n * k, n + 1]).matmul(&u).view([b, n, k, h]); // [B, N, K, H]
        let own = (&attn * &c.diag).sum_dim_intlist(-1, true, Kind::Float); // [B, N, K, 1]
        let h1 = (off + &c.out_q).addcmul(&own, &c.rep_u).relu(); // [B, N, K, H]
        let mut logits = self.out.l3.forward(&self.out.l2.forward(&h1).relu()); // [B, N, K, K]
        if let Some(w) = &self.skip {
            logits += w.unsqueeze(0);
        }
        self.predicted(&logits) // [B, N, K, K]
    }

    /// [`TransitionModel::kernels`] the slow, literal way: one full transition per (b, j, x); the
    /// test's reference.
    #[cfg(test)]
    fn kernels_naive(&self, belief: &Tensor, a: &Tensor) -> Tensor {
        let (b, n, k) = (belief.size()[0], self.n, self.k);
        let eye = Tensor::eye(k, (belief.kind(), belief.device())); // [K, K]
        // inputs[b, j, x] = belief[b] with factor j replaced by one-hot x: [B, N, K, N, K]
        let base = belief.view([b, 1, 1, n, k]).expand([b, n, k, n, k], false);
        let factor = Tensor::eye(n, (belief.kind(), belief.device())).view([1, n, 1, n, 1]); // selects j
        let onehot = eye.view([1, 1, k, 1, k]);
        let inputs: Tensor = &base * (1.0 - &factor) + onehot * &factor; // [B, N, K, N, K]
        let acts = a.view([b, 1]).expand([b, n * k], false).reshape([-1]);
        let (logits, _) = self.forward(&inputs.reshape([b * n * k, n, k]), &acts);
        let next = self.predicted(&logits).view([b, n, k, n, k]); // [B, j, x, N, K]
        // take factor j's own marginal: [B, N, K, K]
        let idx = Tensor::arange(n, (Kind::Int64, belief.device()))
            .view([1, n, 1, 1, 1])
            .expand([b, n, k, 1, k], false);
        next.gather(3, &idx, false).squeeze_dim(3)
    }
}

/// Encoder logits are kept in (−LOGIT_BOUND, LOGIT_BOUND) by a scaled tanh: unbounded logits
/// saturate the softmax within a few hundred updates on this data, its gradient vanishes and the
/// code collapses to a constant (measured: seed-dependent collapse without the bound).
const LOGIT_BOUND: f64 = 4.0;

fn bounded(x: &Tensor) -> Tensor {
    (x / LOGIT_BOUND).tanh() * LOGIT_BOUND
}

/// The discrete world model's networks.
#[derive(Debug)]
pub struct WorldModel {
    pub cfg: WorldModelConfig,
    obs_encoder: Mlp,
    state_encoder: Mlp,
    state_decoder: Mlp,
    obs_decoder: Mlp,
    pub transition: TransitionModel,
}

/// Object-id observations [B, vs, vs] (i64) from flat `[B, vs, vs, 3]` image bytes.
pub fn ids_from_images(images: &[u8], batch: i64, view_size: i64, device: Device) -> Tensor {
    Tensor::from_slice(images)
        .view([batch, view_size, view_size, 3])
        .select(3, 0)
        .to_kind(Kind::Int64)
        .to_device(device)
}

impl WorldModel {
    /// The networks under `p`.
    pub fn new(p: &nn::Path, cfg: &WorldModelConfig) -> WorldModel {
        let cells = cfg.cells();
        WorldModel {
            cfg: cfg.clone(),
            obs_encoder: mlp(p / "obs_encoder", cells * NUM_KINDS, cfg.hidden, cfg.c * cfg.f),
            state_encoder: mlp(p / "state_encoder", cfg.c * cfg.f, cfg.hidden, cfg.n * cfg.k),
            state_decoder: mlp(p / "state_decoder", cfg.n * cfg.k, cfg.hidden, cfg.c * cfg.f),
            obs_decoder: mlp(p / "obs_decoder", cfg.c * cfg.f, cfg.hidden, cells * NUM_KINDS),
            transition: TransitionModel::new(p / "transition", cfg),
        }
    }

    /// q(c|o) logits: [B, vs, vs] ids → [B, C, F].
    pub fn obs_logits(&self, ids: &Tensor) -> Tensor {
        let b = ids.size()[0];
        let x = ids.reshape([b, -1]).one_hot(NUM_KINDS).to_kind(Kind::Float).reshape([b, -1]);
        bounded(&self.obs_encoder.forward(&x)).view([b, self.cfg.c, self.cfg.f])
    }

    /// q(s|c) logits: [B, C, F] → [B, N, K].
    pub fn state_logits(&self, c: &Tensor) -> Tensor {
        let b = c.size()[0];
        bounded(&self.state_encoder.forward(&c.reshape([b, -1]))).view([b, self.cfg.n, self.cfg.k])
    }

    /// p(o|s) per-cell logits: [B, N, K] → [B, cells, 11].
    pub fn decode(&self, s: &Tensor) -> Tensor {
        let b = s.size()[0];
        let c = self.state_decoder.forward(&s.reshape([b, -1])).view([b, self.cfg.c, self.cfg.f]);
        let c = c.softmax(-1, Kind::Float).reshape([b, -1]);
        self.obs_decoder.forward(&c).view([b, self.cfg.cells(), NUM_KINDS])
    }

    /// The belief b = q(s|o) at decision time: [B, vs, vs] ids → [B, N, K] probabilities. It is
    /// the quantity Ṫ and the decoder were trained on: both coding stages as the training samples
    /// at the final temperature τ_end (or `decision_tau`), with their uniform mix and without noise
    /// ([`belief_of_logits`]). The reference rollout, the bridge, its target b_n = q(s|leader view)
    /// and the DQN all consume this, and the next-step accuracy is measured on it.
    pub fn belief(&self, ids: &Tensor) -> Tensor {
        let tau = self.cfg.decision_tau();
        let c = sample(&self.obs_logits(ids), tau, self.cfg.hard, false);
        belief_of_logits(&self.state_logits(&c), tau)
    }

    /// Decoded object ids of a belief [B, N, K] → [B, cells] (per-cell argmax of p(o | b)).
    pub fn decode_mode(&self, belief: &Tensor) -> Tensor {
        self.decode(belief).argmax(-1, false)
    }
}

/// One training batch of (o_t, a_t, o_{t+1}).
pub struct WorldModelBatch {
    /// [B, vs, vs] i64 object ids.
    pub obs: Tensor,
    /// [B] i64 follower actions.
    pub action: Tensor,
    /// [B, vs, vs] i64.
    pub next_obs: Tensor,
}

/// Losses and accuracies of one update.
#[derive(Clone, Copy, Debug, Default)]
pub struct WorldModelStats {
    pub loss: f64,
    pub recon: f64,
    pub prior_kl: f64,
    pub trans_kl: f64,
    pub next_recon: f64,
    pub tau: f64,
}

/// Held-out quality (SPEC issue 3 §3).
#[derive(Clone, Copy, Debug, Default)]
pub struct WorldModelEval {
    /// Cells where decode(mode q(s|o)) equals o.
    pub recon_acc: f64,
    /// Cells where decode(mode Ṫ(mode q(s|o_t), a_t)) equals o_{t+1}.
    pub next_acc: f64,
}

/// Class-weighted cross-entropy of per-cell logits [B, cells, 11] against ids [B, vs, vs]:
/// weights ∝ (1/frequency in the batch)^power (walls and empties dominate the views; power 0 is
/// plain cross-entropy).
fn weighted_ce(logits: &Tensor, ids: &Tensor, power: f64) -> Tensor {
    let target = ids.reshape([-1]);
    let counts = target.bincount::<Tensor>(None, NUM_KINDS).to_kind(Kind::Float) + 1.0;
    let w = (counts.sum(Kind::Float) / (&counts * NUM_KINDS as f64)).pow_tensor_scalar(power);
    let wt = w.index_select(0, &target); // [B*cells]
    let logp = logits.reshape([-1, NUM_KINDS]).log_softmax(-1, Kind::Float);
    let nll = -logp.gather(1, &target.unsqueeze(1), false).squeeze_dim(1);
    (nll * &wt).sum(Kind::Float) / wt.sum(Kind::Float)
}

/// Share of the uniform distribution mixed into training samples ("unimix", as DreamerV3): it keeps
/// the softmaxes out of saturation, where their gradients vanish and the code collapses.
const UNIMIX: f64 = 0.01;

/// The belief of logits [..., K] at temperature `tau`: softmax(logits/τ) with the training
/// samples' uniform mix, what [`sample`] gives without noise and without straight-through.
pub fn belief_of_logits(logits: &Tensor, tau: f64) -> Tensor {
    sample(logits, tau, false, false)
}

/// A relaxed categorical sample along the last dim: Gumbel-softmax with `noise`, else the
/// tempered softmax itself; straight-through one-hot with `hard`.
fn sample(logits: &Tensor, tau: f64, hard: bool, noise: bool) -> Tensor {
    if noise {
        gumbel_softmax(logits, tau, hard, -1)
    } else {
        let p = (logits / tau).softmax(-1, Kind::Float);
        let k = *logits.size().last().unwrap() as f64;
        let p = p * (1.0 - UNIMIX) + UNIMIX / k;
        if hard { crate::gumbel::straight_through(&p, -1) } else { p }
    }
}

/// The world model with its variables and optimiser.
pub struct WorldModelTrainer {
    pub vs: nn::VarStore,
    pub model: WorldModel,
    opt: nn::Optimizer,
    /// Updates done.
    pub step: u64,
}

impl WorldModelTrainer {
    /// A fresh model on `device`.
    pub fn new(cfg: &WorldModelConfig, device: Device) -> Result<WorldModelTrainer, tch::TchError> {
        let vs = nn::VarStore::new(device);
        let model = WorldModel::new(&vs.root(), cfg);
        let opt = nn::Adam::default().build(&vs, cfg.lr)?;
        Ok(WorldModelTrainer { vs, model, opt, step: 0 })
    }

    /// One update on (o_t, a_t, o_{t+1}) (SPEC §3 losses).
    pub fn train_step(&mut self, batch: &WorldModelBatch) -> WorldModelStats {
        let m = &self.model;
        let cfg = &m.cfg;
        let tau = cfg.tau.at(self.step);
        let c_logits = m.obs_logits(&batch.obs); // [B, C, F]
        let c = sample(&c_logits, tau, cfg.hard, cfg.noise);
        let s_logits = m.state_logits(&c); // [B, N, K]
        let s = sample(&s_logits, tau, cfg.hard, cfg.noise);
        let recon = weighted_ce(&m.decode(&s), &batch.obs, cfg.class_weight_power);
        let prior_kl = kl_to_uniform(&c_logits.softmax(-1, Kind::Float))
            + kl_to_uniform(&s_logits.softmax(-1, Kind::Float));
        // target: sg(q(s_{t+1} | o_{t+1}))
        let q_next = tch::no_grad(|| {
            let cn = one_hot_argmax(&m.obs_logits(&batch.next_obs), -1);
            m.state_logits(&cn).softmax(-1, Kind::Float)
        });
        let (t_logits, _) = m.transition.forward(&s, &batch.action); // [B, N, K]
        let log_p = t_logits.log_softmax(-1, Kind::Float);
        let trans_kl = (&q_next * ((&q_next + 1e-10).log() - &log_p))
            .sum_dim_intlist(-1, false, Kind::Float)
            .mean(Kind::Float);
        let s_next = sample(&t_logits, tau, cfg.hard, cfg.noise);
        let next_recon = weighted_ce(&m.decode(&s_next), &batch.next_obs, cfg.class_weight_power);
        let loss = &recon
            + cfg.beta * &prior_kl
            + cfg.trans_weight * &trans_kl
            + cfg.next_recon_weight * &next_recon;
        if cfg.lr_decay_steps > 0 {
            let p = (self.step as f64 / cfg.lr_decay_steps as f64).min(1.0);
            let lr = cfg.lr_final + 0.5 * (cfg.lr - cfg.lr_final) * (1.0 + (std::f64::consts::PI * p).cos());
            self.opt.set_lr(lr);
        }
        self.opt.backward_step_clip_norm(&loss, 10.0);
        self.step += 1;
        WorldModelStats {
            loss: loss.double_value(&[]),
            recon: recon.double_value(&[]),
            prior_kl: prior_kl.double_value(&[]),
            trans_kl: trans_kl.double_value(&[]),
            next_recon: next_recon.double_value(&[]),
            tau,
        }
    }

    /// Reconstruction and next-step accuracy on a held-out batch.
    pub fn evaluate(&self, batch: &WorldModelBatch) -> WorldModelEval {
        tch::no_grad(|| {
            let m = &self.model;
            let b = batch.obs.size()[0];
            let belief = m.belief(&batch.obs);
            let recon = m.decode_mode(&belief).eq_tensor(&batch.obs.reshape([b, -1]));
            let (t_logits, _) = m.transition.forward(&belief, &batch.action);
            let next =
                m.decode_mode(&m.transition.predicted(&t_logits)).eq_tensor(&batch.next_obs.reshape([b, -1]));
            WorldModelEval {
                recon_acc: recon.to_kind(Kind::Float).mean(Kind::Float).double_value(&[]),
                next_acc: next.to_kind(Kind::Float).mean(Kind::Float).double_value(&[]),
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rollouts::Rollouts;

    #[test]
    fn overrides_set_fields_and_reject_typos_and_wrong_types() {
        let set = |o: &[&str]| {
            let o: Vec<String> = o.iter().map(|s| s.to_string()).collect();
            WorldModelConfig::default().with_overrides(&o)
        };
        let c = set(&["trans_weight=0.3", "trans_hidden=128", "hard=true"]).unwrap();
        assert_eq!((c.trans_weight, c.trans_hidden, c.hard), (0.3, 128, true));
        assert_eq!(c.hidden, WorldModelConfig::default().hidden);
        let e = set(&["trans_wieght=0.3"]).unwrap_err().to_string();
        assert!(e.contains("trans_wieght") && e.contains("no such key") && e.contains("trans_weight"), "{e}");
        assert!(set(&["trans_hidden=wide"]).is_err());
        assert!(set(&["trans_weight"]).unwrap_err().to_string().contains("key=value"));
        assert_eq!(set(&["tau.end=0.25"]).unwrap().tau.end, 0.25);
    }

    fn small() -> WorldModelConfig {
        WorldModelConfig { hidden: 64, attn_dim: 16, ..WorldModelConfig::default() }
    }

    #[test]
    fn kernels_are_the_mean_field_marginals_and_row_stochastic() {
        let _rng = crate::pyref::torch_rng();
        tch::manual_seed(3);
        let t = WorldModelTrainer::new(&small(), Device::Cpu).unwrap();
        let tm = &t.model.transition;
        let belief = Tensor::randn([5, 8, 8], (Kind::Float, Device::Cpu)).softmax(-1, Kind::Float);
        let a = Tensor::from_slice(&[0i64, 1, 2, 3, 2]);
        let fast = tch::no_grad(|| tm.kernels(&belief, &a));
        let slow = tch::no_grad(|| tm.kernels_naive(&belief, &a));
        assert_eq!(fast.size(), vec![5, 8, 8, 8]);
        let err = (&fast - &slow).abs().max().double_value(&[]);
        assert!(err < 1e-5, "fast and literal kernels differ by {err}");
        let rows = fast.sum_dim_intlist(-1, false, Kind::Float);
        assert!((rows - 1.0).abs().max().double_value(&[]) < 1e-5);
        // one entry by hand: factor 2 set to class 5 in problem 1
        let input = belief.get(1).copy();
        input.get(2).copy_(&Tensor::eye(8, (Kind::Float, Device::Cpu)).get(5));
        let (logits, attn) = tch::no_grad(|| tm.forward(&input.unsqueeze(0), &a.get(1).unsqueeze(0)));
        let want = tm.predicted(&logits.get(0).get(2));
        assert!((fast.get(1).get(2).get(5) - want).abs().max().double_value(&[]) < 1e-5);
        // attention rows are distributions over the N factors and the action
        assert_eq!(attn.size(), vec![1, 8, 9]);
        assert!((attn.sum_dim_intlist(-1, false, Kind::Float) - 1.0).abs().max().double_value(&[]) < 1e-5);
    }

    #[test]
    fn training_reduces_the_loss_and_learns_the_views() {
        let _rng = crate::pyref::torch_rng();
        tch::manual_seed(0);
        let task = gridworld::task::PersonFollowingConfig::default();
        let train = Rollouts::collect(task, 3000, 1, 0.5);
        let test = Rollouts::collect(task, 500, 2, 0.5);
        let idx: Vec<usize> = (0..500).collect();
        let fresh = WorldModelTrainer::new(&WorldModelConfig::default(), Device::Cpu).unwrap();
        let before = fresh.evaluate(&test.batch(&idx, Device::Cpu));
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(9);
        let (t, restarts) = crate::pretrain::train_world_model(
            &WorldModelConfig::default(),
            &train,
            1000,
            64,
            &mut rng,
            Device::Cpu,
            0.0,
            4,
        )
        .unwrap();
        let after = t.evaluate(&test.batch(&idx, Device::Cpu));
        let constant = test.constant_accuracy(&idx);
        // regression floors on a short run (1,000 updates), above the constant predictor; the
        // quality goals are measured by `models pretrain` (docs/RESULTS.md)
        let msg = format!("{before:?} -> {after:?}, constant {constant}, {restarts} restarts");
        assert!(after.recon_acc > 0.80 && after.recon_acc > constant + 0.08, "{msg}");
        assert!(after.next_acc > before.next_acc + 0.3, "{msg}");
    }
}
