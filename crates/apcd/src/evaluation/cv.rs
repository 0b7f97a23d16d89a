//! Held-out scores of a learned policy and cross-validation (docs/derivation.md §8.5).

use nalgebra::DVector;

use crate::demos::Demonstrations;
use crate::error::{Error, Result};
use crate::linear::{natural, vanilla, LinearGaussianModel, LinearGaussianPolicy, MixturePolicy};
use crate::policy::Policy;

use super::closed_loop::{
    closed_loop_log_likelihood, feature_path, feature_rmse, noise_free_closed_loop, observed_steps,
    posterior_initial_mean,
};
use super::particle::{particle_log_likelihood, ParticleSettings};
use super::tune::{tune, TuneParam, TuneSettings};

/// A learned policy to evaluate.
#[derive(Debug, Clone, Copy)]
pub enum EvalPolicy<'a> {
    /// A linear-Gaussian policy (N-APCD): `log p(Z; π)` is exact.
    Linear(&'a LinearGaussianPolicy),
    /// A V-APCD mixture: `log p(Z; π)` by the particle filter.
    Mixture(&'a MixturePolicy),
}

/// The scores of one demonstration.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoScore {
    /// `log p(Z; π)` (exact, or the particle estimate).
    pub log_likelihood: f64,
    /// Its standard error (0 when exact).
    pub log_likelihood_se: f64,
    /// The RMSE between the features of the noise-free closed loop from `m_0` (the mean
    /// rollout of a linear-Gaussian policy) and the demonstration.
    pub rmse_mean_path: f64,
    /// The RMSE of the noise-free closed loop started at `E[x_0 | z_0]`.
    pub rmse_from_start: f64,
    /// The number of steps with at least one observed feature.
    pub steps: usize,
}

fn rmse_from<P>(
    model: &LinearGaussianModel,
    policy: &P,
    x0: &DVector<f64>,
    demos: &Demonstrations,
    seq: usize,
) -> f64
where
    P: Policy<State = DVector<f64>, Action = DVector<f64>> + ?Sized,
{
    let (xs, us) = noise_free_closed_loop(model, policy, x0);
    feature_rmse(&feature_path(model, &xs, &us), demos, seq)
}

/// Scores every demonstration under a learned policy (docs/derivation.md §8.5): its
/// closed-loop log-likelihood, the RMSE of the mean path and the RMSE of the noise-free
/// closed loop from the posterior mean of `x_0` given its first features.
///
/// # Errors
/// Demonstrations or a policy that do not fit the model; a failing filter.
pub fn evaluate(
    model: &LinearGaussianModel,
    policy: EvalPolicy<'_>,
    demos: &Demonstrations,
    particles: ParticleSettings,
) -> Result<Vec<DemoScore>> {
    demos.check_fits(model.feature_dim(), model.horizon())?;
    let m0 = &model.params().initial.mean;
    (0..demos.len())
        .map(|n| {
            let start = posterior_initial_mean(model, demos, n)?;
            let (ll, se, mean, from) = match policy {
                EvalPolicy::Linear(p) => (
                    closed_loop_log_likelihood(model, p, demos, n)?,
                    0.0,
                    rmse_from(model, p, m0, demos, n),
                    rmse_from(model, p, &start, demos, n),
                ),
                EvalPolicy::Mixture(p) => {
                    let est = particle_log_likelihood(model, p, demos, n, particles)?;
                    (
                        est.log_likelihood,
                        est.standard_error,
                        rmse_from(model, p, m0, demos, n),
                        rmse_from(model, p, &start, demos, n),
                    )
                }
            };
            Ok(DemoScore {
                log_likelihood: ll,
                log_likelihood_se: se,
                rmse_mean_path: mean,
                rmse_from_start: from,
                steps: observed_steps(demos, n),
            })
        })
        .collect()
}

/// Which APCD to learn in each fold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// N-APCD.
    Natural,
    /// V-APCD.
    Vanilla,
}

/// Cross-validation settings.
#[derive(Debug, Clone, PartialEq)]
pub struct CvSettings {
    /// The APCD learned on each fold's training demonstrations.
    pub method: Method,
    /// Scalars tuned by evidence on each fold's training demonstrations (none: the
    /// model's values).
    pub tune: Vec<TuneParam>,
    /// The search of the tuning.
    pub tune_settings: TuneSettings,
    /// `K` folds (`None`: leave-one-out, `K = N`). Demonstration `n` is in fold `n mod K`.
    pub folds: Option<usize>,
    /// The particle filter of V-APCD scores.
    pub particles: ParticleSettings,
}

/// One held-out demonstration's scores in cross-validation.
#[derive(Debug, Clone, PartialEq)]
pub struct HeldOut {
    /// The demonstration (0-based).
    pub demo: usize,
    /// Its fold.
    pub fold: usize,
    /// The values tuned on the fold's training demonstrations.
    pub tuned: Vec<(TuneParam, f64)>,
    /// The scores under the policy learned without it.
    pub score: DemoScore,
}

/// Cross-validation (docs/derivation.md §8.5): for each fold, tune the named scalars on
/// the other folds' demonstrations, learn the APCD from them, and score the fold's
/// demonstrations with [`evaluate`]. Returns one entry per demonstration, in order.
///
/// # Errors
/// Fewer than 2 demonstrations, `K < 2` or `K > N`; any tuning, learning or scoring error
/// (naming the fold).
pub fn cross_validate(
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    settings: &CvSettings,
) -> Result<Vec<HeldOut>> {
    demos.check_fits(model.feature_dim(), model.horizon())?;
    let n = demos.len();
    let k = settings.folds.unwrap_or(n);
    if n < 2 || k < 2 || k > n {
        return Err(Error::Invalid {
            what: "cross-validation".into(),
            step: None,
            message: format!(
                "needs 2 <= folds <= demonstrations, found {k} folds and {n} demonstrations"
            ),
        });
    }
    let in_fold = |f: usize| -> Vec<usize> { (0..n).filter(|i| i % k == f).collect() };
    let mut out: Vec<Option<HeldOut>> = vec![None; n];
    for fold in 0..k {
        let test = in_fold(fold);
        let train: Vec<usize> = (0..n).filter(|i| i % k != fold).collect();
        let train_demos = demos.select(&train)?;
        let test_demos = demos.select(&test)?;
        let fold_err = |e: Error| match e {
            Error::Invalid {
                what,
                step,
                message,
            } => Error::Invalid {
                what: format!("fold {fold}: {what}"),
                step,
                message,
            },
            Error::NotPositiveDefinite { what, step } => Error::NotPositiveDefinite {
                what: format!("fold {fold}: {what}"),
                step,
            },
            Error::Overflow { what, step, cause } => Error::Overflow {
                what: format!("fold {fold}: {what}"),
                step,
                cause,
            },
            e => e,
        };
        let (fold_model, tuned) = if settings.tune.is_empty() {
            (model.clone(), Vec::new())
        } else {
            let r = tune(model, &train_demos, &settings.tune, &settings.tune_settings)
                .map_err(fold_err)?;
            (r.model, r.values)
        };
        let scores = match settings.method {
            Method::Natural => {
                let sol = natural(&fold_model, &train_demos).map_err(fold_err)?;
                evaluate(
                    &fold_model,
                    EvalPolicy::Linear(&sol.policy),
                    &test_demos,
                    settings.particles,
                )
            }
            Method::Vanilla => {
                let sol = vanilla(&fold_model, &train_demos).map_err(fold_err)?;
                evaluate(
                    &fold_model,
                    EvalPolicy::Mixture(&sol.policy),
                    &test_demos,
                    settings.particles,
                )
            }
        }
        .map_err(fold_err)?;
        for (&demo, score) in test.iter().zip(scores) {
            out[demo] = Some(HeldOut {
                demo,
                fold,
                tuned: tuned.clone(),
                score,
            });
        }
    }
    Ok(out
        .into_iter()
        .map(|h| h.expect("every demonstration is in a fold"))
        .collect())
}
