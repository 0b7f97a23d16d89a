//! An iterative LQR teacher for a nonlinear model's deterministic dynamics: tracking a
//! reference in feature space (for the arm: the hand along a path) with an action cost
//! (docs/nonlinear.md §9.7).

use nalgebra::{Cholesky, DMatrix, DVector};

use super::model::NonlinearModel;
use super::{iterate_line_search, rollout_about, Iteration, IterationOptions};
use crate::error::{Error, Result};
use crate::linear::{LinearGaussianPolicy, LinearGaussianStep};

/// The feature-tracking cost (docs/nonlinear.md §9.7):
///
/// `J(ξ_{0:T}) = Σ_{t=0}^{T} c_t(ξ_t)`,
/// `c_t(x, u) = ½ (h_t(x, u) − r_t)ᵀ W_z (h_t(x, u) − r_t) + ½ uᵀ W_u u`.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackingCost {
    reference: Vec<DVector<f64>>,
    feature_weight: DMatrix<f64>,
    action_weight: DMatrix<f64>,
}

impl TrackingCost {
    /// The cost of tracking `reference` (`r_0..r_T`, each of the feature dimension `p`)
    /// with the feature weight `W_z` (`p × p`, symmetric positive semidefinite) and the
    /// action weight `W_u` (`m × m`, symmetric positive definite).
    ///
    /// # Errors
    /// An empty reference or references of different lengths, weights that are not
    /// square, not finite, not symmetric, or not (semi)definite ([`Error::Invalid`],
    /// [`Error::Shape`], [`Error::NotFinite`] naming `"reference"`, `"feature_weight"` or
    /// `"action_weight"` and the step).
    pub fn new(
        reference: Vec<DVector<f64>>,
        feature_weight: DMatrix<f64>,
        action_weight: DMatrix<f64>,
    ) -> Result<Self> {
        let p = feature_weight.nrows();
        if reference.is_empty() {
            return Err(Error::Invalid {
                what: "reference".into(),
                step: None,
                message: "needs at least one step".into(),
            });
        }
        for (t, r) in reference.iter().enumerate() {
            crate::linalg::check_shape("reference", Some(t), r.len(), 1, p, 1)?;
            if !r.iter().all(|v| v.is_finite()) {
                return Err(Error::NotFinite {
                    what: "reference".into(),
                    step: Some(t),
                });
            }
        }
        check_weight("feature_weight", &feature_weight, false)?;
        check_weight("action_weight", &action_weight, true)?;
        Ok(Self {
            reference,
            feature_weight,
            action_weight,
        })
    }

    /// `T`.
    pub fn horizon(&self) -> usize {
        self.reference.len() - 1
    }

    /// `r_t`.
    pub fn reference(&self) -> &[DVector<f64>] {
        &self.reference
    }

    /// `W_z`.
    pub fn feature_weight(&self) -> &DMatrix<f64> {
        &self.feature_weight
    }

    /// `W_u`.
    pub fn action_weight(&self) -> &DMatrix<f64> {
        &self.action_weight
    }

    /// `c_t(x, u) = ½ (h − r_t)ᵀ W_z (h − r_t) + ½ uᵀ W_u u` for the feature value
    /// `h = h_t(x, u)` already computed.
    pub fn step_cost(&self, t: usize, feature: &[f64], u: &[f64]) -> f64 {
        let r = &self.reference[t];
        let e: Vec<f64> = feature.iter().zip(r.iter()).map(|(h, r)| h - r).collect();
        0.5 * quad(&self.feature_weight, &e) + 0.5 * quad(&self.action_weight, u)
    }

    /// `J(ξ_{0:T}) = Σ_t c_t(ξ_t)` of a trajectory through `model`'s features.
    ///
    /// # Errors
    /// A non-finite feature value ([`Error::NotFinite`] naming the step).
    pub fn trajectory_cost(&self, model: &NonlinearModel, xi: &[DVector<f64>]) -> Result<f64> {
        let n = model.state_dim();
        let mut z = vec![0.0; model.feature_dim()];
        let mut j = 0.0;
        for (t, xt) in xi.iter().enumerate() {
            model.feature(t, xt.as_slice(), &mut z)?;
            j += self.step_cost(t, &z, &xt.as_slice()[n..]);
        }
        Ok(j)
    }

    fn check_fits(&self, model: &NonlinearModel) -> Result<()> {
        if self.horizon() != model.horizon() {
            return Err(Error::StepCount {
                what: "reference".into(),
                expected: model.horizon() + 1,
                found: self.reference.len(),
            });
        }
        let (m, p) = (model.action_dim(), model.feature_dim());
        let (wz, wu) = (&self.feature_weight, &self.action_weight);
        crate::linalg::check_shape("feature_weight", None, wz.nrows(), wz.ncols(), p, p)?;
        crate::linalg::check_shape("action_weight", None, wu.nrows(), wu.ncols(), m, m)
    }
}

/// `vᵀ A v`.
fn quad(a: &DMatrix<f64>, v: &[f64]) -> f64 {
    let k = v.len();
    let mut s = 0.0;
    for j in 0..k {
        for i in 0..k {
            s += v[i] * a[(i, j)] * v[j];
        }
    }
    s
}

fn check_weight(what: &str, w: &DMatrix<f64>, definite: bool) -> Result<()> {
    let k = w.nrows();
    crate::linalg::check_shape(what, None, w.nrows(), w.ncols(), k, k)?;
    if !w.iter().all(|v| v.is_finite()) {
        return Err(Error::NotFinite {
            what: what.into(),
            step: None,
        });
    }
    let asym = (w - w.transpose()).amax();
    if asym > 1e-12 * w.amax().max(1.0) {
        return Err(Error::NotSymmetric {
            what: what.into(),
            step: None,
            asymmetry: asym,
        });
    }
    let min = w.clone().symmetric_eigenvalues().min();
    if definite && min <= 0.0 {
        return Err(Error::not_pd(what, None));
    }
    if !definite && min < -1e-12 * w.amax().max(1.0) {
        return Err(Error::NotPositiveSemidefinite {
            what: what.into(),
            step: None,
            min_eigenvalue: min,
        });
    }
    Ok(())
}

/// The iLQR solution: the locally optimal nominal trajectory and the time-varying affine
/// feedback about it.
#[derive(Debug, Clone)]
pub struct IlqrSolution {
    /// The feedback gains `K_t` of the last backward pass (about the final nominal).
    pub gains: Vec<DMatrix<f64>>,
    /// The closed-loop teacher `u_t ~ N(ū_t + K_t (x_t − x̄_t), Q_uu,t⁻¹)`: gain `K_t`,
    /// offset `ū_t − K_t x̄_t`, covariance the inverse of the action Hessian of the
    /// cost-to-go (the mean is the iLQR feedback law; the teacher acts by it).
    pub policy: LinearGaussianPolicy,
    /// The nominal trajectory `x̄_t`, `ū_t` (`x̄_0` the model's initial mean) and how the
    /// iteration went: `iterations` counts the backward passes (the final one about the
    /// result included), `converged` says whether the full step changed `J` by at most
    /// `tolerance · |J|`, `objective` is `J` at the nominal and `objective_trace` `J` at
    /// the initial nominal and after every accepted step.
    pub iteration: Iteration,
}

/// One backward pass: per step the feed-forward `k_t`, the gain `K_t` and `Q_uu,t`.
struct Backward {
    ff: Vec<DVector<f64>>,
    gains: Vec<DMatrix<f64>>,
    q_uu: Vec<DMatrix<f64>>,
}

/// The Gauss–Newton quadratic of the step cost about `ξ̄_t` (docs/nonlinear.md §9.7):
/// with `e = h_t(ξ̄_t) − r_t`, `H = ∂h_t(ξ̄_t)`,
/// `ℓ_ξ = Hᵀ W_z e + (0, W_u ū)`, `ℓ_ξξ = Hᵀ W_z H + diag(0, W_u)`.
fn step_quadratic(
    cost: &TrackingCost,
    t: usize,
    n: usize,
    xi: &DVector<f64>,
    feature: &DVector<f64>,
    h_jac: &DMatrix<f64>,
) -> (DVector<f64>, DMatrix<f64>) {
    let d = xi.len();
    let e = feature - &cost.reference[t];
    let wh = &cost.feature_weight * h_jac;
    let mut grad = wh.tr_mul(&e);
    let mut hess = h_jac.tr_mul(&wh);
    let u = xi.rows(n, d - n);
    let wu = &cost.action_weight;
    let wuu = wu * u;
    for i in 0..d - n {
        grad[n + i] += wuu[i];
        for j in 0..d - n {
            hess[(n + i, n + j)] += wu[(i, j)];
        }
    }
    (grad, hess)
}

/// The backward pass about the nominal `ξ̄` (docs/nonlinear.md §9.7): from
/// `V_{T+1} = 0`, `v_{T+1} = 0`, for `t = T, …, 0`
///
/// ```text
/// Q_ξ  = ℓ_ξ + F_tᵀ v_{t+1},        Q_ξξ = ℓ_ξξ + F_tᵀ V_{t+1} F_t     (t < T)
/// k_t  = −Q_uu⁻¹ Q_u,               K_t  = −Q_uu⁻¹ Q_ux
/// v_t  = Q_x + Q_uxᵀ k_t,           V_t  = Q_xx + Q_uxᵀ K_t
/// ```
///
/// `Q_uu ⪰ W_u ≻ 0` (Gauss–Newton: `V_t` is a Schur complement of a positive
/// semidefinite matrix), so no regularisation is needed.
fn backward_pass(
    model: &NonlinearModel,
    cost: &TrackingCost,
    nominal: &[DVector<f64>],
) -> Result<Backward> {
    let (n, p) = (model.state_dim(), model.feature_dim());
    let horizon = model.horizon();
    let m = model.action_dim();
    let mut out = Backward {
        ff: vec![DVector::zeros(m); horizon + 1],
        gains: vec![DMatrix::zeros(m, n); horizon + 1],
        q_uu: vec![DMatrix::zeros(m, m); horizon + 1],
    };
    let mut v = DVector::zeros(n);
    let mut vv = DMatrix::zeros(n, n);
    let mut z = DVector::zeros(p);
    for t in (0..=horizon).rev() {
        let xi = &nominal[t];
        let (f_jac, h_jac) = model.jacobians(t, xi.as_slice())?;
        model.feature(t, xi.as_slice(), z.as_mut_slice())?;
        let (mut q, mut qq) = step_quadratic(cost, t, n, xi, &z, &h_jac);
        if t < horizon {
            q += f_jac.tr_mul(&v);
            qq += f_jac.tr_mul(&(&vv * &f_jac));
        }
        let q_x = q.rows(0, n);
        let q_u = q.rows(n, m);
        let q_xx = qq.view((0, 0), (n, n));
        let q_ux = qq.view((n, 0), (m, n));
        let q_uu = qq.view((n, n), (m, m)).into_owned();
        let q_uu = (&q_uu + q_uu.transpose()) * 0.5;
        let chol = Cholesky::new(q_uu.clone()).ok_or_else(|| Error::not_pd("Q_uu", Some(t)))?;
        let k = -chol.solve(&q_u.into_owned());
        let gain = -chol.solve(&q_ux.into_owned());
        v = q_x + q_ux.tr_mul(&k);
        let vnew = q_xx + q_ux.tr_mul(&gain);
        vv = (&vnew + vnew.transpose()) * 0.5;
        out.ff[t] = k;
        out.gains[t] = gain;
        out.q_uu[t] = q_uu;
    }
    Ok(out)
}

/// The forward pass with the feed-forward step scaled by `α` (docs/nonlinear.md §9.7):
/// `x_0 = m_0`, `u_t = ū_t + α k_t + K_t (x_t − x̄_t)`, `x_{t+1} = f_t(x_t, u_t)`.
fn forward_pass(
    model: &NonlinearModel,
    back: &Backward,
    nominal: &[DVector<f64>],
    alpha: f64,
) -> Result<Vec<DVector<f64>>> {
    rollout_about(model, nominal, |t, xbar, ubar, x| {
        ubar + &back.ff[t] * alpha + &back.gains[t] * (x - xbar)
    })
}

/// The open-loop rollout `x_0 = m_0`, `x_{t+1} = f_t(x_t, u_t)` of the actions `u_{0:T}`.
///
/// # Errors
/// The wrong number of actions or action length; a non-finite transition.
pub fn open_loop_rollout(
    model: &NonlinearModel,
    actions: &[DVector<f64>],
) -> Result<Vec<DVector<f64>>> {
    let (n, m) = (model.state_dim(), model.action_dim());
    if actions.len() != model.horizon() + 1 {
        return Err(Error::StepCount {
            what: "initial actions".into(),
            expected: model.horizon() + 1,
            found: actions.len(),
        });
    }
    let mut x = model.params().initial.mean.clone();
    let mut out = Vec::with_capacity(actions.len());
    for (t, u) in actions.iter().enumerate() {
        crate::linalg::check_shape("initial actions", Some(t), u.len(), 1, m, 1)?;
        let xi = DVector::from_iterator(n + m, x.iter().chain(u.iter()).copied());
        if t < model.horizon() {
            model.transition(t, xi.as_slice(), x.as_mut_slice())?;
        }
        out.push(xi);
    }
    Ok(out)
}

/// Iterative LQR on `model`'s deterministic dynamics `x_{t+1} = f_t(x_t, u_t)` from
/// `x_0 = m_0` (the noise of the model is ignored) for the tracking cost `cost`
/// (docs/nonlinear.md §9.7).
///
/// From the open-loop rollout of `initial_actions`, repeat: the Gauss–Newton backward
/// pass about the nominal (`backward_pass`), then forward passes with
/// `α = 1, ½, ¼, …` (at most `max_halvings` halvings), accepting the first that lowers
/// `J`; stop, converged, when the full step changes `J` by at most `tolerance · |J|`;
/// stalled when it changes `J` by no more than its rounding
/// ([`super::ROUNDING_FLOOR`]) or no `α` lowers `J`; at the limit after `max_iterations`
/// passes ([`Iteration::outcome`] tells them apart). At
/// convergence `k_t ≈ 0` and the nominal is a stationary point of `J(u_{0:T})`. The
/// returned gains are those of a final backward pass about the nominal.
///
/// # Errors
/// Invalid options; a cost that does not fit the model; initial actions of the wrong
/// shape; a non-finite model evaluation (naming the step).
pub fn ilqr(
    model: &NonlinearModel,
    cost: &TrackingCost,
    initial_actions: &[DVector<f64>],
    options: &IterationOptions,
) -> Result<IlqrSolution> {
    options.validate()?;
    cost.check_fits(model)?;
    let nominal = open_loop_rollout(model, initial_actions)?;
    let j = cost.trajectory_cost(model, &nominal)?;
    let (back, iteration) = iterate_line_search(
        model.state_dim(),
        nominal,
        j,
        options,
        |nominal| backward_pass(model, cost, nominal),
        // A forward pass that leaves the finite numbers is rejected like a worse one.
        |back, nominal, alpha| {
            let cand = forward_pass(model, back, nominal, alpha).ok()?;
            let j_new = cost.trajectory_cost(model, &cand).ok()?;
            Some((cand, j_new))
        },
    )?;
    let (xs, us) = (&iteration.nominal_state, &iteration.nominal_action);
    let steps = (0..xs.len())
        .map(|t| {
            let gain = back.gains[t].clone();
            let offset = &us[t] - &gain * &xs[t];
            let cov = Cholesky::new(back.q_uu[t].clone())
                .ok_or_else(|| Error::not_pd("Q_uu", Some(t)))?
                .inverse();
            LinearGaussianStep::new(gain, offset, cov)
                .ok_or_else(|| Error::not_pd("Q_uu⁻¹", Some(t)))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(IlqrSolution {
        gains: back.gains,
        policy: LinearGaussianPolicy::new(steps),
        iteration,
    })
}
