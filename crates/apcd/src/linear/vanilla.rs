//! The vanilla APCD (V-APCD, M-projection) for linear-Gaussian models (docs/derivation.md §2, §3.2–3.5).

use std::sync::Arc;

use nalgebra::{DefaultAllocator, Dim, OMatrix, OVector, U1};

use super::backward::Backward;
use super::dims::{dispatch, Alloc, Dims};
use super::emission::{EmissionFactor, EmissionTable};
use super::model::LinearGaussianModel;
use super::policy::{
    LinearGaussianPolicy, Marginals, MixturePolicy, PreparedComponent, ValueFunctions,
    VanillaComponent,
};
use super::solve::{
    cholesky_in_place, log_det, lower_solve, solve_two, sub_gram, sym_mul_tr, sym_tr_mul,
};
use super::typed::TypedModel;
use crate::demos::Demonstrations;
use crate::error::{Error, Result};
use crate::linalg::symmetrize;
use crate::linalg::LN_2PI;

/// The V-APCD for a set of demonstrations: the mixture policy and, through it, every
/// component's policy, value quadratics, smoothing marginals and `log p(Z^n)`.
#[derive(Debug, Clone)]
pub struct VanillaSolution {
    /// `π*_t(u|x) = Σ_n w_{n,t}(x) π*^n_t(u|x)`.
    pub policy: MixturePolicy,
}

impl VanillaSolution {
    /// The per-demonstration components.
    pub fn components(&self) -> &[Arc<PreparedComponent>] {
        self.policy.components()
    }
}

/// Learns the vanilla APCD (V-APCD) from `N ≥ 1` demonstrations (docs/derivation.md §2): per sequence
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

/// The V-APCD component of sequence `seq` alone: backward pass (docs/derivation.md §3.2–3.3), then the
/// forward filter of the prior closed loop for the smoothing marginals and `log p(Z)`
/// (docs/derivation.md §3.5).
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
    demos.check_fits(model.feature_dim(), model.horizon())?;
    assert!(seq < demos.len(), "sequence {seq} out of range");
    dispatch!(
        model.state_dim(),
        model.action_dim(),
        model.feature_dim(),
        vanilla_component_impl(model, demos, seq)
    )
}

pub(super) fn vanilla_component_impl<N: Dim, M: Dim, D: Dim, P: Dim>(
    dims: Dims<N, M, D, P>,
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    seq: usize,
) -> Result<VanillaComponent>
where
    DefaultAllocator: Alloc<N, M, D, P>,
{
    let horizon = model.horizon();
    let tm = TypedModel::new(dims, model);
    let mut table = EmissionTable::new(dims, model, demos);
    let with_seq = |e: Error| match e {
        Error::NotPositiveDefinite { what, step } => Error::NotPositiveDefinite {
            what: format!("{what} (sequence {seq})"),
            step,
        },
        e => e,
    };

    // Backward pass: Q*_t, V*_t, π*_t.
    let mut pass = Backward::new(dims);
    let zero2 = OMatrix::zeros_generic(dims.d, dims.d);
    let mut r1 = OVector::zeros_generic(dims.d, U1);
    let mut resid = OVector::zeros_generic(dims.p, U1);
    let mut policy =
        LinearGaussianPolicy::zeros(model.state_dim(), model.action_dim(), horizon + 1);
    let mut value = ValueFunctions::zeros(model.state_dim(), horizon + 1);
    for t in (0..=horizon).rev() {
        let r2 = match table.get(t, demos.pattern_id(seq, t))? {
            Some(f) => {
                emission_r1(f, demos.row(seq, t), &mut resid, &mut r1);
                &f.r2
            }
            None => {
                r1.fill(0.0);
                &zero2
            }
        };
        if t == horizon {
            pass.terminal_q(r2, &r1);
        } else {
            pass.vanilla_q(
                r2,
                &r1,
                tm.f.at(t),
                tm.f_off.at(t),
                tm.noise_factor.at(t),
                *tm.deterministic.at(t),
                t,
            )
            .map_err(with_seq)?;
        }
        pass.policy_and_value(tm.prior.at(t), t, &mut policy, &mut value)
            .map_err(with_seq)?;
    }

    // Forward filter of the prior closed loop, and the smoothing marginals.
    let mut filter = Filter::new(&tm);
    let mut marginals = Marginals::zeros(model.state_dim(), horizon + 1);
    let mut log_likelihood = 0.0;
    for t in 0..=horizon {
        filter
            .smoothing_marginal(&value, t, &mut marginals)
            .map_err(with_seq)?;
        filter.prior_joint(&tm, t);
        if let Some(f) = table.get(t, demos.pattern_id(seq, t))? {
            log_likelihood += filter
                .condition_on_features(f, demos.row(seq, t), t)
                .map_err(with_seq)?;
        }
        if t < horizon {
            filter.predict(tm.f.at(t), tm.f_off.at(t), tm.q.at(t));
        }
    }
    Ok(VanillaComponent {
        policy,
        value,
        marginals,
        log_likelihood,
    })
}

/// `r1 = −G_oᵀ R_oo⁻¹ (z_o − g_o)` (docs/derivation.md §3.1) into `r1`, with `resid` as
/// scratch for `z_o − g_o`.
fn emission_r1<D: Dim, P: Dim>(
    f: &EmissionFactor<D, P>,
    z: &[f64],
    resid: &mut OVector<f64, P>,
    r1: &mut OVector<f64, D>,
) where
    DefaultAllocator: nalgebra::allocator::Allocator<P, D>
        + nalgebra::allocator::Allocator<P, P>
        + nalgebra::allocator::Allocator<D, P>
        + nalgebra::allocator::Allocator<D, D>
        + nalgebra::allocator::Allocator<D>
        + nalgebra::allocator::Allocator<P>,
{
    resid.copy_from_slice(z);
    *resid -= &f.offset;
    r1.gemv(-1.0, &f.gt_rinv, resid, 0.0);
}

/// The forward filter of the prior closed loop on the augmented `ξ_t = (x_t, u_t)`
/// (docs/derivation.md §3.5), with the scratch matrices of its steps (allocated once per
/// pass, so a `Dyn` pass allocates nothing per step).
struct Filter<N: Dim, M: Dim, D: Dim, P: Dim>
where
    DefaultAllocator: Alloc<N, M, D, P>,
{
    dims: Dims<N, M, D, P>,
    /// Predicted `x_t ~ N(m⁻, P⁻)` given `z_0..z_{t−1}`.
    mean: OVector<f64, N>,
    cov: OMatrix<f64, N, N>,
    /// `ξ_t ~ N(m_ξ, P_ξ)`.
    m_xi: OVector<f64, D>,
    p_xi: OMatrix<f64, D, D>,
    /// Scratch of the prior joint: `K P⁻` and `K P⁻ Kᵀ + S`.
    kp: OMatrix<f64, M, N>,
    uu: OMatrix<f64, M, M>,
    /// Scratch of the conditioning: the innovation `y`, then `L_y⁻¹ y`; `Σ_y`, then its
    /// factor `L_y`; `G P_ξ`, then `L_y⁻¹ G P_ξ`.
    innov: OVector<f64, P>,
    s_y: OMatrix<f64, P, P>,
    gp: OMatrix<f64, P, D>,
    /// Scratch of the prediction: `F P_ξ`.
    fp: OMatrix<f64, N, D>,
    /// Scratch of the smoothing marginal: `V2`, `V1`; the factor `L` of `P⁻`; `V2 L`;
    /// `I + Lᵀ V2 L`, then its factor `L_S`; `W = L_S⁻¹ Lᵀ`; `C`; `μ`; two vectors.
    v2: OMatrix<f64, N, N>,
    v1: OVector<f64, N>,
    l: OMatrix<f64, N, N>,
    v2l: OMatrix<f64, N, N>,
    s: OMatrix<f64, N, N>,
    w: OMatrix<f64, N, N>,
    c: OMatrix<f64, N, N>,
    mu: OVector<f64, N>,
    tmp: OVector<f64, N>,
}

impl<N: Dim, M: Dim, D: Dim, P: Dim> Filter<N, M, D, P>
where
    DefaultAllocator: Alloc<N, M, D, P>,
{
    fn new(tm: &TypedModel<N, M, D, P>) -> Self {
        let dims = tm.dims;
        let Dims { n, m, d, p } = dims;
        Self {
            dims,
            mean: tm.m0.clone(),
            cov: tm.p0.clone(),
            m_xi: OVector::zeros_generic(d, U1),
            p_xi: OMatrix::zeros_generic(d, d),
            kp: OMatrix::zeros_generic(m, n),
            uu: OMatrix::zeros_generic(m, m),
            innov: OVector::zeros_generic(p, U1),
            s_y: OMatrix::zeros_generic(p, p),
            gp: OMatrix::zeros_generic(p, d),
            fp: OMatrix::zeros_generic(n, d),
            v2: OMatrix::zeros_generic(n, n),
            v1: OVector::zeros_generic(n, U1),
            l: OMatrix::zeros_generic(n, n),
            v2l: OMatrix::zeros_generic(n, n),
            s: OMatrix::zeros_generic(n, n),
            w: OMatrix::zeros_generic(n, n),
            c: OMatrix::zeros_generic(n, n),
            mu: OVector::zeros_generic(n, U1),
            tmp: OVector::zeros_generic(n, U1),
        }
    }

    /// The joint of `ξ_t = (x_t, u_t)` under the prior, given `x_t ~ N(m⁻, P⁻)`:
    ///
    /// `m_ξ = (m⁻, K m⁻ + k)`,  `P_ξ = [[P⁻, P⁻Kᵀ], [K P⁻, K P⁻ Kᵀ + S]]`
    ///
    /// (the `uu` block formed on its lower triangle, so `P_ξ` is exactly symmetric).
    fn prior_joint(&mut self, tm: &TypedModel<N, M, D, P>, t: usize) {
        let Dims { n, m, .. } = self.dims;
        let nv = n.value();
        let k = tm.k.at(t);
        self.m_xi.rows_generic_mut(0, n).copy_from(&self.mean);
        let mut u = self.m_xi.rows_generic_mut(nv, m);
        u.copy_from(tm.k_off.at(t));
        u.gemv(1.0, k, &self.mean, 1.0);
        self.kp.gemm(1.0, k, &self.cov, 0.0);
        self.uu.copy_from(tm.s.at(t));
        sym_mul_tr(&mut self.uu, 1.0, &self.kp, k);
        self.p_xi
            .generic_view_mut((0, 0), (n, n))
            .copy_from(&self.cov);
        self.p_xi
            .generic_view_mut((nv, 0), (m, n))
            .copy_from(&self.kp);
        self.p_xi
            .generic_view_mut((0, nv), (n, m))
            .tr_copy_from(&self.kp);
        self.p_xi
            .generic_view_mut((nv, nv), (m, m))
            .copy_from(&self.uu);
    }

    /// Conditions `ξ_t ~ N(m_ξ, P_ξ)` on the observed entries of `z_t` (docs/derivation.md §3.5) and
    /// returns the prediction-error term
    /// `log N(z_o; G_o m_ξ + g_o, Σ_y)`, `Σ_y = G_o P_ξ G_oᵀ + R_oo`:
    ///
    /// `m_ξ ← m_ξ + P_ξ G_oᵀ Σ_y⁻¹ (z_o − G_o m_ξ − g_o)`,  `P_ξ ← P_ξ − P_ξ G_oᵀ Σ_y⁻¹ G_o P_ξ`,
    ///
    /// the covariance update formed as the symmetric rank update `P_ξ − UᵀU`,
    /// `U = L_y⁻¹ G_o P_ξ`, `Σ_y = L_y L_yᵀ`, and the mean update as `m_ξ + Uᵀ L_y⁻¹ y`.
    /// (Missing entries are embedded with zero rows and an identity noise block, see
    /// `emission`: they contribute nothing.)
    fn condition_on_features(
        &mut self,
        f: &EmissionFactor<D, P>,
        z: &[f64],
        step: usize,
    ) -> Result<f64> {
        // y = z − g − G m_ξ.
        self.innov.copy_from_slice(z);
        self.innov -= &f.offset;
        self.innov.gemv(-1.0, &f.g, &self.m_xi, 1.0);
        // G P_ξ, Σ_y = (G P_ξ) Gᵀ + R = L_y L_yᵀ.
        self.gp.gemm(1.0, &f.g, &self.p_xi, 0.0);
        self.s_y.copy_from(&f.r);
        sym_mul_tr(&mut self.s_y, 1.0, &self.gp, &f.g);
        if !cholesky_in_place(&mut self.s_y) {
            return Err(Error::not_pd(
                "innovation covariance G P Gᵀ + R",
                Some(step),
            ));
        }
        // U = L_y⁻¹ G P_ξ, w = L_y⁻¹ y.
        lower_solve(&self.s_y, &mut self.gp);
        lower_solve(&self.s_y, &mut self.innov);
        let log_term =
            -0.5 * (self.innov.norm_squared() + log_det(&self.s_y) + f.observed as f64 * LN_2PI);
        self.m_xi.gemv_tr(1.0, &self.gp, &self.innov, 1.0);
        sub_gram(&mut self.p_xi, &self.gp);
        Ok(log_term)
    }

    /// Prediction through the dynamics: `m⁻_{t+1} = F m_ξ + f`, `P⁻_{t+1} = (F P_ξ) Fᵀ + Q`
    /// (formed on its lower triangle, so exactly symmetric).
    fn predict(&mut self, f: &OMatrix<f64, N, D>, f_off: &OVector<f64, N>, q: &OMatrix<f64, N, N>) {
        self.mean.copy_from(f_off);
        self.mean.gemv(1.0, f, &self.m_xi, 1.0);
        self.fp.gemm(1.0, f, &self.p_xi, 0.0);
        self.cov.copy_from(q);
        sym_mul_tr(&mut self.cov, 1.0, &self.fp, f);
    }

    /// The smoothing marginal `p(x_t | Z) ∝ N(x; m⁻, P⁻) exp(−½xᵀV2x − V1ᵀx)`
    /// (docs/derivation.md §3.5):
    ///
    /// `C = (I + P⁻ V2)⁻¹ P⁻`,  `μ = (I + P⁻ V2)⁻¹ (m⁻ − P⁻ V1)`,
    ///
    /// valid for singular `P⁻` (`I + P⁻V2` has eigenvalues ≥ 1). With `P⁻ = L Lᵀ`
    /// (Cholesky) and `S = I + Lᵀ V2 L = L_S L_Sᵀ` (eigenvalues ≥ 1), the push-through
    /// identity `(I + L Lᵀ V2)⁻¹ = I − L S⁻¹ Lᵀ V2` gives
    ///
    /// `C = L S⁻¹ Lᵀ = Wᵀ W`,  `μ = y − Wᵀ L_S⁻¹ (V2 L)ᵀ y`,  `W = L_S⁻¹ Lᵀ`,  `y = m⁻ − P⁻ V1`,
    ///
    /// exactly symmetric and positive semidefinite. When `P⁻` is singular to rounding
    /// (its Cholesky factorisation meets a non-positive pivot), `(I + P⁻V2)` is solved by
    /// [`solve_two`] instead.
    fn smoothing_marginal(
        &mut self,
        value: &ValueFunctions,
        step: usize,
        out: &mut Marginals,
    ) -> Result<()> {
        self.v2.copy_from_slice(value.hessian_slice(step));
        self.v1.copy_from_slice(value.gradient_slice(step));
        // y = m⁻ − P⁻ V1.
        self.mu.copy_from(&self.mean);
        self.mu.gemv(-1.0, &self.cov, &self.v1, 1.0);
        self.l.copy_from(&self.cov);
        if cholesky_in_place(&mut self.l) {
            // V2 L, S = I + Lᵀ (V2 L) = L_S L_Sᵀ.
            self.v2l.gemm(1.0, &self.v2, &self.l, 0.0);
            self.s.fill_with_identity();
            sym_tr_mul(&mut self.s, 1.0, &self.l, &self.v2l);
            if !cholesky_in_place(&mut self.s) {
                return Err(Error::not_pd("I + Lᵀ V2 L (smoothing)", Some(step)));
            }
            // W = L_S⁻¹ Lᵀ, C = Wᵀ W.
            self.w.tr_copy_from(&self.l);
            lower_solve(&self.s, &mut self.w);
            sym_tr_mul(&mut self.c, 0.0, &self.w, &self.w);
            // μ = y − Wᵀ L_S⁻¹ (V2 L)ᵀ y.
            self.tmp.gemv_tr(1.0, &self.v2l, &self.mu, 0.0);
            lower_solve(&self.s, &mut self.tmp);
            self.mu.gemv_tr(-1.0, &self.w, &self.tmp, 1.0);
        } else {
            // (I + P⁻ V2) [C | μ] = [P⁻ | y].
            let n = self.dims.n;
            self.v2l
                .copy_from(&OMatrix::<f64, N, N>::identity_generic(n, n));
            self.v2l.gemm(1.0, &self.cov, &self.v2, 1.0);
            self.c.copy_from(&self.cov);
            if !solve_two(&mut self.v2l, &mut self.c, &mut self.mu) {
                return Err(Error::not_pd("I + P⁻ V2 (smoothing)", Some(step)));
            }
            symmetrize(&mut self.c);
        }
        out.set(step, self.mu.as_slice(), self.c.as_slice());
        Ok(())
    }
}
