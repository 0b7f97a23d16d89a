//! The emission term of SPEC §3.1, factorised once per observation pattern.

use nalgebra::{Cholesky, DMatrix, DVector, Dyn};

use super::model::LinearGaussianModel;
use crate::demos::Demonstrations;
use crate::error::{Error, Result};

/// The emission restricted to the observed entries `o` of one step.
#[derive(Debug, Clone)]
pub(crate) struct EmissionFactor {
    /// The observed entries.
    pub observed: Vec<usize>,
    /// `G_o` (`|o| × d`).
    pub g_o: DMatrix<f64>,
    /// `g_o`.
    pub offset_o: DVector<f64>,
    /// `R_oo`.
    pub r_oo: DMatrix<f64>,
    /// `G_oᵀ R_oo⁻¹` (`d × |o|`).
    pub gt_rinv: DMatrix<f64>,
    /// `r2 = G_oᵀ R_oo⁻¹ G_o` (`d × d`).
    pub r2: DMatrix<f64>,
}

impl EmissionFactor {
    /// Factorises `R_oo` and forms `G_oᵀ R_oo⁻¹` and `r2` (SPEC §3.1).
    fn new(model: &LinearGaussianModel, t: usize, observed: &[usize]) -> Result<Self> {
        let em = &model.params().emission;
        let g = em.matrix.at(t);
        let r = em.cov.at(t);
        let offset = em.offset.at(t);
        let k = observed.len();
        let d = g.ncols();
        let g_o = DMatrix::from_fn(k, d, |i, j| g[(observed[i], j)]);
        let offset_o = DVector::from_fn(k, |i, _| offset[observed[i]]);
        let r_oo = DMatrix::from_fn(k, k, |i, j| r[(observed[i], observed[j])]);
        let step = (!em.cov.is_constant()).then_some(t);
        let chol: Cholesky<f64, Dyn> =
            Cholesky::new(r_oo.clone()).ok_or_else(|| Error::not_pd("emission.R", step))?;
        let gt_rinv = chol.solve(&g_o).transpose();
        let mut r2 = &gt_rinv * &g_o;
        crate::linalg::symmetrize(&mut r2);
        Ok(Self {
            observed: observed.to_vec(),
            g_o,
            offset_o,
            r_oo,
            gt_rinv,
            r2,
        })
    }

    /// `z_o − g_o` for a full row `z`.
    pub fn residual(&self, z: &[f64]) -> DVector<f64> {
        DVector::from_fn(self.observed.len(), |i, _| {
            z[self.observed[i]] - self.offset_o[i]
        })
    }

    /// `r1 = −G_oᵀ R_oo⁻¹ (z_o − g_o)` (SPEC §3.1).
    pub fn r1(&self, z: &[f64]) -> DVector<f64> {
        -(&self.gt_rinv * self.residual(z))
    }
}

/// Emission factors for every observation pattern of a set of demonstrations, computed
/// when first needed and, for a time-invariant emission, shared by all steps.
pub(crate) struct EmissionTable<'a> {
    model: &'a LinearGaussianModel,
    demos: &'a Demonstrations,
    constant: bool,
    /// The step the cached factors belong to (time-varying emissions only).
    cached_step: Option<usize>,
    factors: Vec<Option<EmissionFactor>>,
}

impl<'a> EmissionTable<'a> {
    pub fn new(model: &'a LinearGaussianModel, demos: &'a Demonstrations) -> Self {
        let em = &model.params().emission;
        let constant = em.matrix.is_constant() && em.offset.is_constant() && em.cov.is_constant();
        Self {
            model,
            demos,
            constant,
            cached_step: None,
            factors: vec![None; demos.pattern_count()],
        }
    }

    /// The factor for pattern `id` at step `t`; `None` if the pattern observes nothing.
    pub fn get(&mut self, t: usize, id: usize) -> Result<Option<&EmissionFactor>> {
        let observed = self.demos.pattern(id);
        if observed.is_empty() {
            return Ok(None);
        }
        if !self.constant && self.cached_step != Some(t) {
            self.factors.iter_mut().for_each(|f| *f = None);
            self.cached_step = Some(t);
        }
        if self.factors[id].is_none() {
            self.factors[id] = Some(EmissionFactor::new(self.model, t, observed)?);
        }
        Ok(self.factors[id].as_ref())
    }
}
