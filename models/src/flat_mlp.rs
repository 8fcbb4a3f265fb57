//! The DQN's update without autograd: the Q-network's parameters in one flat buffer, its backward
//! pass written out, and Adam on the whole buffer at once.
//!
//! Why by hand: the update is small (2×256 hidden units, batch 64, ~100 k parameters) and libtorch's
//! generic path spends more time per update around the arithmetic than in it on a CPU. Autograd
//! builds a graph for every forward, the three forwards of double DQN run as three launches per layer,
//! the gradient-norm clip and Adam walk the parameters one tensor at a time (about ten kernels each),
//! and tch exposes neither `_foreach_*` nor `_fused_adam_`. Here the online network runs once over
//! [s; s′] (the s′ half only for the double-DQN argmax), the backward pass of an MLP is four lines
//! per layer, and the gradient lives in one flat tensor whose views the backward writes into, so
//! the norm, the clip and Adam are one kernel each over all parameters. The math is the same as
//! `loss.backward(); clip_grad_norm; Adam::step` (tested against it in `dqn.rs`).
//!
//! [`FlatParams`] makes a var store's variables views into one contiguous tensor, so every other
//! user of the store (export, load, `VarStore::copy`, the forward of the actors) sees nothing new.

use tch::{Kind, Tensor, nn};

/// One Linear layer's weight [out, in] and bias [out], as views.
#[derive(Debug)]
pub struct LayerViews {
    pub weight: Tensor,
    pub bias: Tensor,
}

/// A var store's Linear layers `{prefix}.l{i}.weight|bias`, made views into one flat tensor.
#[derive(Debug)]
pub struct FlatParams {
    /// Every parameter, layer by layer (weight then bias): [P].
    pub flat: Tensor,
    pub layers: Vec<LayerViews>,
}

impl FlatParams {
    /// Moves the store's layer variables into one buffer (values kept) and points them at their
    /// views (`set_data`), so the store and the network built from it now read the buffer.
    pub fn adopt(vs: &nn::VarStore, prefix: &str, n_layers: usize) -> FlatParams {
        let vars = vs.variables();
        let names: Vec<String> = (0..n_layers)
            .flat_map(|i| [format!("{prefix}.l{i}.weight"), format!("{prefix}.l{i}.bias")])
            .collect();
        let numel: i64 = names.iter().map(|n| vars[n].numel() as i64).sum();
        let flat = Tensor::zeros([numel], (Kind::Float, vs.device())); // [P]
        let views = carve(&flat, names.iter().map(|n| &vars[n]));
        tch::no_grad(|| {
            for (name, view) in names.iter().zip(&views) {
                let mut var = vars[name].shallow_clone();
                view.shallow_clone().copy_(&var);
                var.set_data(view);
            }
        });
        FlatParams { flat, layers: Self::pair(views) }
    }

    /// A zero buffer shaped like `self`, with views per layer (the gradient).
    pub fn zeros_like(&self) -> FlatParams {
        let flat = self.flat.zeros_like();
        let views = carve(&flat, self.layers.iter().flat_map(|l| [&l.weight, &l.bias]));
        FlatParams { flat, layers: Self::pair(views) }
    }

    fn pair(views: Vec<Tensor>) -> Vec<LayerViews> {
        let mut it = views.into_iter();
        let mut layers = Vec::new();
        while let (Some(weight), Some(bias)) = (it.next(), it.next()) {
            layers.push(LayerViews { weight, bias });
        }
        layers
    }

    /// Forward pass keeping every layer's output: `acts[0]` = x [R, D], `acts[i+1]` the output of
    /// layer i (ReLU applied except after the last): [R, H_i]; the last is Q [R, A].
    pub fn forward_keep(&self, x: &Tensor) -> Vec<Tensor> {
        let last = self.layers.len() - 1;
        let mut acts = Vec::with_capacity(self.layers.len() + 1);
        acts.push(x.shallow_clone());
        for (i, l) in self.layers.iter().enumerate() {
            let mut z = l.bias.addmm(&acts[i], &l.weight.tr()); // [R, H_i]
            if i < last {
                z = z.relu_();
            }
            acts.push(z);
        }
        acts
    }

    /// Backward pass of [`FlatParams::forward_keep`] for the first `rows` rows, from dL/dQ [rows, A],
    /// written into `grad`'s views (overwritten, not accumulated).
    pub fn backward_into(&self, acts: &[Tensor], d_q: &Tensor, rows: i64, grad: &FlatParams) {
        let mut g = d_q.shallow_clone(); // [rows, H_out]
        for i in (0..self.layers.len()).rev() {
            let input = acts[i].narrow(0, 0, rows); // [rows, H_in]
            let gl = &grad.layers[i];
            let _ = g.tr().mm_out(&gl.weight, &input); // dW = gᵀ·x: [H_out, H_in]
            let _ = g.sum_intlist_out(&gl.bias, [0i64].as_slice(), false, Kind::Float); // db: [H_out]
            if i > 0 {
                let through = g.mm(&self.layers[i].weight); // [rows, H_in]
                g = input.threshold_backward(&through, 0.0); // ReLU: pass where the output was > 0
            }
        }
    }
}

/// Consecutive views of `flat` shaped like `like`, in order.
fn carve<'a>(flat: &Tensor, like: impl Iterator<Item = &'a Tensor>) -> Vec<Tensor> {
    let mut off = 0i64;
    like.map(|t| {
        let n = t.numel() as i64;
        let v = flat.narrow(0, off, n).view(t.size().as_slice());
        off += n;
        v
    })
    .collect()
}

/// Adam (Kingma & Ba; libtorch's `torch::optim::Adam` without weight decay or AMSGrad) on one
/// flat parameter buffer, in place: no temporary is allocated per step.
#[derive(Debug)]
pub struct FlatAdam {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    exp_avg: Tensor,
    exp_avg_sq: Tensor,
    scratch: Tensor,
    step: u64,
}

impl FlatAdam {
    /// tch's `nn::Adam::default()` constants: β = (0.9, 0.999), ε = 1e-8.
    pub fn new(params: &Tensor, lr: f64) -> FlatAdam {
        FlatAdam {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            exp_avg: params.zeros_like(),
            exp_avg_sq: params.zeros_like(),
            scratch: params.zeros_like(),
            step: 0,
        }
    }

    /// One step of `params` [P] along `grad` [P]:
    /// m ← β1 m + (1 − β1) g, v ← β2 v + (1 − β2) g², p ← p − lr/(1 − β1ᵗ) · m / (√v / √(1 − β2ᵗ) + ε).
    pub fn step(&mut self, params: &Tensor, grad: &Tensor) {
        self.step += 1;
        let t = self.step as i32;
        let bias1 = 1.0 - self.beta1.powi(t);
        let bias2 = 1.0 - self.beta2.powi(t);
        tch::no_grad(|| {
            let s = &mut self.scratch;
            let _ = self.exp_avg.lerp_(grad, 1.0 - self.beta1);
            let _ = grad.mul_out(s, grad); // g²
            let _ = self.exp_avg_sq.lerp_(s, 1.0 - self.beta2);
            let _ = self.exp_avg_sq.sqrt_out(s);
            let _ = s.g_div_scalar_(bias2.sqrt());
            let _ = s.g_add_scalar_(self.eps); // the denominator
            let _ = self.exp_avg.div_out(s, s); // m / denominator
            let _ = s.g_mul_scalar_(-self.lr / bias1);
            let _ = params.shallow_clone().g_add_(s);
        });
    }
}
