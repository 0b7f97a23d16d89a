//! Coverage of held-out features by the closed loop's predictive ellipses
//! (docs/derivation.md §8.7): the marginal predictive `p(z_t; π)` of the features at each
//! step, and the share of a demonstration's observed feature points inside its `1σ` and
//! `2σ` ellipses, beside the share a calibrated closed loop would give (chi-square).

use nalgebra::{DMatrix, DVector};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::demos::Demonstrations;
use crate::error::{Error, Result};
use crate::linalg::symmetrize;
use crate::linear::{LinearGaussianModel, LinearGaussianPolicy};
use crate::policy::Policy;

use super::closed_loop::{augment_cov, augment_mean, predict_cov, predict_mean};
use super::cv::EvalPolicy;
use super::particle::ParticleSettings;

/// The predictive of a policy to evaluate: exact ([`feature_predictive`]) for a
/// linear-Gaussian policy, from `P · R` simulations seeded by the particle filter's seed
/// ([`sampled_feature_predictive`]) for a mixture.
///
/// # Errors
/// As [`sampled_feature_predictive`].
pub fn policy_predictive(
    model: &LinearGaussianModel,
    policy: EvalPolicy<'_>,
    particles: ParticleSettings,
) -> Result<FeaturePredictive> {
    match policy {
        EvalPolicy::Linear(p) => Ok(feature_predictive(model, p)),
        EvalPolicy::Mixture(p) => sampled_feature_predictive(
            model,
            p,
            particles.particles * particles.replicas,
            particles.seed,
        ),
    }
}

/// The marginal predictive of the features under a closed loop, one Gaussian per step
/// `t = 0..=T`: `z_t ~ N(mean[t], cov[t])` (exact for a linear-Gaussian policy, moment
/// matched for a mixture).
#[derive(Debug, Clone, PartialEq)]
pub struct FeaturePredictive {
    /// `E[z_t]`.
    pub mean: Vec<DVector<f64>>,
    /// `Cov[z_t]`, the feature noise `R_t` included.
    pub cov: Vec<DMatrix<f64>>,
}

/// The exact marginal predictive of the features under the closed loop of a
/// linear-Gaussian policy from `x_0 ~ N(m_0, P_0)` (docs/derivation.md §8.7): the filter
/// of §8.1 without conditioning, `m_ξ, P_ξ` from `augment`, then
/// `E[z_t] = G_t m_ξ + g_t`, `Cov[z_t] = G_t P_ξ G_tᵀ + R_t`, and `predict`.
pub fn feature_predictive(
    model: &LinearGaussianModel,
    policy: &LinearGaussianPolicy,
) -> FeaturePredictive {
    let p = model.params();
    let em = &p.emission;
    let (mut m, mut c) = (p.initial.mean.clone(), p.initial.cov.clone());
    let (mut mean, mut cov) = (Vec::new(), Vec::new());
    for t in 0..=model.horizon() {
        let gain = policy.gain(t).into_owned();
        let xm = augment_mean(&m, &gain, &policy.offset(t).into_owned());
        let xc = augment_cov(&c, &gain, &policy.cov(t).into_owned());
        let g = em.matrix.at(t);
        mean.push(g * &xm + em.offset.at(t));
        let mut s = g * &xc * g.transpose() + em.cov.at(t);
        symmetrize(&mut s);
        cov.push(s);
        if t < model.horizon() {
            m = predict_mean(&xm, model, t);
            c = predict_cov(&xc, model, t);
        }
    }
    FeaturePredictive { mean, cov }
}

/// The marginal predictive of the features under the closed loop of any policy, moment
/// matched from `samples` seeded simulations (docs/derivation.md §8.7): `x_0 ~ N(m_0, P_0)`,
/// `u_t ~ π_t(·|x_t)`, `x_{t+1} = F_t ξ_t + f_t + w_t`; `E[z_t]` and `Cov[z_t]` are the sample
/// mean and covariance (divisor `S − 1`) of `G_t ξ_t + g_t`, plus `R_t`.
///
/// # Errors
/// Fewer than 2 samples; a policy whose horizon is not the model's.
pub fn sampled_feature_predictive<P>(
    model: &LinearGaussianModel,
    policy: &P,
    samples: usize,
    seed: u64,
) -> Result<FeaturePredictive>
where
    P: Policy<State = DVector<f64>, Action = DVector<f64>> + ?Sized,
{
    if samples < 2 {
        return Err(Error::Invalid {
            what: "predictive samples".into(),
            step: None,
            message: format!("need at least 2, found {samples}"),
        });
    }
    if policy.horizon() != model.horizon() {
        return Err(Error::Invalid {
            what: "policy horizon".into(),
            step: None,
            message: format!("is {}, the model has {}", policy.horizon(), model.horizon()),
        });
    }
    let p = model.params();
    let (n, m, k) = (model.state_dim(), model.action_dim(), model.feature_dim());
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // The streams of the particle filter are 2³²·n + r; this one is apart from them.
    rng.set_stream(u64::MAX);
    let normals = |k: usize, rng: &mut ChaCha8Rng| {
        DVector::from_fn(k, |_, _| {
            <StandardNormal as Distribution<f64>>::sample(&StandardNormal, rng)
        })
    };
    let l0 = model.initial_factor();
    let mut xs: Vec<DVector<f64>> = (0..samples)
        .map(|_| &p.initial.mean + l0 * normals(l0.ncols(), &mut rng))
        .collect();
    let (mut mean, mut cov) = (Vec::new(), Vec::new());
    let s = samples as f64;
    for t in 0..=model.horizon() {
        let g = p.emission.matrix.at(t);
        let xis: Vec<DVector<f64>> = xs
            .iter()
            .map(|x| {
                let u = policy.sample(t, x, &mut rng);
                let mut xi = DVector::zeros(n + m);
                xi.rows_mut(0, n).copy_from(x);
                xi.rows_mut(n, m).copy_from(&u);
                xi
            })
            .collect();
        let zs: Vec<DVector<f64>> = xis
            .iter()
            .map(|xi| g * xi + p.emission.offset.at(t))
            .collect();
        let mu = zs.iter().fold(DVector::zeros(k), |a, z| a + z) / s;
        let mut c = zs.iter().fold(DMatrix::zeros(k, k), |a, z| {
            let d = z - &mu;
            a + &d * d.transpose()
        }) / (s - 1.0)
            + p.emission.cov.at(t);
        symmetrize(&mut c);
        mean.push(mu);
        cov.push(c);
        if t < model.horizon() {
            let f = p.transition.matrix.at(t);
            let fo = p.transition.offset.at(t);
            let lq = model.noise_factor(t);
            xs = xis
                .iter()
                .map(|xi| f * xi + fo + lq * normals(lq.ncols(), &mut rng))
                .collect();
        }
    }
    Ok(FeaturePredictive { mean, cov })
}

/// The shares of feature points inside the predictive's `1σ` and `2σ` ellipses, and the
/// shares a closed loop that generated the points would give.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coverage {
    /// The share of points with `d² ≤ 1` (`d` the Mahalanobis distance of the observed
    /// entries from the predictive mean under the predictive covariance).
    pub within_1sigma: f64,
    /// The share of points with `d² ≤ 4`.
    pub within_2sigma: f64,
    /// The mean over the points of `P(χ²_k ≤ 1)`, `k` the point's number of observed
    /// entries (39.3 % for every point 2-D).
    pub ideal_1sigma: f64,
    /// The mean over the points of `P(χ²_k ≤ 4)` (86.5 % in 2-D).
    pub ideal_2sigma: f64,
    /// The number of points: steps with at least one observed entry.
    pub points: usize,
}

/// The coverage of demonstration `seq` by `predictive` (docs/derivation.md §8.7): at each
/// step with observed entries `o`, `d² = (z_o − μ_o)ᵀ C_oo⁻¹ (z_o − μ_o)`; the point is
/// inside the `kσ` ellipse when `d² ≤ k²`. With no observed step the shares are NaN and
/// `points` is 0 (the summary leaves such a demonstration out).
///
/// # Errors
/// A predictive covariance that is not positive definite (naming the step); a predictive
/// of another horizon or dimension than the demonstrations.
pub fn coverage(
    predictive: &FeaturePredictive,
    demos: &Demonstrations,
    seq: usize,
) -> Result<Coverage> {
    if predictive.mean.len() != demos.steps()
        || predictive
            .mean
            .iter()
            .any(|m| m.len() != demos.feature_dim())
    {
        return Err(Error::Invalid {
            what: "feature predictive".into(),
            step: None,
            message: "does not match the demonstrations' steps and features".into(),
        });
    }
    let (mut one, mut two, mut i1, mut i2, mut points) = (0usize, 0usize, 0.0, 0.0, 0usize);
    for t in 0..demos.steps() {
        let o = demos.observed(seq, t);
        if o.is_empty() {
            continue;
        }
        let row = demos.row(seq, t);
        let (mu, c) = (&predictive.mean[t], &predictive.cov[t]);
        let y = DVector::from_fn(o.len(), |i, _| row[o[i]] - mu[o[i]]);
        let s = DMatrix::from_fn(o.len(), o.len(), |i, j| c[(o[i], o[j])]);
        let chol = s
            .cholesky()
            .ok_or_else(|| Error::not_pd("feature predictive covariance", Some(t)))?;
        let d2 = y.dot(&chol.solve(&y));
        one += usize::from(d2 <= 1.0);
        two += usize::from(d2 <= 4.0);
        i1 += chi_square_cdf(o.len(), 1.0);
        i2 += chi_square_cdf(o.len(), 4.0);
        points += 1;
    }
    let k = points as f64;
    Ok(Coverage {
        within_1sigma: one as f64 / k,
        within_2sigma: two as f64 / k,
        ideal_1sigma: i1 / k,
        ideal_2sigma: i2 / k,
        points,
    })
}

/// The coverage of several demonstrations pooled over their points (each share weighted
/// by its number of points); `None` when no demonstration has a point.
pub fn summarize_coverage<'a>(all: impl IntoIterator<Item = &'a Coverage>) -> Option<Coverage> {
    let (mut a, mut b, mut c, mut d, mut points) = (0.0, 0.0, 0.0, 0.0, 0usize);
    for cv in all.into_iter().filter(|c| c.points > 0) {
        let k = cv.points as f64;
        a += k * cv.within_1sigma;
        b += k * cv.within_2sigma;
        c += k * cv.ideal_1sigma;
        d += k * cv.ideal_2sigma;
        points += cv.points;
    }
    (points > 0).then(|| {
        let k = points as f64;
        Coverage {
            within_1sigma: a / k,
            within_2sigma: b / k,
            ideal_1sigma: c / k,
            ideal_2sigma: d / k,
            points,
        }
    })
}

/// `P(χ²_k ≤ x)` for `k ≥ 1` degrees of freedom: the regularised lower incomplete gamma
/// function `P(k/2, x/2)` by its power series
/// `P(a, y) = e^{−y} y^a Σ_{j≥0} y^j / Γ(a + j + 1)` (docs/derivation.md §8.7);
/// for `k = 2` it is `1 − e^{−x/2}` (39.3 % at `x = 1`, 86.5 % at `x = 4`).
pub fn chi_square_cdf(k: usize, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    let (a, y) = (k as f64 / 2.0, x / 2.0);
    // ln Γ(a + 1) for a half-integer or integer a: Γ(1) = 1, Γ(3/2) = √π / 2, Γ(z + 1) = z Γ(z).
    let mut ln_gamma = if k % 2 == 0 {
        0.0
    } else {
        0.5 * std::f64::consts::PI.ln() - std::f64::consts::LN_2
    };
    let mut z = if k % 2 == 0 { 1.0 } else { 1.5 };
    while z < a + 1.0 - 1e-9 {
        ln_gamma += z.ln();
        z += 1.0;
    }
    let mut term = (-y + a * y.ln() - ln_gamma).exp();
    let mut sum = term;
    let mut j = 1.0;
    while term > 1e-17 * sum && j < 10_000.0 {
        term *= y / (a + j);
        sum += term;
        j += 1.0;
    }
    sum.min(1.0)
}

#[cfg(test)]
mod tests {
    use super::chi_square_cdf;

    #[test]
    fn the_chi_square_cdf_matches_its_closed_forms() {
        for &x in &[0.1f64, 1.0, 2.5, 4.0, 9.0, 30.0] {
            // k = 2: 1 − e^{−x/2}; k = 4: 1 − e^{−x/2}(1 + x/2); k = 6: … (1 + x/2 + x²/8).
            let h = x / 2.0;
            let e = (-h).exp();
            assert!(
                (chi_square_cdf(2, x) - (1.0 - e)).abs() < 1e-14,
                "k=2 x={x}"
            );
            assert!((chi_square_cdf(4, x) - (1.0 - e * (1.0 + h))).abs() < 1e-14);
            assert!((chi_square_cdf(6, x) - (1.0 - e * (1.0 + h + h * h / 2.0))).abs() < 1e-13);
            // k = 1: erf(√(x/2)) = 1 − erfc, by the series of erf, independent of the gamma series.
            let s = h.sqrt();
            let mut erf = 0.0;
            let mut term = s;
            for n in 0..200 {
                erf += term / (2 * n + 1) as f64;
                term *= -s * s / (n + 1) as f64;
            }
            erf *= 2.0 / std::f64::consts::PI.sqrt();
            if x < 10.0 {
                assert!((chi_square_cdf(1, x) - erf).abs() < 1e-12, "k=1 x={x}");
            }
        }
        // k = 3 against the closed form erf(√(x/2)) − √(2x/π) e^{−x/2} at x = 1.
        let erf_half_sqrt2: f64 = 0.682_689_492_137_085_9; // erf(1/√2), P(|N(0,1)| ≤ 1)
        let want = erf_half_sqrt2 - (2.0 / std::f64::consts::PI).sqrt() * (-0.5f64).exp();
        assert!((chi_square_cdf(3, 1.0) - want).abs() < 1e-13);
    }
}
