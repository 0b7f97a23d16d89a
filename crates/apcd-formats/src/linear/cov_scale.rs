//! The optional `cov_scale` of a policy file (docs/derivation.md §8.6): a factor `c` on
//! every covariance `Σ*_t` of the policy, written by a calibration (`apcd tune
//! --calibrate`, `apcd learn --cov-scale`). The file keeps the learned `Σ*_t`; a reader
//! applies `c` ([`apcd::linear::scale_policy_cov`]), so every user of the file — `apcd
//! evaluate`, `apcd rollout --sample`, Python — acts with `c Σ*_t`. A file without it reads
//! as before (`c = 1`). In JSON a top-level number `"cov_scale"`, in `.npz` a float64
//! array `cov_scale` of shape `(1,)`.

use std::path::Path;

use apcd::linear::{scale_mixture_cov, scale_policy_cov};

use super::policy::LoadedPolicy;
use crate::error::{FormatError, Location, Result};

/// The field's name in JSON and the member's in `.npz`.
pub const COV_SCALE_FIELD: &str = "cov_scale";

/// `c` if it is finite and positive, else one line naming the file and the field.
///
/// # Errors
/// [`FormatError::Invalid`] for a NaN, infinite, zero or negative factor.
pub(crate) fn checked(path: &Path, c: f64) -> Result<f64> {
    if c.is_finite() && c > 0.0 {
        Ok(c)
    } else {
        Err(FormatError::invalid(
            path,
            Location::field(COV_SCALE_FIELD),
            format!("must be a finite positive number, found {c}"),
        ))
    }
}

/// The policy with its covariances scaled by the file's `cov_scale` (unchanged without
/// one).
///
/// # Errors
/// A factor that is not finite and positive; a scaled covariance that is no longer
/// positive definite.
pub(crate) fn apply(path: &Path, policy: LoadedPolicy, c: Option<f64>) -> Result<LoadedPolicy> {
    let Some(c) = c else {
        return Ok(policy);
    };
    let c = checked(path, c)?;
    let fail = |e: apcd::Error| {
        FormatError::invalid(path, Location::field(COV_SCALE_FIELD), e.to_string())
    };
    Ok(match policy {
        LoadedPolicy::Natural(p) => LoadedPolicy::Natural(scale_policy_cov(&p, c).map_err(fail)?),
        LoadedPolicy::Vanilla(p) => LoadedPolicy::Vanilla(scale_mixture_cov(&p, c).map_err(fail)?),
    })
}
