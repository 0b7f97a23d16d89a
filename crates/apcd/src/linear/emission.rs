//! The emission term of docs/derivation.md §3.1, factorised once per observation pattern.
//!
//! A pattern `o` (the observed entries of a step) is embedded in full-width (`p`)
//! matrices: rows of `G` and entries of `g` outside `o` are zero, and `R` is replaced by
//! `R_oo` on `o` with an identity block, uncorrelated with `o`, on the missing entries.
//! A missing entry then has zero residual and no influence on any update, so all
//! patterns share the fixed-size code path.

use nalgebra::{Cholesky, DMatrix, DefaultAllocator, OMatrix, OVector};

use super::dims::{typed, typed_v, Alloc, Dims, EmissionAlloc};
use super::model::LinearGaussianModel;
use crate::demos::Demonstrations;
use crate::error::{Error, Result};

/// The emission of one step restricted to one observation pattern, embedded at full width.
#[derive(Debug, Clone)]
pub(crate) struct EmissionFactor<D: nalgebra::Dim, P: nalgebra::Dim>
where
    DefaultAllocator: EmissionAlloc<D, P>,
{
    /// `|o|`.
    pub observed: usize,
    /// `G` with the rows outside `o` zeroed (`p × d`).
    pub g: OMatrix<f64, P, D>,
    /// `g` with the entries outside `o` zeroed.
    pub offset: OVector<f64, P>,
    /// `R_oo` on `o`, identity on the missing entries, zero in between (`p × p`).
    pub r: OMatrix<f64, P, P>,
    /// `G_oᵀ R_oo⁻¹` embedded at full width (`d × p`, zero columns outside `o`).
    pub gt_rinv: OMatrix<f64, D, P>,
    /// `r2 = G_oᵀ R_oo⁻¹ G_o` (`d × d`).
    pub r2: OMatrix<f64, D, D>,
}

impl<D: nalgebra::Dim, P: nalgebra::Dim> EmissionFactor<D, P>
where
    DefaultAllocator: EmissionAlloc<D, P>,
{
    /// Factorises `R_oo` and forms `G_oᵀ R_oo⁻¹` and `r2` (docs/derivation.md §3.1).
    fn new(
        model: &LinearGaussianModel,
        t: usize,
        observed: &[usize],
        d_dim: D,
        p_dim: P,
    ) -> Result<Self> {
        let em = &model.params().emission;
        let (g, r, offset) = (em.matrix.at(t), em.cov.at(t), em.offset.at(t));
        let (k, p, d) = (observed.len(), g.nrows(), g.ncols());
        let g_o = DMatrix::from_fn(k, d, |i, j| g[(observed[i], j)]);
        let r_oo = DMatrix::from_fn(k, k, |i, j| r[(observed[i], observed[j])]);
        let step = (!em.cov.is_constant()).then_some(t);
        let chol = Cholesky::new(r_oo.clone()).ok_or_else(|| Error::not_pd("emission.R", step))?;
        let gt_rinv_o = chol.solve(&g_o).transpose();
        let mut r2 = &gt_rinv_o * &g_o;
        crate::linalg::symmetrize(&mut r2);
        let mut g_m = DMatrix::zeros(p, d);
        let mut off_m = nalgebra::DVector::zeros(p);
        let mut r_m = DMatrix::identity(p, p);
        let mut gt_m = DMatrix::zeros(d, p);
        for (a, &i) in observed.iter().enumerate() {
            g_m.set_row(i, &g.row(i));
            off_m[i] = offset[i];
            gt_m.set_column(i, &gt_rinv_o.column(a));
            r_m[(i, i)] = 0.0;
            for (b, &j) in observed.iter().enumerate() {
                r_m[(i, j)] = r_oo[(a, b)];
            }
        }
        Ok(Self {
            observed: k,
            g: typed(&g_m, p_dim, d_dim),
            offset: typed_v(&off_m, p_dim),
            r: typed(&r_m, p_dim, p_dim),
            gt_rinv: typed(&gt_m, d_dim, p_dim),
            r2: typed(&r2, d_dim, d_dim),
        })
    }
}

/// Emission factors for every observation pattern of a set of demonstrations, computed
/// when first needed and, for a time-invariant emission, shared by all steps.
pub(crate) struct EmissionTable<'a, N, M, D: nalgebra::Dim, P: nalgebra::Dim>
where
    DefaultAllocator: Alloc<N, M, D, P>,
    N: nalgebra::Dim,
    M: nalgebra::Dim,
{
    model: &'a LinearGaussianModel,
    demos: &'a Demonstrations,
    dims: Dims<N, M, D, P>,
    constant: bool,
    /// The step the cached factors belong to (time-varying emissions only).
    cached_step: Option<usize>,
    factors: Vec<Option<EmissionFactor<D, P>>>,
}

impl<'a, N: nalgebra::Dim, M: nalgebra::Dim, D: nalgebra::Dim, P: nalgebra::Dim>
    EmissionTable<'a, N, M, D, P>
where
    DefaultAllocator: Alloc<N, M, D, P>,
{
    pub fn new(
        dims: Dims<N, M, D, P>,
        model: &'a LinearGaussianModel,
        demos: &'a Demonstrations,
    ) -> Self {
        let em = &model.params().emission;
        let constant = em.matrix.is_constant() && em.offset.is_constant() && em.cov.is_constant();
        Self {
            model,
            demos,
            dims,
            constant,
            cached_step: None,
            factors: vec![None; demos.pattern_count()],
        }
    }

    /// The dimensions.
    pub fn dims(&self) -> Dims<N, M, D, P> {
        self.dims
    }

    /// The factor for pattern `id` at step `t`; `None` if the pattern observes nothing.
    pub fn get(&mut self, t: usize, id: usize) -> Result<Option<&EmissionFactor<D, P>>> {
        let observed = self.demos.pattern(id);
        if observed.is_empty() {
            return Ok(None);
        }
        if !self.constant && self.cached_step != Some(t) {
            self.factors.iter_mut().for_each(|f| *f = None);
            self.cached_step = Some(t);
        }
        if self.factors[id].is_none() {
            self.factors[id] = Some(EmissionFactor::new(
                self.model,
                t,
                observed,
                self.dims.d,
                self.dims.p,
            )?);
        }
        Ok(self.factors[id].as_ref())
    }
}
