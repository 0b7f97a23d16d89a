//! The bootstrap particle filter of `log p(Z; π)` for a policy acting in a nonlinear
//! model (docs/nonlinear.md §9.10): the filter of docs/derivation.md §8.4 with the
//! nonlinear transition and features.

use nalgebra::{DMatrix, DVector};
use rand_chacha::ChaCha8Rng;

use crate::demos::Demonstrations;
use crate::error::Result;
use crate::evaluation::particle::{
    run_replicas, standard_normals, systematic_resample, ParticleEstimate, ParticleSettings,
};
use crate::linalg::LN_2PI;
use crate::nonlinear::NonlinearModel;
use crate::policy::{log_sum_exp, Policy};

/// `log N(z_o; h_{t,o}(ξ), R_{t,oo})` of one step's observed entries `o`, from the
/// Cholesky factor of `R_{t,oo}`.
struct FeatureDensity {
    observed: Vec<usize>,
    target: DVector<f64>,
    chol: DMatrix<f64>,
    constant: f64,
    h: Vec<f64>,
}

impl FeatureDensity {
    fn new(model: &NonlinearModel, t: usize, observed: &[usize], row: &[f64]) -> Self {
        let rf = model.params().feature_cov.at(t);
        let k = observed.len();
        let r = DMatrix::from_fn(k, k, |i, j| rf[(observed[i], observed[j])]);
        let chol = r
            .cholesky()
            .expect("a validated feature covariance is positive definite")
            .unpack();
        let log_det = 2.0 * chol.diagonal().iter().map(|v| v.ln()).sum::<f64>();
        Self {
            observed: observed.to_vec(),
            target: DVector::from_fn(k, |i, _| row[observed[i]]),
            chol,
            constant: -0.5 * (k as f64 * LN_2PI + log_det),
            h: vec![0.0; model.feature_dim()],
        }
    }

    /// `log N(z_o; h_{t,o}(ξ), R_oo)`.
    fn log_density(&mut self, model: &NonlinearModel, t: usize, xi: &[f64]) -> Result<f64> {
        model.feature(t, xi, &mut self.h)?;
        let r = DVector::from_fn(self.observed.len(), |i, _| {
            self.target[i] - self.h[self.observed[i]]
        });
        let w = self
            .chol
            .solve_lower_triangular(&r)
            .expect("positive Cholesky diagonal");
        Ok(self.constant - 0.5 * w.norm_squared())
    }
}

/// One replica of the bootstrap filter in the nonlinear closed loop (docs/nonlinear.md
/// §9.10): particles `x_0 = m_0 + L_0 e`; at each step `u ~ π_t(·|x)`, weights
/// `N(z_o; h_{t,o}(x, u), R_oo)`, `log p̂ += log mean w`, systematic resampling,
/// `x' = f_t(x, u) + L_t e` (`P_0 = L_0 L_0ᵀ`, `Q_t = L_t L_tᵀ`).
fn replica<P>(
    model: &NonlinearModel,
    policy: &P,
    demos: &Demonstrations,
    seq: usize,
    particles: usize,
    rng: &mut ChaCha8Rng,
) -> Result<f64>
where
    P: Policy<State = DVector<f64>, Action = DVector<f64>> + ?Sized,
{
    let gauss = model.gaussian_parts();
    let (n, m) = (model.state_dim(), model.action_dim());
    let l0 = gauss.initial_factor();
    let m0 = &model.params().initial.mean;
    let mut xs: Vec<DVector<f64>> = (0..particles)
        .map(|_| m0 + l0 * standard_normals(l0.ncols(), rng))
        .collect();
    let mut total = 0.0;
    for t in 0..=model.horizon() {
        let mut xis: Vec<DVector<f64>> = xs
            .iter()
            .map(|x| {
                let u = policy.sample(t, x, rng);
                DVector::from_iterator(n + m, x.iter().chain(u.iter()).copied())
            })
            .collect();
        let observed = demos.observed(seq, t);
        if !observed.is_empty() {
            let mut dens = FeatureDensity::new(model, t, observed, demos.row(seq, t));
            let lw = xis
                .iter()
                .map(|xi| dens.log_density(model, t, xi.as_slice()))
                .collect::<Result<Vec<f64>>>()?;
            let lse = log_sum_exp(&lw);
            total += lse - (particles as f64).ln();
            if lse == f64::NEG_INFINITY {
                return Ok(f64::NEG_INFINITY);
            }
            let idx = systematic_resample(&lw, lse, rng);
            xis = idx.into_iter().map(|i| xis[i].clone()).collect();
        }
        if t < model.horizon() {
            let lq = gauss.noise_factor(t);
            xs = xis
                .iter()
                .map(|xi| {
                    let mut next = DVector::zeros(n);
                    model.transition(t, xi.as_slice(), next.as_mut_slice())?;
                    Ok(next + lq * standard_normals(lq.ncols(), rng))
                })
                .collect::<Result<_>>()?;
        }
    }
    Ok(total)
}

/// A bootstrap particle-filter estimate of `log p(Z^seq; π)` for a policy acting in a
/// nonlinear model (docs/nonlinear.md §9.10): `R` independent replicas of `P` particles
/// each give unbiased estimates `p̂_r` of `p(Z; π)`; the estimate is `log mean_r p̂_r`, its
/// standard error `sd(p̂_r)/(√R mean p̂_r)` (delta method). Replica `r` of sequence `n`
/// draws from `ChaCha8Rng::seed_from_u64(seed)` on stream `2³²·n + r`, as in the linear
/// case.
///
/// # Errors
/// Demonstrations that do not fit the model, a policy of another horizon, fewer than 1
/// particle or 2 replicas, a non-finite transition or feature (naming the step), or every
/// particle of a replica at zero weight.
pub fn nonlinear_particle_log_likelihood<P>(
    model: &NonlinearModel,
    policy: &P,
    demos: &Demonstrations,
    seq: usize,
    settings: ParticleSettings,
    replica_done: &dyn Fn(),
) -> Result<ParticleEstimate>
where
    P: Policy<State = DVector<f64>, Action = DVector<f64>> + ?Sized,
{
    run_replicas(
        (model.feature_dim(), model.horizon()),
        policy.horizon(),
        demos,
        seq,
        settings,
        replica_done,
        |rng| replica(model, policy, demos, seq, settings.particles, rng),
    )
}
