//! The two objectives the iterations accept steps on (docs/nonlinear.md §7.3, §7.4).

use nalgebra::{Cholesky, DMatrix, DVector, SymmetricEigen};

use super::model::NonlinearModel;
use crate::demos::Demonstrations;
use crate::error::{Error, Result};
use crate::steps::Steps;

/// `A⁺`, the pseudo-inverse of a symmetric positive semidefinite matrix (eigenvalues
/// below `100·n·ε·max|λ|` count as zero, as in the model's validation).
fn pinv_psd(a: &DMatrix<f64>) -> DMatrix<f64> {
    let n = a.nrows();
    let eig = SymmetricEigen::new(a.clone());
    let tol = 100.0 * n as f64 * f64::EPSILON * eig.eigenvalues.amax();
    let mut out = DMatrix::zeros(n, n);
    for (i, &l) in eig.eigenvalues.iter().enumerate() {
        if l > tol {
            let v = eig.eigenvectors.column(i);
            out += (&v * v.transpose()) / l;
        }
    }
    out
}

/// Precomputed inverses of the Gaussian parts.
pub(crate) struct Objective<'a> {
    model: &'a NonlinearModel,
    p0_pinv: DMatrix<f64>,
    q_pinv: Steps<DMatrix<f64>>,
    s_inv: Steps<DMatrix<f64>>,
    /// `R_t⁻¹` for fully observed rows.
    r_inv: Steps<DMatrix<f64>>,
}

impl<'a> Objective<'a> {
    pub(crate) fn new(model: &'a NonlinearModel) -> Self {
        let p = model.params();
        let inv = |a: &DMatrix<f64>| {
            Cholesky::new(a.clone())
                .expect("validated positive definite")
                .inverse()
        };
        Self {
            model,
            p0_pinv: pinv_psd(&p.initial.cov),
            q_pinv: p.process_cov.map(pinv_psd),
            s_inv: p.prior.cov.map(inv),
            r_inv: p.feature_cov.map(inv),
        }
    }

    /// `½ ‖u_t − K_t x_t − k_t‖²_{S_t⁻¹}`.
    fn prior_term(&self, t: usize, xi: &DVector<f64>) -> f64 {
        let n = self.model.state_dim();
        let pr = &self.model.params().prior;
        let x = xi.rows(0, n);
        let mut e = xi.rows(n, xi.len() - n).into_owned() - pr.offset.at(t);
        e.gemv(-1.0, pr.gain.at(t), &x, 1.0);
        0.5 * e.dot(&(self.s_inv.at(t) * &e))
    }

    /// `½ (z_o − h_o)ᵀ R_oo⁻¹ (z_o − h_o)` over the observed entries `o` of `z^n_t`, with
    /// `h = h_t(ξ)` given.
    fn feature_term(&self, t: usize, h: &DVector<f64>, demos: &Demonstrations, seq: usize) -> f64 {
        let obs = demos.observed(seq, t);
        if obs.is_empty() {
            return 0.0;
        }
        let z = demos.row(seq, t);
        let p = h.len();
        if obs.len() == p {
            let y = DVector::from_iterator(p, z.iter().zip(h.iter()).map(|(z, h)| z - h));
            return 0.5 * y.dot(&(self.r_inv.at(t) * &y));
        }
        let r = self.model.params().feature_cov.at(t);
        let k = obs.len();
        let roo = DMatrix::from_fn(k, k, |i, j| r[(obs[i], obs[j])]);
        let y = DVector::from_fn(k, |i, _| z[obs[i]] - h[obs[i]]);
        let c = Cholesky::new(roo).expect("principal block of a positive definite matrix");
        0.5 * y.dot(&c.solve(&y))
    }

    /// The negative log-posterior of one demonstration up to a constant
    /// (docs/nonlinear.md §7.3):
    ///
    /// `J(ξ) = ½‖x_0 − m_0‖²_{P_0⁺} + Σ_{t<T} ½‖x_{t+1} − f_t(ξ_t)‖²_{Q_t⁺}
    ///        + Σ_t ½‖u_t − K_t x_t − k_t‖²_{S_t⁻¹} + Σ_t ½‖z_o − h_o(ξ_t)‖²_{R_oo⁻¹}`.
    pub(crate) fn posterior(
        &self,
        xi: &[DVector<f64>],
        demos: &Demonstrations,
        seq: usize,
    ) -> Result<f64> {
        let model = self.model;
        let (n, p) = (model.state_dim(), model.feature_dim());
        let e0 = xi[0].rows(0, n) - &model.params().initial.mean;
        let mut j = 0.5 * e0.dot(&(&self.p0_pinv * &e0));
        let mut fx = DVector::zeros(n);
        let mut h = DVector::zeros(p);
        for (t, xt) in xi.iter().enumerate() {
            if t < model.horizon() {
                model.transition(t, xt.as_slice(), fx.as_mut_slice())?;
                let e = xi[t + 1].rows(0, n) - &fx;
                j += 0.5 * e.dot(&(self.q_pinv.at(t) * &e));
            }
            j += self.prior_term(t, xt);
            model.feature(t, xt.as_slice(), h.as_mut_slice())?;
            j += self.feature_term(t, &h, demos, seq);
        }
        finite(j)
    }

    /// The deterministic cost of a trajectory (docs/nonlinear.md §7.4):
    ///
    /// `Σ_t [ (1/N) Σ_n ½‖z^n_o − h_o(ξ_t)‖²_{R_oo⁻¹} + ½‖u_t − K_t x_t − k_t‖²_{S_t⁻¹} ]`
    ///
    /// (the dynamics are the constraint, not a term: `ξ` is a rollout).
    pub(crate) fn control_cost(&self, xi: &[DVector<f64>], demos: &Demonstrations) -> Result<f64> {
        let model = self.model;
        let p = model.feature_dim();
        let mut h = DVector::zeros(p);
        let inv_n = 1.0 / demos.len() as f64;
        let mut j = 0.0;
        for (t, xt) in xi.iter().enumerate() {
            j += self.prior_term(t, xt);
            model.feature(t, xt.as_slice(), h.as_mut_slice())?;
            let mut sum = 0.0;
            for n in 0..demos.len() {
                sum += self.feature_term(t, &h, demos, n);
            }
            j += inv_n * sum;
        }
        finite(j)
    }
}

fn finite(j: f64) -> Result<f64> {
    if j.is_finite() {
        Ok(j)
    } else {
        Err(Error::NotFinite {
            what: "objective".into(),
            step: None,
        })
    }
}
