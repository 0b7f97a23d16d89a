//! Calibrated policies: a learned policy with its action covariance scaled by a factor
//! `c`, `Σ_t ← c Σ_t` (for a V-APCD mixture every component's; docs/derivation.md §8.6).
//! The means — the gains, offsets and, for a mixture, the weights — are unchanged, so the
//! noise-free closed loop (the path) is the same; only the closed loop's spread changes.

use crate::error::{Error, Num, Result};

use super::{LinearGaussianPolicy, LinearGaussianStep, MixturePolicy, VanillaComponent};

/// The name of the factor in files, reports and messages.
pub const COV_SCALE: &str = "cov_scale";

/// `c` itself if it is finite and positive, else an error naming [`COV_SCALE`].
///
/// # Errors
/// [`Error::Invalid`] for a NaN, infinite, zero or negative factor.
pub fn check_cov_scale(c: f64) -> Result<f64> {
    if c.is_finite() && c > 0.0 {
        Ok(c)
    } else {
        Err(Error::Invalid {
            what: COV_SCALE.into(),
            step: None,
            message: format!("must be finite and positive, found {}", Num(c)),
        })
    }
}

/// `π_t(u|x) = N(u; K_t x + k_t, c Σ_t)` from `N(u; K_t x + k_t, Σ_t)` (docs/derivation.md
/// §8.6): every step's covariance multiplied by `c` and factorised again by the routine
/// of [`LinearGaussianStep::new`], so a policy file read back with its `cov_scale` draws
/// the same actions, bit for bit, as the policy scaled in memory. `c = 1` returns the
/// policy unchanged.
///
/// # Errors
/// A factor that is not finite and positive; a scaled covariance that is no longer
/// positive definite (an overflow at a huge `c`), naming the step.
pub fn scale_policy_cov(policy: &LinearGaussianPolicy, c: f64) -> Result<LinearGaussianPolicy> {
    check_cov_scale(c)?;
    if c == 1.0 {
        return Ok(policy.clone());
    }
    let steps = (0..=policy.horizon())
        .map(|t| {
            LinearGaussianStep::new(
                policy.gain(t).into_owned(),
                policy.offset(t).into_owned(),
                policy.cov(t) * c,
            )
            .ok_or_else(|| Error::not_pd(format!("{COV_SCALE} · policy cov"), Some(t)))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(LinearGaussianPolicy::new(steps))
}

/// The V-APCD mixture with every component's covariance scaled by `c`
/// ([`scale_policy_cov`]); the components' marginals, hence the weights `w_{n,t}(x)` and
/// the mean action, are unchanged. `c = 1` returns the mixture unchanged.
///
/// # Errors
/// As [`scale_policy_cov`].
pub fn scale_mixture_cov(policy: &MixturePolicy, c: f64) -> Result<MixturePolicy> {
    check_cov_scale(c)?;
    if c == 1.0 {
        return Ok(policy.clone());
    }
    let components = policy
        .components()
        .iter()
        .map(|p| {
            let comp: &VanillaComponent = p.component();
            Ok(VanillaComponent {
                policy: scale_policy_cov(&comp.policy, c)?,
                value: comp.value.clone(),
                marginals: comp.marginals.clone(),
                log_likelihood: comp.log_likelihood,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(MixturePolicy::new(components))
}
