//! The vanilla APCD (V-APCD, M-projection) for linear-Gaussian models (docs/derivation.md §2, §3.2–3.5).

use std::sync::Arc;

use nalgebra::{DefaultAllocator, Dim, OMatrix, OVector, U1};

pub use super::backward::CANCELLATION_LIMIT;
use super::backward::{kept_precision, Backward};
use super::dims::{dispatch, Alloc, Dims};
use super::emission::{EmissionFactor, EmissionTable};
use super::model::LinearGaussianModel;
use super::policy::{
    LinearGaussianPolicy, Marginals, MixturePolicy, PreparedComponent, ValueFunctions,
    VanillaComponent,
};
use super::solve::{solve_two, Chol};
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
/// The standard form of §3.2–3.5 ([`vanilla_component_standard`]) runs first. Where it
/// loses precision — a subtraction of §3.2, §3.3 or §3.5 cancels more than a factor
/// [`CANCELLATION_LIMIT`] (near-exact features, broad initial covariances), or one of
/// its matrices stops being positive definite — the component is computed again in the
/// square-root information form of docs/derivation.md §3.7
/// ([`vanilla_component_square_root`]), which subtracts nothing of the size of the
/// precisions.
///
/// A component depends only on its own sequence, so a sweep over subsets of
/// demonstrations can compute each once and mix them with [`MixturePolicy::new`].
///
/// # Errors
/// As [`vanilla`]; the square-root form's error where both forms fail.
pub fn vanilla_component(
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    seq: usize,
) -> Result<VanillaComponent> {
    match standard_with_check(model, demos, seq) {
        Ok((c, true)) => Ok(c),
        Ok(_) | Err(Error::NotPositiveDefinite { .. } | Error::Overflow { .. }) => {
            vanilla_component_square_root(model, demos, seq)
        }
        Err(e) => Err(e),
    }
}

/// The V-APCD component in the standard form of docs/derivation.md §3.2–3.5 only (no
/// fallback; see [`vanilla_component`]).
///
/// # Errors
/// As [`vanilla`].
pub fn vanilla_component_standard(
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    seq: usize,
) -> Result<VanillaComponent> {
    standard_with_check(model, demos, seq).map(|(c, _)| c)
}

/// The V-APCD component in the square-root information form of docs/derivation.md §3.7
/// (what [`vanilla_component`] falls back to): the same quantities as
/// [`vanilla_component_standard`] in exact arithmetic, accurate for near-exact features
/// and broad initial covariances, at a few times its cost.
///
/// # Errors
/// As [`vanilla`]; an overflow names the model field of the most extreme scale.
pub fn vanilla_component_square_root(
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    seq: usize,
) -> Result<VanillaComponent> {
    demos.check_fits(model.feature_dim(), model.horizon())?;
    assert!(seq < demos.len(), "sequence {seq} out of range");
    super::square_root::vanilla_component_square_root_impl(model, demos, seq)
        .map_err(with_seq(seq))
        .map_err(|e| e.with_overflow_cause(|| model.params().most_extreme_field()))
}

/// The standard form and whether it kept its precision ([`CANCELLATION_LIMIT`]).
fn standard_with_check(
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    seq: usize,
) -> Result<(VanillaComponent, bool)> {
    demos.check_fits(model.feature_dim(), model.horizon())?;
    assert!(seq < demos.len(), "sequence {seq} out of range");
    dispatch!(
        model.state_dim(),
        model.action_dim(),
        model.feature_dim(),
        vanilla_component_impl(model, demos, seq)
    )
    .map_err(|e| e.with_overflow_cause(|| model.params().most_extreme_field()))
}

/// Adds "(sequence `seq`)" to what a recursion error names.
fn with_seq(seq: usize) -> impl Fn(Error) -> Error + Copy {
    move |e: Error| match e {
        Error::NotPositiveDefinite { what, step } => Error::NotPositiveDefinite {
            what: format!("{what} (sequence {seq})"),
            step,
        },
        Error::Overflow { what, step, cause } => Error::Overflow {
            what: format!("{what} (sequence {seq})"),
            step,
            cause,
        },
        e => e,
    }
}

pub(super) fn vanilla_component_impl<N: Dim, M: Dim, D: Dim, P: Dim>(
    dims: Dims<N, M, D, P>,
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    seq: usize,
) -> Result<(VanillaComponent, bool)>
where
    DefaultAllocator: Alloc<N, M, D, P>,
{
    let horizon = model.horizon();
    let tm = TypedModel::new(dims, model);
    let mut table = EmissionTable::new(dims, model, demos);
    let with_seq = with_seq(seq);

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
        pass.policy_and_value(tm.prior.at(t), t, &mut policy, &mut value, true)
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
        if let Some(f) = table.get(t, demos.pattern_id(seq, t))? {
            log_likelihood += filter
                .observe(&tm, f, demos.row(seq, t), t)
                .map_err(with_seq)?;
        }
        if t < horizon {
            filter.predict(&tm, t);
        }
    }
    let precise = pass.precise && filter.precise;
    Ok((
        VanillaComponent {
            policy,
            value,
            marginals,
            log_likelihood,
        },
        precise,
    ))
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

/// The forward filter of the prior closed loop (docs/derivation.md §3.5), on the state:
/// the action `u = K x + k + ε` is integrated out, so the features `z = G_x x + G_u u + g + r`
/// and the next state `x' = A x + a + F_u ε + w` see correlated noises through `ε`.
struct Filter<N: Dim, M: Dim, D: Dim, P: Dim>
where
    DefaultAllocator: Alloc<N, M, D, P>,
{
    dims: Dims<N, M, D, P>,
    /// Predicted `x_t ~ N(m⁻, P⁻)` given `z_0..z_{t−1}`.
    mean: OVector<f64, N>,
    cov: OMatrix<f64, N, N>,
    /// The innovation of step `t`'s features, if any, for the prediction to `t + 1`.
    innovation: Option<Innovation<N, M, P>>,
    /// Whether the prediction's and the smoothing's subtractions so far kept their
    /// precision (docs/derivation.md §3.7).
    precise: bool,
}

/// What the prediction needs of step `t`'s conditioning on its features.
struct Innovation<N: Dim, M: Dim, P: Dim>
where
    DefaultAllocator: nalgebra::allocator::Allocator<P, P>
        + nalgebra::allocator::Allocator<P>
        + nalgebra::allocator::Allocator<N, P>
        + nalgebra::allocator::Allocator<M, P>,
{
    /// `Σ_y = L_y L_yᵀ`.
    ly: Chol<P>,
    /// `L_y⁻¹ y`.
    w: OVector<f64, P>,
    /// `P⁻ Hᵀ`.
    pht: OMatrix<f64, N, P>,
    /// `G_uᵀ`.
    gut: OMatrix<f64, M, P>,
}

impl<N: Dim, M: Dim, D: Dim, P: Dim> Filter<N, M, D, P>
where
    DefaultAllocator: Alloc<N, M, D, P>,
{
    fn new(tm: &TypedModel<N, M, D, P>) -> Self {
        Self {
            dims: tm.dims,
            mean: tm.m0.clone(),
            cov: tm.p0.clone(),
            innovation: None,
            precise: true,
        }
    }

    /// Step `t`'s features under the prior closed loop, given `x_t ~ N(m⁻, P⁻)`: with
    /// `H = G_x + G_u K`, `h = g + G_u k`,
    ///
    /// `y = z − H m⁻ − h`,  `Σ_y = H P⁻ Hᵀ + G_u S G_uᵀ + R`,
    ///
    /// returning the prediction-error term `log N(y; 0, Σ_y)` of `log p(Z)` and keeping
    /// what [`Filter::predict`] needs to condition on `y`. (This is the conditioning of the
    /// joint `ξ_t = (x_t, u_t)` on `z_t` of docs/derivation.md §3.5 with `u_t` integrated
    /// out. Missing entries are embedded with zero rows and an identity noise block, see
    /// `emission`: they contribute nothing.)
    fn observe(
        &mut self,
        tm: &TypedModel<N, M, D, P>,
        f: &EmissionFactor<D, P>,
        z: &[f64],
        t: usize,
    ) -> Result<f64> {
        let Dims { n, m, p, .. } = self.dims;
        let nv = n.value();
        let (k, s) = (tm.k.at(t), tm.s.at(t));
        let gx = f.g.generic_view((0, 0), (p, n));
        let gu = f.g.generic_view((0, nv), (p, m));
        let h = gx + gu * k;
        let mut y = OVector::<f64, P>::from_column_slice_generic(p, U1, z)
            - &f.offset
            - gu * tm.k_off.at(t);
        y.gemv(-1.0, &h, &self.mean, 1.0);
        let gut = gu.transpose();
        let pht = &self.cov * h.transpose();
        let mut s_y = &h * &pht + gu * (s * &gut) + &f.r;
        symmetrize(&mut s_y);
        let ly = Chol::new(s_y).ok_or_else(|| {
            // (On failure only, the matrix again: a non-finite entry is an overflow.)
            let again = &h * &pht + gu * (s * &gut);
            let what = "innovation covariance G P Gᵀ + R";
            Error::not_pd_or_overflow(what, Some(t), again.iter().chain(self.cov.iter()))
        })?;
        let w = ly.lower_solve(y);
        let log_term = -0.5 * (w.norm_squared() + ly.log_det() + f.observed as f64 * LN_2PI);
        self.innovation = Some(Innovation { ly, w, pht, gut });
        Ok(log_term)
    }

    /// Prediction through the prior closed loop, conditioned on step `t`'s innovation if
    /// there is one: with `A`, `a`, `Q̃` of [`ClosedLoop`](super::typed::ClosedLoop) and
    /// the covariance `C = A P⁻ Hᵀ + F_u S G_uᵀ` of `x_{t+1}` with `z_t`,
    ///
    /// `m⁻_{t+1} = A m⁻ + a + C Σ_y⁻¹ y`,  `P⁻_{t+1} = A P⁻ Aᵀ + Q̃ − C Σ_y⁻¹ Cᵀ`,
    ///
    /// the correction formed as `Uᵀ L_y⁻¹ y` and the symmetric rank update `UᵀU`,
    /// `U = L_y⁻¹ Cᵀ`; `P⁻` re-symmetrised.
    fn predict(&mut self, tm: &TypedModel<N, M, D, P>, t: usize) {
        let cl = tm.closed_loop.at(t);
        let mut mean = &cl.a * &self.mean + &cl.a_off;
        let mut cov = &cl.a * &self.cov * cl.a.transpose() + &cl.q;
        if let Some(inn) = self.innovation.take() {
            let c = &cl.a * &inn.pht + &cl.fu_s * &inn.gut;
            let u = inn.ly.lower_solve(c.transpose());
            mean.gemv_tr(1.0, &u, &inn.w, 1.0);
            let before = cov.diagonal();
            cov.gemm_tr(-1.0, &u, &u, 1.0);
            symmetrize(&mut cov);
            self.precise &= kept_precision(cov.nrows(), |i| before[i], |i| cov[(i, i)]);
        } else {
            symmetrize(&mut cov);
        }
        self.mean = mean;
        self.cov = cov;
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
    /// `C = L S⁻¹ Lᵀ = Wᵀ W`,  `μ = y − Wᵀ L_S⁻¹ (V2 L)ᵀ y`,  `W = L_S⁻¹ Lᵀ`,  `y = m⁻ − P⁻ V1`.
    ///
    /// When `P⁻` is singular to rounding (its Cholesky factorisation meets a non-positive
    /// pivot), `(I + P⁻V2) [C | μ] = [P⁻ | y]` is solved by [`solve_two`] instead.
    fn smoothing_marginal(
        &mut self,
        value: &ValueFunctions,
        step: usize,
        out: &mut Marginals,
    ) -> Result<()> {
        let n = self.dims.n;
        let v2 = OMatrix::<f64, N, N>::from_column_slice_generic(n, n, value.hessian_slice(step));
        let v1 = OVector::<f64, N>::from_column_slice_generic(n, U1, value.gradient_slice(step));
        let (mu, c, precise) = smoothing_moments(&self.mean, &self.cov, &v2, &v1, step)?;
        self.precise &= precise;
        out.set(step, mu.as_slice(), c.as_slice());
        Ok(())
    }
}

/// A Gaussian's mean and covariance `(μ, C)`, and whether they kept their precision.
type Moments<N> = (OVector<f64, N>, OMatrix<f64, N, N>, bool);

/// The moments `(μ, C)` of `N(x; m⁻, P⁻) exp(−½xᵀV2x − V1ᵀx)`, by the Cholesky factor of
/// `P⁻` or, for `P⁻` singular to rounding, by [`solve_two`] (see
/// [`Filter::smoothing_marginal`]); `C` symmetric. Also whether the subtractions kept
/// their precision (docs/derivation.md §3.7): in the covariance `P⁻_ii ≤ 10⁶ C_ii`, in the
/// mean `(P⁻V1)_i² ≤ 10¹² (μ_i² + C_ii)`, for every `i`.
fn smoothing_moments<N: Dim>(
    mean: &OVector<f64, N>,
    cov: &OMatrix<f64, N, N>,
    v2: &OMatrix<f64, N, N>,
    v1: &OVector<f64, N>,
    step: usize,
) -> Result<Moments<N>>
where
    DefaultAllocator: nalgebra::allocator::Allocator<N, N> + nalgebra::allocator::Allocator<N>,
{
    let n = cov.shape_generic().0;
    let y = mean - cov * v1;
    let (mu, mut c) = match Chol::new(cov.clone()) {
        Some(l) => {
            let l = l.into_l();
            let v2l = v2 * &l;
            let s = l.tr_mul(&v2l) + OMatrix::<f64, N, N>::identity_generic(n, n);
            let ls = Chol::new(s).ok_or_else(|| {
                let again = l.tr_mul(&v2l);
                Error::not_pd_or_overflow("I + Lᵀ V2 L (smoothing)", Some(step), again.iter())
            })?;
            let w = ls.lower_solve(l.transpose());
            let c = w.tr_mul(&w);
            let mu = &y - w.tr_mul(&ls.lower_solve(v2l.tr_mul(&y)));
            (mu, c)
        }
        None => {
            let mut a = cov * v2 + OMatrix::<f64, N, N>::identity_generic(n, n);
            let mut c = cov.clone();
            let mut mu = y.clone();
            if !solve_two(&mut a, &mut c, &mut mu) {
                return Err(Error::not_pd("I + P⁻ V2 (smoothing)", Some(step)));
            }
            (mu, c)
        }
    };
    symmetrize(&mut c);
    let n = n.value();
    const LIMIT2: f64 = CANCELLATION_LIMIT * CANCELLATION_LIMIT;
    let precise = kept_precision(n, |i| cov[(i, i)], |i| c[(i, i)])
        && (0..n).fold(true, |ok, i| {
            // P⁻V1 = m⁻ − y.
            let pv = mean[i] - y[i];
            ok & (pv * pv <= LIMIT2 * (mu[i] * mu[i] + c[(i, i)]))
        });
    Ok((mu, c, precise))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    fn randn(rng: &mut ChaCha8Rng, r: usize, c: usize) -> DMatrix<f64> {
        DMatrix::from_fn(r, c, |_, _| {
            <StandardNormal as Distribution<f64>>::sample(&StandardNormal, rng)
        })
    }

    /// The same moments by an independent route: `exp(−½xᵀV2x − V1ᵀx)` is, up to a
    /// constant, the likelihood `N(y; H x, I)` of a pseudo-observation with `HᵀH = V2`,
    /// `Hᵀy = −V1`; the Kalman update `μ = m + K(y − Hm)`, `C = P − K H P`,
    /// `K = P Hᵀ (H P Hᵀ + I)⁻¹` needs no factor of `P`.
    fn pseudo_observation(
        m: &DVector<f64>,
        p: &DMatrix<f64>,
        v2: &DMatrix<f64>,
        v1: &DVector<f64>,
    ) -> (DVector<f64>, DMatrix<f64>) {
        let n = m.len();
        let h = v2.clone().cholesky().unwrap().l().transpose();
        let y = -h.transpose().try_inverse().unwrap() * v1;
        let s = &h * p * h.transpose() + DMatrix::identity(n, n);
        let k = p * h.transpose() * s.try_inverse().unwrap();
        (m + &k * (y - &h * m), p - &k * &h * p)
    }

    #[test]
    fn smoothing_moments_match_a_pseudo_observation_for_regular_and_singular_p() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for n in [2usize, 4, 6] {
            let g = randn(&mut rng, n, n);
            let v2 = &g * g.transpose() + DMatrix::identity(n, n) * 0.5;
            let v1 = randn(&mut rng, n, 1).column(0).into_owned();
            let m = randn(&mut rng, n, 1).column(0).into_owned();
            let b = randn(&mut rng, n, n);
            let regular = &b * b.transpose() * 0.3;
            // Rows 0 and 1 equal (integers, so the second pivot is exactly 0): singular.
            let mut singular = DMatrix::<f64>::identity(n, n) * 2.0;
            for (i, j, v) in [(0, 0, 1.0), (1, 1, 1.0), (0, 1, 1.0), (1, 0, 1.0)] {
                singular[(i, j)] = v;
            }
            assert!(Chol::new(regular.clone()).is_some());
            assert!(Chol::new(singular.clone()).is_none());
            for p in [regular, singular] {
                let (mu, c, _) = smoothing_moments(&m, &p, &v2, &v1, 0).unwrap();
                let (mu_ref, c_ref) = pseudo_observation(&m, &p, &v2, &v1);
                let scale = 1.0 + c_ref.amax() + mu_ref.amax();
                assert!(
                    (&mu - &mu_ref).amax() <= 1e-10 * scale,
                    "n = {n}: {mu} vs {mu_ref}"
                );
                assert!(
                    (&c - &c_ref).amax() <= 1e-10 * scale,
                    "n = {n}: {c} vs {c_ref}"
                );
                assert_eq!(c, c.transpose());
            }
        }
    }
}
