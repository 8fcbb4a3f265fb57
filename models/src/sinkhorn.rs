//! The exact Schrödinger bridge between two beliefs over a chain of reference kernels (SPEC §4,
//! "Exact bridge"; paper eq. SB_system, SB_doob, SB_path): Fortet / iterative proportional fitting,
//! the "space-time Sinkhorn", in the log domain and batched over every leading dimension.
//!
//! Given kernels K_0..K_{n−1} (`[..., K, K]`, K_t[x, y] = probability of x → y) and beliefs b_0, b_n
//! (`[..., K]`), [`solve`] finds potentials with
//!
//! ```text
//! ψ_t = K_t ψ_{t+1},   φ_{t+1} = K_tᵀ φ_t,   φ_0 ⊙ ψ_0 = b_0,   φ_n ⊙ ψ_n = b_n
//! ```
//!
//! and returns the marginals P_t = φ_t ⊙ ψ_t and the Doob h-transform kernels
//! T̄_t(x, y) = K_t(x, y) ψ_{t+1}(y) / ψ_t(x).
//!
//! **Why the loop runs on the product kernel.** Everything in the system is fixed by the pair
//! (φ_0, ψ_n): ψ_0 = M ψ_n and φ_n = Mᵀ φ_0 with M = K_0⋯K_{n−1}. So the space-time iteration
//! "fit the start, sweep forward, fit the end, sweep back" is exactly static Sinkhorn on M, and
//! running it on M costs two `[..., K, K]` log-sum-exps per iteration instead of 2n. M is composed
//! once, in f64 (exactly: see `compose`); after the loop one backward and one forward sweep through
//! the K_t, in the log domain, give ψ_t and φ_t for every t, so the returned potentials satisfy the
//! two recursions to rounding.
//! The static coupling π(x_0, x_n) = φ_0(x_0) M(x_0, x_n) ψ_n(x_n) is entropic optimal transport
//! with cost −log M and ε = 1 (tested against POT below).
//!
//! **Stopping rule.** One iteration fits the start (φ_0 ← b_0 / ψ_0), then the end
//! (ψ_n ← b_n / φ_n, with φ_n = Mᵀ φ_0), and then measures the constraint it did not update last:
//! the start's L1 violation ‖φ_0 ⊙ (M ψ_n) − b_0‖₁. The loop stops when its maximum over the batch
//! is below `tol`, or after `max_iter` iterations. Either way the end was fitted last, so P_n = b_n
//! holds to rounding and the residual is the start's. The reported residual is recomputed from the
//! returned potentials, per problem, as the larger of the two L1 violations.
//!
//! **Zeros.** Kernel entries and belief entries may be exactly 0 (entmax gives exact zeros): they
//! become −∞ in the log domain and every division is masked where the numerator is 0, so no NaN
//! appears. Before iterating, [`solve`] checks that a coupling exists on the support of M and
//! returns [`SinkhornError::Infeasible`] otherwise (see [`HALL_MAX_K`] for how complete the check is).
//!
//! Gradients: the solver runs under `no_grad` and returns detached tensors. It is the amortized
//! bridge's teacher, not a differentiable layer.

use tch::{Device, Kind, Tensor};

/// Largest class count K for which [`solve`] checks the full Hall (supply–demand) condition over
/// all 2^K sets of states (on the CPU, ~2^K steps per problem). Above it only the reachability
/// conditions are checked, and a problem that passes them but admits no coupling shows up as
/// `converged = false` with a residual that stays large.
pub const HALL_MAX_K: i64 = 12;

/// Largest relative mismatch between the total masses of b_0 and b_n that [`solve`] accepts; within
/// it, b_n is rescaled to b_0's mass (a coupling needs equal masses, and f32 softmax outputs differ
/// by ~1e-7).
pub const MASS_TOL: f64 = 1e-4;

/// The bridge between b_0 and b_n over the reference kernels (leading batch dims `[...]` as given).
pub struct BridgeSolution {
    /// log ψ_t, t = 0..n, each `[..., K]` (−∞ where ψ_t = 0).
    pub log_psi: Vec<Tensor>,
    /// log φ_t, t = 0..n, each `[..., K]` (−∞ where φ_t = 0).
    pub log_phi: Vec<Tensor>,
    /// P_t = φ_t ⊙ ψ_t, t = 0..n, each `[..., K]`; P_n = b_n, P_0 = b_0 up to the residual.
    pub marginals: Vec<Tensor>,
    /// T̄_t, t = 0..n−1, each `[..., K, K]`, row-stochastic where ψ_t > 0 (which covers the support
    /// of P_t). Rows with ψ_t(x) = 0 (no path from x into b_n's support) carry no bridge mass and
    /// are set to the reference row K_t(x, ·).
    pub kernels: Vec<Tensor>,
    /// Iterations run (each one fits the start, fits the end and measures the start's violation).
    pub iterations: usize,
    /// Maximum over the batch of the final L1 constraint violation.
    pub residual: f64,
    /// `[...]` bool: this problem's final residual is below `tol`.
    pub converged: Tensor,
}

/// Why [`solve`] could not produce a bridge.
#[derive(Debug, thiserror::Error)]
pub enum SinkhornError {
    /// Inconsistent or unsupported shapes.
    #[error("sinkhorn::solve: {0}")]
    Shape(String),
    /// Inputs of a kind or on a device the solver cannot use together.
    #[error("sinkhorn::solve: {0}")]
    Kind(String),
    /// NaN or ±∞ in the inputs, or a non-finite value that appeared while solving.
    #[error("sinkhorn::solve: {0}")]
    NonFinite(String),
    /// Negative kernel or belief entries.
    #[error("sinkhorn::solve: {0}")]
    Negative(String),
    /// b_0 has no mass, or b_0 and b_n carry different total mass.
    #[error("sinkhorn::solve: {0}")]
    Mass(String),
    /// (b_0, b_n) admit no coupling on the support of K_0⋯K_{n−1}.
    #[error(
        "sinkhorn::solve: no coupling of b_0 and b_n exists on the reference kernels' support in \
         {problems} problem(s); first at batch index {first_index:?}: {why}. The kernels' exact zeros \
         forbid every path that would carry b_0 to b_n: check the planned actions or the target belief, \
         or smooth the kernels (mix in a little uniform mass)"
    )]
    Infeasible {
        /// How many problems of the batch are infeasible.
        problems: usize,
        /// Index of the first one into the leading dims (empty for an unbatched problem).
        first_index: Vec<i64>,
        /// Which condition it breaks, with the states and masses involved.
        why: String,
    },
}

/// Solves the Schrödinger system for every problem of the batch at once (module docs: algorithm,
/// stopping rule, zeros). `kernels`: n ≥ 1 tensors `[..., K, K]`; `b0`, `bn`: `[..., K]` with the
/// same leading dims; all f32 or all f64, on one device.
pub fn solve(
    kernels: &[Tensor],
    b0: &Tensor,
    bn: &Tensor,
    tol: f64,
    max_iter: usize,
) -> Result<BridgeSolution, SinkhornError> {
    let _no_grad = tch::no_grad_guard();
    let (batch, k) = validate(kernels, b0, bn)?;
    let (n, p) = (kernels.len() as i64, batch.iter().product::<i64>());
    let b0 = b0.detach().reshape([p, k]); // [P, K]
    let bn = bn.detach().reshape([p, k]); // [P, K]
    let flat: Vec<Tensor> = kernels.iter().map(|kt| kt.detach().reshape([p, k, k])).collect();
    let kst = Tensor::stack(&flat, 0); // [n, P, K, K]
    let range = check_values(&kst, &b0, &bn)?;
    let bn = check_mass(&b0, &bn, &batch)?; // [P, K], b_0's mass
    let log_kst = kst.log(); // [n, P, K, K], log 0 = −∞
    let log_k = log_kst.unbind(0);
    let log_m = compose(&range).to_kind(b0.kind()); // [P, K, K]: log M
    check_feasible(&log_m, &b0, &bn, &batch)?;

    let (b0_zero, bn_zero) = (b0.eq(0.0), bn.eq(0.0));
    let (lb0, lbn) = (b0.log(), bn.log());
    // log x − log y, with −∞ wherever x = 0 (the feasibility check makes y > 0 wherever x > 0).
    let fit = |lx: &Tensor, ly: &Tensor, x_zero: &Tensor| (lx - ly).masked_fill(x_zero, f64::NEG_INFINITY);

    let mut log_psi_n = Tensor::zeros_like(&bn).masked_fill(&bn_zero, f64::NEG_INFINITY);
    let mut log_psi_0 = backward(&log_m, &log_psi_n);
    let mut log_phi_0 = fit(&lb0, &log_psi_0, &b0_zero);
    let mut iterations = 0;
    for it in 1..=max_iter {
        iterations = it;
        if it > 1 {
            log_phi_0 = fit(&lb0, &log_psi_0, &b0_zero); // fit the start
        }
        let log_phi_n = forward(&log_m, &log_phi_0);
        log_psi_n = fit(&lbn, &log_phi_n, &bn_zero); // fit the end
        log_psi_0 = backward(&log_m, &log_psi_n);
        let residual = l1(&log_phi_0, &log_psi_0, &b0).max().double_value(&[]); // the start
        if residual.is_nan() {
            return Err(SinkhornError::NonFinite(format!(
                "the residual became NaN at iteration {it}: please report the inputs (this is a bug)"
            )));
        }
        if residual < tol {
            break;
        }
    }

    // Sweep through the K_t for every potential (SPEC §4: ψ_t = K_t ψ_{t+1}, φ_{t+1} = K_tᵀ φ_t).
    let mut log_psi = vec![log_psi_n];
    for lk in log_k.iter().rev() {
        let next = backward(lk, log_psi.last().unwrap());
        log_psi.push(next);
    }
    log_psi.reverse();
    let mut log_phi = vec![log_phi_0];
    for lk in &log_k {
        let next = forward(lk, log_phi.last().unwrap());
        log_phi.push(next);
    }
    let (log_psi, log_phi) = (Tensor::stack(&log_psi, 0), Tensor::stack(&log_phi, 0)); // [n+1, P, K]
    let marginals = (&log_phi + &log_psi).exp(); // [n+1, P, K]
    // SPEC §4, Doob tilt: T̄_t(x, y) = K_t(x, y) ψ_{t+1}(y) / ψ_t(x), all t at once.
    let (now, next) = (log_psi.narrow(0, 0, n), log_psi.narrow(0, 1, n)); // [n, P, K]
    let tilted = (&log_kst + next.unsqueeze(-2) - now.unsqueeze(-1)).exp(); // [n, P, K, K]
    let bridge = tilted.where_self(&now.isfinite().unsqueeze(-1), &kst); // ψ_t(x) = 0: K_t's row

    let start = l1(&log_phi.get(0), &log_psi.get(0), &b0);
    let per_problem = start.maximum(&l1(&log_phi.get(n), &log_psi.get(n), &bn)); // [P]
    let residual = per_problem.max().double_value(&[]);
    if !residual.is_finite() || marginals.isfinite().logical_not().any().int64_value(&[]) != 0 {
        return Err(SinkhornError::NonFinite(format!(
            "non-finite marginals or residual ({residual}) after {iterations} iterations: please report \
             the inputs (this is a bug)"
        )));
    }
    let converged = per_problem.lt(tol).reshape(batch.as_slice());

    // [T, P, ...] → T tensors [batch..., ...].
    let unflatten = |ts: Tensor, tail: &[i64]| -> Vec<Tensor> {
        let shape: Vec<i64> = [ts.size()[0]].iter().chain(&batch).chain(tail).copied().collect();
        ts.reshape(shape.as_slice()).unbind(0)
    };
    Ok(BridgeSolution {
        log_psi: unflatten(log_psi, &[k]),
        log_phi: unflatten(log_phi, &[k]),
        marginals: unflatten(marginals, &[k]),
        kernels: unflatten(bridge, &[k, k]),
        iterations,
        residual,
        converged,
    })
}

/// Removes the free additive constants from log-potentials, for distillation targets: each
/// log ψ_t (`[..., K]`) is centred over its K classes (mean of its finite entries subtracted; −∞
/// entries, where ψ_t = 0, stay −∞ and must be masked by the caller).
///
/// The exact system is only fixed up to ψ → cψ, φ → φ/c per problem. Centring every t separately
/// removes that constant and also one constant per step, which the exact recursion would keep but
/// the amortized bridge's self-normalised tilt T̄_t(y|x) ∝ K_t(x, y) ψ̂_{t+1}(y) (SPEC §4) ignores:
/// so the targets carry exactly the information the amortized bridge can express. Works the same
/// on log φ_t.
pub fn gauge_fixed(log_psi: &[Tensor]) -> Vec<Tensor> {
    log_psi
        .iter()
        .map(|l| {
            let finite = l.isfinite(); // [..., K]
            let count = finite.sum_dim_intlist(-1, true, l.kind()).clamp_min(1.0); // [..., 1]
            let sum = l.where_self(&finite, &l.zeros_like()).sum_dim_intlist(-1, true, l.kind()); // [..., 1]
            l - sum / count
        })
        .collect()
}

/// The marginals of `b0` pushed through fixed kernels: b_{t+1} = b_t · K_t (SPEC §4). Returns the
/// n+1 beliefs b_0..b_n, `[..., K]`. (The bridge's [`crate::bridge::reference_rollout`] also
/// recomputes each K_t from Ṫ at b_t; this one keeps the kernels.)
pub fn push_forward(kernels: &[Tensor], b0: &Tensor) -> Vec<Tensor> {
    let mut beliefs = vec![b0.shallow_clone()];
    for kt in kernels {
        let next = beliefs.last().unwrap().unsqueeze(-2).matmul(kt).squeeze_dim(-2); // [..., K]
        beliefs.push(next);
    }
    beliefs
}

/// Path KL(P_T̄ ‖ P_K) = Σ_t E_{x∼P_t} KL(T̄_t(x, ·) ‖ K_t(x, ·)) (SPEC §4, the training loss's path
/// term; the initial term KL(P_0 ‖ b_0) is 0 for a bridge that starts at b_0). `marginals`: P_0..P_{n−1}
/// (more are ignored), `bridge` and `reference`: n kernels `[..., K, K]`. Returns `[...]`. Entries
/// with T̄ = 0 contribute 0 (gradients stay finite there); T̄ > 0 where K = 0 gives +∞.
pub fn path_kl(marginals: &[Tensor], bridge: &[Tensor], reference: &[Tensor]) -> Tensor {
    assert_eq!(bridge.len(), reference.len(), "path_kl: one reference kernel per bridge kernel");
    assert!(marginals.len() >= bridge.len(), "path_kl: one marginal per step");
    let mut total = marginals[0].zeros_like().sum_dim_intlist(-1, false, marginals[0].kind()); // [...]
    for ((p, tb), kt) in marginals.iter().zip(bridge).zip(reference) {
        let on = tb.gt(0.0);
        let one = tb.ones_like();
        let (tb_safe, k_safe) = (tb.where_self(&on, &one), kt.where_self(&on, &one));
        let row = (tb * (tb_safe.log() - k_safe.log())).sum_dim_intlist(-1, false, tb.kind()); // [..., K]
        let weighted = (p * &row).where_self(&p.gt(0.0), &row.zeros_like());
        total += weighted.sum_dim_intlist(-1, false, p.kind());
    }
    total
}

/// log M in f64 (`[P, K, K]`), M = K_0⋯K_{n−1}. A plain chain of matmuls is exact to a few
/// ulps (all terms are non-negative, so nothing cancels) as long as every intermediate entry stays
/// in f64's normal range; the bounds Π_t min⁺K_t ≤ (positive entries) ≤ Π_t max-row-sum K_t say
/// whether it does. When they do not (entries below ~e^−690 / n, say), the chain is composed with
/// log-sum-exp instead: exact at any range, ~5× slower.
fn compose(range: &Range) -> Tensor {
    let lin = range.kernels.unbind(0); // n × [P, K, K], f64
    if lin.len() > 1 && range.log_min_pos > -690.0 && range.log_max_row < 690.0 {
        lin[1..].iter().fold(lin[0].shallow_clone(), |acc, kt| acc.matmul(kt)).log()
    } else {
        let log_k: Vec<Tensor> = lin.iter().map(|kt| kt.log()).collect();
        log_k[1..].iter().fold(log_k[0].shallow_clone(), |acc, lk| {
            (acc.unsqueeze(-1) + lk.unsqueeze(-3)).logsumexp([-2], false)
        })
    }
}

/// log(K ψ) from log K `[P, K, K]` and log ψ `[P, K]`.
fn backward(log_k: &Tensor, log_psi: &Tensor) -> Tensor {
    (log_k + log_psi.unsqueeze(-2)).logsumexp([-1], false)
}

/// log(Kᵀ φ) from log K `[P, K, K]` and log φ `[P, K]`.
fn forward(log_k: &Tensor, log_phi: &Tensor) -> Tensor {
    (log_k + log_phi.unsqueeze(-1)).logsumexp([-2], false)
}

/// ‖exp(log φ + log ψ) − b‖₁ per problem, `[P]`.
fn l1(log_phi: &Tensor, log_psi: &Tensor, b: &Tensor) -> Tensor {
    ((log_phi + log_psi).exp() - b).abs().sum_dim_intlist(-1, false, b.kind())
}

/// Checks shapes, kinds and devices; returns the leading dims and K.
fn validate(kernels: &[Tensor], b0: &Tensor, bn: &Tensor) -> Result<(Vec<i64>, i64), SinkhornError> {
    if kernels.is_empty() {
        return Err(SinkhornError::Shape("need at least one reference kernel (n ≥ 1)".into()));
    }
    let shape = b0.size();
    let Some((&k, batch)) = shape.split_last() else {
        return Err(SinkhornError::Shape("b_0 must have shape [..., K], got a scalar".into()));
    };
    if k == 0 {
        return Err(SinkhornError::Shape("b_0 has K = 0 classes".into()));
    }
    if bn.size() != shape {
        return Err(SinkhornError::Shape(format!(
            "b_0 is {shape:?} but b_n is {:?}: they must match",
            bn.size()
        )));
    }
    let want: Vec<i64> = batch.iter().copied().chain([k, k]).collect();
    let (kind, device) = (b0.kind(), b0.device());
    if !matches!(kind, Kind::Float | Kind::Double) {
        return Err(SinkhornError::Kind(format!("b_0 is {kind:?}: use f32 or f64")));
    }
    for (t, kt) in kernels.iter().enumerate() {
        if kt.size() != want {
            return Err(SinkhornError::Shape(format!(
                "kernel K_{t} is {:?} but b_0 {shape:?} needs {want:?}",
                kt.size()
            )));
        }
    }
    let all: Vec<(String, &Tensor)> = [("b_0".to_string(), b0), ("b_n".to_string(), bn)]
        .into_iter()
        .chain(kernels.iter().enumerate().map(|(t, kt)| (format!("K_{t}"), kt)))
        .collect();
    for (name, x) in &all {
        if x.kind() != kind || x.device() != device {
            return Err(SinkhornError::Kind(format!(
                "{name} is {:?} on {:?} but b_0 is {kind:?} on {device:?}: convert them to one kind \
                 and device",
                x.kind(),
                x.device()
            )));
        }
    }
    Ok((batch.to_vec(), k))
}

/// The kernels in f64 (`[n, P, K, K]`) and the log-bounds Σ_t log min⁺K_t and Σ_t log max-row-sum K_t
/// that `compose` needs.
struct Range {
    kernels: Tensor,
    log_min_pos: f64,
    log_max_row: f64,
}

/// Checks that the kernels (`[n, P, K, K]`) and beliefs are finite and non-negative, and measures
/// the kernels' range, in one synchronisation.
fn check_values(kst: &Tensor, b0: &Tensor, bn: &Tensor) -> Result<Range, SinkhornError> {
    let n = kst.size()[0] as usize;
    let dims = [1i64, 2, 3];
    let nonfinite = kst.isfinite().logical_not().any_dims(dims.as_slice(), false); // [n]
    let negative = kst.lt(0.0).any_dims(dims.as_slice(), false); // [n]
    let beliefs = [b0, bn].map(|b| [b.isfinite().logical_not().any(), b.lt(0.0).any()]);
    let kernels = kst.to_kind(Kind::Double);
    let min_pos = kernels.masked_fill(&kernels.le(0.0), f64::INFINITY).amin(dims, false); // [n]
    let max_row = kernels.sum_dim_intlist(-1, false, Kind::Double).amax([1, 2], false); // [n]
    let scalars = Tensor::stack(&beliefs.iter().flatten().collect::<Vec<_>>(), 0).to_kind(Kind::Double);
    let ranges = Tensor::stack(&[min_pos.log().sum(Kind::Double), max_row.log().sum(Kind::Double)], 0);
    let all =
        Tensor::cat(&[nonfinite.to_kind(Kind::Double), negative.to_kind(Kind::Double), scalars, ranges], 0);
    let v = to_vec_f64(&all); // [n non-finite?, n negative?, b_0 ×2, b_n ×2, 2 bounds]
    let named = (0..n).map(|t| (format!("K_{t}"), v[t], v[n + t]));
    let named =
        [("b_0".to_string(), v[2 * n], v[2 * n + 1]), ("b_n".to_string(), v[2 * n + 2], v[2 * n + 3])]
            .into_iter()
            .chain(named);
    for (name, nonfinite, negative) in named {
        if nonfinite != 0.0 {
            return Err(SinkhornError::NonFinite(format!("{name} contains NaN or ±∞")));
        }
        if negative != 0.0 {
            return Err(SinkhornError::Negative(format!(
                "{name} has negative entries: kernels and beliefs must be non-negative"
            )));
        }
    }
    Ok(Range { kernels, log_min_pos: v[2 * n + 4], log_max_row: v[2 * n + 5] })
}

/// Checks that b_0 has mass and that b_n carries the same; returns b_n rescaled to b_0's mass.
fn check_mass(b0: &Tensor, bn: &Tensor, batch: &[i64]) -> Result<Tensor, SinkhornError> {
    let m0 = b0.sum_dim_intlist(-1, true, b0.kind()); // [P, 1]
    let mn = bn.sum_dim_intlist(-1, true, bn.kind()); // [P, 1]
    let empty = m0.le(0.0).reshape([-1]);
    let off = (&m0 - &mn).abs().gt_tensor(&(&m0 * MASS_TOL)).reshape([-1]);
    for (bad, what) in [(empty, "b_0 has no mass"), (off, "b_0 and b_n carry different total mass")] {
        if bad.any().int64_value(&[]) != 0 {
            let first = first_true(&bad);
            let (a, b) = (m0.double_value(&[first, 0]), mn.double_value(&[first, 0]));
            return Err(SinkhornError::Mass(format!(
                "{what} in {} problem(s); first at batch index {:?} (Σb_0 = {a}, Σb_n = {b}, relative \
                 tolerance {MASS_TOL}): pass probability vectors",
                count_true(&bad),
                unravel(first, batch)
            )));
        }
    }
    Ok(bn * (&m0 / &mn))
}

/// Feasibility of a coupling on supp M (`log_m` `[P, K, K]`), per problem on the CPU (the check
/// is combinatorial and tiny): reachability both ways, then, for K ≤ [`HALL_MAX_K`], Hall's
/// condition b_0(S) ≤ b_n(N(S)) for every set S of start states, N(S) the states M reaches from S.
/// With equal masses Hall's condition is necessary and sufficient (Gale's supply–demand theorem).
/// The reachability checks are exact (any positive mass counts), which the log-domain divisions
/// need; Hall's allows a rounding slack, since a tie b_0(S) = b_n(N(S)) is feasible (its coupling
/// sits on the boundary).
fn check_feasible(log_m: &Tensor, b0: &Tensor, bn: &Tensor, batch: &[i64]) -> Result<(), SinkhornError> {
    let k = b0.size()[1] as usize;
    let supp = to_vec_i64(&log_m.isfinite()); // [P·K·K]: M(x, y) > 0
    let (b0v, bnv) = (to_vec_f64(b0), to_vec_f64(bn)); // [P·K]
    let eps = if b0.kind() == Kind::Float { f32::EPSILON as f64 } else { f64::EPSILON };
    let mut hall = Hall::new(k);
    let (mut problems, mut first) = (0, None);
    for (i, ((m, a), b)) in supp.chunks(k * k).zip(b0v.chunks(k)).zip(bnv.chunks(k)).enumerate() {
        let on = |x: usize, y: usize| m[x * k + y] != 0;
        let stuck = (0..k).find(|&x| a[x] > 0.0 && !(0..k).any(|y| b[y] > 0.0 && on(x, y)));
        let orphan = (0..k).find(|&y| b[y] > 0.0 && !(0..k).any(|x| a[x] > 0.0 && on(x, y)));
        let why = match (stuck, orphan) {
            (Some(x), _) => Some(format!(
                "start state {x} (b_0 mass {:.3e}) reaches no state of b_n's support {:?}",
                a[x],
                support(b)
            )),
            (None, Some(y)) => Some(format!(
                "b_n puts mass {:.3e} on state {y}, which no state of b_0's support {:?} reaches",
                b[y],
                support(a)
            )),
            (None, None) if k as i64 <= HALL_MAX_K => {
                let slack = 16.0 * k as f64 * eps * a.iter().sum::<f64>();
                hall.violation(m, a, b, slack)
            }
            (None, None) => None,
        };
        if let Some(why) = why {
            problems += 1;
            first.get_or_insert((i as i64, why));
        }
    }
    match first {
        None => Ok(()),
        Some((i, why)) => Err(SinkhornError::Infeasible { problems, first_index: unravel(i, batch), why }),
    }
}

/// Hall's condition over all 2^K sets of start states, with bitmasks; the buffers are reused
/// across problems.
struct Hall {
    k: usize,
    mass0: Vec<f64>,  // b_0(S), by set S of start states
    mass_n: Vec<f64>, // b_n(T), by set T of end states
    nbr: Vec<u64>,    // N(S)
}

impl Hall {
    fn new(k: usize) -> Self {
        let sets = if k as i64 <= HALL_MAX_K { 1 << k } else { 0 };
        Hall { k, mass0: vec![0.0; sets], mass_n: vec![0.0; sets], nbr: vec![0; sets] }
    }

    /// Why the problem (supp `m` `[K·K]`, b_0 `a`, b_n `b`) violates Hall's condition, if it does.
    fn violation(&mut self, m: &[i64], a: &[f64], b: &[f64], slack: f64) -> Option<String> {
        let k = self.k;
        let rows: Vec<u64> =
            (0..k).map(|x| (0..k).filter(|&y| m[x * k + y] != 0).fold(0, |r, y| r | 1 << y)).collect();
        let mut worst: Option<(usize, f64)> = None;
        for s in 1..1usize << k {
            let (low, rest) = (s.trailing_zeros() as usize, s & (s - 1));
            self.mass0[s] = self.mass0[rest] + a[low];
            self.mass_n[s] = self.mass_n[rest] + b[low];
            self.nbr[s] = self.nbr[rest] | rows[low];
        }
        for s in 1..1usize << k {
            let deficit = self.mass0[s] - self.mass_n[self.nbr[s] as usize];
            if deficit > slack && worst.is_none_or(|(_, d)| deficit > d) {
                worst = Some((s, deficit));
            }
        }
        let (s, _) = worst?;
        let bits = |set: u64| (0..k).filter(move |&x| set >> x & 1 == 1).collect::<Vec<_>>();
        let reach: Vec<usize> = bits(self.nbr[s]).into_iter().filter(|&y| b[y] > 0.0).collect();
        Some(format!(
            "Hall's condition fails: start states {:?} carry b_0 mass {:.6} but reach only the b_n \
             states {reach:?}, which carry {:.6}",
            bits(s as u64),
            self.mass0[s],
            self.mass_n[self.nbr[s] as usize]
        ))
    }
}

fn support(b: &[f64]) -> Vec<usize> {
    (0..b.len()).filter(|&i| b[i] > 0.0).collect()
}

fn to_vec_f64(t: &Tensor) -> Vec<f64> {
    Vec::<f64>::try_from(&t.to_device(Device::Cpu).to_kind(Kind::Double).reshape([-1]))
        .expect("tensor to Vec<f64>")
}

fn to_vec_i64(t: &Tensor) -> Vec<i64> {
    Vec::<i64>::try_from(&t.to_device(Device::Cpu).to_kind(Kind::Int64).reshape([-1]))
        .expect("tensor to Vec<i64>")
}

fn first_true(mask: &Tensor) -> i64 {
    to_vec_i64(mask).iter().position(|&v| v != 0).expect("a true entry") as i64
}

fn count_true(mask: &Tensor) -> usize {
    to_vec_i64(mask).iter().filter(|&&v| v != 0).count()
}

/// Flat problem index → index into the leading dims.
fn unravel(mut flat: i64, batch: &[i64]) -> Vec<i64> {
    let mut index = vec![0; batch.len()];
    for (slot, &d) in index.iter_mut().zip(batch).rev() {
        *slot = flat % d;
        flat /= d;
    }
    index
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use serde_json::json;

    const TOL: f64 = 1e-12;
    const MAX_ITER: usize = 20_000;

    /// A row-stochastic K×K matrix (row-major); with `zeros`, each entry is 0 with that probability
    /// (every row keeps at least one non-zero).
    fn kernel(rng: &mut ChaCha8Rng, k: usize, zeros: f64) -> Vec<f64> {
        let mut m = vec![0.0; k * k];
        for x in 0..k {
            let keep = rng.random_range(0..k);
            for y in 0..k {
                if y == keep || rng.random::<f64>() >= zeros {
                    m[x * k + y] = 0.05 + rng.random::<f64>();
                }
            }
            let s: f64 = m[x * k..(x + 1) * k].iter().sum();
            m[x * k..(x + 1) * k].iter_mut().for_each(|v| *v /= s);
        }
        m
    }

    fn prob(rng: &mut ChaCha8Rng, k: usize, zeros: f64) -> Vec<f64> {
        let keep = rng.random_range(0..k);
        let mut b: Vec<f64> = (0..k)
            .map(|x| if x == keep || rng.random::<f64>() >= zeros { 0.05 + rng.random::<f64>() } else { 0.0 })
            .collect();
        let s: f64 = b.iter().sum();
        b.iter_mut().for_each(|v| *v /= s);
        b
    }

    fn matmul(a: &[f64], b: &[f64], k: usize) -> Vec<f64> {
        let mut c = vec![0.0; k * k];
        for x in 0..k {
            for y in 0..k {
                c[x * k + y] = (0..k).map(|z| a[x * k + z] * b[z * k + y]).sum();
            }
        }
        c
    }

    /// b · K_0⋯K_{n−1}, plain f64.
    fn push(b: &[f64], kernels: &[Vec<f64>], k: usize) -> Vec<f64> {
        kernels
            .iter()
            .fold(b.to_vec(), |b, m| (0..k).map(|y| (0..k).map(|x| b[x] * m[x * k + y]).sum()).collect())
    }

    fn tensor(v: &[f64], shape: &[i64]) -> Tensor {
        Tensor::from_slice(v).reshape(shape)
    }

    fn vec(t: &Tensor) -> Vec<f64> {
        to_vec_f64(t)
    }

    fn max_abs(a: &Tensor, b: &Tensor) -> f64 {
        (a.to_kind(Kind::Double) - b.to_kind(Kind::Double)).abs().max().double_value(&[])
    }

    /// One problem: kernels, b_0, b_n (plain f64, row-major).
    struct Problem {
        k: usize,
        kernels: Vec<Vec<f64>>,
        b0: Vec<f64>,
        bn: Vec<f64>,
    }

    /// A feasible problem: b_n is b_0 pushed through other kernels with the same support, so a
    /// coupling on the support exists by construction.
    fn feasible(rng: &mut ChaCha8Rng, k: usize, n: usize, zeros: f64) -> Problem {
        let kernels: Vec<Vec<f64>> = (0..n).map(|_| kernel(rng, k, zeros)).collect();
        let other: Vec<Vec<f64>> = kernels
            .iter()
            .map(|m| {
                let mut o: Vec<f64> =
                    m.iter().map(|&v| if v > 0.0 { v * (0.2 + rng.random::<f64>()) } else { 0.0 }).collect();
                for x in 0..k {
                    let s: f64 = o[x * k..(x + 1) * k].iter().sum();
                    o[x * k..(x + 1) * k].iter_mut().for_each(|v| *v /= s);
                }
                o
            })
            .collect();
        let b0 = prob(rng, k, zeros);
        let bn = push(&b0, &other, k);
        Problem { k, kernels, b0, bn }
    }

    /// Stacks problems of one (K, n) into batch tensors with leading dims `batch`.
    fn stack(problems: &[Problem], batch: &[i64]) -> (Vec<Tensor>, Tensor, Tensor) {
        let k = problems[0].k as i64;
        let n = problems[0].kernels.len();
        let shape = |tail: &[i64]| -> Vec<i64> { batch.iter().chain(tail).copied().collect() };
        let kernels = (0..n)
            .map(|t| {
                let flat: Vec<f64> = problems.iter().flat_map(|p| p.kernels[t].clone()).collect();
                tensor(&flat, &shape(&[k, k]))
            })
            .collect();
        let b0: Vec<f64> = problems.iter().flat_map(|p| p.b0.clone()).collect();
        let bn: Vec<f64> = problems.iter().flat_map(|p| p.bn.clone()).collect();
        (kernels, tensor(&b0, &shape(&[k])), tensor(&bn, &shape(&[k])))
    }

    fn solve_one(p: &Problem) -> BridgeSolution {
        let (kernels, b0, bn) = stack(std::slice::from_ref(p), &[]);
        solve(&kernels, &b0, &bn, TOL, MAX_ITER).expect("a feasible problem solves")
    }

    #[test]
    fn static_coupling_matches_pot_entropic_ot() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut problems = Vec::new();
        for &n in &[1, 3, 5] {
            for &k in &[3, 5, 8] {
                let kernels: Vec<Vec<f64>> = (0..n).map(|_| kernel(&mut rng, k, 0.0)).collect();
                let (b0, bn) = (prob(&mut rng, k, 0.0), prob(&mut rng, k, 0.0));
                problems.push(Problem { k, kernels, b0, bn });
            }
        }
        problems.push(feasible(&mut rng, 5, 2, 0.4)); // exact zeros: C = +∞ there
        let cases: Vec<_> = problems
            .iter()
            .map(|p| {
                let rows = |m: &Vec<f64>| m.chunks(p.k).map(|r| r.to_vec()).collect::<Vec<_>>();
                json!({"kernels": p.kernels.iter().map(rows).collect::<Vec<_>>(), "b0": p.b0, "bn": p.bn})
            })
            .collect();
        let out = crate::pyref::run(
            "pot_ref.py",
            &json!({"reg": 1.0, "num_iter_max": 100_000, "stop_thr": 1e-13, "cases": cases}),
        );
        let mut worst: f64 = 0.0;
        for (p, plan) in problems.iter().zip(out["plans"].as_array().unwrap()) {
            let k = p.k;
            let sol = solve_one(p);
            assert!(sol.residual < TOL, "residual {}", sol.residual);
            let m = p.kernels[1..].iter().fold(p.kernels[0].clone(), |acc, b| matmul(&acc, b, k));
            let (phi0, psin) = (vec(&sol.log_phi[0].exp()), vec(&sol.log_psi[p.kernels.len()].exp()));
            for x in 0..k {
                for y in 0..k {
                    let ours = phi0[x] * m[x * k + y] * psin[y];
                    let theirs = plan[x][y].as_f64().unwrap();
                    worst = worst.max((ours - theirs).abs());
                }
            }
        }
        eprintln!("max |π − π_POT| = {worst:.3e} over {} problems", problems.len());
        assert!(worst < 1e-9, "static coupling differs from POT by {worst:.3e}");
    }

    /// All K^{n+1} paths, with IPF on the path measure (independent of the solver), K = 3, n = 3.
    #[test]
    fn matches_brute_force_ipf_on_paths() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let (k, n) = (3usize, 3usize);
        let (mut worst_p, mut worst_kl, mut worst_t) = (0.0f64, 0.0f64, 0.0f64);
        for case in 0..6 {
            let p = if case < 4 {
                let kernels: Vec<Vec<f64>> = (0..n).map(|_| kernel(&mut rng, k, 0.0)).collect();
                Problem { k, kernels, b0: prob(&mut rng, k, 0.0), bn: prob(&mut rng, k, 0.0) }
            } else {
                feasible(&mut rng, k, n, 0.35)
            };
            let paths: Vec<Vec<usize>> = (0..k.pow(n as u32 + 1))
                .map(|i| (0..=n).map(|t| i / k.pow(t as u32) % k).collect())
                .collect();
            let chain =
                |path: &[usize]| -> f64 { (0..n).map(|t| p.kernels[t][path[t] * k + path[t + 1]]).product() };
            // IPF from the counting measure on x_0 (any positive start law gives the same bridge).
            let mut w: Vec<f64> = paths.iter().map(|q| chain(q)).collect();
            for _ in 0..100_000 {
                let mut m0 = vec![0.0; k];
                paths.iter().zip(&w).for_each(|(q, &v)| m0[q[0]] += v);
                paths
                    .iter()
                    .zip(w.iter_mut())
                    .for_each(|(q, v)| *v *= if m0[q[0]] > 0.0 { p.b0[q[0]] / m0[q[0]] } else { 0.0 });
                let mut mn = vec![0.0; k];
                paths.iter().zip(&w).for_each(|(q, &v)| mn[q[n]] += v);
                paths
                    .iter()
                    .zip(w.iter_mut())
                    .for_each(|(q, v)| *v *= if mn[q[n]] > 0.0 { p.bn[q[n]] / mn[q[n]] } else { 0.0 });
                let mut m0 = vec![0.0; k];
                paths.iter().zip(&w).for_each(|(q, &v)| m0[q[0]] += v);
                if (0..k).map(|x| (m0[x] - p.b0[x]).abs()).sum::<f64>() < 1e-15 {
                    break;
                }
            }
            // Reference path law started at b_0: KL(P ‖ b_0(x_0) ∏ K_t) is the path KL.
            let kl: f64 = paths
                .iter()
                .zip(&w)
                .filter(|&(_, &v)| v > 0.0)
                .map(|(q, &v)| v * (v / (p.b0[q[0]] * chain(q))).ln())
                .sum();
            let sol = solve_one(&p);
            for t in 0..=n {
                let mut pt = vec![0.0; k];
                paths.iter().zip(&w).for_each(|(q, &v)| pt[q[t]] += v);
                let ours = vec(&sol.marginals[t]);
                worst_p = worst_p.max((0..k).map(|x| (ours[x] - pt[x]).abs()).fold(0.0, f64::max));
                if t < n {
                    // Bridge kernel = the path measure's conditional P(x_{t+1} | x_t).
                    let tb = vec(&sol.kernels[t]);
                    for x in (0..k).filter(|&x| pt[x] > 1e-12) {
                        for y in 0..k {
                            let joint: f64 = paths
                                .iter()
                                .zip(&w)
                                .filter(|(q, _)| q[t] == x && q[t + 1] == y)
                                .map(|(_, &v)| v)
                                .sum();
                            worst_t = worst_t.max((tb[x * k + y] - joint / pt[x]).abs());
                        }
                    }
                }
            }
            let (kernels, _, _) = stack(std::slice::from_ref(&p), &[]);
            let ours_kl = path_kl(&sol.marginals, &sol.kernels, &kernels).double_value(&[]);
            worst_kl = worst_kl.max((ours_kl - kl).abs());
            assert!(kl > 1e-3, "a non-trivial bridge (KL {kl})");
        }
        eprintln!("brute force: max |ΔP_t| = {worst_p:.3e}, |ΔT̄_t| = {worst_t:.3e}, |ΔKL| = {worst_kl:.3e}");
        assert!(
            worst_p < 1e-10 && worst_t < 1e-9 && worst_kl < 1e-10,
            "{worst_p:.3e} {worst_t:.3e} {worst_kl:.3e}"
        );
    }

    #[test]
    fn doob_kernels_are_row_stochastic_and_carry_the_marginals() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (k, n, batch) = (6usize, 4usize, [4i64, 3]);
        let problems: Vec<Problem> =
            (0..12).map(|i| feasible(&mut rng, k, n, if i % 2 == 0 { 0.0 } else { 0.5 })).collect();
        let (kernels, b0, bn) = stack(&problems, &batch);
        let sol = solve(&kernels, &b0, &bn, TOL, MAX_ITER).unwrap();
        assert_eq!(sol.marginals.len(), n + 1);
        assert_eq!(sol.kernels[0].size(), vec![4, 3, k as i64, k as i64]);
        assert!(max_abs(&sol.marginals[0], &b0) < 1e-11 && max_abs(&sol.marginals[n], &bn) < 1e-11);
        let mut worst_row: f64 = 0.0;
        for t in 0..n {
            let rows = sol.kernels[t].sum_dim_intlist(-1, false, Kind::Double) - 1.0;
            let on = sol.marginals[t].gt(0.0);
            worst_row = worst_row.max(rows.abs().where_self(&on, &rows.zeros_like()).max().double_value(&[]));
        }
        let rolled = push_forward(&sol.kernels, &sol.marginals[0]);
        let worst_roll = (0..=n).map(|t| max_abs(&rolled[t], &sol.marginals[t])).fold(0.0, f64::max);
        eprintln!("Doob: max |row sum − 1| = {worst_row:.3e}, max |P_t T̄_t − P_t+1| = {worst_roll:.3e}");
        assert!(worst_row < 1e-12 && worst_roll < 1e-12);
        // The returned potentials satisfy both recursions (relative to their scale).
        let rel = |a: &Tensor, b: &Tensor| max_abs(a, b) / (1.0 + b.abs().max().double_value(&[]));
        for (t, kt) in kernels.iter().enumerate() {
            let (psi, psi_next) = (sol.log_psi[t].exp(), sol.log_psi[t + 1].exp());
            let (phi, phi_next) = (sol.log_phi[t].exp(), sol.log_phi[t + 1].exp());
            assert!(rel(&kt.matmul(&psi_next.unsqueeze(-1)).squeeze_dim(-1), &psi) < 1e-12);
            assert!(rel(&phi.unsqueeze(-2).matmul(kt).squeeze_dim(-2), &phi_next) < 1e-12);
        }
    }

    #[test]
    fn a_batch_equals_its_problems_solved_alone() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let (k, n) = (4usize, 3usize);
        let problems: Vec<Problem> =
            (0..6).map(|i| feasible(&mut rng, k, n, [0.0, 0.3, 0.6][i % 3])).collect();
        let (kernels, b0, bn) = stack(&problems, &[3, 2]);
        let batch = solve(&kernels, &b0, &bn, TOL, MAX_ITER).unwrap();
        assert_eq!(batch.converged.size(), vec![3, 2]);
        let fixed = gauge_fixed(&batch.log_psi);
        let mut worst: f64 = 0.0;
        for (i, p) in problems.iter().enumerate() {
            let (a, b) = (i as i64 / 2, i as i64 % 2);
            let alone = solve_one(p);
            assert!(alone.iterations <= batch.iterations);
            let alone_fixed = gauge_fixed(&alone.log_psi);
            for t in 0..=n {
                worst = worst.max(max_abs(&batch.marginals[t].get(a).get(b), &alone.marginals[t]));
                let (x, y) = (fixed[t].get(a).get(b), &alone_fixed[t]);
                assert_eq!(
                    vec(&x.isfinite().to_kind(Kind::Double)),
                    vec(&y.isfinite().to_kind(Kind::Double))
                );
                let on = y.isfinite();
                worst = worst
                    .max(max_abs(&x.where_self(&on, &x.zeros_like()), &y.where_self(&on, &y.zeros_like())));
                if t < n {
                    worst = worst.max(max_abs(&batch.kernels[t].get(a).get(b), &alone.kernels[t]));
                }
            }
        }
        eprintln!("batched vs alone: max difference {worst:.3e}");
        assert!(worst < 1e-9, "{worst:.3e}");
    }

    #[test]
    fn sparse_feasible_problems_converge_in_f64_and_f32() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (k, n) = (8usize, 8usize);
        let problems: Vec<Problem> = (0..64).map(|_| feasible(&mut rng, k, n, 0.6)).collect();
        let (kernels, b0, bn) = stack(&problems, &[8, 8]);
        assert!(kernels[0].eq(0.0).any().int64_value(&[]) != 0 && b0.eq(0.0).any().int64_value(&[]) != 0);
        let sol = solve(&kernels, &b0, &bn, 1e-10, MAX_ITER).unwrap();
        assert!(sol.residual < 1e-10 && sol.converged.all().int64_value(&[]) != 0);
        assert!(sol.marginals.iter().chain(&sol.kernels).all(|t| t.isnan().any().int64_value(&[]) == 0));
        let f32s = |ts: &[Tensor]| ts.iter().map(|t| t.to_kind(Kind::Float)).collect::<Vec<_>>();
        let sol32 =
            solve(&f32s(&kernels), &b0.to_kind(Kind::Float), &bn.to_kind(Kind::Float), 1e-5, MAX_ITER)
                .unwrap();
        assert_eq!(sol32.marginals[0].kind(), Kind::Float);
        assert!(sol32.residual < 1e-5 && sol32.converged.all().int64_value(&[]) != 0);
        let worst = (0..=n).map(|t| max_abs(&sol32.marginals[t], &sol.marginals[t])).fold(0.0, f64::max);
        eprintln!(
            "sparse 64×K8×n8: f64 {} iterations, residual {:.2e}; f32 {} iterations, residual {:.2e}, \
             max |ΔP| vs f64 {worst:.2e}",
            sol.iterations, sol.residual, sol32.iterations, sol32.residual
        );
        assert!(worst < 1e-4);
    }

    /// Two blocks {0, 1} and {2, 3} that never mix.
    fn blocks() -> Vec<f64> {
        vec![0.5, 0.5, 0.0, 0.0, 0.3, 0.7, 0.0, 0.0, 0.0, 0.0, 0.6, 0.4, 0.0, 0.0, 0.1, 0.9]
    }

    #[test]
    fn unreachable_targets_are_reported_infeasible() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        // Six problems on the block kernels; problems 4 and 5 put b_n mass in the other block.
        let mut problems: Vec<Problem> = (0..6)
            .map(|_| {
                let b0 = vec![0.4, 0.6, 0.0, 0.0];
                let m = 0.5 + 0.1 * rng.random::<f64>();
                let bn = vec![m, 1.0 - m, 0.0, 0.0];
                Problem { k: 4, kernels: vec![blocks(), blocks()], b0, bn }
            })
            .collect();
        problems[4].bn = vec![0.5, 0.3, 0.2, 0.0];
        problems[5].bn = vec![0.0, 0.0, 0.5, 0.5];
        let (kernels, b0, bn) = stack(&problems, &[2, 3]);
        match solve(&kernels, &b0, &bn, TOL, MAX_ITER) {
            Err(e @ SinkhornError::Infeasible { .. }) => {
                let SinkhornError::Infeasible { problems, ref first_index, ref why } = e else {
                    unreachable!()
                };
                assert_eq!((problems, first_index.clone()), (2, vec![1, 1]));
                assert!(why.contains("state 2"), "{why}");
                eprintln!("{e}");
            }
            other => panic!("expected Infeasible, got {:?}", other.map(|s| s.residual)),
        }
        // A start state that reaches nothing in b_n's support.
        let p = Problem {
            k: 4,
            kernels: vec![blocks()],
            b0: vec![0.5, 0.0, 0.5, 0.0],
            bn: vec![0.5, 0.5, 0.0, 0.0],
        };
        let (kernels, b0, bn) = stack(std::slice::from_ref(&p), &[]);
        let err = solve(&kernels, &b0, &bn, TOL, MAX_ITER).err().expect("infeasible");
        assert!(matches!(&err, SinkhornError::Infeasible { first_index, .. } if first_index.is_empty()));
        assert!(err.to_string().contains("start state 2"), "{err}");
    }

    /// States 0 and 1 both lead only to 0; state 2 leads to 1 or 2. Every singleton condition
    /// holds, but {0, 1} carries 0.8 of b_0 and reaches only 0.5 of b_n.
    fn hall_only(k: usize) -> Problem {
        let mut m = vec![0.0; k * k];
        m[0] = 1.0;
        m[k] = 1.0;
        for x in 2..k {
            for y in 1..k {
                m[x * k + y] = 1.0 / (k - 1) as f64;
            }
        }
        let mut b0 = vec![0.4, 0.4];
        b0.extend(vec![0.2 / (k - 2) as f64; k - 2]);
        let mut bn = vec![0.5];
        bn.extend(vec![0.5 / (k - 1) as f64; k - 1]);
        Problem { k, kernels: vec![m], b0, bn }
    }

    #[test]
    fn hall_violations_are_infeasible_and_large_k_shows_as_not_converged() {
        let p = hall_only(3);
        let (kernels, b0, bn) = stack(std::slice::from_ref(&p), &[]);
        let err = solve(&kernels, &b0, &bn, TOL, MAX_ITER).err().expect("infeasible by Hall");
        assert!(err.to_string().contains("Hall") && err.to_string().contains("[0, 1]"), "{err}");
        // Above HALL_MAX_K the same defect passes the checks: a large residual, not NaN.
        let p = hall_only(HALL_MAX_K as usize + 1);
        let (kernels, b0, bn) = stack(std::slice::from_ref(&p), &[]);
        let sol = solve(&kernels, &b0, &bn, 1e-8, 300).expect("passes the reachability checks");
        assert_eq!(sol.iterations, 300);
        assert!(sol.residual.is_finite() && sol.residual > 0.1, "residual {}", sol.residual);
        assert_eq!(sol.converged.int64_value(&[]), 0);
        assert!(sol.marginals.iter().chain(&sol.kernels).all(|t| t.isfinite().all().int64_value(&[]) != 0));
    }

    #[test]
    fn reports_iterations_and_residual() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let p = feasible(&mut rng, 5, 3, 0.5);
        let (kernels, b0, bn) = stack(std::slice::from_ref(&p), &[]);
        let full = solve(&kernels, &b0, &bn, 1e-11, MAX_ITER).unwrap();
        assert!(full.iterations > 1 && full.iterations < MAX_ITER && full.residual < 1e-11);
        assert_ne!(full.converged.int64_value(&[]), 0);
        let one = solve(&kernels, &b0, &bn, 1e-11, 1).unwrap();
        assert_eq!(one.iterations, 1);
        assert!(one.residual > 1e-11 && one.converged.int64_value(&[]) == 0);
        // The reported residual is the returned marginals' violation.
        let l1 = (&one.marginals[0] - &b0).abs().sum(Kind::Double).double_value(&[]);
        assert!((one.residual - l1).abs() < 1e-15, "{} vs {l1}", one.residual);
        eprintln!(
            "converged in {} iterations, residual {:.2e}; after 1: {:.2e}",
            full.iterations, full.residual, one.residual
        );
    }

    #[test]
    fn rejects_bad_inputs_with_reasons() {
        let k = tensor(&blocks(), &[4, 4]);
        let b = tensor(&[0.25; 4], &[4]);
        let e = |r: Result<BridgeSolution, SinkhornError>| r.err().expect("an error").to_string();
        assert!(e(solve(&[], &b, &b, TOL, 10)).contains("at least one"));
        assert!(e(solve(&[k.shallow_clone()], &b, &tensor(&[0.5; 2], &[2]), TOL, 10)).contains("must match"));
        assert!(e(solve(&[k.reshape([1, 4, 4])], &b, &b, TOL, 10)).contains("kernel K_0"));
        assert!(e(solve(&[&k * -1.0], &b, &b, TOL, 10)).contains("negative"));
        assert!(e(solve(&[k.shallow_clone()], &(&b * f64::NAN), &b, TOL, 10)).contains("NaN"));
        assert!(e(solve(&[k.shallow_clone()], &b, &(&b * 0.9), TOL, 10)).contains("different total mass"));
        assert!(e(solve(&[k.to_kind(Kind::Float)], &b, &b, TOL, 10)).contains("one kind"));
    }

    #[test]
    fn product_kernel_is_exact_at_any_range() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let exact = |lk: &[Tensor]| {
            lk[1..].iter().fold(lk[0].shallow_clone(), |acc, b| {
                (acc.unsqueeze(-1) + b.unsqueeze(-3)).logsumexp([-2], false)
            })
        };
        for tiny in [None, Some(1e-40), Some(1e-200)] {
            let problems: Vec<Problem> = (0..6)
                .map(|i| {
                    let mut p = feasible(&mut rng, 5, 4, [0.0, 0.5][i % 2]);
                    if let Some(v) = tiny {
                        p.kernels
                            .iter_mut()
                            .for_each(|m| m.iter_mut().step_by(3).filter(|v| **v > 0.0).for_each(|e| *e = v));
                    }
                    p
                })
                .collect();
            let (kernels, b0, bn) = stack(&problems, &[6]);
            let log_k: Vec<Tensor> = kernels.iter().map(|k| k.log()).collect();
            let range = check_values(&Tensor::stack(&kernels, 0), &b0, &bn).unwrap();
            assert_eq!(range.log_min_pos > -690.0, tiny != Some(1e-200), "the fast path is taken when safe");
            let (fast, slow) = (compose(&range), exact(&log_k));
            assert_eq!(
                vec(&fast.isfinite().to_kind(Kind::Double)),
                vec(&slow.isfinite().to_kind(Kind::Double))
            );
            let on = slow.isfinite();
            let err =
                max_abs(&fast.where_self(&on, &fast.zeros_like()), &slow.where_self(&on, &slow.zeros_like()));
            assert!(err < 1e-12, "log M differs by {err:.3e} (tiny entries {tiny:?})");
        }
    }

    #[test]
    fn gauge_fixing_removes_the_free_constant() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let problems: Vec<Problem> = (0..4).map(|_| feasible(&mut rng, 5, 3, 0.4)).collect();
        let (kernels, b0, bn) = stack(&problems, &[4]);
        let sol = solve(&kernels, &b0, &bn, TOL, MAX_ITER).unwrap();
        let shifted: Vec<Tensor> = sol.log_psi.iter().map(|l| l + 3.7).collect();
        let (a, b) = (gauge_fixed(&sol.log_psi), gauge_fixed(&shifted));
        for (x, y) in a.iter().zip(&b) {
            let on = x.isfinite();
            let (x0, y0) = (x.where_self(&on, &x.zeros_like()), y.where_self(&on, &y.zeros_like()));
            assert!(max_abs(&x0, &y0) < 1e-12);
            assert!(x0.sum_dim_intlist(-1, false, Kind::Double).abs().max().double_value(&[]) < 1e-12);
        }
    }
}
