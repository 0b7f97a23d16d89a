//! A linear-Gaussian model's parameters copied into matrices of dimension types
//! `N, M, D, P` (see `dims`), once per call of a recursion.

use nalgebra::{DefaultAllocator, Dim, OMatrix, OVector};

use super::dims::{typed, typed_v, Alloc, Dims};
use super::model::LinearGaussianModel;
use crate::steps::Steps;

/// The prior terms of docs/derivation.md §3.3 at one step, typed.
pub(crate) struct TypedPrior<N: Dim, M: Dim>
where
    DefaultAllocator: nalgebra::allocator::Allocator<M, M>
        + nalgebra::allocator::Allocator<M, N>
        + nalgebra::allocator::Allocator<N, N>
        + nalgebra::allocator::Allocator<M>
        + nalgebra::allocator::Allocator<N>,
{
    /// `S⁻¹`.
    pub s_inv: OMatrix<f64, M, M>,
    /// `S⁻¹ K`.
    pub s_inv_gain: OMatrix<f64, M, N>,
    /// `S⁻¹ k`.
    pub s_inv_offset: OVector<f64, M>,
    /// `Kᵀ S⁻¹ K`.
    pub gain_quad: OMatrix<f64, N, N>,
    /// `Kᵀ S⁻¹ k`.
    pub gain_lin: OVector<f64, N>,
}

/// The prior closed loop of one transition (docs/derivation.md §3.5): with `F = [F_x F_u]`
/// and `u = K x + k + ε`, `ε ~ N(0, S)`, `x' = A x + a + F_u ε + w`, `w ~ N(0, Q)`.
pub(crate) struct ClosedLoop<N: Dim, M: Dim>
where
    DefaultAllocator: nalgebra::allocator::Allocator<N, N>
        + nalgebra::allocator::Allocator<N, M>
        + nalgebra::allocator::Allocator<N>,
{
    /// `A = F_x + F_u K`.
    pub a: OMatrix<f64, N, N>,
    /// `a = f + F_u k`.
    pub a_off: OVector<f64, N>,
    /// `Q̃ = F_u S F_uᵀ + Q`, the covariance of `F_u ε + w`.
    pub q: OMatrix<f64, N, N>,
    /// `F_u S`, for the covariance `F_u S G_uᵀ` of `F_u ε + w` with the features' noise.
    pub fu_s: OMatrix<f64, N, M>,
}

/// The model, typed.
pub(crate) struct TypedModel<N: Dim, M: Dim, D: Dim, P: Dim>
where
    DefaultAllocator: Alloc<N, M, D, P>,
{
    pub dims: Dims<N, M, D, P>,
    pub f: Steps<OMatrix<f64, N, D>>,
    pub f_off: Steps<OVector<f64, N>>,
    /// `L_t` with `Q_t = L_t L_tᵀ`, its `rank(Q_t)` columns padded with zero columns to
    /// `n × n` (the zero columns add nothing to `L_t L_tᵀ`).
    pub noise_factor: Steps<OMatrix<f64, N, N>>,
    /// Whether `Q_t = 0` (deterministic step).
    pub deterministic: Steps<bool>,
    pub k: Steps<OMatrix<f64, M, N>>,
    pub k_off: Steps<OVector<f64, M>>,
    pub s: Steps<OMatrix<f64, M, M>>,
    pub prior: Steps<TypedPrior<N, M>>,
    /// The prior closed loop of each transition `t = 0..T−1`.
    pub closed_loop: Steps<ClosedLoop<N, M>>,
    pub m0: OVector<f64, N>,
    pub p0: OMatrix<f64, N, N>,
}

impl<N: Dim, M: Dim, D: Dim, P: Dim> TypedModel<N, M, D, P>
where
    DefaultAllocator: Alloc<N, M, D, P>,
{
    pub fn new(dims: Dims<N, M, D, P>, model: &LinearGaussianModel) -> Self {
        let Dims { n, m, d, .. } = dims;
        let pr = model.params();
        let closed_loop = |t: usize| {
            let (f, f_off, q) = (
                pr.transition.matrix.at(t),
                pr.transition.offset.at(t),
                pr.transition.cov.at(t),
            );
            let fx = typed(&f.columns(0, n.value()).into_owned(), n, n);
            let fu = typed(&f.columns(n.value(), m.value()).into_owned(), n, m);
            let k = typed(pr.prior.gain.at(t), m, n);
            let s = typed(pr.prior.cov.at(t), m, m);
            let fu_s = &fu * &s;
            let mut q_cl = &fu_s * fu.transpose() + typed(q, n, n);
            crate::linalg::symmetrize(&mut q_cl);
            ClosedLoop {
                a: fx + &fu * k,
                a_off: typed_v(f_off, n) + &fu * typed_v(pr.prior.offset.at(t), m),
                q: q_cl,
                fu_s,
            }
        };
        let constant = pr.transition.matrix.is_constant()
            && pr.transition.offset.is_constant()
            && pr.transition.cov.is_constant()
            && pr.prior.gain.is_constant()
            && pr.prior.offset.is_constant()
            && pr.prior.cov.is_constant();
        let closed_loop = if constant {
            Steps::Constant(closed_loop(0))
        } else {
            Steps::PerStep((0..model.horizon()).map(closed_loop).collect())
        };
        Self {
            closed_loop,
            dims,
            f: pr.transition.matrix.map(|a| typed(a, n, d)),
            f_off: pr.transition.offset.map(|v| typed_v(v, n)),
            noise_factor: model.noise_factor_steps().map(|l| {
                let mut padded = OMatrix::zeros_generic(n, n);
                for (j, col) in l.column_iter().enumerate() {
                    padded.column_mut(j).copy_from_slice(col.as_slice());
                }
                padded
            }),
            deterministic: model.noise_factor_steps().map(|l| l.ncols() == 0),
            k: pr.prior.gain.map(|a| typed(a, m, n)),
            k_off: pr.prior.offset.map(|v| typed_v(v, m)),
            s: pr.prior.cov.map(|a| typed(a, m, m)),
            prior: model.prior_terms_steps().map(|p| TypedPrior {
                s_inv: typed(&p.s_inv, m, m),
                s_inv_gain: typed(&p.s_inv_gain, m, n),
                s_inv_offset: typed_v(&p.s_inv_offset, m),
                gain_quad: typed(&p.gain_quad, n, n),
                gain_lin: typed_v(&p.gain_lin, n),
            }),
            m0: typed_v(&pr.initial.mean, n),
            p0: typed(&crate::linalg::symmetrized(&pr.initial.cov), n, n),
        }
    }
}
