//! α-entmax (SPEC §3; Peters, Niculae & Martins 2019): the sparse attention map of the transition
//! model Ṫ and the amortized bridge,
//!
//! p_i = [(α−1)z_i − τ]₊^{1/(α−1)},  τ such that Σ_i p_i = 1,  for scores z (the `x` argument),
//!
//! with the conventions of the deep-spin `entmax` package (`entmax_bisect(X, alpha, dim)`,
//! `entmax15`, `sparsemax`). α → 1 is softmax, α = 2 is sparsemax; for α > 1 entries below the
//! threshold get exactly zero probability.
//!
//! # Why the code is shaped this way
//!
//! tch has no custom autograd `Function`, so the backward pass has to come out of ordinary ops.
//! Write u_i = (α−1)z_i − τ and s_i = p_i^{2−α} on the support S = {u_i > 0} (s_i = 0 off it).
//! On S, ∂p_i/∂z_j = s_i (δ_ij − ∂τ/∂z_j / (α−1)); differentiating Σ_i p_i = 1 gives
//! ∂τ/∂z_j = (α−1) s_j / Σs, hence the Jacobian J = diag(s) − s sᵀ/Σs (rows and columns off S vanish).
//!
//! So we find τ* with no gradient (bisection, or the exact sort-based threshold), then rebuild
//!
//! τ = τ* + (α−1) Σ_j (s_j/Σs)(z_j − sg(z_j)),  s = sg(p)^{2−α},
//!
//! whose value is τ* and whose derivative is exactly ∂τ/∂z above; autograd through
//! p = relu((α−1)z − τ)^{1/(α−1)} then yields J. The final renormalisation p/Σp (it absorbs the
//! bisection's last-bit error) keeps J, because 1ᵀJ = 0. Only first derivatives are right: s is
//! detached, so double-backward does not see the curvature of τ.
//!
//! Masking: entries equal to −∞ get probability exactly 0 and gradient exactly 0; they are replaced
//! by finite values before any arithmetic (−∞ − (−∞) would be NaN). A slice along `dim` that is
//! entirely −∞ has no distribution: it is a caller error, and such a slice comes back all zeros
//! (sum 0) with zero gradient rather than NaN, so one bad row cannot poison a batch. Inputs must not
//! contain NaN or +∞ (the result is then NaN).

use tch::{Kind, Tensor};

/// Bisection halvings: the initial bracket is shorter than 1 in the max-shifted frame, so 56 halvings
/// leave it below f64 resolution (the deep-spin package uses 50).
const BISECT_ITERS: usize = 56;

/// α-entmax along `dim` by bisection, any α in (1, 2]. Correct gradients by construction.
///
/// SPEC §3. `dim` may be negative; any batch shape, f32 or f64. −∞ entries are masked (probability
/// exactly 0); an all-−∞ slice returns zeros (see the module doc). Panics if α ∉ (1, 2].
pub fn entmax_bisect(x: &Tensor, alpha: f64, dim: i64) -> Tensor {
    assert!(alpha > 1.0 && alpha <= 2.0, "entmax_bisect: alpha must be in (1, 2], got {alpha}");
    let frame = Frame::new(x, alpha, dim);
    let tau = tch::no_grad(|| bisect_threshold(&frame.y_sg, alpha, frame.dim));
    frame.finish(&tau, alpha)
}

/// 1.5-entmax along `dim`, exact (sort-based, Peters et al. 2019).
///
/// SPEC §3. Same contract as [`entmax_bisect`] with α = 1.5.
pub fn entmax15(x: &Tensor, dim: i64) -> Tensor {
    if let Some(p) = entmax15_inference(x, dim) {
        return p;
    }
    let frame = Frame::new(x, 1.5, dim);
    let tau = tch::no_grad(|| sorted_threshold(&frame.y_sg, frame.dim, Exact::Entmax15));
    frame.finish(&tau, 1.5)
}

/// 1.5-entmax along the last dim of a CPU f32 tensor that needs no gradient (decision time:
/// Ṫ's attention at every step of every perspective shift), row by row in plain Rust, the same
/// sort-based τ* as [`sorted_threshold`]. The tensor route spends ~30 libtorch kernels on rows of
/// 9 entries (0.18 ms at batch 1, a third of a kernels call); this is two copies. `None` where it
/// does not apply (gradient, device, dtype, dim, NaN): the caller takes the tensor route.
fn entmax15_inference(x: &Tensor, dim: i64) -> Option<Tensor> {
    let rank = x.dim() as i64;
    if rank == 0
        || dim.rem_euclid(rank) != rank - 1
        || x.requires_grad()
        || x.device() != tch::Device::Cpu
        || x.kind() != Kind::Float
    {
        return None;
    }
    let d = *x.size().last()? as usize;
    let v = Vec::<f32>::try_from(x.contiguous().view(-1)).ok()?;
    if d == 0 || v.iter().any(|z| z.is_nan()) {
        return None;
    }
    let mut out = vec![0f32; v.len()];
    let (mut sorted, mut taus) = (Vec::with_capacity(d), Vec::with_capacity(d));
    for (row, p) in v.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
        let max = row.iter().copied().filter(|z| z.is_finite()).fold(f32::NEG_INFINITY, f32::max);
        if max == f32::NEG_INFINITY {
            continue; // all masked: p stays 0
        }
        sorted.clear();
        sorted.extend(row.iter().filter(|z| z.is_finite()).map(|z| (z - max) * 0.5)); // y = (α−1)(z − max z)
        sorted.sort_unstable_by(|a, b| b.total_cmp(a));
        let (mut cum, mut cum_sq, mut support) = (0f64, 0f64, 0usize);
        taus.clear();
        for (i, &y) in sorted.iter().enumerate() {
            let k = (i + 1) as f64;
            cum += y as f64;
            cum_sq += (y as f64) * (y as f64);
            let mean = cum / k;
            let delta = (1.0 - k * (cum_sq / k - mean * mean)) / k;
            let tau = mean - delta.max(0.0).sqrt(); // τ_k: Σ_{i≤k} p_i = 1 on the top k
            support += (tau <= y as f64) as usize;
            taus.push(tau);
        }
        let tau_star = taus[support.max(1) - 1];
        let mut total = 0f64;
        for (pi, &z) in p.iter_mut().zip(row) {
            if z.is_finite() {
                let u = (((z - max) * 0.5) as f64 - tau_star).max(0.0);
                *pi = (u * u) as f32;
                total += u * u;
            }
        }
        if total > 0.0 {
            p.iter_mut().for_each(|pi| *pi = (*pi as f64 / total) as f32);
        }
    }
    Some(Tensor::from_slice(&out).view(x.size().as_slice()))
}

/// sparsemax (α = 2) along `dim`, exact (sort-based).
///
/// SPEC §3. Same contract as [`entmax_bisect`] with α = 2.
pub fn sparsemax(x: &Tensor, dim: i64) -> Tensor {
    let frame = Frame::new(x, 2.0, dim);
    let tau = tch::no_grad(|| sorted_threshold(&frame.y_sg, frame.dim, Exact::Sparsemax));
    frame.finish(&tau, 2.0)
}

/// The scaled, max-shifted scores every variant works on: y = (α−1)(z − sg(max z)), so that
/// p = relu(y − τ)^{1/(α−1)}. Shifting by a detached constant changes neither p nor its gradient,
/// and puts max y at 0.
struct Frame {
    /// Entries that take part (`x != −∞`).
    keep: Tensor,
    /// y with masked entries 0; carries the gradient.
    y: Tensor,
    /// y detached, masked entries −∞: what the threshold is found on.
    y_sg: Tensor,
    /// `dim`, made non-negative.
    dim: i64,
}

impl Frame {
    fn new(x: &Tensor, alpha: f64, dim: i64) -> Frame {
        let rank = x.dim() as i64;
        assert!(-rank <= dim && dim < rank, "entmax: dim {dim} out of range for a rank-{rank} tensor");
        let dim = dim.rem_euclid(rank);
        let keep = x.ne(f64::NEG_INFINITY);
        let max = x.detach().amax(dim, true); // [.., 1, ..]
        let max = max.where_scalarother(&max.ne(f64::NEG_INFINITY), 0.0); // all-masked slice
        let y = (x.where_scalarother(&keep, 0.0) - max).where_scalarother(&keep, 0.0) * (alpha - 1.0);
        let y_sg = y.detach().where_scalarother(&keep, f64::NEG_INFINITY);
        Frame { keep, y, y_sg, dim }
    }

    /// p = relu(y − τ)^{1/(α−1)} / Σ, with τ rebuilt from the detached τ* (module doc).
    fn finish(&self, tau_star: &Tensor, alpha: f64) -> Tensor {
        let inv = 1.0 / (alpha - 1.0);
        let dim = self.dim;
        let p_star = power(&(&self.y_sg - tau_star).relu(), inv);
        let s = p_star.pow_tensor_scalar(2.0 - alpha).where_scalarother(&p_star.gt(0.0), 0.0);
        let s_sum = s.sum_dim_intlist(dim, true, None); // [.., 1, ..]
        let s_sum = s_sum.where_scalarother(&s_sum.gt(0.0), 1.0);
        // τ = τ* + Σ_j (s_j/Σs)(y_j − sg y_j): y already holds the factor (α−1).
        let tau = tau_star + ((&self.y - self.y.detach()) * &s).sum_dim_intlist(dim, true, None) / s_sum;
        let u = (&self.y - tau).where_scalarother(&self.keep, -1.0).relu();
        let p = power(&u, inv);
        let total = p.sum_dim_intlist(dim, true, None);
        let total = total.where_scalarother(&total.gt(0.0), 1.0); // all-masked slice: p stays 0
        p / total
    }
}

/// u^e for e ≥ 1, with the cheap exact forms for sparsemax and 1.5-entmax.
fn power(u: &Tensor, e: f64) -> Tensor {
    if e == 1.0 {
        u.shallow_clone()
    } else if e == 2.0 {
        u.square()
    } else {
        u.pow_tensor_scalar(e)
    }
}

/// τ* by bisection on detached, max-shifted scores (max 0, masked −∞). At τ = −1 the top entry
/// alone has p = 1, so Σp ≥ 1; at τ = −(1/d)^{α−1} every p ≤ 1/d, so Σp ≤ 1.
fn bisect_threshold(y_sg: &Tensor, alpha: f64, dim: i64) -> Tensor {
    let inv = 1.0 / (alpha - 1.0);
    let d = y_sg.size()[dim as usize] as f64;
    let mut lo = y_sg.amax(dim, true).zeros_like() - 1.0; // [.., 1, ..]
    let mut width = 1.0 - (1.0 / d).powf(alpha - 1.0);
    for _ in 0..BISECT_ITERS {
        width /= 2.0;
        let mid = &lo + width;
        let mass = power(&(y_sg - &mid).relu(), inv).sum_dim_intlist(dim, true, None);
        lo = mid.where_self(&mass.ge(1.0), &lo);
    }
    lo + width / 2.0
}

#[derive(Clone, Copy)]
enum Exact {
    Entmax15,
    Sparsemax,
}

/// τ* exactly, from the scores sorted in decreasing order (Peters et al. 2019, Alg. 2; Martins &
/// Astudillo 2016): for a support of the top k, τ_k solves Σ_{i≤k} p_i = 1 in closed form, and the
/// support is the largest k whose own threshold keeps its k-th entry. Masked entries sort last and
/// are zeroed before the cumulative sums, so no −∞ enters the arithmetic.
fn sorted_threshold(y_sg: &Tensor, dim: i64, form: Exact) -> Tensor {
    let size = y_sg.size();
    let d = size[dim as usize];
    let (sorted, _) = y_sg.sort(dim, true);
    let valid = sorted.ne(f64::NEG_INFINITY);
    let sorted = sorted.where_scalarother(&valid, 0.0);
    let mut shape = vec![1; size.len()];
    shape[dim as usize] = d;
    let k = Tensor::arange_start(1, d + 1, (y_sg.kind(), y_sg.device())).view(shape.as_slice()); // [.., d, ..]
    let cumsum = sorted.cumsum(dim, None);
    let tau = match form {
        Exact::Sparsemax => (cumsum - 1.0) / &k,
        Exact::Entmax15 => {
            let mean = &cumsum / &k;
            let mean_sq = sorted.square().cumsum(dim, None) / &k;
            let ss = &k * (mean_sq - mean.square());
            let delta = (-ss + 1.0) / &k;
            mean - delta.relu().sqrt()
        }
    };
    let support = valid.logical_and(&tau.le_tensor(&sorted));
    let size_k = support.sum_dim_intlist(dim, true, Kind::Int64).clamp_min(1);
    tau.gather(dim, &(size_k - 1), false)
}

/// α-entmax by the fastest exact route: sort-based for α = 1.5 and α = 2, bisection otherwise.
pub fn entmax(x: &Tensor, alpha: f64, dim: i64) -> Tensor {
    if alpha == 1.5 {
        entmax15(x, dim)
    } else if alpha == 2.0 {
        sparsemax(x, dim)
    } else {
        entmax_bisect(x, alpha, dim)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use serde_json::json;

    /// Standard normal by Box–Muller (no extra dependency).
    fn normal(rng: &mut ChaCha8Rng) -> f64 {
        let u1: f64 = 1.0 - rng.random::<f64>();
        let u2: f64 = rng.random();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }

    /// 3·N(0,1) scores with a fraction `masked` set to −∞, redrawn until every slice along `dim`
    /// keeps a finite entry. Values are rounded to f32 when `kind` is Float, so both sides see the
    /// same numbers.
    fn scores(rng: &mut ChaCha8Rng, shape: &[i64], dim: i64, masked: f64, kind: Kind) -> Vec<f64> {
        let n = shape.iter().product::<i64>() as usize;
        loop {
            let v: Vec<f64> = (0..n)
                .map(|_| {
                    let z = 3.0 * normal(rng);
                    let z = if kind == Kind::Float { z as f32 as f64 } else { z };
                    if rng.random::<f64>() < masked { f64::NEG_INFINITY } else { z }
                })
                .collect();
            let t = Tensor::from_slice(&v).view(shape);
            if t.ne(f64::NEG_INFINITY).any_dim(dim, false).all().int64_value(&[]) == 1 {
                return v;
            }
        }
    }

    fn to_vec(t: &Tensor) -> Vec<f64> {
        Vec::<f64>::try_from(t.to_kind(Kind::Double).flatten(0, -1)).unwrap()
    }

    fn leaf(v: &[f64], shape: &[i64], kind: Kind) -> Tensor {
        Tensor::from_slice(v).view(shape).to_kind(kind).set_requires_grad(true)
    }

    #[derive(Clone, Copy, Debug)]
    enum Which {
        Bisect(f64),
        Entmax15,
        Sparsemax,
    }

    impl Which {
        fn alpha(self) -> f64 {
            match self {
                Which::Bisect(a) => a,
                Which::Entmax15 => 1.5,
                Which::Sparsemax => 2.0,
            }
        }
        fn apply(self, x: &Tensor, dim: i64) -> Tensor {
            match self {
                Which::Bisect(a) => entmax_bisect(x, a, dim),
                Which::Entmax15 => entmax15(x, dim),
                Which::Sparsemax => sparsemax(x, dim),
            }
        }
    }

    /// Values p and dL/dx for L = Σ w·p.
    fn value_and_grad(
        which: Which,
        x: &[f64],
        w: &[f64],
        shape: &[i64],
        dim: i64,
        kind: Kind,
    ) -> (Vec<f64>, Vec<f64>) {
        let xt = leaf(x, shape, kind);
        let wt = Tensor::from_slice(w).view(shape).to_kind(kind);
        let p = which.apply(&xt, dim);
        (&p * wt).sum(kind).backward();
        (to_vec(&p), to_vec(&xt.grad()))
    }

    /// Smallest |(α−1)z_i − τ| over the finite entries, in f64: how close the input is to a
    /// support-boundary kink, where the gradient jumps.
    fn kink_distance(x: &[f64], shape: &[i64], dim: i64, alpha: f64) -> f64 {
        let frame = Frame::new(&Tensor::from_slice(x).view(shape), alpha, dim);
        let tau = bisect_threshold(&frame.y_sg, alpha, frame.dim);
        let u = (&frame.y_sg - tau).abs().where_scalarother(&frame.keep, f64::INFINITY);
        u.min().double_value(&[])
    }

    fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
        assert_eq!(a.len(), b.len());
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
    }

    struct Case {
        which: Which,
        kind: Kind,
        shape: Vec<i64>,
        dim: i64,
        x: Vec<f64>,
        w: Vec<f64>,
    }

    #[test]
    fn matches_python_entmax_package() {
        let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_e17a);
        let mut cases = Vec::new();
        for _draw in 0..2 {
            for shape in [vec![4, 7], vec![3, 5, 6]] {
                for dim in [0, 1, -1] {
                    for which in [
                        Which::Bisect(1.25),
                        Which::Bisect(1.5),
                        Which::Bisect(2.0),
                        Which::Entmax15,
                        Which::Sparsemax,
                    ] {
                        for kind in [Kind::Float, Kind::Double] {
                            let x = scores(&mut rng, &shape, dim, 0.15, kind);
                            let w: Vec<f64> = x.iter().map(|_| normal(&mut rng)).collect();
                            cases.push(Case { which, kind, shape: shape.clone(), dim, x, w });
                        }
                    }
                }
            }
        }
        let input = json!({
            "cases": cases.iter().map(|c| {
                let (name, alpha) = match c.which {
                    Which::Bisect(a) => ("bisect", a),
                    Which::Entmax15 => ("entmax15", 1.5),
                    Which::Sparsemax => ("sparsemax", 2.0),
                };
                json!({
                    "fn": name, "alpha": alpha, "dim": c.dim,
                    "dtype": if c.kind == Kind::Float { "float32" } else { "float64" },
                    "shape": c.shape, "x": c.x, "w": c.w, // −∞ serialises as null
                })
            }).collect::<Vec<_>>()
        });
        let out = crate::pyref::run("entmax_ref.py", &input);
        let out = out["cases"].as_array().expect("entmax_ref.py printed no cases");
        assert_eq!(out.len(), cases.len());
        let floats = |v: &serde_json::Value| -> Vec<f64> {
            v.as_array().unwrap().iter().map(|e| e.as_f64().unwrap_or(f64::NAN)).collect()
        };
        // The kink detector itself: sparsemax of [1, 0] puts the second entry exactly on the boundary.
        assert!(kink_distance(&[1.0, 0.0], &[2], 0, 2.0) < 1e-12);
        let (mut compared, mut skipped) = (0, 0);
        let mut nearest_kink = f64::INFINITY;
        let mut worst = [[0.0f64; 2]; 2]; // [f32, f64] × [value, grad]
        for (c, o) in cases.iter().zip(out) {
            let (p, g) = value_and_grad(c.which, &c.x, &c.w, &c.shape, c.dim, c.kind);
            let (p_ref, g_ref) = (floats(&o["p"]), floats(&o["grad"]));
            let (k, tol_p, tol_g) = if c.kind == Kind::Float { (0, 1e-5, 1e-5) } else { (1, 1e-6, 1e-6) };
            let ep = max_abs_diff(&p, &p_ref);
            assert!(
                ep <= tol_p,
                "{:?} {:?} dim {} {:?}: value error {ep:e}",
                c.which,
                c.kind,
                c.dim,
                c.shape
            );
            worst[k][0] = worst[k][0].max(ep);
            let kink = kink_distance(&c.x, &c.shape, c.dim, c.which.alpha());
            nearest_kink = nearest_kink.min(kink);
            if kink < 1e-4 {
                skipped += 1;
                continue;
            }
            compared += 1;
            let eg = max_abs_diff(&g, &g_ref);
            assert!(
                eg <= tol_g,
                "{:?} {:?} dim {} {:?}: gradient error {eg:e}",
                c.which,
                c.kind,
                c.dim,
                c.shape
            );
            worst[k][1] = worst[k][1].max(eg);
        }
        eprintln!(
            "entmax vs python: {} cases, gradients compared {compared}, skipped {skipped} (kinks, nearest {nearest_kink:.1e}); \
             max |Δp| f32 {:.2e} f64 {:.2e}, max |Δgrad| f32 {:.2e} f64 {:.2e}",
            cases.len(),
            worst[0][0],
            worst[1][0],
            worst[0][1],
            worst[1][1]
        );
        assert!(compared >= cases.len() * 9 / 10, "only {compared} of {} gradients compared", cases.len());
    }

    /// The row-by-row 1.5-entmax of decision time (CPU, f32, no gradient, last dim) gives the
    /// tensor route's probabilities, masked entries and all-masked rows included; tensors that
    /// need a gradient or reduce another dim take the tensor route.
    #[test]
    fn inference_rows_match_the_tensor_route() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        for (shape, masked) in
            [(vec![64, 8, 8, 9], 0.0), (vec![7, 9], 0.3), (vec![3, 4, 5], 0.5), (vec![1, 1], 0.0)]
        {
            let x = scores(&mut rng, &shape, -1, masked, Kind::Float);
            let x = Tensor::from_slice(&x).to_kind(Kind::Float).view(shape.as_slice());
            if masked > 0.0 {
                // one all-masked row: p stays 0
                let _ = x.select(0, 0).narrow(-1, 0, 1).flatten(0, -1).fill_(f64::NEG_INFINITY);
                if shape.len() == 2 {
                    let _ = x.select(0, 0).fill_(f64::NEG_INFINITY);
                }
            }
            let fast = entmax15_inference(&x, -1).expect("the inference route applies");
            let frame = Frame::new(&x, 1.5, -1);
            let tau = sorted_threshold(&frame.y_sg, frame.dim, Exact::Entmax15);
            let reference = frame.finish(&tau, 1.5);
            let diff = (&fast - &reference).abs().max().double_value(&[]);
            assert!(diff < 1e-6, "{shape:?}: |Δp| {diff:e}");
            assert_eq!(fast.size(), reference.size());
        }
        let x = Tensor::randn([4, 9], (Kind::Float, tch::Device::Cpu));
        assert!(entmax15_inference(&x.set_requires_grad(true), -1).is_none());
        assert!(entmax15_inference(&x, 0).is_none());
        assert!(entmax15_inference(&x.to_kind(Kind::Double), -1).is_none());
    }

    #[test]
    fn exact_forms_match_bisection() {
        let mut rng = ChaCha8Rng::seed_from_u64(15);
        for (exact, alpha) in [(Which::Entmax15, 1.5), (Which::Sparsemax, 2.0)] {
            for (shape, dim) in [(vec![6, 9], -1), (vec![6, 9], 0), (vec![2, 5, 4], 1)] {
                let x = scores(&mut rng, &shape, dim, 0.2, Kind::Double);
                let w: Vec<f64> = x.iter().map(|_| normal(&mut rng)).collect();
                let (p, g) = value_and_grad(exact, &x, &w, &shape, dim, Kind::Double);
                let (pb, gb) = value_and_grad(Which::Bisect(alpha), &x, &w, &shape, dim, Kind::Double);
                let (ep, eg) = (max_abs_diff(&p, &pb), max_abs_diff(&g, &gb));
                assert!(ep < 1e-9 && eg < 1e-9, "{exact:?} dim {dim}: |Δp| {ep:e}, |Δgrad| {eg:e}");
            }
        }
    }

    #[test]
    fn outputs_are_sparse_distributions() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let shape = [5, 8, 6];
        for kind in [Kind::Float, Kind::Double] {
            for which in [Which::Bisect(1.25), Which::Bisect(1.5), Which::Entmax15, Which::Sparsemax] {
                for dim in [0, 1, 2, -2] {
                    let x = scores(&mut rng, &shape, dim, 0.1, kind);
                    let xt = leaf(&x, &shape, kind);
                    let p = which.apply(&xt, dim);
                    assert_eq!(p.kind(), kind);
                    let sums = to_vec(&p.sum_dim_intlist(dim, false, Kind::Double));
                    let tol = if kind == Kind::Float { 1e-5 } else { 1e-12 };
                    assert!(sums.iter().all(|s| (s - 1.0).abs() < tol), "{which:?} dim {dim}: sums {sums:?}");
                    let pv = to_vec(&p);
                    assert!(pv.iter().all(|&v| v >= 0.0), "{which:?}: negative probability");
                    for (xi, pi) in x.iter().zip(&pv) {
                        if *xi == f64::NEG_INFINITY {
                            assert_eq!(*pi, 0.0, "{which:?}: masked entry got mass");
                        }
                    }
                    let zeros = x.iter().zip(&pv).filter(|(xi, pi)| xi.is_finite() && **pi == 0.0).count();
                    assert!(zeros > 0, "{which:?} dim {dim}: no exact zeros among finite entries");
                    // Σp ≡ 1, so its gradient must vanish (and be finite at masked entries).
                    p.sum(kind).backward();
                    let g = to_vec(&xt.grad());
                    let gtol = if kind == Kind::Float { 1e-5 } else { 1e-12 };
                    assert!(g.iter().all(|v| v.abs() < gtol), "{which:?} dim {dim}: grad of Σp {g:?}");
                }
            }
        }
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let shape = [3, 7];
        for which in [Which::Bisect(1.25), Which::Bisect(1.7), Which::Entmax15, Which::Sparsemax] {
            let x = scores(&mut rng, &shape, 1, 0.0, Kind::Double);
            assert!(kink_distance(&x, &shape, 1, which.alpha()) > 1e-3, "pick another seed");
            let w: Vec<f64> = x.iter().map(|_| normal(&mut rng)).collect();
            let (_, g) = value_and_grad(which, &x, &w, &shape, 1, Kind::Double);
            let loss = |x: &[f64]| -> f64 {
                let p = which.apply(&Tensor::from_slice(x).view(shape), 1);
                to_vec(&p).iter().zip(&w).map(|(a, b)| a * b).sum()
            };
            let h = 1e-6;
            for i in 0..x.len() {
                let (mut up, mut down) = (x.clone(), x.clone());
                up[i] += h;
                down[i] -= h;
                let fd = (loss(&up) - loss(&down)) / (2.0 * h);
                assert!((fd - g[i]).abs() < 1e-6, "{which:?} entry {i}: autograd {} vs fd {fd}", g[i]);
            }
        }
    }

    #[test]
    fn sparsemax_of_large_margin_is_one_hot() {
        let x = Tensor::from_slice(&[0.3f32, -1.0, 9.0, 0.0, 2.5]);
        assert_eq!(to_vec(&sparsemax(&x, 0)), [0.0, 0.0, 1.0, 0.0, 0.0]);
        let pb = to_vec(&entmax_bisect(&x.to_kind(Kind::Double), 2.0, -1));
        assert!(max_abs_diff(&pb, &[0.0, 0.0, 1.0, 0.0, 0.0]) < 1e-12, "{pb:?}");
    }

    #[test]
    fn alpha_near_one_is_close_to_softmax() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let x: Vec<f64> = (0..40).map(|_| normal(&mut rng)).collect();
        let xt = Tensor::from_slice(&x).view([4, 10]);
        let p = to_vec(&entmax_bisect(&xt, 1.001, -1));
        let q = to_vec(&xt.softmax(-1, Kind::Double));
        let e = max_abs_diff(&p, &q);
        assert!(e < 2e-3, "1.001-entmax vs softmax: {e:e}");
    }

    #[test]
    fn fully_masked_slice_returns_zeros_without_nan() {
        let inf = f64::NEG_INFINITY;
        let x = [1.0, inf, 0.5, inf, inf, inf];
        for which in [Which::Bisect(1.5), Which::Entmax15, Which::Sparsemax] {
            let (p, g) =
                value_and_grad(which, &x, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], &[2, 3], -1, Kind::Double);
            assert!(p[3..].iter().all(|&v| v == 0.0), "{which:?}: {p:?}");
            assert!((p[..3].iter().sum::<f64>() - 1.0).abs() < 1e-12, "{which:?}: {p:?}");
            assert!(g.iter().all(|v| v.is_finite()) && g[3..].iter().all(|&v| v == 0.0), "{which:?}: {g:?}");
        }
    }
}
