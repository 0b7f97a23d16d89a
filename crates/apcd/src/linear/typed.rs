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

/// The model, typed.
pub(crate) struct TypedModel<N: Dim, M: Dim, D: Dim, P: Dim>
where
    DefaultAllocator: Alloc<N, M, D, P>,
{
    pub dims: Dims<N, M, D, P>,
    pub f: Steps<OMatrix<f64, N, D>>,
    pub f_off: Steps<OVector<f64, N>>,
    pub q: Steps<OMatrix<f64, N, N>>,
    /// `L_t` with `Q_t = L_t L_tᵀ`, its `rank(Q_t)` columns padded with zero columns to
    /// `n × n` (the zero columns add nothing to `L_t L_tᵀ`).
    pub noise_factor: Steps<OMatrix<f64, N, N>>,
    /// Whether `Q_t = 0` (deterministic step).
    pub deterministic: Steps<bool>,
    pub k: Steps<OMatrix<f64, M, N>>,
    pub k_off: Steps<OVector<f64, M>>,
    pub s: Steps<OMatrix<f64, M, M>>,
    pub prior: Steps<TypedPrior<N, M>>,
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
        Self {
            dims,
            f: pr.transition.matrix.map(|a| typed(a, n, d)),
            f_off: pr.transition.offset.map(|v| typed_v(v, n)),
            q: pr.transition.cov.map(|a| typed(a, n, n)),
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
