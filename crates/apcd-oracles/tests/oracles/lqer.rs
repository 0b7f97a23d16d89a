//! The LQR / LQER teacher (docs/derivation.md §4, §5) against independent oracles.
//!
//! Oracles (none uses the library's recursion):
//!
//! 1. **Exact risk-sensitive objective of any affine policy** (`objective`). With
//!    `u_t = L_t x_t + l_t` (`t < T`, `u_T = 0`), `x_0 = m_0 + F_0 z_0` (`P_0 = F_0 F_0ᵀ`,
//!    possibly zero) and `w_t = F_{t+1} z_{t+1}` (`W_t = F_{t+1} F_{t+1}ᵀ`), every state is
//!    an affine function `x_t = Φ_t z + φ_t` of one standard normal vector
//!    `z = (z_0, …, z_T) ~ N(0, I_r)`, `r = rank P_0 + Σ_t rank W_t`, so the total cost is a
//!    quadratic form `J = zᵀ Ã z + 2 b̃ᵀ z + c`. For `θ = λ/2`, completing the square,
//!
//!    `E[exp(θ J)] = det(I − 2θÃ)^{−1/2} exp(θ c + 2θ² b̃ᵀ (I − 2θÃ)⁻¹ b̃)`,
//!
//!    finite iff `I − λÃ ≻ 0`, and with `Ã = U diag(a) Uᵀ`, `β = Uᵀ b̃`, the certainty
//!    equivalent `CE(λ) = (2/λ) log E[exp(λ/2 · J)]` is
//!
//!    `CE = c + Σ_i [λ β_i² / (1 − λ a_i) − log(1 − λ a_i) / λ]`,
//!
//!    whose limit `λ → 0` is `E[J] = c + tr Ã`. The LQER minimises `CE` (for `λ > 0` this
//!    is minimising `E[exp(λ/2 · J)]`, for `λ < 0` maximising it). The oracle is checked
//!    against Monte Carlo (sample standard errors) and against its cumulant expansion
//!    `CE = κ₁ + λκ₂/4 + λ²κ₃/24 + O(λ³)` with `κ₂ = 2 tr Ã² + 4‖b̃‖²`,
//!    `κ₃ = 8 tr Ã³ + 24 b̃ᵀÃb̃`.
//! 2. **Policy evaluation** (`evaluate`): the certainty equivalent of a *given* affine
//!    policy by a backward recursion written with explicit `N = I − λWP` solves (no
//!    minimisation); checked against oracle 1 and used for the paper's `T = 1000` teacher,
//!    where oracle 1 would need a 4004 × 4004 eigendecomposition.
//! 3. The DAREX / scipy DARE solutions in `tests/data/darex.json` (λ = 0 limit).
//!
//! Tolerances are stated where they are used, with the reasoning; every check has a
//! sanity counterpart that shows it can fail.

use apcd::lqr::{lqer, lqr, TrackingController, TrackingProblem};
use apcd::{Error, Policy, Steps};
use nalgebra::{DMatrix, DVector, SymmetricEigen};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde_json::Value;

const EPS: f64 = f64::EPSILON;

// ---------------------------------------------------------------------------------------
// Random helpers.

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    <StandardNormal as Distribution<f64>>::sample(&StandardNormal, rng)
}

fn randn(rng: &mut ChaCha8Rng, r: usize, c: usize, scale: f64) -> DMatrix<f64> {
    DMatrix::from_fn(r, c, |_, _| scale * normal(rng))
}

fn randv(rng: &mut ChaCha8Rng, r: usize, scale: f64) -> DVector<f64> {
    DVector::from_fn(r, |_, _| scale * normal(rng))
}

fn sym(a: &DMatrix<f64>) -> DMatrix<f64> {
    (a + a.transpose()) * 0.5
}

/// A random symmetric positive semidefinite matrix of the given rank (plus `floor·I`).
fn random_psd(rng: &mut ChaCha8Rng, n: usize, rank: usize, scale: f64, floor: f64) -> DMatrix<f64> {
    let l = randn(rng, n, rank, 1.0);
    sym(&((&l * l.transpose() + DMatrix::identity(n, n) * floor) * scale))
}

/// `F` (`n × rank`) with `F Fᵀ = S` for a positive semidefinite `S` (eigenvalues below
/// `100 n ε max|λ|` count as zero).
fn psd_factor(s: &DMatrix<f64>) -> DMatrix<f64> {
    let n = s.nrows();
    let eig = SymmetricEigen::new(sym(s));
    let tol = 100.0 * n as f64 * EPS * eig.eigenvalues.amax();
    assert!(eig.eigenvalues.min() >= -tol, "not PSD");
    let keep: Vec<usize> = (0..n).filter(|&i| eig.eigenvalues[i] > tol).collect();
    DMatrix::from_fn(n, keep.len(), |r, c| {
        eig.eigenvalues[keep[c]].sqrt() * eig.eigenvectors[(r, keep[c])]
    })
}

fn spectral_norm_sym(a: &DMatrix<f64>) -> f64 {
    SymmetricEigen::new(sym(a)).eigenvalues.amax()
}

// ---------------------------------------------------------------------------------------
// Problems and policies.

/// `x_0 ~ N(mean, cov)`.
#[derive(Clone, Debug)]
struct Initial {
    mean: DVector<f64>,
    cov: DMatrix<f64>,
}

/// `u_t = gains[t] x_t + offsets[t]`, `t = 0..T−1` (`u_T = 0`).
#[derive(Clone, Debug)]
struct Affine {
    gains: Vec<DMatrix<f64>>,
    offsets: Vec<DVector<f64>>,
}

impl Affine {
    /// The controller's policy at steps `from..T`.
    fn of(c: &TrackingController, from: usize) -> Self {
        let t = c.gains.len() - 1;
        Self {
            gains: c.gains[from..t].to_vec(),
            offsets: c.offsets[from..t].to_vec(),
        }
    }

    /// All parameters, gains (column-major) then the offset, step by step.
    fn params(&self) -> Vec<f64> {
        let mut v = Vec::new();
        for (g, o) in self.gains.iter().zip(&self.offsets) {
            v.extend_from_slice(g.as_slice());
            v.extend_from_slice(o.as_slice());
        }
        v
    }

    fn with_params(&self, p: &[f64]) -> Self {
        let mut out = self.clone();
        let mut i = 0;
        for (g, o) in out.gains.iter_mut().zip(out.offsets.iter_mut()) {
            let k = g.len();
            g.as_mut_slice().copy_from_slice(&p[i..i + k]);
            i += k;
            let k = o.len();
            o.as_mut_slice().copy_from_slice(&p[i..i + k]);
            i += k;
        }
        out
    }

    /// For each parameter, the step it belongs to and whether it is a gain entry.
    fn layout(&self) -> Vec<(usize, bool)> {
        let mut v = Vec::new();
        for (t, (g, o)) in self.gains.iter().zip(&self.offsets).enumerate() {
            v.extend(std::iter::repeat_n((t, true), g.len()));
            v.extend(std::iter::repeat_n((t, false), o.len()));
        }
        v
    }
}

/// A seeded random time-varying problem: `A_t = I + 0.3·N`, `B_t = 0.7·N`, `W_t` of rank
/// cycling through `0, 1, n, n − 1` (scale `noise`), `Wx` of rank `wx_rank`, `Wu` positive
/// definite, random references, and `x_0 ~ N(m_0, P_0)` with `P_0` of rank `p0_rank`.
fn random_setup(
    seed: u64,
    n: usize,
    m: usize,
    horizon: usize,
    wx_rank: usize,
    p0_rank: usize,
    noise: f64,
) -> (TrackingProblem, Initial) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let a = (0..horizon)
        .map(|_| DMatrix::identity(n, n) + randn(&mut rng, n, n, 0.3))
        .collect();
    let b = (0..horizon).map(|_| randn(&mut rng, n, m, 0.7)).collect();
    let w = (0..horizon)
        .map(|t| {
            let rank = [0, 1, n, n - 1][t % 4];
            random_psd(&mut rng, n, rank, noise, 0.0)
        })
        .collect();
    let problem = TrackingProblem {
        a: Steps::PerStep(a),
        b: Steps::PerStep(b),
        noise_cov: Steps::PerStep(w),
        state_weight: random_psd(&mut rng, n, wx_rank, 1.0, 0.0),
        action_weight: random_psd(&mut rng, m, m, 0.5, 0.3),
        reference: (0..=horizon).map(|_| randv(&mut rng, n, 1.0)).collect(),
        risk: 0.0,
    };
    let initial = Initial {
        mean: randv(&mut rng, n, 1.0),
        cov: random_psd(&mut rng, n, p0_rank, 0.05, 0.0),
    };
    (problem, initial)
}

fn with_risk(p: &TrackingProblem, risk: f64) -> TrackingProblem {
    TrackingProblem { risk, ..p.clone() }
}

/// The problem restricted to steps `from..=T`.
fn tail(p: &TrackingProblem, from: usize) -> TrackingProblem {
    let t = p.horizon();
    let per =
        |s: &Steps<DMatrix<f64>>| Steps::PerStep((from..t).map(|k| s.at(k).clone()).collect());
    TrackingProblem {
        a: per(&p.a),
        b: per(&p.b),
        noise_cov: per(&p.noise_cov),
        state_weight: p.state_weight.clone(),
        action_weight: p.action_weight.clone(),
        reference: p.reference[from..].to_vec(),
        risk: p.risk,
    }
}

// ---------------------------------------------------------------------------------------
// Oracle 1: the exact risk-sensitive objective of an affine policy.

/// `J = zᵀ Ã z + 2 b̃ᵀ z + c`, `z ~ N(0, I_r)`, for the policy on the problem.
struct QuadraticCost {
    a: DMatrix<f64>,
    b: DVector<f64>,
    c: f64,
}

// Steps index several per-step sequences at once.
#[allow(clippy::needless_range_loop)]
fn quadratic_cost(p: &TrackingProblem, x0: &Initial, pol: &Affine) -> QuadraticCost {
    let horizon = p.horizon();
    let n = p.state_weight.nrows();
    let f0 = psd_factor(&x0.cov);
    let fw: Vec<DMatrix<f64>> = (0..horizon)
        .map(|t| psd_factor(p.noise_cov.at(t)))
        .collect();
    let r = f0.ncols() + fw.iter().map(|f| f.ncols()).sum::<usize>();
    let (wx, wu) = (&p.state_weight, &p.action_weight);

    let mut phi = DMatrix::zeros(n, r);
    phi.view_mut((0, 0), (n, f0.ncols())).copy_from(&f0);
    let mut mean = x0.mean.clone();
    let mut col = f0.ncols();
    let mut qa = DMatrix::zeros(r, r);
    let mut qb = DVector::zeros(r);
    let mut qc = 0.0;
    // (C z + d)ᵀ W (C z + d), where only the first `used` columns of `C` can be nonzero
    // (the noise of the steps so far): the rest of `qa` and `qb` gets nothing.
    let mut add = |c_mat: &DMatrix<f64>, d: &DVector<f64>, w: &DMatrix<f64>, used: usize| {
        let c_used = c_mat.columns(0, used);
        let wc = w * c_used;
        let mut qa_used = qa.view_mut((0, 0), (used, used));
        qa_used += c_used.transpose() * &wc;
        let mut qb_used = qb.rows_mut(0, used);
        qb_used += wc.transpose() * d;
        qc += d.dot(&(w * d));
    };
    for t in 0..=horizon {
        add(&phi, &(&mean - &p.reference[t]), wx, col);
        if t == horizon {
            break;
        }
        let (l, o) = (&pol.gains[t], &pol.offsets[t]);
        let u_phi = l * &phi;
        let u_mean = l * &mean + o;
        add(&u_phi, &u_mean, wu, col);
        let (a, b) = (p.a.at(t), p.b.at(t));
        let next_phi = a * &phi + b * &u_phi;
        mean = a * &mean + b * u_mean;
        phi = next_phi;
        let k = fw[t].ncols();
        let mut block = phi.view_mut((0, col), (n, k));
        block += &fw[t];
        col += k;
    }
    assert_eq!(col, r);
    QuadraticCost {
        a: sym(&qa),
        b: qb,
        c: qc,
    }
}

/// The oracle's answer for one `λ`.
#[derive(Clone, Copy, Debug)]
struct Objective {
    /// `(2/λ) log E[exp(λ/2 · J)]` (`E[J]` for `λ = 0`; `+∞` when infinite).
    ce: f64,
    /// `min_i (1 − λ a_i)` (`1` without noise): the objective is finite iff `> 0`.
    margin: f64,
    /// Magnitude of the terms summed (for rounding bounds): `|c| + Σ |term_i|`.
    size: f64,
    /// Cumulants `κ₁ = E J`, `κ₂ = Var J`, `κ₃` of `J`.
    k1: f64,
    k2: f64,
    k3: f64,
}

fn ce_of_quadratic(q: &QuadraticCost, risk: f64) -> Objective {
    // (nalgebra cannot decompose a 0 × 0 matrix: no randomness at all.)
    let (values, beta) = if q.a.nrows() == 0 {
        (DVector::zeros(0), DVector::zeros(0))
    } else {
        let eig = SymmetricEigen::new(q.a.clone());
        let beta = eig.eigenvectors.transpose() * &q.b;
        (eig.eigenvalues, beta)
    };
    let mut ce = q.c;
    let mut size = q.c.abs();
    let mut margin: f64 = 1.0;
    for (i, &ai) in values.iter().enumerate() {
        let d = 1.0 - risk * ai;
        margin = margin.min(d);
        let term = if risk == 0.0 {
            ai
        } else if d <= 0.0 {
            f64::INFINITY
        } else {
            risk * beta[i] * beta[i] / d - (-risk * ai).ln_1p() / risk
        };
        ce += term;
        size += term.abs();
    }
    let a2 = &q.a * &q.a;
    Objective {
        ce,
        margin,
        size,
        k1: q.c + q.a.trace(),
        k2: 2.0 * a2.trace() + 4.0 * q.b.norm_squared(),
        k3: 8.0 * (&a2 * &q.a).trace() + 24.0 * q.b.dot(&(&q.a * &q.b)),
    }
}

fn objective(p: &TrackingProblem, x0: &Initial, pol: &Affine, risk: f64) -> Objective {
    ce_of_quadratic(&quadratic_cost(p, x0, pol), risk)
}

/// [`Objective::margin`] alone, `min_i (1 − λ a_i)` of the same quadratic form, from the
/// eigenvalues without the eigenvectors, the certainty equivalent or the cumulants (on the
/// paper's horizons `A` is several hundred wide, and the full decomposition and `A²`, `A³`
/// took most of a test's time).
fn margin(p: &TrackingProblem, x0: &Initial, pol: &Affine, risk: f64) -> f64 {
    let a = quadratic_cost(p, x0, pol).a;
    if a.nrows() == 0 {
        return 1.0;
    }
    a.symmetric_eigenvalues()
        .iter()
        .fold(1.0, |m: f64, &ai| m.min(1.0 - risk * ai))
}

/// `x_0 = x` exactly.
fn point(x: &DVector<f64>) -> Initial {
    Initial {
        mean: x.clone(),
        cov: DMatrix::zeros(x.len(), x.len()),
    }
}

// ---------------------------------------------------------------------------------------
// Oracle 2: policy evaluation by a backward recursion with explicit N⁻¹.

/// `V^π_t(x) = xᵀ P x − 2 sᵀ x + q`, the certainty equivalent of the cost-to-go of the
/// policy, by `(2/λ) log E[exp(λ/2 V(μ + w))] = μᵀ P N⁻¹ μ − 2 (N⁻ᵀ s)ᵀ μ + q
/// + λ sᵀ N⁻¹ W s − (1/λ) log det N`, `N = I − λ W P` (LU solves and determinant).
/// `None` if some `N` has a nonpositive eigenvalue (the objective is infinite).
fn evaluate(
    p: &TrackingProblem,
    pol: &Affine,
    risk: f64,
) -> Option<(DMatrix<f64>, DVector<f64>, f64)> {
    let horizon = p.horizon();
    let n = p.state_weight.nrows();
    let (wx, wu) = (&p.state_weight, &p.action_weight);
    let r_t = &p.reference[horizon];
    let mut pm = wx.clone();
    let mut s = wx * r_t;
    let mut q = r_t.dot(&(wx * r_t));
    for t in (0..horizon).rev() {
        let (a, b, w) = (p.a.at(t), p.b.at(t), p.noise_cov.at(t));
        let (pt, st, noise_const) = if risk == 0.0 {
            (pm.clone(), s.clone(), (w * &pm).trace())
        } else {
            // Eigenvalues of N are 1 − λ eig(W^{1/2} P W^{1/2}).
            let fw = psd_factor(w);
            let k = fw.transpose() * &pm * &fw;
            if k.nrows() > 0 {
                let kmax = SymmetricEigen::new(sym(&k)).eigenvalues;
                if kmax.iter().any(|&ki| 1.0 - risk * ki <= 0.0) {
                    return None;
                }
            }
            let nm = DMatrix::identity(n, n) - w * &pm * risk;
            let lu = nm.clone().lu();
            let det = lu.determinant();
            let ninv = lu.try_inverse().expect("N invertible");
            let pt = sym(&(&pm * &ninv));
            let st = ninv.transpose() * &s;
            let c = risk * s.dot(&(&ninv * w * &s)) - det.ln() / risk;
            (pt, st, c)
        };
        let (l, o) = (&pol.gains[t], &pol.offsets[t]);
        let acl = a + b * l;
        let bo = b * o;
        let r = &p.reference[t];
        let p_new = sym(&(wx + l.transpose() * wu * l + acl.transpose() * &pt * &acl));
        let s_new = wx * r + acl.transpose() * (&st - &pt * &bo) - l.transpose() * wu * o;
        q = r.dot(&(wx * r)) + o.dot(&(wu * o)) + bo.dot(&(&pt * &bo)) - 2.0 * st.dot(&bo)
            + q
            + noise_const;
        pm = p_new;
        s = s_new;
    }
    Some((pm, s, q))
}

fn eval_value(v: &(DMatrix<f64>, DVector<f64>, f64), x: &DVector<f64>) -> f64 {
    x.dot(&(&v.0 * x)) - 2.0 * v.1.dot(x) + v.2
}

// ---------------------------------------------------------------------------------------
// The optimality check: gradient and perturbations of the oracle objective.

/// What the optimality check found.
#[derive(Debug, Default)]
struct OptimalityReport {
    /// `max_i |g_i / c_ii| / (1 + |θ_i|)`: how far the minimiser along each coordinate
    /// lies from the parameter (relative), and which coordinate.
    worst_shift: f64,
    worst_coordinate: String,
    /// The smallest increase over all perturbations, relative to `size`.
    smallest_increase: f64,
    /// `max |Δ₊ − Δ₋| / (Δ₊ + Δ₋)` at the smallest magnitude.
    worst_asymmetry: f64,
    perturbations: usize,
    /// Every violation found (empty: the policy passes).
    failures: Vec<String>,
}

/// Coordinate shift allowed: the minimiser of the objective along each parameter
/// coordinate, `θ_i − g_i/c_ii` (central differences with `h_i = 1e-4 (1 + |θ_i|)`),
/// must lie within `SHIFT_TOL (1 + |θ_i|)` of `θ_i`. Rounding: the objective is computed
/// to ~`1e-14·size` (observed differences between equivalent evaluations), so
/// `g_i` is accurate to ~`1e-14 size/h_i` and the shift to ~`1e-10 size/c_ii`; the
/// truncation error `h² f‴/(6c)` is ~`1e-8` relative. Observed shifts are ≤ 1e-8 (run
/// with `--nocapture`); a parameter off by `1e-2` shows a shift of ~`1e-3..1e-2`.
const SHIFT_TOL: f64 = 1e-6;
/// Perturbation magnitudes, relative to `max(1, ‖block‖)`.
const MAGNITUDES: [f64; 4] = [1e-3, 1e-2, 1e-1, 1.0];

/// Checks that `pol` minimises the oracle objective over affine policies: (1) the
/// minimiser along every parameter coordinate is within `SHIFT_TOL` of it (numerical
/// gradient ≈ 0 relative to the curvature), (2) random perturbations of each step's gain,
/// each step's offset, and all of them jointly, by `±δ` for each of `MAGNITUDES`, increase
/// the objective by more than its rounding floor, and (3) at the smallest `δ` the increase
/// is symmetric in `±δ` (second order).
fn check_optimal(
    p: &TrackingProblem,
    x0: &Initial,
    pol: &Affine,
    risk: f64,
    rng: &mut ChaCha8Rng,
) -> OptimalityReport {
    let f = |q: &Affine| -> f64 {
        let o = objective(p, x0, q, risk);
        if o.margin > 0.0 {
            o.ce
        } else {
            // The objective is +∞ (λ > 0) — never below a finite optimum.
            f64::INFINITY
        }
    };
    let mut report = OptimalityReport {
        smallest_increase: f64::INFINITY,
        ..Default::default()
    };
    let base_obj = objective(p, x0, pol, risk);
    if base_obj.margin.is_nan() || base_obj.margin <= 0.0 {
        report.failures.push(format!(
            "objective infinite at the candidate (margin {})",
            base_obj.margin
        ));
        return report;
    }
    let base = base_obj.ce;
    // Rounding floor of a difference of two objective values.
    let floor = 1e3 * EPS * base_obj.size;

    // 1. Coordinate-wise gradient and curvature.
    let theta = pol.params();
    let layout = pol.layout();
    for i in 0..theta.len() {
        let h = 1e-4 * (1.0 + theta[i].abs());
        let mut tp = theta.clone();
        tp[i] += h;
        let fp = f(&pol.with_params(&tp));
        tp[i] = theta[i] - h;
        let fm = f(&pol.with_params(&tp));
        let g = (fp - fm) / (2.0 * h);
        let c = (fp - 2.0 * base + fm) / (h * h);
        let name = format!(
            "coordinate {i} (step {}, {})",
            layout[i].0,
            if layout[i].1 { "gain" } else { "offset" }
        );
        if c.is_nan() || c <= 0.0 {
            report.failures.push(format!("{name}: curvature {c:e} ≤ 0"));
            continue;
        }
        let shift = (g / c).abs() / (1.0 + theta[i].abs());
        if shift > report.worst_shift {
            report.worst_shift = shift;
            report.worst_coordinate = name.clone();
        }
        if shift > SHIFT_TOL {
            report.failures.push(format!(
                "{name}: the minimiser along it is {shift:.2e} away (relative), gradient {g:.2e}, curvature {c:.2e}"
            ));
        }
    }

    // 2. Random perturbations, each step's gain and offset separately, and all jointly.
    let horizon = pol.gains.len();
    let (m, n) = pol.gains[0].shape();
    let mut directions: Vec<(String, Affine)> = Vec::new();
    let zero = || Affine {
        gains: vec![DMatrix::zeros(m, n); horizon],
        offsets: vec![DVector::zeros(m); horizon],
    };
    let unit_m = |rng: &mut ChaCha8Rng, scale: f64| {
        let d = randn(rng, m, n, 1.0);
        &d * (scale / d.norm())
    };
    let unit_v = |rng: &mut ChaCha8Rng, scale: f64| {
        let d = randv(rng, m, 1.0);
        &d * (scale / d.norm())
    };
    for t in 0..horizon {
        let mut d = zero();
        d.gains[t] = unit_m(rng, pol.gains[t].norm().max(1.0));
        directions.push((format!("gain L_{t}"), d));
        let mut d = zero();
        d.offsets[t] = unit_v(rng, pol.offsets[t].norm().max(1.0));
        directions.push((format!("offset l_{t}"), d));
    }
    let mut d = zero();
    for t in 0..horizon {
        d.gains[t] = unit_m(rng, pol.gains[t].norm().max(1.0));
        d.offsets[t] = unit_v(rng, pol.offsets[t].norm().max(1.0));
    }
    directions.push(("all steps jointly".into(), d));
    let shifted = |d: &Affine, delta: f64| Affine {
        gains: pol
            .gains
            .iter()
            .zip(&d.gains)
            .map(|(g, e)| g + e * delta)
            .collect(),
        offsets: pol
            .offsets
            .iter()
            .zip(&d.offsets)
            .map(|(o, e)| o + e * delta)
            .collect(),
    };
    for (what, d) in &directions {
        for (k, &delta) in MAGNITUDES.iter().enumerate() {
            let up = f(&shifted(d, delta)) - base;
            let down = f(&shifted(d, -delta)) - base;
            report.perturbations += 2;
            for (sign, inc) in [("+", up), ("−", down)] {
                if inc.is_nan() || inc <= floor {
                    report.failures.push(format!(
                        "{what}, {sign}{delta:e}: objective changes by {inc:e} (rounding floor {floor:e})"
                    ));
                }
                report.smallest_increase = report.smallest_increase.min(inc / base_obj.size);
            }
            if k == 0 {
                // Second order: Δ± = ½δ²dᵀ∇²d ± δ gᵀd + O(δ³); with g = 0 the asymmetry is
                // O(δ) ~ 1e-3 relative; a nonzero gradient shows as |gᵀd|/(δ dᵀ∇²d).
                let asym = (up - down).abs() / (up + down).abs();
                report.worst_asymmetry = report.worst_asymmetry.max(asym);
                if asym.is_nan() || asym > 0.05 {
                    report.failures.push(format!(
                        "{what}, ±{delta:e}: asymmetric increase {up:e} vs {down:e}"
                    ));
                }
            }
        }
    }
    report
}

// ---------------------------------------------------------------------------------------
// Oracle 1 itself: Monte Carlo and the cumulant expansion.

/// Simulates `J` for `x_0 ~ N(m_0, P_0)`, `w_t ~ N(0, W_t)` under the policy.
// Steps index several per-step sequences at once.
#[allow(clippy::needless_range_loop)]
fn simulate_cost(
    p: &TrackingProblem,
    x0: &Initial,
    pol: &Affine,
    samples: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<f64> {
    let horizon = p.horizon();
    let n = p.state_weight.nrows();
    let f0 = psd_factor(&x0.cov);
    let fw: Vec<DMatrix<f64>> = (0..horizon)
        .map(|t| psd_factor(p.noise_cov.at(t)))
        .collect();
    (0..samples)
        .map(|_| {
            let mut x = &x0.mean + &f0 * randv(rng, f0.ncols(), 1.0);
            let mut j = 0.0;
            for t in 0..=horizon {
                let e = &x - &p.reference[t];
                j += e.dot(&(&p.state_weight * &e));
                if t == horizon {
                    break;
                }
                let u = &pol.gains[t] * &x + &pol.offsets[t];
                j += u.dot(&(&p.action_weight * &u));
                let w = &fw[t] * randv(rng, fw[t].ncols(), 1.0);
                x = p.a.at(t) * &x + p.b.at(t) * &u + w;
                assert_eq!(x.len(), n);
            }
            j
        })
        .collect()
}

fn mean_sd(xs: &[f64]) -> (f64, f64) {
    let k = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / k;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (k - 1.0);
    (mean, var.sqrt())
}

#[test]
fn oracle_matches_monte_carlo() {
    // A random (non-optimal) affine policy on a small time-varying system with random x_0.
    let (p, x0) = random_setup(101, 2, 1, 4, 2, 2, 0.3);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let pol = Affine {
        gains: (0..4).map(|_| randn(&mut rng, 1, 2, 0.3)).collect(),
        offsets: (0..4).map(|_| randv(&mut rng, 1, 0.5)).collect(),
    };
    let q = quadratic_cost(&p, &x0, &pol);
    let a_max = SymmetricEigen::new(q.a.clone()).eigenvalues.max();
    let samples = 400_000;
    let js = simulate_cost(&p, &x0, &pol, samples, &mut rng);
    let k = samples as f64;

    // λ = 0: E[J] and Var[J]. 4 standard errors: a false failure has probability ~6e-5.
    let exact = ce_of_quadratic(&q, 0.0);
    let (mean, sd) = mean_sd(&js);
    let se = sd / k.sqrt();
    eprintln!("E[J]: oracle {:.6}, MC {mean:.6} ± {se:.2e}", exact.ce);
    assert!(
        (mean - exact.ce).abs() <= 4.0 * se,
        "E[J]: {mean} vs {}",
        exact.ce
    );
    let sq: Vec<f64> = js.iter().map(|j| (j - mean).powi(2)).collect();
    let (var, sd_sq) = mean_sd(&sq);
    let se_var = sd_sq / k.sqrt();
    eprintln!("Var[J]: oracle {:.6}, MC {var:.6} ± {se_var:.2e}", exact.k2);
    assert!((var - exact.k2).abs() <= 4.0 * se_var);

    // λ ≠ 0: log E[exp(λ/2 J)] by the delta method, se(log Ê) = sd(e)/(√K Ê). |λ| a_max
    // = 0.2, so E[exp(λJ)] (the second moment) is finite and the standard error valid.
    for risk in [0.2 / a_max, -0.2 / a_max] {
        let exact = ce_of_quadratic(&q, risk);
        let e: Vec<f64> = js
            .iter()
            .map(|j| (0.5 * risk * (j - exact.k1)).exp())
            .collect();
        let (me, sde) = mean_sd(&e);
        let log_mc = me.ln() + 0.5 * risk * exact.k1;
        let se_log = sde / (k.sqrt() * me);
        let log_exact = 0.5 * risk * exact.ce;
        eprintln!(
            "λ = {risk:.3e}: log E[exp(λJ/2)] oracle {log_exact:.6}, MC {log_mc:.6} ± {se_log:.2e}; risk part λ/2 (CE − E J) = {:.4}",
            0.5 * risk * (exact.ce - exact.k1)
        );
        assert!(
            (log_mc - log_exact).abs() <= 4.0 * se_log,
            "λ = {risk}: MC {log_mc} vs oracle {log_exact} (se {se_log})"
        );
        // Power: the risk terms are ≥ 10 standard errors, so an oracle without them (or
        // with λ instead of λ/2) would fail.
        let without = 0.5 * risk * exact.k1;
        assert!((log_mc - without).abs() > 10.0 * se_log);
        let doubled = 0.5 * risk * ce_of_quadratic(&q, 2.0 * risk).ce;
        assert!((log_mc - doubled).abs() > 10.0 * se_log);
    }
}

#[test]
fn oracle_has_the_cumulant_expansion() {
    // CE(λ) = (2/λ) K(λ/2), K the cumulant generating function of J, so
    // CE = κ₁ + λκ₂/4 + λ²κ₃/24 + λ³κ₄/192 + …, with the cumulants of
    // J = zᵀÃz + 2b̃ᵀz + c computed independently (trace formulas). Tolerance: 1.5 × a
    // bound on the λ³ term (κ₄ = 48 tr Ã⁴ + 192 b̃ᵀÃ²b̃ ≤ 48 r a_max⁴ + 192 ‖b̃‖² a_max²;
    // later terms shrink by ~|λ| a_max ≤ 1e-2 each) plus rounding 1e-13·size. The λ²
    // term is checked to exceed 10 × the tolerance, so a wrong κ₃ (or CE) is caught.
    for seed in [1u64, 2, 3] {
        let (p, x0) = random_setup(seed, 3, 2, 5, 3, 3, 0.5);
        let c = lqr(&p).unwrap();
        let q = quadratic_cost(&p, &x0, &Affine::of(&c, 0));
        let a_max = SymmetricEigen::new(q.a.clone()).eigenvalues.max();
        for rel in [1e-3, -1e-3, 1e-2] {
            let risk = rel / a_max;
            let o = ce_of_quadratic(&q, risk);
            let series = o.k1 + risk * o.k2 / 4.0 + risk * risk * o.k3 / 24.0;
            let second = (risk * risk * o.k3 / 24.0).abs();
            let err = (o.ce - series).abs();
            // Third-order remainder bound: (|λ| a_max)³-scaled, with κ₄ ≤ 48 tr Ã⁴ +
            // 192 b̃ᵀÃ²b̃ ≤ (48 r a_max⁴ + 192 ‖b̃‖² a_max²).
            let r = q.a.nrows() as f64;
            let k4 = 48.0 * r * a_max.powi(4) + 192.0 * q.b.norm_squared() * a_max.powi(2);
            let tol = (risk.abs().powi(3) * k4 / 192.0) * 1.5 + 1e-13 * o.size;
            eprintln!(
                "seed {seed} λ a_max = {rel:e}: |CE − series| = {err:.2e}, tol {tol:.2e}, λ² term {second:.2e}"
            );
            assert!(err <= tol, "seed {seed}: {err:e} > {tol:e}");
            assert!(second > 10.0 * tol, "the λ² term must be resolvable");
        }
    }
}

#[test]
fn policy_evaluation_matches_the_oracle() {
    // Oracle 2 against oracle 1 for random and optimal policies, λ < 0, = 0, > 0, from
    // random known states. Both are f64 evaluations of the same number by unrelated
    // routes (a joint eigendecomposition vs T small solves); allow 1e-11 of the size of
    // the terms summed (observed ≤ 1e-13).
    let mut worst: f64 = 0.0;
    for seed in [21u64, 22, 23] {
        let (p, _) = random_setup(seed, 3, 2, 6, 2, 0, 0.4);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let random = Affine {
            gains: (0..6).map(|_| randn(&mut rng, 2, 3, 0.3)).collect(),
            offsets: (0..6).map(|_| randv(&mut rng, 2, 0.5)).collect(),
        };
        let x = randv(&mut rng, 3, 1.0);
        let q = quadratic_cost(&p, &point(&x), &random);
        let a_max = SymmetricEigen::new(q.a.clone()).eigenvalues.max();
        for rel in [-0.5, 0.0, 0.3, 0.9] {
            let risk = rel / a_max;
            for pol in [
                random.clone(),
                Affine::of(&lqer(&with_risk(&p, risk * 0.5)).unwrap(), 0),
            ] {
                let o = objective(&p, &point(&x), &pol, risk);
                let v = evaluate(&p, &pol, risk);
                if o.margin <= 0.0 {
                    assert!(v.is_none(), "oracle infinite, evaluation finite");
                    continue;
                }
                let e = eval_value(&v.expect("finite"), &x);
                let err = (e - o.ce).abs() / o.size;
                worst = worst.max(err);
                assert!(err <= 1e-11, "seed {seed} λ a_max {rel}: {e} vs {}", o.ce);
            }
        }
    }
    eprintln!("policy evaluation vs oracle: worst relative difference {worst:.2e}");
}

// ---------------------------------------------------------------------------------------
// The LQER against the oracle.

/// The seeded systems of the optimality tests: `(seed, n, m, T, rank Wx, rank P_0)`.
const SYSTEMS: [(u64, usize, usize, usize, usize, usize); 4] = [
    (31, 3, 2, 5, 3, 3),
    (32, 3, 1, 6, 2, 0), // singular Wx, known x_0
    (33, 2, 2, 4, 2, 1),
    (34, 4, 2, 5, 4, 2),
];

/// `λ` as a multiple of `1 / a_max(LQR)`: the risk terms are large (`λ a ~ 0.4`) but the
/// objective stays finite for random x_0 and moderate perturbations.
const RISKS: [f64; 3] = [0.4, 0.0, -0.4];

#[test]
fn lqer_minimises_the_risk_sensitive_objective() {
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    for (seed, n, m, horizon, wx_rank, p0_rank) in SYSTEMS {
        let (p, x0) = random_setup(seed, n, m, horizon, wx_rank, p0_rank, 0.5);
        let a_max = {
            let q = quadratic_cost(&p, &x0, &Affine::of(&lqr(&p).unwrap(), 0));
            SymmetricEigen::new(q.a).eigenvalues.max()
        };
        for rel in RISKS {
            let risk = rel / a_max;
            let c = lqer(&with_risk(&p, risk)).unwrap();
            let pol = Affine::of(&c, 0);
            let report = check_optimal(&p, &x0, &pol, risk, &mut rng);
            assert!(
                report.failures.is_empty(),
                "seed {seed}, λ a_max = {rel}: {:#?}",
                report.failures
            );
            eprintln!(
                "seed {seed} n={n} m={m} T={horizon} λ a_max = {rel:+}: worst coordinate shift {:.1e} (tol {SHIFT_TOL:.0e}) at {}, {} perturbations, smallest increase {:.1e}·size, worst asymmetry at 1e-3 {:.1e}",
                report.worst_shift, report.worst_coordinate, report.perturbations, report.smallest_increase, report.worst_asymmetry
            );
        }
    }
}

#[test]
fn sanity_a_wrong_controller_fails_the_optimality_check() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (seed, n, m, horizon, wx_rank, p0_rank) = SYSTEMS[0];
    let (p, x0) = random_setup(seed, n, m, horizon, wx_rank, p0_rank, 0.5);
    let a_max = {
        let q = quadratic_cost(&p, &x0, &Affine::of(&lqr(&p).unwrap(), 0));
        SymmetricEigen::new(q.a).eigenvalues.max()
    };
    let risk = 0.4 / a_max;
    let good = Affine::of(&lqer(&with_risk(&p, risk)).unwrap(), 0);
    let ok = check_optimal(&p, &x0, &good, risk, &mut rng);
    assert!(ok.failures.is_empty(), "{:#?}", ok.failures);
    // A wrong policy must fail, and clearly: its worst coordinate shift is ≥ 100 × the
    // tolerance (a parameter off by 1e-2 moves the coordinate minimiser by ~1e-2).
    let mut wrong = Vec::new();
    for t in 0..horizon {
        let mut bad = good.clone();
        bad.gains[t][(0, 1)] += 1e-2;
        wrong.push((format!("L_{t}[0,1] + 1e-2"), bad, risk));
    }
    let mut bad = good.clone();
    bad.offsets[2][0] += 1e-2;
    wrong.push(("l_2[0] + 1e-2".into(), bad, risk));
    // The LQR is not optimal for λ > 0, nor the LQER for λ = 0.
    wrong.push((
        "LQR under λ > 0".into(),
        Affine::of(&lqr(&p).unwrap(), 0),
        risk,
    ));
    wrong.push(("LQER under λ = 0".into(), good.clone(), 0.0));
    for (what, bad, lambda) in wrong {
        let r = check_optimal(&p, &x0, &bad, lambda, &mut rng);
        eprintln!(
            "{what}: {} failures; worst coordinate shift {:.2e} at {} (tol {SHIFT_TOL:.0e}); worst asymmetry {:.2e} (tol 0.05)",
            r.failures.len(),
            r.worst_shift,
            r.worst_coordinate,
            r.worst_asymmetry
        );
        assert!(!r.failures.is_empty(), "{what} passes the optimality check");
        assert!(
            r.worst_shift > 100.0 * SHIFT_TOL,
            "{what}: fails only marginally"
        );
    }
}

#[test]
fn values_are_the_certainty_equivalents_of_the_cost_to_go() {
    // V_t(x) = xᵀP_t x − 2s_tᵀx + q_t must equal the oracle's CE of the controller's tail
    // policy on the tail problem from x_t = x, for every t. Both are f64 evaluations of
    // the same number by unrelated routes; allow 1e-11 of the size of the oracle's terms
    // (observed ≤ 1e-13).
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let mut worst: f64 = 0.0;
    for (seed, n, m, horizon, wx_rank, _) in SYSTEMS {
        let (p, x0) = random_setup(seed, n, m, horizon, wx_rank, 0, 0.5);
        let a_max = {
            let q = quadratic_cost(&p, &x0, &Affine::of(&lqr(&p).unwrap(), 0));
            SymmetricEigen::new(q.a).eigenvalues.max()
        };
        for rel in RISKS {
            let risk = rel / a_max;
            let c = lqer(&with_risk(&p, risk)).unwrap();
            assert_eq!(c.risk, risk);
            for t in 0..=horizon {
                let x = randv(&mut rng, n, 1.0);
                let o = objective(&tail(&p, t), &point(&x), &Affine::of(&c, t), risk);
                let v = c.value(t, &x);
                let err = (v - o.ce).abs() / o.size;
                worst = worst.max(err);
                assert!(
                    err <= 1e-11,
                    "seed {seed} λ a_max {rel} t {t}: V_t(x) = {v}, oracle {}",
                    o.ce
                );
            }
        }
    }
    eprintln!("V_t vs oracle: worst relative difference {worst:.2e}");
}

#[test]
fn lqr_is_lqer_at_zero_risk_and_risk_changes_the_trade_off() {
    for (seed, n, m, horizon, wx_rank, p0_rank) in SYSTEMS {
        let (p, x0) = random_setup(seed, n, m, horizon, wx_rank, p0_rank, 0.5);
        let neutral = lqr(&with_risk(&p, 123.0)).unwrap(); // lqr ignores problem.risk
        assert_eq!(
            neutral,
            lqer(&p).unwrap(),
            "lqr = lqer at λ = 0, bit for bit"
        );
        assert_eq!(neutral.risk, 0.0);
        let pol0 = Affine::of(&neutral, 0);
        let q = quadratic_cost(&p, &x0, &pol0);
        let a_max = SymmetricEigen::new(q.a.clone()).eigenvalues.max();

        // λ → 0: the LQER tends to the LQR. dL/dλ is O(‖L‖ a_max)-ish, so at λ a_max =
        // 1e-9 the gains agree to ~1e-9 relative; allow 1e-7 (and the λ = 0.4 gains
        // differ by far more, below).
        let tiny = lqer(&with_risk(&p, 1e-9 / a_max)).unwrap();
        for t in 0..horizon {
            let d = (&tiny.gains[t] - &neutral.gains[t]).norm()
                + (&tiny.offsets[t] - &neutral.offsets[t]).norm();
            let s = neutral.gains[t].norm() + neutral.offsets[t].norm();
            assert!(d <= 1e-7 * s, "seed {seed} t {t}: {d:e}");
        }

        // Risk aversion trades expected cost for a lower certainty equivalent, and risk
        // seeking the other way round: each controller is best at its own λ, strictly.
        for rel in [0.4, -0.4] {
            let risk = rel / a_max;
            let pol = Affine::of(&lqer(&with_risk(&p, risk)).unwrap(), 0);
            let mean_lqer = objective(&p, &x0, &pol, 0.0);
            let mean_lqr = objective(&p, &x0, &pol0, 0.0);
            let ce_lqer = objective(&p, &x0, &pol, risk);
            let ce_lqr = objective(&p, &x0, &pol0, risk);
            let floor = 1e3 * EPS * mean_lqr.size;
            eprintln!(
                "seed {seed} λ a_max {rel:+}: E J lqr {:.6} lqer {:.6}; CE lqr {:.6} lqer {:.6}",
                mean_lqr.ce, mean_lqer.ce, ce_lqr.ce, ce_lqer.ce
            );
            assert!(mean_lqer.ce - mean_lqr.ce > floor);
            assert!(ce_lqr.ce - ce_lqer.ce > floor);
            let dl: f64 = (0..horizon)
                .map(|t| (&pol.gains[t] - &pol0.gains[t]).norm())
                .sum();
            assert!(
                dl > 1e-3,
                "seed {seed}: λ barely changes the gains ({dl:e})"
            );
        }
    }
}

#[test]
fn module_example_runs() {
    // The doc example of `apcd::lqr::lqer` (doc tests are not part of this test target).
    use nalgebra::{dmatrix, dvector};
    let dt = 0.1;
    let horizon = 30;
    let problem = TrackingProblem {
        a: Steps::Constant(dmatrix![1.0, dt; 0.0, 1.0]),
        b: Steps::Constant(dmatrix![0.5 * dt * dt; dt]),
        noise_cov: Steps::Constant(dmatrix![1e-4, 0.0; 0.0, 1e-2]),
        state_weight: dmatrix![10.0, 0.0; 0.0, 0.1],
        action_weight: dmatrix![0.1],
        reference: vec![dvector![1.0, 0.0]; horizon + 1],
        risk: 0.5,
    };
    let teacher = lqer(&problem).unwrap();
    assert_eq!(teacher.horizon(), horizon);
    let x0 = dvector![0.0, 0.0];
    assert!(teacher.action(0, &x0)[0] > 0.0);
    assert_eq!(teacher.action(horizon, &x0), DVector::zeros(1));
    let neutral = lqr(&problem).unwrap();
    assert!(neutral.value(0, &x0) < teacher.value(0, &x0));
}

#[test]
fn policy_trait_is_the_deterministic_controller() {
    let (p, _) = random_setup(41, 3, 2, 4, 3, 0, 0.5);
    let c = lqer(&with_risk(&p, 0.01)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    assert_eq!(Policy::horizon(&c), 4);
    assert_eq!(c.gains.len(), 5);
    assert_eq!(c.value_hessians.len(), 5);
    assert_eq!(c.gains[4], DMatrix::zeros(2, 3));
    assert_eq!(c.offsets[4], DVector::zeros(2));
    for t in 0..=4 {
        let x = randv(&mut rng, 3, 2.0);
        let u = c.action(t, &x);
        assert_eq!(u, &c.gains[t] * &x + &c.offsets[t]);
        // `sample` is the action and draws nothing from the generator.
        let mut other = rng.clone();
        assert_eq!(c.sample(t, &x, &mut other), u);
        assert_eq!(other.random::<u64>(), rng.clone().random::<u64>());
        assert_eq!(c.log_density(t, &x, &u), 0.0);
        let scale = u.amax().max(1.0);
        let mut near = u.clone();
        near[0] += 1e-13 * scale;
        assert_eq!(c.log_density(t, &x, &near), 0.0);
        let mut off = u.clone();
        off[1] += 1e-9 * scale;
        assert_eq!(c.log_density(t, &x, &off), f64::NEG_INFINITY);
        assert_eq!(c.log_density(t, &x, &DVector::zeros(3)), f64::NEG_INFINITY);
    }
    assert_eq!(c.action(4, &randv(&mut rng, 3, 1.0)), DVector::zeros(2));
}

// ---------------------------------------------------------------------------------------
// Neurotic breakdown and validation.

/// Scalar LQR `P_t` for `A = B = Wx = Wu = 1` (no noise): `P ← 1 + P − P²/(1 + P)`.
fn scalar_values(horizon: usize) -> Vec<f64> {
    let mut v = vec![1.0; horizon + 1];
    for t in (0..horizon).rev() {
        let p = v[t + 1];
        v[t] = 1.0 + p - p * p / (1.0 + p);
    }
    v
}

fn scalar_problem(horizon: usize, noisy_step: usize, w: f64, risk: f64) -> TrackingProblem {
    let one = DMatrix::from_element(1, 1, 1.0);
    TrackingProblem {
        a: Steps::Constant(one.clone()),
        b: Steps::Constant(one.clone()),
        noise_cov: Steps::PerStep(
            (0..horizon)
                .map(|t| DMatrix::from_element(1, 1, if t == noisy_step { w } else { 0.0 }))
                .collect(),
        ),
        state_weight: one.clone(),
        action_weight: one,
        reference: vec![DVector::from_element(1, 0.3); horizon + 1],
        risk,
    }
}

#[test]
fn neurotic_breakdown_names_the_step() {
    // Noise only at step k: N_t = 1 except N_k = 1 − λ w P_{k+1}, with P_{k+1} the
    // noise-free (risk-independent) LQR value. Breakdown iff λ w P_{k+1} ≥ 1.
    let (horizon, w) = (10, 0.7);
    let v = scalar_values(horizon);
    for k in [0, 3, 9] {
        let threshold = 1.0 / (w * v[k + 1]);
        let ok = lqer(&scalar_problem(horizon, k, w, 0.99 * threshold));
        assert!(ok.is_ok(), "k = {k}: below the threshold: {ok:?}");
        let err = lqer(&scalar_problem(horizon, k, w, 1.01 * threshold)).unwrap_err();
        match &err {
            Error::NeuroticBreakdown {
                step,
                min_eigenvalue,
            } => {
                assert_eq!(*step, k);
                // 1 − 1.01 = −0.01, up to rounding of P_{k+1} (a few ε).
                assert!((min_eigenvalue + 0.01).abs() <= 1e-12, "{min_eigenvalue}");
            }
            other => panic!("k = {k}: expected a breakdown, got {other:?}"),
        }
        let msg = err.to_string();
        assert!(
            msg.contains(&format!("step {k}")) && msg.contains("neurotic"),
            "{msg}"
        );
        // The oracle agrees: beyond the threshold the objective of any policy (here the
        // controller computed just below it) is infinite, below it is finite.
        let below = lqer(&scalar_problem(horizon, k, w, 0.99 * threshold)).unwrap();
        let pol = Affine::of(&below, 0);
        let p = scalar_problem(horizon, k, w, 0.0);
        let x = DVector::from_element(1, 0.5);
        assert!(objective(&p, &point(&x), &pol, 0.99 * threshold).margin > 0.0);
        assert!(objective(&p, &point(&x), &pol, 1.01 * threshold).margin <= 0.0);
    }
    // Risk seeking never breaks down: N = I + |λ| W P has eigenvalues ≥ 1.
    assert!(lqer(&scalar_problem(horizon, 3, w, -1e12)).is_ok());
}

#[test]
fn breakdown_threshold_is_where_the_objective_becomes_infinite() {
    // A generic time-varying system with noise at most steps: bisect the library's
    // breakdown threshold λ*, then check with the oracle (from a known x_0) that the
    // controller just below it has a finite objective there, and an infinite one just
    // above (for λ > λ*, E[exp(λJ/2)] = ∞ for every policy).
    for seed in [51u64, 52] {
        let (p, _) = random_setup(seed, 3, 2, 7, 3, 0, 0.5);
        let mut hi = 1.0;
        while lqer(&with_risk(&p, hi)).is_ok() {
            hi *= 2.0;
        }
        let mut lo = 0.0;
        for _ in 0..80 {
            let mid = 0.5 * (lo + hi);
            if lqer(&with_risk(&p, mid)).is_ok() {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let err = lqer(&with_risk(&p, hi * (1.0 + 1e-4))).unwrap_err();
        let Error::NeuroticBreakdown { step, .. } = err else {
            panic!("expected a breakdown, got {err:?}")
        };
        assert!(step < p.horizon());
        let below = lo * (1.0 - 1e-4);
        let pol = Affine::of(&lqer(&with_risk(&p, below)).unwrap(), 0);
        let x = DVector::from_element(3, 0.2);
        let at_below = objective(&p, &point(&x), &pol, below);
        let at_above = objective(&p, &point(&x), &pol, hi * (1.0 + 1e-4));
        eprintln!(
            "seed {seed}: λ* ∈ [{lo:.6e}, {hi:.6e}], breakdown at step {step}; oracle margin {:.2e} below, {:.2e} above",
            at_below.margin, at_above.margin
        );
        assert!(at_below.margin > 0.0 && at_below.ce.is_finite());
        assert!(at_above.margin <= 0.0);
    }
}

#[test]
fn validation_errors_name_the_field_and_step() {
    let (p, _) = random_setup(61, 3, 2, 4, 3, 0, 0.5);
    assert!(lqer(&p).is_ok());
    let check = |q: TrackingProblem, what: &str, step: Option<usize>| {
        let e = lqer(&q).expect_err(what);
        let msg = e.to_string();
        assert!(msg.starts_with(what), "{what}: {msg}");
        if let Some(t) = step {
            assert!(msg.contains(&format!("step {t}")), "{what}: {msg}");
        }
        e
    };
    let mut q = p.clone();
    if let Steps::PerStep(v) = &mut q.a {
        v[2] = DMatrix::zeros(3, 2);
    }
    assert!(matches!(
        check(q, "a", Some(2)),
        Error::Shape { step: Some(2), .. }
    ));

    let mut q = p.clone();
    if let Steps::PerStep(v) = &mut q.b {
        v.pop();
    }
    assert!(matches!(
        check(q, "b", None),
        Error::StepCount {
            expected: 4,
            found: 3,
            ..
        }
    ));

    let mut q = p.clone();
    if let Steps::PerStep(v) = &mut q.b {
        v[1][(0, 0)] = f64::NAN;
    }
    assert!(matches!(check(q, "b", Some(1)), Error::NotFinite { .. }));

    let mut q = p.clone();
    q.noise_cov = Steps::Constant(-DMatrix::identity(3, 3));
    assert!(matches!(
        check(q, "noise_cov", None),
        Error::NotPositiveSemidefinite { .. }
    ));

    let mut q = p.clone();
    if let Steps::PerStep(v) = &mut q.noise_cov {
        v[3][(0, 1)] += 1.0;
    }
    assert!(matches!(
        check(q, "noise_cov", Some(3)),
        Error::NotSymmetric { .. }
    ));

    let mut q = p.clone();
    q.state_weight[(1, 1)] = -1.0;
    assert!(matches!(
        check(q, "state_weight", None),
        Error::NotPositiveSemidefinite { .. }
    ));

    let mut q = p.clone();
    q.state_weight = DMatrix::identity(3, 2);
    assert!(matches!(
        check(q, "state_weight", None),
        Error::Shape { .. }
    ));

    let mut q = p.clone();
    q.action_weight = DMatrix::zeros(2, 2); // PSD but not PD
    assert!(matches!(
        check(q, "action_weight", None),
        Error::NotPositiveDefinite { .. }
    ));

    let mut q = p.clone();
    q.reference[4] = DVector::zeros(2);
    assert!(matches!(
        check(q, "reference", Some(4)),
        Error::Shape { .. }
    ));

    let mut q = p.clone();
    q.reference[0][2] = f64::INFINITY;
    assert!(matches!(
        check(q, "reference", Some(0)),
        Error::NotFinite { .. }
    ));

    let mut q = p.clone();
    q.reference.clear();
    assert!(matches!(check(q, "reference", None), Error::Invalid { .. }));

    let mut q = p.clone();
    q.risk = f64::NAN;
    assert!(matches!(check(q, "risk", None), Error::NotFinite { .. }));
    // ... but lqr ignores the risk field.
    assert!(lqr(&with_risk(&p, f64::NAN)).is_ok());

    // Horizon 0: only the terminal cost; u_0 = 0.
    let q = TrackingProblem {
        a: Steps::PerStep(vec![]),
        b: Steps::PerStep(vec![]),
        noise_cov: Steps::PerStep(vec![]),
        reference: vec![p.reference[0].clone()],
        ..p.clone()
    };
    let c = lqer(&q).unwrap();
    assert_eq!(c.gains, vec![DMatrix::zeros(2, 3)]);
    assert_eq!(c.value_hessians[0], p.state_weight);
}

// ---------------------------------------------------------------------------------------
// λ = 0, time-invariant, long horizon: the DARE.

/// DAREX / scipy cases used (all in `dare.rs`'s usable list: `Q ⪰ 0`, `R ≻ 0`, no
/// cross term, stabilisable and detectable, converging within `MAX_HORIZON`).
const DARE_CASES: [&str; 8] = [
    "scipy_TestSolveDiscreteAre_case03",
    "scipy_TestSolveDiscreteAre_case04_darex01",
    "scipy_TestSolveDiscreteAre_case05_darex02",
    "scipy_TestSolveDiscreteAre_case08_darex05",
    "scipy_TestSolveDiscreteAre_case09_darex06",
    "scipy_TestSolveDiscreteAre_case10_darex07",
    "scipy_TestSolveDiscreteAre_case11_darex08",
    "scipy_TestSolveDiscreteAre_case13_darex10",
];
const MAX_HORIZON: usize = 16384;
/// Multiples of `ε` in the bounds (as in `dare.rs`).
const C_FWD: f64 = 100.0;
const C_RES: f64 = 100.0;

fn json_matrix(v: &Value) -> DMatrix<f64> {
    let rows = v.as_array().expect("matrix");
    let c = rows[0].as_array().expect("row").len();
    DMatrix::from_fn(rows.len(), c, |i, j| rows[i][j].as_f64().expect("number"))
}

/// A DAREX case: `X = AᵀXA − AᵀXB(R + BᵀXB)⁻¹BᵀXA + Q`, the reference `X` and the
/// absolute residual tolerance it carries (zero for a closed form).
struct DareCase {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    q: DMatrix<f64>,
    r: DMatrix<f64>,
    x: DMatrix<f64>,
    atol: f64,
}

fn darex_case(name: &str) -> DareCase {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/darex.json");
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(path).expect("darex.json")).unwrap();
    let case = v["cases"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"].as_str() == Some(name))
        .unwrap_or_else(|| panic!("{name} missing"))
        .clone();
    let (x, atol) = match case.get("X_closed_form") {
        Some(x) if !x.is_null() => (json_matrix(x), 0.0),
        _ => (
            json_matrix(&case["X"]),
            case["scipy_tolerance"]["atol"].as_f64().unwrap(),
        ),
    };
    DareCase {
        a: json_matrix(&case["A"]),
        b: json_matrix(&case["B"]),
        q: json_matrix(&case["Q"]),
        r: json_matrix(&case["R"]),
        x,
        atol,
    }
}

/// The DARE residual `AᵀVA − AᵀVB(R + BᵀVB)⁻¹BᵀVA + Q − V` and the componentwise size of
/// its terms (rounding in any evaluation of the Riccati map perturbs entry `(i, j)` by
/// `O(ε)` times entry `(i, j)` of the size).
fn dare_residual(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    v: &DMatrix<f64>,
) -> (DMatrix<f64>, DMatrix<f64>) {
    let abs = |m: &DMatrix<f64>| m.map(f64::abs);
    let h = sym(&(r + b.transpose() * v * b));
    let hinv = h.clone().try_inverse().expect("invertible");
    let btva = b.transpose() * v * a;
    let res = a.transpose() * v * a - btva.transpose() * &hinv * &btva + q - v;
    let size = abs(a).transpose() * abs(v) * abs(a)
        + abs(&btva).transpose() * abs(&hinv) * abs(&btva)
        + abs(q)
        + abs(v);
    (sym(&res), size)
}

/// `κ = ‖Σ_k A_clᵏᵀ A_clᵏ‖₂`: a DARE residual `r` moves the solution by
/// `Σ_k A_clᵏᵀ r A_clᵏ`, of norm ≤ κ‖r‖ (the Stein operator's inverse is a positive map).
fn stein_kappa(a: &DMatrix<f64>, b: &DMatrix<f64>, r: &DMatrix<f64>, x: &DMatrix<f64>) -> f64 {
    let n = a.nrows();
    let h = sym(&(r + b.transpose() * x * b));
    let k = h.cholesky().unwrap().solve(&(b.transpose() * x * a));
    let mut phi = a - b * k;
    let mut y = DMatrix::<f64>::identity(n, n);
    for _ in 0..64 {
        let add = phi.transpose() * &y * &phi;
        y += &add;
        if add.norm() <= EPS * y.norm() {
            return spectral_norm_sym(&y);
        }
        phi = &phi * &phi;
    }
    panic!("closed loop not stable");
}

fn time_invariant(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    w: &DMatrix<f64>,
    horizon: usize,
    risk: f64,
) -> TrackingProblem {
    TrackingProblem {
        a: Steps::Constant(a.clone()),
        b: Steps::Constant(b.clone()),
        noise_cov: Steps::Constant(w.clone()),
        state_weight: q.clone(),
        action_weight: r.clone(),
        reference: vec![DVector::zeros(a.nrows()); horizon + 1],
        risk,
    }
}

#[test]
fn lqr_value_converges_to_the_dare_solution() {
    // For a time-invariant problem P_t of horizon T is P_0 of horizon T − t, so one run
    // gives the whole sequence of horizons; double T until ‖P_0 − P_{T/2}‖ is below the
    // rounding level 0.1·C_FWD·κ·ε·s. Bounds (as in dare.rs): normwise
    // ‖P_0 − X‖₂ ≤ κ (C_FWD ε s + n atol_ref), s = ‖size(X)‖_F, and entrywise
    // |res(P_0)| ≤ C_RES ε size(P_0). The noise W must not matter at λ = 0.
    let mut rng = ChaCha8Rng::seed_from_u64(0xDA4E);
    for name in DARE_CASES {
        let DareCase {
            a,
            b,
            q,
            r,
            x,
            atol,
        } = darex_case(name);
        let n = a.nrows();
        let kappa = stein_kappa(&a, &b, &r, &x);
        let (_, size_x) = dare_residual(&a, &b, &q, &r, &x);
        let s = size_x.norm();
        let tol = kappa * (C_FWD * EPS * s + n as f64 * atol);
        let conv_tol = 0.1 * C_FWD * kappa * EPS * s;
        let mut first: Option<DMatrix<f64>> = None;
        for (label, w) in [
            ("W = 0", DMatrix::zeros(n, n)),
            ("W ≻ 0", random_psd(&mut rng, n, n, 1.0, 0.1)),
        ] {
            let mut horizon = 64;
            let p0 = loop {
                let c = lqr(&time_invariant(&a, &b, &q, &r, &w, horizon, 0.0)).unwrap();
                let change =
                    spectral_norm_sym(&(&c.value_hessians[0] - &c.value_hessians[horizon / 2]));
                assert!(c.value_linear[0].amax() == 0.0 && c.offsets[0].amax() == 0.0);
                if change <= conv_tol {
                    break c.value_hessians[0].clone();
                }
                assert!(
                    horizon < MAX_HORIZON,
                    "{name}: not converged at T = {horizon} ({change:e})"
                );
                horizon *= 2;
            };
            let err = spectral_norm_sym(&(&p0 - &x));
            let (res, size) = dare_residual(&a, &b, &q, &r, &p0);
            let res_ratio = res
                .iter()
                .zip(size.iter())
                .map(|(e, z)| e.abs() / (C_RES * EPS * z))
                .fold(0.0, f64::max);
            eprintln!(
                "{name} [{label}] n={n} T={horizon}: ‖P_0 − X‖ = {err:.2e} (‖X‖ {:.2e}), tol {tol:.2e}, ratio {:.1e}; residual ratio {res_ratio:.1e}",
                spectral_norm_sym(&x),
                err / tol
            );
            assert!(err <= tol, "{name}: ‖P_0 − X‖ = {err:e} > {tol:e}");
            assert!(res_ratio <= 1.0, "{name}: residual {res_ratio} × tolerance");
            match &first {
                None => first = Some(p0),
                Some(p_first) => assert!(spectral_norm_sym(&(&p0 - p_first)) <= conv_tol),
            }
        }
    }
}

#[test]
fn sanity_the_dare_checks_can_fail() {
    // One Riccati step (horizon 1) and X + 1e-7‖X‖ e_n e_nᵀ must fail the checks above.
    for name in &DARE_CASES[..4] {
        let DareCase {
            a,
            b,
            q,
            r,
            x,
            atol,
        } = darex_case(name);
        let n = a.nrows();
        let kappa = stein_kappa(&a, &b, &r, &x);
        let s = dare_residual(&a, &b, &q, &r, &x).1.norm();
        let tol = kappa * (C_FWD * EPS * s + n as f64 * atol);
        let res_ratio = |v: &DMatrix<f64>| {
            let (res, size) = dare_residual(&a, &b, &q, &r, v);
            res.iter()
                .zip(size.iter())
                .map(|(e, z)| e.abs() / (C_RES * EPS * z))
                .fold(0.0, f64::max)
        };
        let short = lqr(&time_invariant(
            &a,
            &b,
            &q,
            &r,
            &DMatrix::zeros(n, n),
            1,
            0.0,
        ))
        .unwrap();
        let p0 = &short.value_hessians[0];
        assert!(
            spectral_norm_sym(&(p0 - &x)) > tol && res_ratio(p0) > 1.0,
            "{name}: T = 1 passes"
        );
        let mut wrong = x.clone();
        wrong[(n - 1, n - 1)] += 1e-7 * spectral_norm_sym(&x);
        assert!(
            spectral_norm_sym(&(&wrong - &x)) > tol,
            "{name}: normwise passes 1e-7"
        );
        assert!(res_ratio(&wrong) > 1.0, "{name}: residual passes 1e-7");
    }
}

#[test]
fn lqer_value_converges_to_the_risk_sensitive_riccati_fixed_point() {
    // λ > 0, time invariant: P_0 → P with P = Wx + AᵀP̃A − AᵀP̃B(Wu + BᵀP̃B)⁻¹BᵀP̃A,
    // P̃ = (P⁻¹ − λW)⁻¹ (explicit inverses here; the library uses a Woodbury form). The
    // residual is checked relative to ‖P‖: the fixed point is computed to ~κ ε, and an
    // explicit double inverse adds ~cond(P)·ε; allow 1e-9 (observed ~1e-14).
    let DareCase { a, b, q, r, x, .. } = darex_case("scipy_TestSolveDiscreteAre_case03");
    let n = a.nrows();
    let w = DMatrix::identity(n, n) * 0.1;
    let risk = 0.3 / (0.1 * spectral_norm_sym(&x));
    let horizon = 4096;
    let c = lqer(&time_invariant(&a, &b, &q, &r, &w, horizon, risk)).unwrap();
    let p = &c.value_hessians[0];
    let change = spectral_norm_sym(&(p - &c.value_hessians[horizon / 2]));
    let pt = (p.clone().try_inverse().unwrap() - &w * risk)
        .try_inverse()
        .unwrap();
    let h = &r + b.transpose() * &pt * &b;
    let fixed = &q + a.transpose() * &pt * &a
        - a.transpose() * &pt * &b * h.try_inverse().unwrap() * b.transpose() * &pt * &a;
    let res = spectral_norm_sym(&(&fixed - p)) / spectral_norm_sym(p);
    let moved = spectral_norm_sym(&(p - &x)) / spectral_norm_sym(&x);
    eprintln!("risk-sensitive ARE: relative residual {res:.2e}, change(T, T/2) {change:.1e}, ‖P − X_LQR‖/‖X‖ = {moved:.2e}");
    assert!(res <= 1e-9);
    assert!(
        moved > 1e-3,
        "the risk must move the fixed point away from the DARE's"
    );
}

// ---------------------------------------------------------------------------------------
// The paper's teacher (docs/derivation.md §5).

fn paper_problem() -> TrackingProblem {
    let dt = 2e-3;
    let horizon = 1000;
    let i2 = DMatrix::<f64>::identity(2, 2);
    let mut a = DMatrix::identity(4, 4);
    a.view_mut((0, 2), (2, 2)).copy_from(&(&i2 * dt));
    let mut b = DMatrix::zeros(4, 2);
    b.view_mut((0, 0), (2, 2))
        .copy_from(&(&i2 * (0.5 * dt * dt)));
    b.view_mut((2, 0), (2, 2)).copy_from(&(&i2 * dt));
    let d = DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 10f64.sqrt()]));
    let cm = DMatrix::from_row_slice(2, 2, &[1.0, 0.5, 0.5, 1.0]);
    let sw = &d * cm * &d;
    let mut w = DMatrix::zeros(4, 4);
    w.view_mut((0, 0), (2, 2))
        .copy_from(&(&sw * (dt.powi(3) / 3.0)));
    w.view_mut((0, 2), (2, 2))
        .copy_from(&(&sw * (dt * dt / 2.0)));
    w.view_mut((2, 0), (2, 2))
        .copy_from(&(&sw * (dt * dt / 2.0)));
    w.view_mut((2, 2), (2, 2)).copy_from(&(&sw * dt));
    let pi = std::f64::consts::PI;
    let reference = (0..=horizon)
        .map(|t| {
            let s = t as f64 * dt;
            DVector::from_vec(vec![
                (2.0 * pi * s / 2.0).sin(),
                0.5 * (4.0 * pi * s / 2.0).sin(),
                0.0,
                0.0,
            ])
        })
        .collect();
    TrackingProblem {
        a: Steps::Constant(a),
        b: Steps::Constant(b),
        noise_cov: Steps::Constant(w),
        state_weight: DMatrix::from_diagonal(&DVector::from_vec(vec![1e4, 1e4, 1.0, 1.0])),
        action_weight: DMatrix::identity(2, 2),
        reference,
        risk: 1e-4,
    }
}

#[test]
fn paper_teacher_has_no_breakdown_and_a_finite_objective_from_known_states() {
    let p = paper_problem();
    let c = lqer(&p).expect("no neurotic breakdown at the paper's setting");
    let pol = Affine::of(&c, 0);
    eprintln!("paper teacher L_0 = {}", c.gains[0]);
    eprintln!("paper teacher l_0 = {}", c.offsets[0]);
    eprintln!("paper teacher P_0 = {}", c.value_hessians[0]);

    // From any known x_0 the certainty equivalent is finite and equals the independent
    // policy evaluation (oracle 2, explicit N⁻¹): the whole quadratic V_0, compared
    // entrywise and at points. The two differ by rounding over 1000 steps with values up
    // to ~1e6; allow 1e-9 relative (observed ~1e-14).
    let eval = evaluate(&p, &pol, p.risk).expect("finite objective from known states");
    let p_err = spectral_norm_sym(&(&eval.0 - &c.value_hessians[0]))
        / spectral_norm_sym(&c.value_hessians[0]);
    let s_err = (&eval.1 - &c.value_linear[0]).norm() / c.value_linear[0].norm();
    let q_err = (eval.2 - c.value_constants[0]).abs() / c.value_constants[0].abs();
    eprintln!("paper teacher vs policy evaluation: P_0 {p_err:.1e}, s_0 {s_err:.1e}, q_0 {q_err:.1e} (relative)");
    assert!(p_err <= 1e-9 && s_err <= 1e-9 && q_err <= 1e-9);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for k in 0..5 {
        let x = if k == 0 {
            DVector::zeros(4)
        } else {
            randv(&mut rng, 4, 0.3)
        };
        let (v, e) = (c.value(0, &x), eval_value(&eval, &x));
        assert!(v.is_finite());
        assert!((v - e).abs() <= 1e-9 * e.abs(), "V_0 = {v}, evaluation {e}");
    }
    // How far the setting is from breakdown: the smallest eigenvalue of N over the
    // steps, 1 − λ max_t eig(W^{1/2} P_{t+1} W^{1/2}) (from the evaluation's own P_t
    // would be the same; here from the controller's).
    let fw = psd_factor(p.noise_cov.at(0));
    let worst = c.value_hessians[1..]
        .iter()
        .map(|pt| {
            SymmetricEigen::new(sym(&(fw.transpose() * pt * &fw)))
                .eigenvalues
                .max()
        })
        .fold(0.0, f64::max);
    let min_eig_n = 1.0 - p.risk * worst;
    eprintln!("paper teacher: min_t eig(N_t) = {min_eig_n:.6} (breakdown at ≤ 0)");
    assert!(min_eig_n > 0.5);

    // x_0 ~ N(0, σ₀² I), σ₀² = 0.1 (docs/derivation.md §5). Averaging over x_0, the objective is the
    // Gaussian integral (2/λ) log E exp(λ/2 V_0(x_0)) of the quadratic V_0 (evaluation's
    // P_0), finite iff 1 − λ σ₀² eig_max(P_0) > 0. With eig_max(P_0) ≈ 8.6e5 it is NOT:
    // E[exp(λJ/2)] = ∞ at the paper's setting for every policy (the LQER minimises the
    // conditional objective for each x_0), although the controller is well defined and
    // the objective from every known x_0 is finite. The largest σ₀² with a finite
    // objective is 1/(λ eig_max(P_0)) ≈ 0.012.
    let p0_max = SymmetricEigen::new(eval.0.clone()).eigenvalues.max();
    let critical = 1.0 / (p.risk * p0_max);
    let averaged = |var: f64, v: &(DMatrix<f64>, DVector<f64>, f64), risk: f64| {
        let f0 = DMatrix::<f64>::identity(4, 4) * var.sqrt();
        ce_of_quadratic(
            &QuadraticCost {
                a: sym(&(f0.transpose() * &v.0 * &f0)),
                b: -(f0.transpose() * &v.1),
                c: v.2,
            },
            risk,
        )
    };
    let at_paper = averaged(0.1, &eval, p.risk);
    let at_half = averaged(0.5 * critical, &eval, p.risk);
    let lqr_eval = evaluate(&p, &Affine::of(&lqr(&p).unwrap(), 0), 0.0).unwrap();
    let mean_lqer = averaged(0.1, &evaluate(&p, &pol, 0.0).unwrap(), 0.0).ce;
    let mean_lqr = averaged(0.1, &lqr_eval, 0.0).ce;
    eprintln!(
        "paper teacher, x_0 ~ N(0, 0.1 I): margin 1 − λσ₀²eig_max(P_0) = {:.4} (objective infinite); \
         critical σ₀² = {critical:.4e}; at σ₀² = critical/2: CE = {:.4}; E[J]: LQER {mean_lqer:.4}, LQR {mean_lqr:.4}",
        at_paper.margin, at_half.ce
    );
    assert!(
        at_paper.margin < 0.0,
        "x_0-averaged objective unexpectedly finite"
    );
    assert!(at_half.margin > 0.0 && at_half.ce.is_finite());
    assert!(mean_lqr < mean_lqer, "the LQR has the lower expected cost");

    // The teacher beats perturbed versions of itself (oracle 2 from x_0 = 0 and another
    // state): random directions on L_0, l_0, on all steps jointly, at two magnitudes.
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for x in [
        DVector::zeros(4),
        DVector::from_vec(vec![0.3, -0.2, 0.5, 0.1]),
    ] {
        let base = eval_value(&eval, &x);
        for delta in [1e-2, 1e-1] {
            for which in 0..3 {
                let mut q = pol.clone();
                for t in 0..q.gains.len() {
                    let pick = match which {
                        0 => t == 0,
                        1 => t == 500,
                        _ => true,
                    };
                    if pick {
                        let dg = randn(&mut rng, 2, 4, 1.0);
                        let dl = randv(&mut rng, 2, 1.0);
                        let scale = delta * q.gains[t].norm() / dg.norm();
                        q.gains[t] += &dg * scale;
                        let scale = delta * q.offsets[t].norm().max(1.0) / dl.norm();
                        q.offsets[t] += &dl * scale;
                    }
                }
                let v = evaluate(&p, &q, p.risk).map_or(f64::INFINITY, |e| eval_value(&e, &x));
                assert!(
                    v > base * (1.0 + 1e-12),
                    "perturbation {which} δ {delta}: {v} ≤ {base}"
                );
            }
        }
    }
}

#[test]
fn paper_setting_puts_the_lqr_beyond_its_risk_threshold() {
    // At λ = 1e-4 the *LQR*'s risk-sensitive objective becomes infinite (from any known
    // x_0) once the horizon exceeds a threshold T_c < 1000, while the LQER's stays finite:
    // λ is close to the largest risk the problem admits. T_c is found by policy
    // evaluation (oracle 2) and confirmed by the full quadratic form (oracle 1, margins
    // 1 − λ a_max of opposite signs at T_c − 1 and T_c; a ~830 × 830 eigenproblem).
    let p = paper_problem();
    let truncated = |h: usize| {
        let mut q = p.clone();
        q.reference.truncate(h + 1);
        q
    };
    let lqr_finite = |h: usize| {
        let q = truncated(h);
        evaluate(&q, &Affine::of(&lqr(&q).unwrap(), 0), q.risk).is_some()
    };
    assert!(lqr_finite(50) && !lqr_finite(1000));
    let (mut lo, mut hi) = (50usize, 1000usize);
    while hi - lo > 1 {
        let mid = (lo + hi) / 2;
        if lqr_finite(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let x = DVector::zeros(4);
    let below = truncated(lo);
    let above = truncated(hi);
    let m_below = margin(
        &below,
        &point(&x),
        &Affine::of(&lqr(&below).unwrap(), 0),
        p.risk,
    );
    let m_above = margin(
        &above,
        &point(&x),
        &Affine::of(&lqr(&above).unwrap(), 0),
        p.risk,
    );
    eprintln!(
        "paper setting: LQR objective finite up to T = {lo}, infinite from T = {hi}; oracle margins {m_below:.3e}, {m_above:.3e}"
    );
    assert!(m_below > 0.0 && m_above <= 0.0);
    // The LQER's stays finite at every horizon up to the paper's.
    for h in [lo, hi, 1000] {
        let q = truncated(h);
        assert!(evaluate(&q, &Affine::of(&lqer(&q).unwrap(), 0), q.risk).is_some());
    }
}
