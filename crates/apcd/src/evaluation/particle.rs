//! A seeded bootstrap particle-filter estimate of `log p(Z; π)` with a standard error, for
//! any policy acting in a linear-Gaussian model (docs/derivation.md §8.4).

use nalgebra::{DMatrix, DVector};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::demos::Demonstrations;
use crate::error::{Error, Result};
use crate::linalg::LN_2PI;
use crate::linear::LinearGaussianModel;
use crate::policy::{log_sum_exp, Policy};

/// How many particles, how many independent replicas, and the seed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ParticleSettings {
    /// Particles per replica (at least 1).
    pub particles: usize,
    /// Independent replicas (at least 2: the standard error comes from their spread).
    pub replicas: usize,
    /// The seed; replica `r` of sequence `n` uses `ChaCha8Rng::seed_from_u64(seed)` on
    /// stream `2³²·n + r`.
    pub seed: u64,
}

impl Default for ParticleSettings {
    fn default() -> Self {
        Self {
            particles: 1000,
            replicas: 8,
            seed: 0,
        }
    }
}

/// A particle estimate of `log p(Z; π)`.
#[derive(Debug, Clone, PartialEq)]
pub struct ParticleEstimate {
    /// `log((1/R) Σ_r p̂_r)`: the log of the mean of the replicas' unbiased estimates.
    pub log_likelihood: f64,
    /// Its standard error by the delta method, `sd(p̂_r) / (√R · mean p̂_r)`.
    pub standard_error: f64,
    /// `log p̂_r` of every replica.
    pub replicas: Vec<f64>,
}

/// `log N(z_o; G_o ξ + g_o, R_oo)` for every particle, from the Cholesky factor of `R_oo`.
struct EmissionDensity {
    rows: Vec<usize>,
    g: DMatrix<f64>,
    target: DVector<f64>,
    chol: DMatrix<f64>,
    constant: f64,
}

impl EmissionDensity {
    fn new(model: &LinearGaussianModel, t: usize, observed: &[usize], row: &[f64]) -> Self {
        let em = &model.params().emission;
        let (gf, gv, rf) = (em.matrix.at(t), em.offset.at(t), em.cov.at(t));
        let k = observed.len();
        let g = DMatrix::from_fn(k, gf.ncols(), |i, j| gf[(observed[i], j)]);
        let target = DVector::from_fn(k, |i, _| row[observed[i]] - gv[observed[i]]);
        let r = DMatrix::from_fn(k, k, |i, j| rf[(observed[i], observed[j])]);
        let chol = r
            .cholesky()
            .expect("a validated emission covariance is positive definite")
            .unpack();
        let log_det = 2.0 * chol.diagonal().iter().map(|v| v.ln()).sum::<f64>();
        Self {
            rows: observed.to_vec(),
            g,
            target,
            chol,
            constant: -0.5 * (k as f64 * LN_2PI + log_det),
        }
    }

    fn log_density(&self, xi: &DVector<f64>) -> f64 {
        let r = &self.target - &self.g * xi;
        let w = self
            .chol
            .solve_lower_triangular(&r)
            .expect("positive Cholesky diagonal");
        self.constant - 0.5 * w.norm_squared()
    }
}

pub(crate) fn standard_normals(k: usize, rng: &mut ChaCha8Rng) -> DVector<f64> {
    DVector::from_fn(k, |_, _| {
        <StandardNormal as Distribution<f64>>::sample(&StandardNormal, rng)
    })
}

/// Systematic resampling: the indices of `P` draws from the normalised weights
/// `exp(lw − lse)` with one uniform offset.
pub(crate) fn systematic_resample(lw: &[f64], lse: f64, rng: &mut ChaCha8Rng) -> Vec<usize> {
    let p = lw.len();
    let u0: f64 = rng.random::<f64>() / p as f64;
    let mut out = Vec::with_capacity(p);
    let mut cum = 0.0;
    let mut i = 0;
    for j in 0..p {
        let target = u0 + j as f64 / p as f64;
        while i < p - 1 && cum + (lw[i] - lse).exp() < target {
            cum += (lw[i] - lse).exp();
            i += 1;
        }
        out.push(i);
    }
    out
}

/// One replica of the bootstrap filter (docs/derivation.md §8.4): particles
/// `x_0 ~ N(m_0, P_0)`; at each step `u ~ π_t(·|x)`, weights
/// `w = N(z_o; G_o ξ + g_o, R_oo)`, `log p̂ += log mean w`, systematic resampling,
/// `x' = F ξ + f + L w`.
fn replica<P>(
    model: &LinearGaussianModel,
    policy: &P,
    demos: &Demonstrations,
    seq: usize,
    particles: usize,
    rng: &mut ChaCha8Rng,
) -> f64
where
    P: Policy<State = DVector<f64>, Action = DVector<f64>> + ?Sized,
{
    let p = model.params();
    let (n, m) = (model.state_dim(), model.action_dim());
    let l0 = model.initial_factor();
    let mut xs: Vec<DVector<f64>> = (0..particles)
        .map(|_| &p.initial.mean + l0 * standard_normals(l0.ncols(), rng))
        .collect();
    let mut total = 0.0;
    for t in 0..=model.horizon() {
        let mut xis: Vec<DVector<f64>> = xs
            .iter()
            .map(|x| {
                let u = policy.sample(t, x, rng);
                let mut xi = DVector::zeros(n + m);
                xi.rows_mut(0, n).copy_from(x);
                xi.rows_mut(n, m).copy_from(&u);
                xi
            })
            .collect();
        let observed = demos.observed(seq, t);
        if !observed.is_empty() {
            let dens = EmissionDensity::new(model, t, observed, demos.row(seq, t));
            debug_assert_eq!(dens.rows.len(), observed.len());
            let lw: Vec<f64> = xis.iter().map(|xi| dens.log_density(xi)).collect();
            let lse = log_sum_exp(&lw);
            total += lse - (particles as f64).ln();
            if lse == f64::NEG_INFINITY {
                return f64::NEG_INFINITY;
            }
            let idx = systematic_resample(&lw, lse, rng);
            xis = idx.into_iter().map(|i| xis[i].clone()).collect();
        }
        if t < model.horizon() {
            let f = p.transition.matrix.at(t);
            let fo = p.transition.offset.at(t);
            let lq = model.noise_factor(t);
            xs = xis
                .iter()
                .map(|xi| f * xi + fo + lq * standard_normals(lq.ncols(), rng))
                .collect();
        }
    }
    total
}

/// A bootstrap particle-filter estimate of `log p(Z^seq; π)` for any policy in a
/// linear-Gaussian model (docs/derivation.md §8.4): `R` independent replicas of `P`
/// particles each give unbiased estimates `p̂_r` of `p(Z; π)`; the estimate is
/// `log mean_r p̂_r` and its standard error `sd(p̂_r)/(√R mean p̂_r)` (delta method).
///
/// # Errors
/// Demonstrations that do not fit the model, fewer than 1 particle or 2 replicas, or every
/// particle of some replica at zero weight (the estimate would be `−∞`).
pub fn particle_log_likelihood<P>(
    model: &LinearGaussianModel,
    policy: &P,
    demos: &Demonstrations,
    seq: usize,
    settings: ParticleSettings,
) -> Result<ParticleEstimate>
where
    P: Policy<State = DVector<f64>, Action = DVector<f64>> + ?Sized,
{
    particle_log_likelihood_with_progress(model, policy, demos, seq, settings, &|| {})
}

/// [`particle_log_likelihood`], calling `replica_done()` after each replica (for a
/// caller's progress report; the library prints nothing). The estimate is the same.
///
/// # Errors
/// As [`particle_log_likelihood`].
pub fn particle_log_likelihood_with_progress<P>(
    model: &LinearGaussianModel,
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
        |rng| Ok(replica(model, policy, demos, seq, settings.particles, rng)),
    )
}

/// The driver of the particle estimates (linear and nonlinear models,
/// docs/derivation.md §8.4): checks that the demonstrations fit the model's
/// `(feature_dim, horizon)`, that the policy has the model's horizon and the settings,
/// then runs `replica` on `settings.replicas` independent ChaCha8 streams of
/// `settings.seed` (stream `(seq << 32) + r` for replica `r`, reporting each done) and
/// combines their log-likelihoods into the estimate and its standard error.
///
/// # Errors
/// Demonstrations that do not fit, a policy of another horizon, invalid settings, or the
/// first error of a replica.
pub(crate) fn run_replicas(
    (feature_dim, horizon): (usize, usize),
    policy_horizon: usize,
    demos: &Demonstrations,
    seq: usize,
    settings: ParticleSettings,
    replica_done: &dyn Fn(),
    replica: impl Fn(&mut ChaCha8Rng) -> Result<f64>,
) -> Result<ParticleEstimate> {
    demos.check_fits(feature_dim, horizon)?;
    if policy_horizon != horizon {
        return Err(Error::Invalid {
            what: "policy horizon".into(),
            step: None,
            message: format!("is {policy_horizon}, the model has {horizon}"),
        });
    }
    check_settings(settings)?;
    assert!(seq < demos.len(), "sequence {seq} out of range");
    let logs = (0..settings.replicas)
        .map(|r| {
            let mut rng = ChaCha8Rng::seed_from_u64(settings.seed);
            rng.set_stream(((seq as u64) << 32) + r as u64);
            let l = replica(&mut rng)?;
            replica_done();
            Ok(l)
        })
        .collect::<Result<Vec<f64>>>()?;
    combine(logs, seq)
}

/// Checks the particle settings: at least 1 particle and 2 replicas.
///
/// # Errors
/// [`Error::Invalid`] naming `"particle settings"`.
pub(crate) fn check_settings(settings: ParticleSettings) -> Result<()> {
    if settings.particles == 0 || settings.replicas < 2 {
        return Err(Error::Invalid {
            what: "particle settings".into(),
            step: None,
            message: "need at least 1 particle and 2 replicas".into(),
        });
    }
    Ok(())
}

/// The estimate from the replicas' `log p̂_r` (docs/derivation.md §8.4):
/// `log((1/R) Σ_r p̂_r)` and the delta-method standard error `sd(p̂_r)/(√R mean p̂_r)`.
///
/// # Errors
/// A replica whose particles all had zero weight ([`Error::Invalid`] naming the sequence).
pub(crate) fn combine(logs: Vec<f64>, seq: usize) -> Result<ParticleEstimate> {
    if logs.iter().any(|l| !l.is_finite()) {
        return Err(Error::Invalid {
            what: format!("particle filter (sequence {seq})"),
            step: None,
            message: "every particle has zero weight; use more particles".into(),
        });
    }
    let rn = logs.len() as f64;
    let max = logs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let w: Vec<f64> = logs.iter().map(|l| (l - max).exp()).collect();
    let mean = w.iter().sum::<f64>() / rn;
    let var = w.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (rn - 1.0);
    Ok(ParticleEstimate {
        log_likelihood: max + mean.ln(),
        standard_error: var.sqrt() / (rn.sqrt() * mean),
        replicas: logs,
    })
}
