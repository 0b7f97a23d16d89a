//! The teacher: finite-horizon, time-varying LQR and LQER tracking regulators (docs/derivation.md §4).
//!
//! For the linear system `x_{t+1} = A_t x_t + B_t u_t + w_t`, `w_t ~ N(0, W_t)`,
//! `t = 0..T−1`, and the tracking cost
//!
//! `c_t = (x_t − r_t)ᵀ Wx (x_t − r_t) + u_tᵀ Wu u_t`,  `t = 0..T`,  `J = Σ_t c_t`,
//!
//! the linear quadratic exponential regulator (LQER, Jacobson 1973) with risk parameter
//! `λ` minimises the certainty equivalent `(2/λ) log E[exp(λ/2 · J)]` over all state
//! feedback policies. For `λ > 0` (risk averse) this is minimising `E[exp(λ/2 · J)]` as in
//! docs/derivation.md §4; `λ → 0` gives the expected cost `E[J]`, minimised by the LQR; `λ < 0` (risk
//! seeking) maximises `E[exp(λ/2 · J)]`. The optimal policy is deterministic and affine,
//! `u_t = L_t x_t + l_t`, with `u_T = 0` (the last step has no transition to act on).
//!
//! The backward recursion of docs/derivation.md §4 runs on `V_t(x) = xᵀ P_t x − 2 s_tᵀ x + q_t`, the
//! optimal certainty equivalent of the cost-to-go from `x_t = x`
//! (`V_t(x) = (2/λ) log E[exp(λ/2 · Σ_{k≥t} c_k) | x_t = x]`, and `E[Σ_{k≥t} c_k | x_t = x]`
//! for `λ = 0`). Starting from `terminal_value`, each step `t = T−1..0` is
//!
//! 1. `noise_coupling`: `N = I − λ W_t P_{t+1}` and its spectrum
//!    (`check_breakdown`: all eigenvalues must be `> 0`, else a *neurotic breakdown*,
//!    [`Error::NeuroticBreakdown`]);
//! 2. `risk_adjusted_value`: `P̃ = P N⁻¹`, `s̃ = N⁻ᵀ s`;
//! 3. `action_hessian`: `H = Wu + Bᵀ P̃ B`;
//! 4. `feedback`: `L_t = −H⁻¹ Bᵀ P̃ A`, `l_t = H⁻¹ Bᵀ s̃`;
//! 5. `value_update`: `P_t = Wx + Aᵀ P̃ (A + B L_t)`, `s_t = Wx r_t + (A + B L_t)ᵀ s̃`,
//!    and the constant `q_t` (`constant_update`).

use nalgebra::{Cholesky, DMatrix, DVector, Dyn, SymmetricEigen};
use rand::Rng;

use crate::error::{Error, Result, Step};
use crate::linalg::{check_matrix, check_pd, check_psd, check_vector, symmetrize};
use crate::policy::Policy;
use crate::steps::Steps;

/// A finite-horizon tracking problem (docs/derivation.md §4): dynamics, noise, weights, references and
/// the risk parameter.
///
/// The horizon is `T = reference.len() − 1`; the dimensions are `n = state_weight.nrows()`
/// and `m = action_weight.nrows()`. Everything is checked by [`lqer`] and [`lqr`], and an
/// error names the field (`"a"`, `"b"`, `"noise_cov"`, `"state_weight"`,
/// `"action_weight"`, `"reference"`, `"risk"`) and, for per-step entries, the step.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackingProblem {
    /// `A_t` (`n × n`), `t = 0..T−1` (`T` entries if per step).
    pub a: Steps<DMatrix<f64>>,
    /// `B_t` (`n × m`), `t = 0..T−1`.
    pub b: Steps<DMatrix<f64>>,
    /// `W_t` (`n × n`, symmetric positive semidefinite; zero for deterministic dynamics),
    /// the covariance of `w_t`, `t = 0..T−1`.
    pub noise_cov: Steps<DMatrix<f64>>,
    /// `Wx` (`n × n`, symmetric positive semidefinite).
    pub state_weight: DMatrix<f64>,
    /// `Wu` (`m × m`, symmetric positive definite).
    pub action_weight: DMatrix<f64>,
    /// `r_t` (length `n`), `t = 0..T`: `T + 1` entries.
    pub reference: Vec<DVector<f64>>,
    /// `λ`, finite: `> 0` risk averse, `0` risk neutral (LQR), `< 0` risk seeking.
    pub risk: f64,
}

impl TrackingProblem {
    /// `T = reference.len() − 1` (0 for an empty reference, which [`lqer`] rejects).
    pub fn horizon(&self) -> usize {
        self.reference.len().saturating_sub(1)
    }
}

/// The LQER (or LQR) controller `u_t = L_t x_t + l_t`, `t = 0..T` (`L_T = 0`, `l_T = 0`),
/// with its value functions `V_t(x) = xᵀ P_t x − 2 s_tᵀ x + q_t`.
///
/// All vectors have `T + 1` entries, index `t`.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackingController {
    /// `L_t` (`m × n`); `L_T = 0`.
    pub gains: Vec<DMatrix<f64>>,
    /// `l_t` (length `m`); `l_T = 0`.
    pub offsets: Vec<DVector<f64>>,
    /// `P_t` (`n × n`, symmetric positive semidefinite).
    pub value_hessians: Vec<DMatrix<f64>>,
    /// `s_t` (length `n`).
    pub value_linear: Vec<DVector<f64>>,
    /// `q_t`: `V_t(x) = xᵀ P_t x − 2 s_tᵀ x + q_t` is the optimal certainty equivalent
    /// `(2/λ) log E[exp(λ/2 · Σ_{k≥t} c_k) | x_t = x]` (the expected cost-to-go for
    /// `λ = 0`).
    pub value_constants: Vec<f64>,
    /// The risk parameter `λ` the controller was computed for.
    pub risk: f64,
}

impl TrackingController {
    /// `L_t x + l_t`.
    ///
    /// # Panics
    /// If `t > T` or `x` has the wrong length.
    pub fn control(&self, t: usize, x: &DVector<f64>) -> DVector<f64> {
        &self.gains[t] * x + &self.offsets[t]
    }

    /// `V_t(x) = xᵀ P_t x − 2 s_tᵀ x + q_t`: the optimal certainty equivalent of the
    /// cost-to-go `Σ_{k=t}^{T} c_k` from the known state `x_t = x`,
    /// `(2/λ) log E[exp(λ/2 · Σ_{k≥t} c_k) | x_t = x]`, or its expectation for `λ = 0`.
    ///
    /// # Panics
    /// If `t > T` or `x` has the wrong length.
    pub fn value(&self, t: usize, x: &DVector<f64>) -> f64 {
        let px = &self.value_hessians[t] * x;
        x.dot(&px) - 2.0 * self.value_linear[t].dot(x) + self.value_constants[t]
    }
}

impl Policy for TrackingController {
    type State = DVector<f64>;
    type Action = DVector<f64>;

    fn horizon(&self) -> usize {
        self.gains.len() - 1
    }

    /// `u_t = L_t x + l_t`.
    fn action(&self, t: usize, x: &DVector<f64>) -> DVector<f64> {
        self.control(t, x)
    }

    /// The controller is deterministic: `π_t(·|x)` is a point mass at `a = L_t x + l_t`,
    /// which has no density. This returns the log of its mass: `0.0` if `u` equals `a`
    /// within `1e-12` relative (`max_i |u_i − a_i| ≤ 1e-12 · max(1, max_i |a_i|)`), and
    /// `−∞` otherwise (also for a `u` of the wrong length).
    fn log_density(&self, t: usize, x: &DVector<f64>, u: &DVector<f64>) -> f64 {
        let a = self.control(t, x);
        if u.len() != a.len() {
            return f64::NEG_INFINITY;
        }
        let scale = a.amax().max(1.0);
        let within = u
            .iter()
            .zip(a.iter())
            .all(|(ui, ai)| (ui - ai).abs() <= 1e-12 * scale);
        if within {
            0.0
        } else {
            f64::NEG_INFINITY
        }
    }

    /// The action `L_t x + l_t` (no randomness is drawn).
    fn sample(&self, t: usize, x: &DVector<f64>, _rng: &mut dyn Rng) -> DVector<f64> {
        self.control(t, x)
    }
}

/// The LQER tracking controller of `problem` (docs/derivation.md §4), for its risk parameter `λ`.
///
/// `λ = problem.risk` may be negative (risk seeking): `N = I − λ W P` then has all
/// eigenvalues `≥ 1` (`W P` has nonnegative ones), so the recursion never breaks down.
///
/// # Errors
/// - a shape, step-count, finiteness, symmetry or definiteness error naming the field
///   (see [`TrackingProblem`]);
/// - [`Error::NeuroticBreakdown`] naming the step `t` at which `N = I − λ W_t P_{t+1}`
///   has an eigenvalue `≤ 0`: `E[exp(λ/2 · J)]` is then infinite for every policy.
///
/// ```
/// use apcd::lqr::{lqer, lqr, TrackingProblem};
/// use apcd::{Policy, Steps};
/// use nalgebra::{dmatrix, dvector, DVector};
///
/// // A 1-D mass (position, velocity) pushed by a force, tracking position 1.
/// let dt = 0.1;
/// let horizon = 30;
/// let problem = TrackingProblem {
///     a: Steps::Constant(dmatrix![1.0, dt; 0.0, 1.0]),
///     b: Steps::Constant(dmatrix![0.5 * dt * dt; dt]),
///     noise_cov: Steps::Constant(dmatrix![1e-4, 0.0; 0.0, 1e-2]),
///     state_weight: dmatrix![10.0, 0.0; 0.0, 0.1],
///     action_weight: dmatrix![0.1],
///     reference: vec![dvector![1.0, 0.0]; horizon + 1],
///     risk: 0.5,
/// };
/// let teacher = lqer(&problem)?;
/// assert_eq!(teacher.horizon(), horizon);
/// let x0 = dvector![0.0, 0.0];
/// let u0 = teacher.action(0, &x0);
/// assert!(u0[0] > 0.0); // push towards the reference
/// assert_eq!(teacher.action(horizon, &x0), DVector::zeros(1)); // u_T = 0
/// // `value` is the optimal certainty equivalent (2/λ) log E[exp(λ/2 · J) | x_0]; for
/// // λ > 0 it exceeds the least expected cost, the LQR's value.
/// let neutral = lqr(&problem)?;
/// assert!(neutral.value(0, &x0) < teacher.value(0, &x0));
/// # Ok::<(), apcd::Error>(())
/// ```
pub fn lqer(problem: &TrackingProblem) -> Result<TrackingController> {
    solve(problem, problem.risk)
}

/// The LQR tracking controller of `problem`: [`lqer`] with `λ = 0` (`problem.risk` is
/// ignored). It minimises the expected cost `E[J]`, and its
/// [`value`](TrackingController::value) is the expected cost-to-go.
///
/// # Errors
/// As [`lqer`], except that it never breaks down.
pub fn lqr(problem: &TrackingProblem) -> Result<TrackingController> {
    solve(problem, 0.0)
}

/// The validated problem: dimensions and a factor `W_t = F_t F_tᵀ` of every noise
/// covariance (`F_t` is `n × rank W_t`).
struct Checked {
    n: usize,
    m: usize,
    horizon: usize,
    noise_factor: Steps<DMatrix<f64>>,
}

/// Checks shapes, step counts, finiteness and definiteness of every field.
fn validate(problem: &TrackingProblem, risk: f64) -> Result<Checked> {
    if !risk.is_finite() {
        return Err(Error::NotFinite {
            what: "risk".into(),
            step: None,
        });
    }
    if problem.reference.is_empty() {
        return Err(Error::Invalid {
            what: "reference".into(),
            step: None,
            message: "needs T + 1 ≥ 1 entries (r_0..r_T)".into(),
        });
    }
    let horizon = problem.reference.len() - 1;
    let n = problem.state_weight.nrows();
    let m = problem.action_weight.nrows();
    if n == 0 {
        return Err(Error::ZeroDimension {
            what: "state_weight (state dimension)".into(),
        });
    }
    if m == 0 {
        return Err(Error::ZeroDimension {
            what: "action_weight (action dimension)".into(),
        });
    }
    check_matrix("state_weight", None, &problem.state_weight, n, n)?;
    check_psd("state_weight", None, &problem.state_weight)?;
    check_matrix("action_weight", None, &problem.action_weight, m, m)?;
    check_pd("action_weight", None, &problem.action_weight)?;
    for (t, r) in problem.reference.iter().enumerate() {
        check_vector("reference", Some(t), r, n)?;
    }
    problem.a.check_len("a", horizon)?;
    problem.b.check_len("b", horizon)?;
    problem.noise_cov.check_len("noise_cov", horizon)?;
    for (step, a) in problem.a.entries() {
        check_matrix("a", step, a, n, n)?;
    }
    for (step, b) in problem.b.entries() {
        check_matrix("b", step, b, n, m)?;
    }
    let noise_factor = problem.noise_cov.try_map(|step: Step, w| {
        check_matrix("noise_cov", step, w, n, n)?;
        check_psd("noise_cov", step, w)
    })?;
    Ok(Checked {
        n,
        m,
        horizon,
        noise_factor,
    })
}

/// The recursion of docs/derivation.md §4 for the risk parameter `risk`.
fn solve(problem: &TrackingProblem, risk: f64) -> Result<TrackingController> {
    let Checked {
        n,
        m,
        horizon,
        noise_factor,
    } = validate(problem, risk)?;
    let wx = &problem.state_weight;
    let wu = &problem.action_weight;
    let steps = horizon + 1;
    let mut gains = vec![DMatrix::zeros(m, n); steps];
    let mut offsets = vec![DVector::zeros(m); steps];
    let mut value_hessians = Vec::with_capacity(steps);
    let mut value_linear = Vec::with_capacity(steps);
    let mut value_constants = Vec::with_capacity(steps);

    let (mut p, mut s, mut q) = terminal_value(wx, &problem.reference[horizon]);
    value_hessians.push(p.clone());
    value_linear.push(s.clone());
    value_constants.push(q);
    for t in (0..horizon).rev() {
        let a = problem.a.at(t);
        let b = problem.b.at(t);
        let coupling = noise_coupling(&p, noise_factor.at(t), risk);
        check_breakdown(&coupling, risk, n, t)?;
        let adjusted = risk_adjusted_value(&p, &s, &coupling, risk);
        let h = action_hessian(wu, b, &adjusted.hessian, t)?;
        let (gain, offset) = feedback(&h, a, b, &adjusted);
        let (p_next, s_next) = value_update(wx, &problem.reference[t], a, b, &gain, &adjusted);
        q = constant_update(
            wx,
            &problem.reference[t],
            q,
            adjusted.constant,
            &h.hessian,
            &offset,
        );
        p = p_next;
        s = s_next;
        if !(p.iter().all(|v| v.is_finite()) && s.iter().all(|v| v.is_finite())) {
            return Err(Error::NotFinite {
                what: "value (P_t, s_t): the recursion overflowed".into(),
                step: Some(t),
            });
        }
        gains[t] = gain;
        offsets[t] = offset;
        value_hessians.push(p.clone());
        value_linear.push(s.clone());
        value_constants.push(q);
    }
    value_hessians.reverse();
    value_linear.reverse();
    value_constants.reverse();
    Ok(TrackingController {
        gains,
        offsets,
        value_hessians,
        value_linear,
        value_constants,
        risk,
    })
}

/// The terminal value (docs/derivation.md §4): `V_T(x) = (x − r_T)ᵀ Wx (x − r_T)` (`u_T = 0`), i.e.
/// `P_T = Wx`, `s_T = Wx r_T`, `q_T = r_Tᵀ Wx r_T`.
fn terminal_value(
    state_weight: &DMatrix<f64>,
    reference: &DVector<f64>,
) -> (DMatrix<f64>, DVector<f64>, f64) {
    let s = state_weight * reference;
    let q = reference.dot(&s);
    (state_weight.clone(), s, q)
}

/// How the noise `w_t` couples to the value at `t + 1`: with `W = F Fᵀ` (`F` is
/// `n × r`, `r = rank W`), the symmetric `r × r` matrix `Fᵀ P F = U diag(κ) Uᵀ`.
///
/// `N = I − λ W P` (docs/derivation.md §4) has the eigenvalues `1 − λ κ_i` and `1` (`n − r` times),
/// since `W P = F (Fᵀ P)` has the nonzero eigenvalues of `Fᵀ P F`; and
/// `N⁻¹ W = F M⁻¹ Fᵀ`, `M = I_r − λ Fᵀ P F = U diag(1 − λ κ) Uᵀ`, which is what
/// `risk_adjusted_value` uses. For `λ = 0` the eigenvectors are not needed and `U` is
/// empty.
#[derive(Debug, Clone)]
struct NoiseCoupling {
    /// `κ`, the eigenvalues of `Fᵀ P F` (all `κ_i ≥ 0` up to rounding). For `λ = 0`
    /// only their sum `tr(W P)` is kept, as a single entry.
    eigenvalues: DVector<f64>,
    /// `P F U` (`n × r`; `n × 0` for `λ = 0`).
    value_directions: DMatrix<f64>,
    /// `F U` (`n × r`; `n × 0` for `λ = 0`).
    noise_directions: DMatrix<f64>,
}

/// `Fᵀ P F = U diag(κ) Uᵀ` for the noise factor `W = F Fᵀ` (see `NoiseCoupling`), the
/// spectral data of `N = I − λ W P` (docs/derivation.md §4).
fn noise_coupling(p: &DMatrix<f64>, noise_factor: &DMatrix<f64>, risk: f64) -> NoiseCoupling {
    let n = p.nrows();
    let pf = p * noise_factor;
    let mut k = noise_factor.transpose() * &pf;
    symmetrize(&mut k);
    if risk == 0.0 {
        return NoiseCoupling {
            eigenvalues: DVector::from_element(1, k.trace()),
            value_directions: DMatrix::zeros(n, 0),
            noise_directions: DMatrix::zeros(n, 0),
        };
    }
    if k.nrows() == 0 {
        // W = 0: N = I.
        return NoiseCoupling {
            eigenvalues: DVector::zeros(0),
            value_directions: DMatrix::zeros(n, 0),
            noise_directions: DMatrix::zeros(n, 0),
        };
    }
    let eig = SymmetricEigen::new(k);
    NoiseCoupling {
        value_directions: pf * &eig.eigenvectors,
        noise_directions: noise_factor * &eig.eigenvectors,
        eigenvalues: eig.eigenvalues,
    }
}

/// The smallest eigenvalue of `N = I − λ W P` (docs/derivation.md §4): `min(1, min_i (1 − λ κ_i))`
/// (`1` is an eigenvalue when `rank W < n`).
///
/// # Errors
/// [`Error::NeuroticBreakdown`] at `step` if it is not `> 0`.
fn check_breakdown(coupling: &NoiseCoupling, risk: f64, n: usize, step: usize) -> Result<f64> {
    if risk == 0.0 {
        return Ok(1.0);
    }
    let r = coupling.eigenvalues.len();
    let mut min = if r < n { 1.0 } else { f64::INFINITY };
    for &kappa in coupling.eigenvalues.iter() {
        min = min.min(1.0 - risk * kappa);
    }
    // A NaN (overflowed value) counts as a breakdown too.
    if min <= 0.0 || min.is_nan() {
        return Err(Error::NeuroticBreakdown {
            step,
            min_eigenvalue: min,
        });
    }
    Ok(min)
}

/// The value at `t + 1` seen through the noise: `P̃`, `s̃` and the constant the noise adds.
#[derive(Debug, Clone)]
struct RiskAdjustedValue {
    /// `P̃ = P N⁻¹` (symmetric).
    hessian: DMatrix<f64>,
    /// `s̃ = N⁻ᵀ s`.
    linear: DVector<f64>,
    /// `λ sᵀ N⁻¹ W s − (1/λ) log det N`, and its limit `tr(W P)` for `λ = 0`: the
    /// constant of `(2/λ) log E[exp(λ/2 · V(μ + w))] = μᵀ P̃ μ − 2 s̃ᵀ μ + q + constant`,
    /// `w ~ N(0, W)`.
    constant: f64,
}

/// `P̃ = P N⁻¹`, `s̃ = N⁻ᵀ s`, `N = I − λ W P` (docs/derivation.md §4).
///
/// They are computed in the equivalent symmetric form (Woodbury, with `W = F Fᵀ`,
/// `M = I − λ Fᵀ P F`): `P̃ = P + λ P F M⁻¹ Fᵀ P`, `s̃ = s + λ P F M⁻¹ Fᵀ s`, and, with
/// `NoiseCoupling`'s `U`, `κ`, `β = (F U)ᵀ s`,
/// `constant = Σ_i [λ β_i² / (1 − λ κ_i) − log(1 − λ κ_i) / λ]`. For `λ = 0`: `P̃ = P`,
/// `s̃ = s`, `constant = tr(W P)`.
fn risk_adjusted_value(
    p: &DMatrix<f64>,
    s: &DVector<f64>,
    coupling: &NoiseCoupling,
    risk: f64,
) -> RiskAdjustedValue {
    if risk == 0.0 {
        return RiskAdjustedValue {
            hessian: p.clone(),
            linear: s.clone(),
            constant: coupling.eigenvalues.sum(),
        };
    }
    let beta = coupling.noise_directions.transpose() * s;
    let mut weighted = coupling.value_directions.clone();
    let mut constant = 0.0;
    for (i, &kappa) in coupling.eigenvalues.iter().enumerate() {
        let d = 1.0 - risk * kappa;
        let w = risk / d;
        weighted.column_mut(i).scale_mut(w);
        constant += w * beta[i] * beta[i] - (-risk * kappa).ln_1p() / risk;
    }
    let mut hessian = p + &weighted * coupling.value_directions.transpose();
    symmetrize(&mut hessian);
    let linear = s + &weighted * &beta;
    RiskAdjustedValue {
        hessian,
        linear,
        constant,
    }
}

/// The Hessian of the step's cost in the action: `H = Wu + Bᵀ P̃ B` (docs/derivation.md §4), with its
/// Cholesky factor.
struct ActionHessian {
    /// `H` (symmetric).
    hessian: DMatrix<f64>,
    /// Its Cholesky factor.
    cholesky: Cholesky<f64, Dyn>,
}

/// `H = Wu + Bᵀ P̃ B` (docs/derivation.md §4).
///
/// # Errors
/// [`Error::NotPositiveDefinite`] at `step` if `H` is not numerically positive definite
/// (it is for a valid problem without breakdown; this guards against overflow).
fn action_hessian(
    action_weight: &DMatrix<f64>,
    b: &DMatrix<f64>,
    p_tilde: &DMatrix<f64>,
    step: usize,
) -> Result<ActionHessian> {
    let mut hessian = action_weight + b.transpose() * p_tilde * b;
    symmetrize(&mut hessian);
    let cholesky = Cholesky::new(hessian.clone())
        .ok_or_else(|| Error::not_pd("H = Wu + Bᵀ P̃ B", Some(step)))?;
    Ok(ActionHessian { hessian, cholesky })
}

/// The optimal feedback (docs/derivation.md §4): `L_t = −H⁻¹ Bᵀ P̃ A`, `l_t = H⁻¹ Bᵀ s̃`.
fn feedback(
    h: &ActionHessian,
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    adjusted: &RiskAdjustedValue,
) -> (DMatrix<f64>, DVector<f64>) {
    let bt_p = b.transpose() * &adjusted.hessian;
    let gain = -h.cholesky.solve(&(bt_p * a));
    let offset = h.cholesky.solve(&(b.transpose() * &adjusted.linear));
    (gain, offset)
}

/// The value update (docs/derivation.md §4): `P_t = Wx + Aᵀ P̃ (A + B L_t)` (symmetrised),
/// `s_t = Wx r_t + (A + B L_t)ᵀ s̃`.
fn value_update(
    state_weight: &DMatrix<f64>,
    reference: &DVector<f64>,
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    gain: &DMatrix<f64>,
    adjusted: &RiskAdjustedValue,
) -> (DMatrix<f64>, DVector<f64>) {
    let closed_loop = a + b * gain;
    let mut p = state_weight + a.transpose() * &adjusted.hessian * &closed_loop;
    symmetrize(&mut p);
    let s = state_weight * reference + closed_loop.transpose() * &adjusted.linear;
    (p, s)
}

/// The constant of `V_t` (not printed in docs/derivation.md §4, which writes `+ const`):
/// `q_t = r_tᵀ Wx r_t + q_{t+1} + λ s_{t+1}ᵀ N⁻¹ W s_{t+1} − (1/λ) log det N − l_tᵀ H l_t`
/// (the noise terms are `RiskAdjustedValue::constant`; at `u = l_t` the minimised
/// action terms at `x = 0` are `l_tᵀ H l_t − 2 l_tᵀ Bᵀ s̃ = −l_tᵀ H l_t`).
fn constant_update(
    state_weight: &DMatrix<f64>,
    reference: &DVector<f64>,
    next: f64,
    noise_constant: f64,
    h: &DMatrix<f64>,
    offset: &DVector<f64>,
) -> f64 {
    reference.dot(&(state_weight * reference)) + next + noise_constant - offset.dot(&(h * offset))
}
