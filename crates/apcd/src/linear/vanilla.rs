//! The vanilla APCD (V-APCD, M-projection) for linear-Gaussian models (SPEC §2, §3.2–3.5).

use nalgebra::{Cholesky, DMatrix, DVector};

use super::backward::{policy_and_value, vanilla_q, Quadratic};
use super::emission::{EmissionFactor, EmissionTable};
use super::model::LinearGaussianModel;
use super::policy::{Gaussian, LinearGaussianPolicy, MixturePolicy, VanillaComponent};
use crate::demos::Demonstrations;
use crate::error::{Error, Result};
use crate::linalg::{chol_log_det, symmetrize, LN_2PI};

/// The V-APCD for a set of demonstrations: the mixture policy and, through it, every
/// component's policy, value quadratics, smoothing marginals and `log p(Z^n)`.
#[derive(Debug, Clone)]
pub struct VanillaSolution {
    /// `π*_t(u|x) = Σ_n w_{n,t}(x) π*^n_t(u|x)`.
    pub policy: MixturePolicy,
}

impl VanillaSolution {
    /// The per-demonstration components.
    pub fn components(&self) -> &[VanillaComponent] {
        self.policy.components()
    }
}

/// Learns the vanilla APCD (V-APCD) from `N ≥ 1` demonstrations (SPEC §2): per sequence
/// `π*^n_t(u|x) = p(u_t | x_t, z_t..z_T)`, mixed with weights
/// `w_{n,t}(x) ∝ p(x_t = x | Z^n)`.
///
/// # Errors
/// Demonstrations that do not fit the model; a matrix of the recursion that stops being
/// positive definite (naming the step and sequence).
///
/// ```
/// # use apcd::linear::{Emission, InitialState, LinearGaussianModel, LinearGaussianParams, Prior, Transition};
/// # use apcd::{Demonstrations, Policy, Steps};
/// # use nalgebra::{dmatrix, dvector};
/// # let model = LinearGaussianModel::new(LinearGaussianParams {
/// #     horizon: 2, state_dim: 1, action_dim: 1, feature_dim: 1,
/// #     initial: InitialState { mean: dvector![0.0], cov: dmatrix![1.0] },
/// #     transition: Transition { matrix: Steps::Constant(dmatrix![1.0, 1.0]),
/// #         offset: Steps::Constant(dvector![0.0]), cov: Steps::Constant(dmatrix![0.01]) },
/// #     prior: Prior { gain: Steps::Constant(dmatrix![0.0]), offset: Steps::Constant(dvector![0.0]),
/// #         cov: Steps::Constant(dmatrix![1.0]) },
/// #     emission: Emission { matrix: Steps::Constant(dmatrix![1.0, 0.0]),
/// #         offset: Steps::Constant(dvector![0.0]), cov: Steps::Constant(dmatrix![0.1]) },
/// # })?;
/// let demos = Demonstrations::new(1, vec![
///     vec![vec![Some(0.0)], vec![Some(1.0)], vec![Some(2.0)]],
///     vec![vec![Some(0.0)], vec![Some(-1.0)], vec![Some(-2.0)]],
/// ])?;
/// let sol = apcd::linear::vanilla(&model, &demos)?;
/// assert_eq!(sol.components().len(), 2);
/// assert!(sol.components()[0].log_likelihood.is_finite());
/// // Near x = 1 the first demonstration dominates and the mixture pushes upwards.
/// assert!(sol.policy.action(1, &dvector![1.0])[0] > 0.5);
/// # Ok::<(), apcd::Error>(())
/// ```
pub fn vanilla(model: &LinearGaussianModel, demos: &Demonstrations) -> Result<VanillaSolution> {
    demos.check_fits(model.feature_dim(), model.horizon())?;
    let components = (0..demos.len())
        .map(|n| vanilla_component(model, demos, n))
        .collect::<Result<Vec<_>>>()?;
    Ok(VanillaSolution {
        policy: MixturePolicy::new(components),
    })
}

/// The V-APCD component of sequence `seq` alone: backward pass (SPEC §3.2–3.3), then the
/// forward filter of the prior closed loop for the smoothing marginals and `log p(Z)`
/// (SPEC §3.5).
///
/// A component depends only on its own sequence, so a sweep over subsets of
/// demonstrations can compute each once and mix them with [`MixturePolicy::new`].
///
/// # Errors
/// As [`vanilla`].
pub fn vanilla_component(
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    seq: usize,
) -> Result<VanillaComponent> {
    let horizon = model.horizon();
    demos.check_fits(model.feature_dim(), horizon)?;
    let n = model.state_dim();
    let d = n + model.action_dim();
    let tr = &model.params().transition;
    let mut table = EmissionTable::new(model, demos);
    let with_seq = |e: Error| match e {
        Error::NotPositiveDefinite { what, step } => Error::NotPositiveDefinite {
            what: format!("{what} (sequence {seq})"),
            step,
        },
        e => e,
    };

    // Backward pass: Q*_t, V*_t, π*_t.
    let mut policy = Vec::with_capacity(horizon + 1);
    let mut value: Vec<Quadratic> = Vec::with_capacity(horizon + 1);
    for t in (0..=horizon).rev() {
        let z = demos.row(seq, t);
        let (r2, r1) = match table.get(t, demos.pattern_id(seq, t))? {
            Some(f) => (f.r2.clone(), f.r1(z)),
            None => (DMatrix::zeros(d, d), DVector::zeros(d)),
        };
        let q = match value.last() {
            None => Quadratic {
                hessian: r2,
                gradient: r1,
            },
            Some(next) => vanilla_q(
                &r2,
                &r1,
                tr.matrix.at(t),
                tr.offset.at(t),
                model.noise_factor(t),
                next,
                t,
            )
            .map_err(with_seq)?,
        };
        let (step, v) = policy_and_value(&q, model.prior_terms(t), n, t).map_err(with_seq)?;
        policy.push(step);
        value.push(v);
    }
    policy.reverse();
    value.reverse();

    // Forward filter of the prior closed loop, and the smoothing marginals.
    let init = &model.params().initial;
    let mut mean = init.mean.clone();
    let mut cov = init.cov.clone();
    symmetrize(&mut cov);
    let mut marginals = Vec::with_capacity(horizon + 1);
    let mut log_likelihood = 0.0;
    for t in 0..=horizon {
        marginals.push(smoothing_marginal(&mean, &cov, &value[t], t).map_err(with_seq)?);
        let (mut m_xi, mut p_xi) = prior_joint(model, t, &mean, &cov);
        if let Some(f) = table.get(t, demos.pattern_id(seq, t))? {
            log_likelihood += condition_on_features(f, demos.row(seq, t), &mut m_xi, &mut p_xi, t)
                .map_err(with_seq)?;
        }
        if t < horizon {
            (mean, cov) = predict(tr.matrix.at(t), tr.offset.at(t), tr.cov.at(t), &m_xi, &p_xi);
        }
    }
    Ok(VanillaComponent {
        policy: LinearGaussianPolicy::new(policy),
        value,
        marginals,
        log_likelihood,
    })
}

/// The joint of `ξ_t = (x_t, u_t)` under the prior, given `x_t ~ N(m⁻, P⁻)` (SPEC §3.5):
///
/// `m_ξ = (m⁻, K m⁻ + k)`,  `P_ξ = [[P⁻, P⁻Kᵀ], [K P⁻, K P⁻ Kᵀ + S]]`.
fn prior_joint(
    model: &LinearGaussianModel,
    t: usize,
    mean: &DVector<f64>,
    cov: &DMatrix<f64>,
) -> (DVector<f64>, DMatrix<f64>) {
    let pr = &model.params().prior;
    let k = pr.gain.at(t);
    let n = mean.len();
    let m = k.nrows();
    let mut m_xi = DVector::zeros(n + m);
    m_xi.rows_mut(0, n).copy_from(mean);
    m_xi.rows_mut(n, m).copy_from(&(k * mean + pr.offset.at(t)));
    let kp = k * cov;
    let mut p_xi = DMatrix::zeros(n + m, n + m);
    p_xi.view_mut((0, 0), (n, n)).copy_from(cov);
    p_xi.view_mut((n, 0), (m, n)).copy_from(&kp);
    p_xi.view_mut((0, n), (n, m)).copy_from(&kp.transpose());
    let mut uu = &kp * k.transpose() + pr.cov.at(t);
    symmetrize(&mut uu);
    p_xi.view_mut((n, n), (m, m)).copy_from(&uu);
    (m_xi, p_xi)
}

/// Conditions `ξ_t ~ N(m_ξ, P_ξ)` on the observed entries of `z_t` (SPEC §3.5), in place,
/// and returns the prediction-error term `log N(z_o; G_o m_ξ + g_o, G_o P_ξ G_oᵀ + R_oo)`.
///
/// The covariance update uses the Joseph form
/// `P⁺ = (I − K G_o) P (I − K G_o)ᵀ + K R_oo Kᵀ`, `K = P G_oᵀ Σ_y⁻¹`,
/// which keeps `P⁺` symmetric positive semidefinite over long horizons.
fn condition_on_features(
    f: &EmissionFactor,
    z: &[f64],
    m_xi: &mut DVector<f64>,
    p_xi: &mut DMatrix<f64>,
    step: usize,
) -> Result<f64> {
    let y = f.residual(z) - &f.g_o * &*m_xi;
    let pg = &*p_xi * f.g_o.transpose();
    let mut s_y = &f.g_o * &pg + &f.r_oo;
    symmetrize(&mut s_y);
    let chol: Cholesky<f64, _> = Cholesky::new(s_y)
        .ok_or_else(|| Error::not_pd("innovation covariance G P Gᵀ + R", Some(step)))?;
    // K = P Gᵀ Σ_y⁻¹.
    let gain = chol.solve(&pg.transpose()).transpose();
    let w = chol
        .l_dirty()
        .solve_lower_triangular(&y)
        .expect("positive diagonal");
    let log_term = -0.5 * (w.norm_squared() + chol_log_det(&chol) + y.len() as f64 * LN_2PI);
    *m_xi += &gain * y;
    let d = m_xi.len();
    let mut a = DMatrix::identity(d, d);
    a -= &gain * &f.g_o;
    let mut p = &a * &*p_xi * a.transpose() + &gain * &f.r_oo * gain.transpose();
    symmetrize(&mut p);
    *p_xi = p;
    Ok(log_term)
}

/// Prediction through the dynamics: `m⁻_{t+1} = F m_ξ + f`, `P⁻_{t+1} = F P_ξ Fᵀ + Q`.
fn predict(
    f_mat: &DMatrix<f64>,
    f_off: &DVector<f64>,
    q: &DMatrix<f64>,
    m_xi: &DVector<f64>,
    p_xi: &DMatrix<f64>,
) -> (DVector<f64>, DMatrix<f64>) {
    let mean = f_mat * m_xi + f_off;
    let mut cov = f_mat * p_xi * f_mat.transpose() + q;
    symmetrize(&mut cov);
    (mean, cov)
}

/// The smoothing marginal `p(x_t | Z) ∝ N(x; m⁻, P⁻) exp(−½xᵀV2x − V1ᵀx)` (SPEC §3.5):
///
/// `C = (I + P⁻ V2)⁻¹ P⁻`,  `μ = (I + P⁻ V2)⁻¹ (m⁻ − P⁻ V1)`,
///
/// valid for singular `P⁻` (`I + P⁻V2` has eigenvalues ≥ 1).
fn smoothing_marginal(
    mean: &DVector<f64>,
    cov: &DMatrix<f64>,
    value: &Quadratic,
    step: usize,
) -> Result<Gaussian> {
    let n = mean.len();
    let mut a = cov * &value.hessian;
    for i in 0..n {
        a[(i, i)] += 1.0;
    }
    let lu = a.lu();
    let mut c = lu
        .solve(cov)
        .ok_or_else(|| Error::not_pd("I + P⁻ V2 (smoothing)", Some(step)))?;
    symmetrize(&mut c);
    let mu = lu
        .solve(&(mean - cov * &value.gradient))
        .ok_or_else(|| Error::not_pd("I + P⁻ V2 (smoothing)", Some(step)))?;
    Ok(Gaussian { mean: mu, cov: c })
}
