//! The nonlinear model (docs/nonlinear.md §9.1): `f_t`, `h_t` behind a trait, the
//! Gaussian parts validated like the linear-Gaussian model, and the linearisation about a
//! trajectory (docs/nonlinear.md §9.2).

use std::fmt::Debug;
use std::sync::Arc;

use nalgebra::{DMatrix, DVector};

use crate::error::{Error, Result, Step};
use crate::linear::{
    Emission, InitialState, LinearGaussianModel, LinearGaussianParams, Prior, Transition,
};
use crate::steps::Steps;

/// The nonlinear parts of a model: the mean transition `f_t(x, u)` and the mean features
/// `h_t(x, u)`, with (optionally) their Jacobians.
///
/// A model that gives no Jacobian (the default methods return `false`) gets central
/// finite differences, checked for finiteness ([`finite_difference_jacobians`]).
pub trait ModelFunctions: Debug + Send + Sync {
    /// `n`.
    fn state_dim(&self) -> usize;
    /// `m`.
    fn action_dim(&self) -> usize;
    /// `p`.
    fn feature_dim(&self) -> usize;

    /// `f_t(x, u)` into `out` (length `n`), `t = 0..T-1`.
    fn transition(&self, t: usize, x: &[f64], u: &[f64], out: &mut [f64]);

    /// `h_t(x, u)` into `out` (length `p`), `t = 0..T`.
    fn feature(&self, t: usize, x: &[f64], u: &[f64], out: &mut [f64]);

    /// `∂f_t/∂(x, u)` into `jac` (`n × (n+m)`, already of that shape); `false` if the
    /// model gives none (then finite differences are used).
    fn transition_jacobian(
        &self,
        _t: usize,
        _x: &[f64],
        _u: &[f64],
        _jac: &mut DMatrix<f64>,
    ) -> bool {
        false
    }

    /// `∂h_t/∂(x, u)` into `jac` (`p × (n+m)`); `false` if the model gives none.
    fn feature_jacobian(&self, _t: usize, _x: &[f64], _u: &[f64], _jac: &mut DMatrix<f64>) -> bool {
        false
    }
}

/// The parameters of a nonlinear model (docs/nonlinear.md §9.1):
///
/// `x_0 ~ N(m_0, P_0)`,  `x_{t+1} = f_t(x_t, u_t) + w_t`, `w_t ~ N(0, Q_t)`,
/// `u_t ~ N(K_t x_t + k_t, S_t)`,  `z_t = h_t(x_t, u_t) + v_t`, `v_t ~ N(0, R_t)`.
#[derive(Debug, Clone)]
pub struct NonlinearParams {
    /// `T`, the number of transitions.
    pub horizon: usize,
    /// `f_t`, `h_t` and their Jacobians.
    pub functions: Arc<dyn ModelFunctions>,
    /// `p(x_0)`.
    pub initial: InitialState,
    /// `Q_t` (`T` steps; positive semidefinite).
    pub process_cov: Steps<DMatrix<f64>>,
    /// `ρ_t` (`T + 1` steps).
    pub prior: Prior,
    /// `R_t` (`T + 1` steps; positive definite).
    pub feature_cov: Steps<DMatrix<f64>>,
}

/// A validated nonlinear model.
///
/// The Gaussian parts are checked exactly as in [`LinearGaussianModel::new`], with the
/// fields named as in the nonlinear model files (`"process_cov"`, `"feature_cov"`,
/// `"prior.S"`, `"initial.cov"`, …).
#[derive(Debug, Clone)]
pub struct NonlinearModel {
    params: NonlinearParams,
    /// The linear-Gaussian model with `F = 0`, `G = 0`: the validated Gaussian parts, from
    /// which every linearisation is built.
    template: LinearGaussianModel,
}

/// Renames the linear model's field names to the nonlinear file's.
fn rename(e: Error) -> Error {
    let fix = |w: String| -> String {
        w.replace("transition.Q", "process_cov")
            .replace("emission.R", "feature_cov")
    };
    match e {
        Error::Shape {
            what,
            step,
            expected_rows,
            expected_cols,
            rows,
            cols,
        } => Error::Shape {
            what: fix(what),
            step,
            expected_rows,
            expected_cols,
            rows,
            cols,
        },
        Error::StepCount {
            what,
            expected,
            found,
        } => Error::StepCount {
            what: fix(what),
            expected,
            found,
        },
        Error::NotFinite { what, step } => Error::NotFinite {
            what: fix(what),
            step,
        },
        Error::NotSymmetric {
            what,
            step,
            asymmetry,
        } => Error::NotSymmetric {
            what: fix(what),
            step,
            asymmetry,
        },
        Error::NotPositiveDefinite { what, step } => Error::NotPositiveDefinite {
            what: fix(what),
            step,
        },
        Error::NotPositiveSemidefinite {
            what,
            step,
            min_eigenvalue,
        } => Error::NotPositiveSemidefinite {
            what: fix(what),
            step,
            min_eigenvalue,
        },
        e => e,
    }
}

/// The linearisation of `f_t` and `h_t` about a trajectory `ξ̄_{0:T}`
/// (docs/nonlinear.md §9.2): `f_t(ξ) ≈ F_t ξ + f_t`, `h_t(ξ) ≈ G_t ξ + g_t`, with
/// `F_t = ∂f_t(ξ̄_t)`, `f_t = f_t(ξ̄_t) − F_t ξ̄_t` and likewise for `h`.
#[derive(Debug, Clone)]
pub struct Linearisation {
    /// `F_t`, `t = 0..T-1`.
    pub transition: Vec<DMatrix<f64>>,
    /// `f_t(ξ̄_t) − F_t ξ̄_t`.
    pub transition_offset: Vec<DVector<f64>>,
    /// `G_t`, `t = 0..T`.
    pub emission: Vec<DMatrix<f64>>,
    /// `h_t(ξ̄_t) − G_t ξ̄_t`.
    pub emission_offset: Vec<DVector<f64>>,
}

impl NonlinearModel {
    /// Validates the parameters and builds the model.
    ///
    /// # Errors
    /// As [`LinearGaussianModel::new`] for the Gaussian parts (fields renamed to
    /// `process_cov` / `feature_cov`).
    pub fn new(params: NonlinearParams) -> Result<Self> {
        let fun = &params.functions;
        let (n, m, p) = (fun.state_dim(), fun.action_dim(), fun.feature_dim());
        let d = n + m;
        let template = LinearGaussianModel::new(LinearGaussianParams {
            horizon: params.horizon,
            state_dim: n,
            action_dim: m,
            feature_dim: p,
            initial: params.initial.clone(),
            transition: Transition {
                matrix: Steps::Constant(DMatrix::zeros(n, d)),
                offset: Steps::Constant(DVector::zeros(n)),
                cov: params.process_cov.clone(),
            },
            prior: params.prior.clone(),
            emission: Emission {
                matrix: Steps::Constant(DMatrix::zeros(p, d)),
                offset: Steps::Constant(DVector::zeros(p)),
                cov: params.feature_cov.clone(),
            },
        })
        .map_err(rename)?;
        Ok(Self { params, template })
    }

    /// The parameters the model was built from.
    pub fn params(&self) -> &NonlinearParams {
        &self.params
    }

    /// The linear-Gaussian model with `F_t = 0`, `f_t = 0`, `G_t = 0`, `g_t = 0` and this
    /// model's Gaussian parts (`P_0`, `Q_t`, `ρ_t`, `R_t`): its horizon and dimensions are
    /// this model's, so a policy for this model can be checked against it.
    pub fn gaussian_parts(&self) -> &LinearGaussianModel {
        &self.template
    }

    /// `f_t`, `h_t`.
    pub fn functions(&self) -> &dyn ModelFunctions {
        &*self.params.functions
    }

    /// `T`.
    pub fn horizon(&self) -> usize {
        self.params.horizon
    }

    /// `n`.
    pub fn state_dim(&self) -> usize {
        self.params.functions.state_dim()
    }

    /// `m`.
    pub fn action_dim(&self) -> usize {
        self.params.functions.action_dim()
    }

    /// `p`.
    pub fn feature_dim(&self) -> usize {
        self.params.functions.feature_dim()
    }

    /// `f_t(ξ)` for `ξ = (x, u)`, checked finite.
    ///
    /// # Errors
    /// A non-finite value ([`Error::NotFinite`] naming `"transition f(x, u)"` and `t`).
    pub fn transition(&self, t: usize, xi: &[f64], out: &mut [f64]) -> Result<()> {
        let n = self.state_dim();
        self.params.functions.transition(t, &xi[..n], &xi[n..], out);
        finite("transition f(x, u)", Some(t), out)
    }

    /// `h_t(ξ)` for `ξ = (x, u)`, checked finite.
    ///
    /// # Errors
    /// A non-finite value ([`Error::NotFinite`] naming `"feature h(x, u)"` and `t`).
    pub fn feature(&self, t: usize, xi: &[f64], out: &mut [f64]) -> Result<()> {
        let n = self.state_dim();
        self.params.functions.feature(t, &xi[..n], &xi[n..], out);
        finite("feature h(x, u)", Some(t), out)
    }

    /// `(F_t, G_t)`: the Jacobians of `f_t` and `h_t` at `ξ` (analytic when the model gives
    /// them, else central finite differences). At `t = T` only `G_T` (the first is empty).
    ///
    /// # Errors
    /// A non-finite value or Jacobian, naming the function and the step.
    pub fn jacobians(&self, t: usize, xi: &[f64]) -> Result<(DMatrix<f64>, DMatrix<f64>)> {
        let (n, p) = (self.state_dim(), self.feature_dim());
        let d = xi.len();
        let fun = &*self.params.functions;
        let (x, u) = xi.split_at(n);
        let mut fj = DMatrix::zeros(if t < self.horizon() { n } else { 0 }, d);
        if t < self.horizon() && !fun.transition_jacobian(t, x, u, &mut fj) {
            fj = finite_difference(n, xi, |z, out| fun.transition(t, &z[..n], &z[n..], out));
        }
        finite("Jacobian of transition f(x, u)", Some(t), fj.as_slice())?;
        let mut gj = DMatrix::zeros(p, d);
        if !fun.feature_jacobian(t, x, u, &mut gj) {
            gj = finite_difference(p, xi, |z, out| fun.feature(t, &z[..n], &z[n..], out));
        }
        finite("Jacobian of feature h(x, u)", Some(t), gj.as_slice())?;
        Ok((fj, gj))
    }

    /// Linearises `f_t`, `h_t` about `ξ̄_{0:T}` (docs/nonlinear.md §9.2).
    ///
    /// # Errors
    /// As [`Self::transition`], [`Self::feature`], [`Self::jacobians`].
    pub fn linearise(&self, xi: &[DVector<f64>]) -> Result<Linearisation> {
        let horizon = self.horizon();
        assert_eq!(xi.len(), horizon + 1, "a trajectory has T + 1 steps");
        let (n, p) = (self.state_dim(), self.feature_dim());
        let mut lin = Linearisation {
            transition: Vec::with_capacity(horizon),
            transition_offset: Vec::with_capacity(horizon),
            emission: Vec::with_capacity(horizon + 1),
            emission_offset: Vec::with_capacity(horizon + 1),
        };
        for (t, xt) in xi.iter().enumerate() {
            let (fj, gj) = self.jacobians(t, xt.as_slice())?;
            if t < horizon {
                let mut fv = DVector::zeros(n);
                self.transition(t, xt.as_slice(), fv.as_mut_slice())?;
                fv.gemv(-1.0, &fj, xt, 1.0);
                lin.transition.push(fj);
                lin.transition_offset.push(fv);
            }
            let mut hv = DVector::zeros(p);
            self.feature(t, xt.as_slice(), hv.as_mut_slice())?;
            hv.gemv(-1.0, &gj, xt, 1.0);
            lin.emission.push(gj);
            lin.emission_offset.push(hv);
        }
        Ok(lin)
    }

    /// The linear-Gaussian model of a linearisation: `F_t`, `f_t`, `G_t`, `g_t` from `lin`,
    /// every Gaussian part from this model.
    ///
    /// # Errors
    /// A linearisation with a non-finite entry ([`Error::NotFinite`]).
    pub fn linear_model(&self, lin: Linearisation) -> Result<LinearGaussianModel> {
        let mut params = self.template.params().clone();
        params.transition.matrix = Steps::PerStep(lin.transition);
        params.transition.offset = Steps::PerStep(lin.transition_offset);
        params.emission.matrix = Steps::PerStep(lin.emission);
        params.emission.offset = Steps::PerStep(lin.emission_offset);
        LinearGaussianModel::new(params)
    }

    /// The mean trajectory of the prior closed loop without noise:
    /// `x_0 = m_0`, `u_t = K_t x_t + k_t`, `x_{t+1} = f_t(x_t, u_t)`, as `ξ_{0:T}`.
    ///
    /// # Errors
    /// A non-finite transition ([`Error::NotFinite`] naming the step).
    pub fn prior_rollout(&self) -> Result<Vec<DVector<f64>>> {
        let (n, m) = (self.state_dim(), self.action_dim());
        let pr = &self.params.prior;
        let mut x = self.params.initial.mean.clone();
        let mut out = Vec::with_capacity(self.horizon() + 1);
        for t in 0..=self.horizon() {
            let u = pr.gain.at(t) * &x + pr.offset.at(t);
            let xi = DVector::from_iterator(n + m, x.iter().chain(u.iter()).copied());
            if t < self.horizon() {
                self.transition(t, xi.as_slice(), x.as_mut_slice())?;
            }
            out.push(xi);
        }
        Ok(out)
    }
}

fn finite(what: &str, step: Step, xs: &[f64]) -> Result<()> {
    if xs.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(Error::NotFinite {
            what: what.to_string(),
            step,
        })
    }
}

/// Central differences of `g: ℝ^d → ℝ^rows` at `xi`, step `h_j = ε^{1/3} max(1, |ξ_j|)`
/// (truncation and rounding error both `O(ε^{2/3})`).
fn finite_difference(rows: usize, xi: &[f64], g: impl Fn(&[f64], &mut [f64])) -> DMatrix<f64> {
    let d = xi.len();
    let mut jac = DMatrix::zeros(rows, d);
    let mut z = xi.to_vec();
    let (mut plus, mut minus) = (vec![0.0; rows], vec![0.0; rows]);
    for j in 0..d {
        let h = f64::EPSILON.cbrt() * xi[j].abs().max(1.0);
        z[j] = xi[j] + h;
        g(&z, &mut plus);
        z[j] = xi[j] - h;
        g(&z, &mut minus);
        z[j] = xi[j];
        let h2 = (xi[j] + h) - (xi[j] - h);
        for i in 0..rows {
            jac[(i, j)] = (plus[i] - minus[i]) / h2;
        }
    }
    jac
}

/// The central finite-difference Jacobians `(∂f_t, ∂h_t)` of `functions` at `(x, u)`,
/// each checked finite: the fallback for models without analytic Jacobians, and the
/// reference to check analytic ones against ([`jacobian_error`]).
///
/// # Errors
/// A non-finite difference quotient ([`Error::NotFinite`] naming the function and `t`).
pub fn finite_difference_jacobians(
    functions: &dyn ModelFunctions,
    t: usize,
    x: &[f64],
    u: &[f64],
) -> Result<(DMatrix<f64>, DMatrix<f64>)> {
    let n = functions.state_dim();
    let xi: Vec<f64> = x.iter().chain(u).copied().collect();
    let fj = finite_difference(n, &xi, |z, out| {
        functions.transition(t, &z[..n], &z[n..], out)
    });
    finite(
        "finite-difference Jacobian of transition f(x, u)",
        Some(t),
        fj.as_slice(),
    )?;
    let gj = finite_difference(functions.feature_dim(), &xi, |z, out| {
        functions.feature(t, &z[..n], &z[n..], out)
    });
    finite(
        "finite-difference Jacobian of feature h(x, u)",
        Some(t),
        gj.as_slice(),
    )?;
    Ok((fj, gj))
}

/// The largest difference between the analytic Jacobians of `functions` at `(x, u)` and
/// central finite differences, relative to `max(1, |entry|)`, as `(transition, feature)`;
/// `None` for a function without an analytic Jacobian.
///
/// # Errors
/// As [`finite_difference_jacobians`].
pub fn jacobian_error(
    functions: &dyn ModelFunctions,
    t: usize,
    x: &[f64],
    u: &[f64],
) -> Result<(Option<f64>, Option<f64>)> {
    let (n, m, p) = (
        functions.state_dim(),
        functions.action_dim(),
        functions.feature_dim(),
    );
    let (fd_f, fd_h) = finite_difference_jacobians(functions, t, x, u)?;
    let rel = |a: &DMatrix<f64>, b: &DMatrix<f64>| {
        a.iter()
            .zip(b.iter())
            .map(|(a, b)| (a - b).abs() / b.abs().max(1.0))
            .fold(0.0, f64::max)
    };
    let mut fj = DMatrix::zeros(n, n + m);
    let ef = functions
        .transition_jacobian(t, x, u, &mut fj)
        .then(|| rel(&fj, &fd_f));
    let mut gj = DMatrix::zeros(p, n + m);
    let eh = functions
        .feature_jacobian(t, x, u, &mut gj)
        .then(|| rel(&gj, &fd_h));
    Ok((ef, eh))
}
