//! The linear-Gaussian model of docs/derivation.md §3 and its validation.

use nalgebra::{Cholesky, DMatrix, DVector, Dyn};

use crate::error::{Error, Result};
use crate::linalg::{check_matrix, check_pd, check_psd, check_vector};
use crate::steps::Steps;

/// The initial state distribution `x_0 ~ N(m_0, P_0)`; `P_0` may be singular.
#[derive(Debug, Clone, PartialEq)]
pub struct InitialState {
    /// `m_0` (length `n`).
    pub mean: DVector<f64>,
    /// `P_0` (`n × n`, symmetric positive semidefinite).
    pub cov: DMatrix<f64>,
}

/// The transition `x_{t+1} = F_t ξ_t + f_t + w_t`, `w_t ~ N(0, Q_t)`, `t = 0..T-1`.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    /// `F_t` (`n × (n+m)`), acting on `ξ_t = (x_t, u_t)`.
    pub matrix: Steps<DMatrix<f64>>,
    /// `f_t` (length `n`).
    pub offset: Steps<DVector<f64>>,
    /// `Q_t` (`n × n`, symmetric positive semidefinite; zero for deterministic dynamics).
    pub cov: Steps<DMatrix<f64>>,
}

/// The prior (auxiliary) policy `ρ_t(u|x) = N(u; K_t x + k_t, S_t)`, `t = 0..T`.
#[derive(Debug, Clone, PartialEq)]
pub struct Prior {
    /// `K_t` (`m × n`).
    pub gain: Steps<DMatrix<f64>>,
    /// `k_t` (length `m`).
    pub offset: Steps<DVector<f64>>,
    /// `S_t` (`m × m`, symmetric positive definite).
    pub cov: Steps<DMatrix<f64>>,
}

/// The emission `z_t = G_t ξ_t + g_t + v_t`, `v_t ~ N(0, R_t)`, `t = 0..T`.
#[derive(Debug, Clone, PartialEq)]
pub struct Emission {
    /// `G_t` (`p × (n+m)`): features of state *and* action.
    pub matrix: Steps<DMatrix<f64>>,
    /// `g_t` (length `p`).
    pub offset: Steps<DVector<f64>>,
    /// `R_t` (`p × p`, symmetric positive definite).
    pub cov: Steps<DMatrix<f64>>,
}

/// The parameters of a linear-Gaussian model (docs/derivation.md §3), as plain data.
///
/// Build a validated [`LinearGaussianModel`] from them with [`LinearGaussianModel::new`].
#[derive(Debug, Clone, PartialEq)]
pub struct LinearGaussianParams {
    /// `T`, the number of transitions; the model has steps `t = 0..T`.
    pub horizon: usize,
    /// `n`.
    pub state_dim: usize,
    /// `m`.
    pub action_dim: usize,
    /// `p`.
    pub feature_dim: usize,
    /// `p(x_0)`.
    pub initial: InitialState,
    /// `τ_t`, `T` steps.
    pub transition: Transition,
    /// `ρ_t`, `T + 1` steps.
    pub prior: Prior,
    /// `ε_t`, `T + 1` steps.
    pub emission: Emission,
}

/// Quantities of the prior at one step that every backward step needs (docs/derivation.md §3.3).
#[derive(Debug, Clone)]
pub(crate) struct PriorTerms {
    /// `S⁻¹`.
    pub s_inv: DMatrix<f64>,
    /// `S⁻¹ K`.
    pub s_inv_gain: DMatrix<f64>,
    /// `S⁻¹ k`.
    pub s_inv_offset: DVector<f64>,
    /// `Kᵀ S⁻¹ K`.
    pub gain_quad: DMatrix<f64>,
    /// `Kᵀ S⁻¹ k`.
    pub gain_lin: DVector<f64>,
}

/// A validated linear-Gaussian model (docs/derivation.md §3).
///
/// Every dimension, step count, finiteness and (semi)definiteness requirement is checked
/// once, by [`LinearGaussianModel::new`]; the recursions then only fail if a matrix stops
/// being positive definite numerically, and say at which step.
///
/// ```
/// use apcd::linear::{Emission, InitialState, LinearGaussianModel, LinearGaussianParams, Prior, Transition};
/// use apcd::Steps;
/// use nalgebra::{dmatrix, dvector};
///
/// // A scalar integrator x' = x + u, observed with noise: n = m = p = 1, T = 10.
/// let model = LinearGaussianModel::new(LinearGaussianParams {
///     horizon: 10, state_dim: 1, action_dim: 1, feature_dim: 1,
///     initial: InitialState { mean: dvector![0.0], cov: dmatrix![1.0] },
///     transition: Transition {
///         matrix: Steps::Constant(dmatrix![1.0, 1.0]),
///         offset: Steps::Constant(dvector![0.0]),
///         cov: Steps::Constant(dmatrix![0.01]),
///     },
///     prior: Prior {
///         gain: Steps::Constant(dmatrix![0.0]),
///         offset: Steps::Constant(dvector![0.0]),
///         cov: Steps::Constant(dmatrix![1.0]),
///     },
///     emission: Emission {
///         matrix: Steps::Constant(dmatrix![1.0, 0.0]),
///         offset: Steps::Constant(dvector![0.0]),
///         cov: Steps::Constant(dmatrix![0.1]),
///     },
/// })?;
/// assert_eq!(model.horizon(), 10);
/// # Ok::<(), apcd::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct LinearGaussianModel {
    params: LinearGaussianParams,
    /// `L_t` with `Q_t = L_t L_tᵀ` (`n × rank Q_t`).
    noise_factor: Steps<DMatrix<f64>>,
    /// Prior terms; constant iff `K`, `k` and `S` are all constant.
    prior_terms: Steps<PriorTerms>,
    /// Cholesky factors of `S_t`, for sampling the prior.
    prior_chol: Steps<Cholesky<f64, Dyn>>,
    /// `L_0` with `P_0 = L_0 L_0ᵀ`.
    initial_factor: DMatrix<f64>,
}

fn per_step_shape(
    what: &str,
    steps: &Steps<DMatrix<f64>>,
    count: usize,
    r: usize,
    c: usize,
) -> Result<()> {
    steps.check_len(what, count)?;
    for (step, a) in steps.entries() {
        check_matrix(what, step, a, r, c)?;
    }
    Ok(())
}

fn per_step_vector(
    what: &str,
    steps: &Steps<DVector<f64>>,
    count: usize,
    len: usize,
) -> Result<()> {
    steps.check_len(what, count)?;
    for (step, v) in steps.entries() {
        check_vector(what, step, v, len)?;
    }
    Ok(())
}

/// Builds the per-step prior terms from the factorised `S_t`; constant only if `K`, `k`
/// and `S` all are. `S⁻¹` is formed once per entry of `S`, not once per step.
fn prior_terms(prior: &Prior, chol: &Steps<Cholesky<f64, Dyn>>, steps: usize) -> Steps<PriorTerms> {
    let s_inv = chol.map(|c| c.inverse());
    let one = |t: usize| -> PriorTerms {
        let s_inv = s_inv.at(t).clone();
        let gain = prior.gain.at(t);
        let offset = prior.offset.at(t);
        let s_inv_gain = &s_inv * gain;
        let s_inv_offset = &s_inv * offset;
        let mut gain_quad = gain.transpose() * &s_inv_gain;
        crate::linalg::symmetrize(&mut gain_quad);
        let gain_lin = gain.transpose() * &s_inv_offset;
        PriorTerms {
            s_inv,
            s_inv_gain,
            s_inv_offset,
            gain_quad,
            gain_lin,
        }
    };
    if prior.gain.is_constant() && prior.offset.is_constant() && prior.cov.is_constant() {
        Steps::Constant(one(0))
    } else {
        Steps::PerStep((0..steps).map(one).collect())
    }
}

impl LinearGaussianParams {
    /// The field of the most extreme scale, for a message about an overflow: the largest
    /// entry in magnitude of any field, or the smallest diagonal entry of a covariance
    /// that is inverted (`emission.R`, `prior.S`: a precision of its reciprocal), whichever
    /// is further from 1 in orders of magnitude. E.g. `"transition.F has entries of
    /// 1e150"`, `"emission.R has a diagonal entry of 1e-300"`.
    pub fn most_extreme_field(&self) -> String {
        let largest = |m: &DMatrix<f64>| m.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let largest_v = |v: &DVector<f64>| v.iter().fold(0.0f64, |a, x| a.max(x.abs()));
        let smallest_diag =
            |m: &DMatrix<f64>| m.diagonal().iter().fold(f64::INFINITY, |a, v| a.min(*v));
        let mut big: Vec<(&str, f64)> = vec![
            ("initial.mean", largest_v(&self.initial.mean)),
            ("initial.cov", largest(&self.initial.cov)),
        ];
        let mut steps = |name: &'static str, s: &Steps<DMatrix<f64>>| {
            big.push((
                name,
                s.entries().map(|(_, m)| largest(m)).fold(0.0, f64::max),
            ));
        };
        steps("transition.F", &self.transition.matrix);
        steps("transition.Q", &self.transition.cov);
        steps("prior.K", &self.prior.gain);
        steps("prior.S", &self.prior.cov);
        steps("emission.G", &self.emission.matrix);
        steps("emission.R", &self.emission.cov);
        for (name, s) in [
            ("transition.f", &self.transition.offset),
            ("prior.k", &self.prior.offset),
            ("emission.g", &self.emission.offset),
        ] {
            big.push((
                name,
                s.entries().map(|(_, v)| largest_v(v)).fold(0.0, f64::max),
            ));
        }
        let small = [
            ("prior.S", &self.prior.cov),
            ("emission.R", &self.emission.cov),
        ]
        .map(|(name, s)| {
            let d = s
                .entries()
                .map(|(_, m)| smallest_diag(m))
                .fold(f64::INFINITY, f64::min);
            (name, d)
        });
        let (name, value) = big
            .into_iter()
            .filter(|(_, v)| *v > 0.0)
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap_or(("transition.F", 0.0));
        let (small_name, small_value) = small
            .into_iter()
            .filter(|(_, v)| *v > 0.0 && v.is_finite())
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap_or(("emission.R", 1.0));
        if small_value > 0.0 && -small_value.log10() > value.log10() {
            format!(
                "{small_name} has a diagonal entry of {}",
                crate::error::Num(small_value)
            )
        } else {
            format!("{name} has entries of {}", crate::error::Num(value))
        }
    }
}

impl LinearGaussianModel {
    /// Validates the parameters and builds the model.
    ///
    /// # Errors
    /// A zero dimension ([`Error::ZeroDimension`]; a horizon of 0, one step without
    /// transitions, is allowed), a per-step field with the wrong number
    /// of entries ([`Error::StepCount`]; `T` for the transition, `T + 1` for prior and
    /// emission), a wrong shape ([`Error::Shape`]), a NaN or infinity
    /// ([`Error::NotFinite`]), an asymmetric covariance ([`Error::NotSymmetric`]), `S_t`
    /// or `R_t` not positive definite ([`Error::NotPositiveDefinite`]), `P_0` or `Q_t` not
    /// positive semidefinite ([`Error::NotPositiveSemidefinite`]). Fields are named as in
    /// the model file (`"transition.F"`, `"emission.R"`, …).
    pub fn new(params: LinearGaussianParams) -> Result<Self> {
        let LinearGaussianParams {
            horizon: t_h,
            state_dim: n,
            action_dim: m,
            feature_dim: p,
            ..
        } = params;
        for (what, v) in [("state_dim", n), ("action_dim", m), ("feature_dim", p)] {
            if v == 0 {
                return Err(Error::ZeroDimension {
                    what: what.to_string(),
                });
            }
        }
        let d = n + m;
        check_vector("initial.mean", None, &params.initial.mean, n)?;
        check_matrix("initial.cov", None, &params.initial.cov, n, n)?;
        let initial_factor = check_psd("initial.cov", None, &params.initial.cov)?;

        let tr = &params.transition;
        per_step_shape("transition.F", &tr.matrix, t_h, n, d)?;
        per_step_vector("transition.f", &tr.offset, t_h, n)?;
        per_step_shape("transition.Q", &tr.cov, t_h, n, n)?;
        let noise_factor = tr
            .cov
            .try_map(|step, q| check_psd("transition.Q", step, q))?;

        let pr = &params.prior;
        per_step_shape("prior.K", &pr.gain, t_h + 1, m, n)?;
        per_step_vector("prior.k", &pr.offset, t_h + 1, m)?;
        per_step_shape("prior.S", &pr.cov, t_h + 1, m, m)?;
        let prior_chol = pr.cov.try_map(|step, s| check_pd("prior.S", step, s))?;
        let prior_terms = prior_terms(pr, &prior_chol, t_h + 1);

        let em = &params.emission;
        per_step_shape("emission.G", &em.matrix, t_h + 1, p, d)?;
        per_step_vector("emission.g", &em.offset, t_h + 1, p)?;
        per_step_shape("emission.R", &em.cov, t_h + 1, p, p)?;
        for (step, r) in em.cov.entries() {
            check_pd("emission.R", step, r)?;
        }

        Ok(Self {
            params,
            noise_factor,
            prior_terms,
            prior_chol,
            initial_factor,
        })
    }

    /// The parameters the model was built from.
    pub fn params(&self) -> &LinearGaussianParams {
        &self.params
    }

    /// `T`, the number of transitions.
    pub fn horizon(&self) -> usize {
        self.params.horizon
    }

    /// `n`.
    pub fn state_dim(&self) -> usize {
        self.params.state_dim
    }

    /// `m`.
    pub fn action_dim(&self) -> usize {
        self.params.action_dim
    }

    /// `p`.
    pub fn feature_dim(&self) -> usize {
        self.params.feature_dim
    }

    /// `L_t` with `Q_t = L_t L_tᵀ`, `n × rank(Q_t)` (zero columns for deterministic steps).
    pub fn noise_factor(&self, t: usize) -> &DMatrix<f64> {
        self.noise_factor.at(t)
    }

    /// `L_0` with `P_0 = L_0 L_0ᵀ`, `n × rank(P_0)`.
    pub fn initial_factor(&self) -> &DMatrix<f64> {
        &self.initial_factor
    }

    /// Cholesky factor of the prior covariance `S_t`.
    pub fn prior_cholesky(&self, t: usize) -> &Cholesky<f64, Dyn> {
        self.prior_chol.at(t)
    }

    pub(crate) fn prior_terms_steps(&self) -> &Steps<PriorTerms> {
        &self.prior_terms
    }

    pub(crate) fn noise_factor_steps(&self) -> &Steps<DMatrix<f64>> {
        &self.noise_factor
    }

    /// Whether `Q_t = 0` at every step (deterministic dynamics).
    pub fn is_deterministic(&self) -> bool {
        (0..self.horizon()).all(|t| self.noise_factor(t).ncols() == 0)
    }
}
