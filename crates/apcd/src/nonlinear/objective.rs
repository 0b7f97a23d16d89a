//! The two objectives the iterations accept steps on (docs/nonlinear.md §9.3, §9.4).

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
            out += (v * v.transpose()) / l;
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

    /// `½ ‖u_t − K_t x_t − k_t‖²_{S_t⁻¹}` (no allocation: `m` is small).
    fn prior_term(&self, t: usize, xi: &DVector<f64>) -> f64 {
        let n = self.model.state_dim();
        let pr = &self.model.params().prior;
        let (k, off) = (pr.gain.at(t), pr.offset.at(t));
        let m = xi.len() - n;
        let mut e = [0.0; 8];
        let e = if m <= 8 {
            &mut e[..m]
        } else {
            return self.prior_term_large(t, xi);
        };
        for (i, ei) in e.iter_mut().enumerate() {
            let mut v = xi[n + i] - off[i];
            for j in 0..n {
                v -= k[(i, j)] * xi[j];
            }
            *ei = v;
        }
        half_quadratic(self.s_inv.at(t), e)
    }

    fn prior_term_large(&self, t: usize, xi: &DVector<f64>) -> f64 {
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
        if obs.len() == p && p <= 8 {
            let mut y = [0.0; 8];
            for i in 0..p {
                y[i] = z[i] - h[i];
            }
            return half_quadratic(self.r_inv.at(t), &y[..p]);
        }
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
    /// (docs/nonlinear.md §9.3):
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
        let mut fx = vec![0.0; n];
        let mut h = DVector::zeros(p);
        for (t, xt) in xi.iter().enumerate() {
            if t < model.horizon() {
                model.transition(t, xt.as_slice(), &mut fx)?;
                for (i, v) in fx.iter_mut().enumerate() {
                    *v = xi[t + 1][i] - *v;
                }
                j += half_quadratic(self.q_pinv.at(t), &fx);
            }
            j += self.prior_term(t, xt);
            model.feature(t, xt.as_slice(), h.as_mut_slice())?;
            j += self.feature_term(t, &h, demos, seq);
        }
        finite(j)
    }

    /// The deterministic cost of a trajectory (docs/nonlinear.md §9.4):
    ///
    /// `Σ_t [ (1/N) Σ_n ½‖z^n_o − h_o(ξ_t)‖²_{R_oo⁻¹} + ½‖u_t − K_t x_t − k_t‖²_{S_t⁻¹} ]`
    ///
    /// (the dynamics are the constraint, not a term: `ξ` is a rollout). The feature term is
    /// evaluated per observation pattern from the table of [`FeatureGroups`].
    pub(crate) fn control_cost(&self, xi: &[DVector<f64>], groups: &FeatureGroups) -> Result<f64> {
        let model = self.model;
        let p = model.feature_dim();
        let mut h = DVector::zeros(p);
        let mut j = 0.0;
        for (t, xt) in xi.iter().enumerate() {
            j += self.prior_term(t, xt);
            model.feature(t, xt.as_slice(), h.as_mut_slice())?;
            j += groups.cost(t, &h);
        }
        finite(j)
    }
}

/// The sequences' features at one step grouped by observation pattern `o`: `c` sequences,
/// their mean `z̄_o`, `A = R_oo⁻¹` and the spread `½ Σ_n ‖z^n_o − z̄_o‖²_A`, so that
///
/// `Σ_n ½‖z^n_o − h_o‖²_A = ½ c ‖z̄_o − h_o‖²_A + spread`
///
/// costs one quadratic form per pattern instead of one per sequence.
struct Group {
    obs: Vec<usize>,
    count: f64,
    mean: DVector<f64>,
    precision: DMatrix<f64>,
    spread: f64,
}

/// The averaged feature cost's groups at every step (docs/nonlinear.md §9.4).
pub(crate) struct FeatureGroups {
    steps: Vec<Vec<Group>>,
    inv_n: f64,
}

impl FeatureGroups {
    pub(crate) fn new(model: &NonlinearModel, demos: &Demonstrations) -> Self {
        let steps = (0..demos.steps())
            .map(|t| {
                let mut groups: Vec<Group> = Vec::new();
                let mut members: Vec<Vec<usize>> = Vec::new();
                for n in 0..demos.len() {
                    let obs = demos.observed(n, t);
                    if obs.is_empty() {
                        continue;
                    }
                    match groups.iter().position(|g| g.obs == obs) {
                        Some(i) => members[i].push(n),
                        None => {
                            let r = model.params().feature_cov.at(t);
                            let k = obs.len();
                            let roo = DMatrix::from_fn(k, k, |i, j| r[(obs[i], obs[j])]);
                            groups.push(Group {
                                obs: obs.to_vec(),
                                count: 0.0,
                                mean: DVector::zeros(k),
                                precision: Cholesky::new(roo)
                                    .expect("principal block of a positive definite matrix")
                                    .inverse(),
                                spread: 0.0,
                            });
                            members.push(vec![n]);
                        }
                    }
                }
                for (g, ms) in groups.iter_mut().zip(&members) {
                    let zs: Vec<DVector<f64>> = ms
                        .iter()
                        .map(|&n| {
                            let z = demos.row(n, t);
                            DVector::from_fn(g.obs.len(), |i, _| z[g.obs[i]])
                        })
                        .collect();
                    g.count = ms.len() as f64;
                    g.mean = zs.iter().sum::<DVector<f64>>() / g.count;
                    g.spread = zs
                        .iter()
                        .map(|z| {
                            let e = z - &g.mean;
                            0.5 * e.dot(&(&g.precision * &e))
                        })
                        .sum();
                }
                groups
            })
            .collect();
        Self {
            steps,
            inv_n: 1.0 / demos.len() as f64,
        }
    }

    /// `(1/N) Σ_n ½‖z^n_o − h_o‖²_{R_oo⁻¹}` at step `t`.
    fn cost(&self, t: usize, h: &DVector<f64>) -> f64 {
        let mut sum = 0.0;
        for g in &self.steps[t] {
            let e = DVector::from_fn(g.obs.len(), |i, _| g.mean[i] - h[g.obs[i]]);
            sum += 0.5 * g.count * e.dot(&(&g.precision * &e)) + g.spread;
        }
        self.inv_n * sum
    }
}

/// `½ eᵀ A e` for a symmetric `A`.
#[inline]
fn half_quadratic(a: &DMatrix<f64>, e: &[f64]) -> f64 {
    let mut sum = 0.0;
    for (j, ej) in e.iter().enumerate() {
        let col = a.column(j);
        let mut c = 0.0;
        for (i, ei) in e.iter().enumerate() {
            c += col[i] * ei;
        }
        sum += c * ej;
    }
    0.5 * sum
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
