//! Gumbel-softmax relaxation of categorical samples (Jang et al. 2017; Maddison et al. 2017) and
//! the temperature schedule the world model anneals with (SPEC §3).

pub use config::TemperatureSchedule;
use tch::{Kind, Tensor};

/// A relaxed sample of `softmax(logits)` along `dim`: `softmax((logits + g) / tau)` with Gumbel
/// noise g. With `hard`, the forward value is the one-hot argmax while gradients flow through the
/// soft sample (straight-through).
pub fn gumbel_softmax(logits: &Tensor, tau: f64, hard: bool, dim: i64) -> Tensor {
    // g = −log(−log U), U ~ Uniform(0,1), kept away from 0 and 1
    let u = logits.rand_like().clamp(1e-10, 1.0 - 1e-7);
    let g = -(-u.log()).log();
    let soft = ((logits + g) / tau).softmax(dim, logits.kind());
    if hard { straight_through(&soft, dim) } else { soft }
}

/// One-hot argmax of `probs` in the forward pass, the gradient of `probs` in the backward pass.
pub fn straight_through(probs: &Tensor, dim: i64) -> Tensor {
    let hard = one_hot_argmax(probs, dim);
    &hard - probs.detach() + probs
}

/// One-hot of the argmax along `dim`, same shape and kind as `x`, no gradient.
pub fn one_hot_argmax(x: &Tensor, dim: i64) -> Tensor {
    let idx = x.argmax(dim, true);
    x.zeros_like().scatter_value(dim, &idx, 1.0).detach()
}

/// Mean KL of per-factor categoricals `p` (probabilities) to the uniform distribution over the last
/// dim: Σ p log p + log K, averaged over everything else.
pub fn kl_to_uniform(p: &Tensor) -> Tensor {
    let k = *p.size().last().unwrap() as f64;
    ((p * (p + 1e-10).log()).sum_dim_intlist(-1, false, Kind::Float) + k.ln()).mean(Kind::Float)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_are_distributions_and_hard_is_one_hot() {
        let _rng = crate::pyref::torch_rng();
        tch::manual_seed(0);
        let logits = Tensor::randn([64, 8, 5], (Kind::Float, tch::Device::Cpu)).set_requires_grad(true);
        let s = gumbel_softmax(&logits, 0.7, false, -1);
        let sums = s.sum_dim_intlist(-1, false, Kind::Float);
        assert!((sums - 1.0).abs().max().double_value(&[]) < 1e-5);
        let h = gumbel_softmax(&logits, 0.7, true, -1);
        assert_eq!(h.sum_dim_intlist(-1, false, Kind::Float).min().double_value(&[]), 1.0);
        assert_eq!(h.max().double_value(&[]), 1.0);
        let off: Tensor = &h * (1.0 - &h);
        assert_eq!(off.abs().max().double_value(&[]), 0.0, "entries are 0 or 1");
        // straight-through keeps gradients
        (h * Tensor::randn([64, 8, 5], (Kind::Float, tch::Device::Cpu))).sum(Kind::Float).backward();
        assert!(logits.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0);
    }

    #[test]
    fn samples_follow_the_categorical() {
        let _rng = crate::pyref::torch_rng();
        tch::manual_seed(1);
        let p = Tensor::from_slice(&[0.6f32, 0.3, 0.1]);
        let logits = p.log().unsqueeze(0).repeat([20000, 1]);
        let h = gumbel_softmax(&logits, 1.0, true, -1).mean_dim(0, false, Kind::Float);
        let err = (h - p).abs().max().double_value(&[]);
        assert!(err < 0.015, "hard Gumbel samples match the categorical (err {err})");
    }

    #[test]
    fn schedule_anneals_to_the_floor() {
        let _rng = crate::pyref::torch_rng();
        let s = TemperatureSchedule::default();
        assert_eq!(s.at(0), 1.0);
        assert!(s.at(1000) < 1.0 && s.at(1000) > 0.5);
        assert_eq!(s.at(100_000), 0.5);
        let u = Tensor::full([3, 4], 0.25, (Kind::Float, tch::Device::Cpu));
        assert!(kl_to_uniform(&u).double_value(&[]).abs() < 1e-6);
    }
}
