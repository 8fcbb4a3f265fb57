//! Whether the reference chain can carry information from b_0 to b_n (SPEC §3, amended): the
//! diagnostics `models pretrain` reports beside the quality table.
//!
//! * the Dobrushin contraction coefficient δ(K) = ½ max_{x,x'} ‖K(x,·) − K(x',·)‖₁ of each
//!   per-factor kernel and of their product M = K_0⋯K_{n−1} over the horizon: δ(M) ≈ 0 means M is
//!   rank one, every start ends at the same endpoint, and a bridge over it transports nothing;
//! * the endpoint's sensitivity to b_0: ‖b_n − b_n'‖₁ / ‖b_0 − b_0'‖₁ for pairs of problems,
//!   with the kernels held fixed (b_0' pushed through problem i's M) and recomputed (a reference
//!   rollout from b_0' under problem i's plan);
//! * per-factor persistence: in the data, how often a factor's most likely class is the same at
//!   o_t and o_{t+1}; in the model, the kernels' mass on staying, Σ_x b_t(x)·K_t(x, x);
//! * the exact bridge's Sinkhorn iterations on the held-out problems.

use tch::{Kind, Tensor};

use crate::bridge::reference_rollout;
use crate::sinkhorn;
use crate::world_model::{WorldModel, WorldModelBatch};

/// δ of every kernel `[..., K, K]` (row-stochastic), `[...]`.
pub fn dobrushin(kernels: &Tensor) -> Tensor {
    let diff = kernels.unsqueeze(-2) - kernels.unsqueeze(-3); // [..., K, K, K]: rows x, x'
    let tv = diff.abs().sum_dim_intlist(-1, false, kernels.kind()) * 0.5; // [..., K, K]
    tv.flatten(-2, -1).amax(-1, false)
}

/// The product K_0⋯K_{n−1} of `[..., K, K]` kernels.
pub fn product(kernels: &[Tensor]) -> Tensor {
    let mut m = kernels[0].shallow_clone();
    for k in &kernels[1..] {
        m = m.matmul(k);
    }
    m
}

/// Median of a tensor's elements.
fn median(x: &Tensor) -> f64 {
    x.to_kind(Kind::Double).flatten(0, -1).median().double_value(&[])
}

/// What [`chain`] measured.
#[derive(Clone, Debug, Default)]
pub struct ChainReport {
    /// Problems measured and the horizon n.
    pub problems: usize,
    pub horizon: usize,
    /// Median over (problem, step, factor) of δ(K_t^{(j)}).
    pub delta_k: f64,
    /// Median and 10 % / 90 % quantiles over (problem, factor) of δ(M^{(j)}).
    pub delta_m: f64,
    pub delta_m_q10: f64,
    pub delta_m_q90: f64,
    /// Median endpoint sensitivity to b_0 with fixed and with recomputed kernels.
    pub sensitivity_fixed: f64,
    pub sensitivity_recomputed: f64,
    /// Share of (tuple, factor) whose most likely class is the same at o_t and o_{t+1}, in the
    /// data (the encoder's beliefs of both views), and Ṫ's kernel mass on staying at b_t.
    pub data_persistence: f64,
    pub model_stay_mass: f64,
    /// Sinkhorn iterations of the exact bridge from b_0 to b_n = q(s | leader view), and the share
    /// of problems it solved to `tol`.
    pub sinkhorn_iterations: usize,
    pub sinkhorn_converged: f64,
}

/// Measures the chain on held-out problems: `ego`, `leader` [B, vs, vs] ids with their `plan`
/// [B, n], and held-out (o_t, a_t, o_{t+1}) tuples `step` for persistence.
pub fn chain(
    wm: &WorldModel,
    ego: &Tensor,
    leader: &Tensor,
    plan: &Tensor,
    step: &WorldModelBatch,
) -> ChainReport {
    tch::no_grad(|| {
        let b = ego.size()[0];
        let b0 = wm.belief(ego); // [B, N, K]
        let r = reference_rollout(wm, &b0, plan);
        let ks = Tensor::stack(&r.kernels, 1); // [B, n, N, K, K]
        let m = product(&r.kernels); // [B, N, K, K]
        let dm = dobrushin(&m).to_kind(Kind::Double).flatten(0, -1); // [B·N]
        let q = |p: f64| dm.quantile_scalar(p, None, false, "linear").double_value(&[]);
        // pairs (i, i + 1 mod B): the partner's start through i's kernels
        let partner = Tensor::arange(b, (Kind::Int64, ego.device())).roll([-1], [0]);
        let b0p = b0.index_select(0, &partner); // [B, N, K]
        let dist0 = (&b0 - &b0p).abs().sum_dim_intlist(-1, false, Kind::Float); // [B, N]
        let fixed = (&b0 - &b0p).unsqueeze(-2).matmul(&m).squeeze_dim(-2); // [B, N, K]
        let fixed = fixed.abs().sum_dim_intlist(-1, false, Kind::Float); // [B, N]
        let bn = r.beliefs.last().unwrap();
        let rp = reference_rollout(wm, &b0p, plan);
        let recomputed = (bn - rp.beliefs.last().unwrap()).abs().sum_dim_intlist(-1, false, Kind::Float);
        let moved = dist0.gt(0.05); // pairs whose starts differ at all
        let ratio = |d: &Tensor| median(&(d / dist0.clamp_min(1e-12)).masked_select(&moved));
        // persistence in the data and in Ṫ
        let bt = wm.belief(&step.obs);
        let bt1 = wm.belief(&step.next_obs);
        let same = bt.argmax(-1, false).eq_tensor(&bt1.argmax(-1, false)).to_kind(Kind::Double);
        let kt = wm.transition.kernels(&bt, &step.action); // [B', N, K, K]
        let stay = (kt.diagonal(0, -2, -1) * &bt).sum_dim_intlist(-1, false, Kind::Double); // [B', N]
        let target = wm.belief(leader);
        let (iterations, converged) = match sinkhorn::solve(&r.kernels, &b0, &target, 1e-4, 200) {
            Ok(s) => (s.iterations, s.converged.to_kind(Kind::Double).mean(Kind::Double).double_value(&[])),
            Err(e) => {
                eprintln!("diagnostics: the exact bridge failed on the held-out problems: {e}");
                (0, 0.0)
            }
        };
        ChainReport {
            problems: b as usize,
            horizon: r.kernels.len(),
            delta_k: median(&dobrushin(&ks)),
            delta_m: median(&dm),
            delta_m_q10: q(0.1),
            delta_m_q90: q(0.9),
            sensitivity_fixed: ratio(&fixed),
            sensitivity_recomputed: ratio(&recomputed),
            data_persistence: same.mean(Kind::Double).double_value(&[]),
            model_stay_mass: stay.mean(Kind::Double).double_value(&[]),
            sinkhorn_iterations: iterations,
            sinkhorn_converged: converged,
        }
    })
}

impl ChainReport {
    /// The diagnostics as a markdown table.
    pub fn table(&self) -> String {
        let mut s = format!(
            "\n| chain diagnostic ({} held-out problems, horizon {}) | value |\n|---|---:|\n",
            self.problems, self.horizon
        );
        let rows: [(&str, String); 8] = [
            ("δ(K_t^(j)) per-step kernel contraction, median", format!("{:.3}", self.delta_k)),
            (
                "δ(M^(j)) over the horizon, median [q10, q90]",
                format!("{:.2e} [{:.2e}, {:.2e}]", self.delta_m, self.delta_m_q10, self.delta_m_q90),
            ),
            ("endpoint sensitivity to b_0, kernels fixed, median", format!("{:.2e}", self.sensitivity_fixed)),
            (
                "endpoint sensitivity to b_0, kernels recomputed, median",
                format!("{:.2e}", self.sensitivity_recomputed),
            ),
            (
                "data: a factor's most likely class persists o_t → o_t+1",
                format!("{:.3}", self.data_persistence),
            ),
            ("model: kernel mass on staying Σ_x b_t(x) K_t(x,x)", format!("{:.3}", self.model_stay_mass)),
            ("exact bridge: Sinkhorn iterations (tol 1e-4, max 200)", self.sinkhorn_iterations.to_string()),
            ("exact bridge: share of problems converged", format!("{:.3}", self.sinkhorn_converged)),
        ];
        for (k, v) in rows {
            s += &format!("| {k} | {v} |\n");
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn dobrushin_of_identity_is_one_and_of_rank_one_is_zero() {
        let _rng = crate::pyref::torch_rng();
        let eye = Tensor::eye(4, (Kind::Double, Device::Cpu));
        assert!((dobrushin(&eye).double_value(&[]) - 1.0).abs() < 1e-12);
        let row = Tensor::from_slice(&[0.1f64, 0.2, 0.3, 0.4]);
        let rank_one = row.unsqueeze(0).repeat([4, 1]);
        assert!(dobrushin(&rank_one).double_value(&[]).abs() < 1e-12);
        // ½‖(0.9, 0.1) − (0.2, 0.8)‖₁ = 0.7, and δ(K²) ≤ δ(K)²
        let k = Tensor::from_slice(&[0.9f64, 0.1, 0.2, 0.8]).view([2, 2]);
        assert!((dobrushin(&k).double_value(&[]) - 0.7).abs() < 1e-12);
        let k2 = product(&[k.shallow_clone(), k.shallow_clone()]);
        assert!((dobrushin(&k2).double_value(&[]) - 0.49).abs() < 1e-12);
        // batched: [2] out of [2, 2, 2]
        assert_eq!(dobrushin(&Tensor::stack(&[k, k2], 0)).size(), vec![2]);
    }
}
