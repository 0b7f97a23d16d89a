//! Held-out scores of a learned policy and cross-validation (docs/derivation.md §8.5).

use nalgebra::DVector;

use crate::demos::Demonstrations;
use crate::error::{Error, Result};
use crate::linear::{natural, vanilla, LinearGaussianModel, LinearGaussianPolicy, MixturePolicy};
use crate::policy::Policy;

use super::calibration::{calibrate, CalibrationSettings};
use super::closed_loop::{
    closed_loop_log_likelihood, feature_path, feature_rmse, noise_free_closed_loop, observed_steps,
    posterior_initial_mean,
};
use super::coverage::{coverage, policy_predictive, Coverage};
use super::particle::{particle_log_likelihood_with_progress, ParticleSettings};
use super::tune::{tune, TuneParam, TuneSettings};
use crate::linear::{scale_mixture_cov, scale_policy_cov};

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
    /// rollout of a linear-Gaussian policy) and the demonstration; `None` when the
    /// demonstration has no observed entry (there is nothing to compare).
    pub rmse_mean_path: Option<f64>,
    /// The RMSE of the noise-free closed loop started at `E[x_0 | z_0]`; `None` when the
    /// demonstration has no observed entry.
    pub rmse_from_start: Option<f64>,
    /// The number of steps with at least one observed feature.
    pub steps: usize,
}

/// The averages of a report over scored demonstrations ([`summarize_scores`]).
#[derive(Debug, Clone, PartialEq)]
pub struct ScoreSummary {
    /// `Σ_n log p(Z^n; π) / Σ_n steps_n` over the demonstrations with an observed entry.
    pub mean_log_likelihood_per_step: f64,
    /// The mean of `rmse_from_start` over the demonstrations with an observed entry.
    pub mean_rmse: f64,
    /// The mean of `rmse_mean_path` over the demonstrations with an observed entry.
    pub mean_rmse_mean_path: f64,
    /// How many demonstrations the averages are over.
    pub scored: usize,
    /// The positions (0-based, in the order given) of the demonstrations left out because
    /// none of their entries is observed.
    pub skipped: Vec<usize>,
}

/// The report's averages (docs/derivation.md §8.5) over the demonstrations that have at
/// least one observed entry: `Σ log p / Σ steps`, the mean `rmse_from_start` and the mean
/// `rmse_mean_path`. A demonstration with nothing observed has no RMSE and contributes
/// `log p = 0` over 0 steps; it is left out and listed in [`ScoreSummary::skipped`]
/// (callers say so), instead of making every mean undefined.
///
/// # Errors
/// [`Error::Invalid`] when no demonstration has an observed entry (the report would have
/// nothing in it), or when there are no scores at all.
pub fn summarize_scores<'a>(
    scores: impl IntoIterator<Item = &'a DemoScore>,
) -> Result<ScoreSummary> {
    let mut skipped = Vec::new();
    let (mut ll, mut steps, mut rmse, mut rmse_mean, mut scored) = (0.0, 0usize, 0.0, 0.0, 0usize);
    let mut total = 0usize;
    for (i, s) in scores.into_iter().enumerate() {
        total += 1;
        match (s.steps, s.rmse_from_start, s.rmse_mean_path) {
            (k, Some(from), Some(mean)) if k > 0 => {
                ll += s.log_likelihood;
                steps += k;
                rmse += from;
                rmse_mean += mean;
                scored += 1;
            }
            _ => skipped.push(i),
        }
    }
    if scored == 0 {
        return Err(Error::Invalid {
            what: "demonstrations".into(),
            step: None,
            message: match total {
                0 => "none to score".into(),
                1 => "the only sequence has no observed entry; the report would have nothing in it"
                    .into(),
                _ => format!(
                    "none of the {total} sequences has an observed entry; the report would have nothing in it"
                ),
            },
        });
    }
    let k = scored as f64;
    Ok(ScoreSummary {
        mean_log_likelihood_per_step: ll / steps as f64,
        mean_rmse: rmse / k,
        mean_rmse_mean_path: rmse_mean / k,
        scored,
        skipped,
    })
}

/// The RMSE of the noise-free closed loop from `x0` against demonstration `seq`
/// ([`feature_rmse`] of [`noise_free_closed_loop`]); `None` when nothing of it is observed.
fn rmse_from<P>(
    model: &LinearGaussianModel,
    policy: &P,
    x0: &DVector<f64>,
    demos: &Demonstrations,
    seq: usize,
) -> Option<f64>
where
    P: Policy<State = DVector<f64>, Action = DVector<f64>> + ?Sized,
{
    if observed_steps(demos, seq) == 0 {
        return None;
    }
    let (xs, us) = noise_free_closed_loop(model, policy, x0);
    Some(feature_rmse(&feature_path(model, &xs, &us), demos, seq))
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
    evaluate_with_progress(model, policy, demos, particles, &|_, _| {})
}

/// The units of work of [`evaluate_with_progress`] on `demos`: one per demonstration for
/// a linear-Gaussian policy, one per particle-filter replica (`R` per demonstration) for
/// a mixture.
pub fn evaluation_units(policy: EvalPolicy<'_>, demos: usize, particles: ParticleSettings) -> u64 {
    match policy {
        EvalPolicy::Linear(_) => demos as u64,
        EvalPolicy::Mixture(_) => demos as u64 * particles.replicas as u64,
    }
}

/// [`evaluate`], calling `progress(done, total)` as the work advances (for a caller's
/// progress report; the library prints nothing): after each demonstration for a
/// linear-Gaussian policy, after each particle-filter replica for a mixture, with
/// `total` = [`evaluation_units`]. The scores are the same.
///
/// # Errors
/// As [`evaluate`].
pub fn evaluate_with_progress(
    model: &LinearGaussianModel,
    policy: EvalPolicy<'_>,
    demos: &Demonstrations,
    particles: ParticleSettings,
    progress: &dyn Fn(u64, u64),
) -> Result<Vec<DemoScore>> {
    demos.check_fits(model.feature_dim(), model.horizon())?;
    let m0 = &model.params().initial.mean;
    let total = evaluation_units(policy, demos.len(), particles);
    let done = std::cell::Cell::new(0u64);
    let tick = || {
        done.set(done.get() + 1);
        progress(done.get(), total);
    };
    (0..demos.len())
        .map(|n| {
            let start = posterior_initial_mean(model, demos, n)?;
            let (ll, se, mean, from) = match policy {
                EvalPolicy::Linear(p) => {
                    let scores = (
                        closed_loop_log_likelihood(model, p, demos, n)?,
                        0.0,
                        rmse_from(model, p, m0, demos, n),
                        rmse_from(model, p, &start, demos, n),
                    );
                    tick();
                    scores
                }
                EvalPolicy::Mixture(p) => {
                    let est = particle_log_likelihood_with_progress(
                        model, p, demos, n, particles, &tick,
                    )?;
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
    /// The calibration run on each fold's training demonstrations instead of `tune`
    /// (docs/derivation.md §8.6; `None`: no calibration). Its method should be `method`.
    pub calibrate: Option<CalibrationSettings>,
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
    /// Its coverage by the closed loop's predictive ellipses (docs/derivation.md §8.7).
    pub coverage: Coverage,
}

/// Cross-validation (docs/derivation.md §8.5): for each fold, tune the named scalars on
/// the other folds' demonstrations (or calibrate on them, §8.6), learn the APCD from them
/// (its covariance scaled by the calibrated `cov_scale`), and score the fold's
/// demonstrations with [`evaluate`] and [`coverage`] (§8.7). Returns one entry per
/// demonstration, in order.
///
/// # Errors
/// Fewer than 2 demonstrations, `K < 2` or `K > N`; any tuning, learning or scoring error
/// (naming the fold).
pub fn cross_validate(
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    settings: &CvSettings,
) -> Result<Vec<HeldOut>> {
    cross_validate_with_progress(model, demos, settings, &|_, _| {})
}

/// [`cross_validate`], calling `progress(done, K)` after each of the `K` folds (for a
/// caller's progress report; the library prints nothing). The scores are the same.
///
/// # Errors
/// As [`cross_validate`].
pub fn cross_validate_with_progress(
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    settings: &CvSettings,
    progress: &dyn Fn(u64, u64),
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
        // Only the fold's training demonstrations reach the tuning or the calibration.
        let (fold_model, tuned, cov_scale) = if let Some(cal) = &settings.calibrate {
            let c = calibrate(model, &train_demos, cal).map_err(fold_err)?;
            let values = c.values();
            (c.model, values, c.cov_scale)
        } else if settings.tune.is_empty() {
            (model.clone(), Vec::new(), 1.0)
        } else {
            let r = tune(model, &train_demos, &settings.tune, &settings.tune_settings)
                .map_err(fold_err)?;
            (r.model, r.values, 1.0)
        };
        let score_with = |policy: EvalPolicy<'_>| -> Result<(Vec<DemoScore>, Vec<Coverage>)> {
            let scores = evaluate(&fold_model, policy, &test_demos, settings.particles)?;
            let predictive = policy_predictive(&fold_model, policy, settings.particles)?;
            let covered = (0..test_demos.len())
                .map(|n| coverage(&predictive, &test_demos, n))
                .collect::<Result<Vec<_>>>()?;
            Ok((scores, covered))
        };
        let (scores, covered) = match settings.method {
            Method::Natural => {
                let sol = natural(&fold_model, &train_demos).map_err(fold_err)?;
                let p = scale_policy_cov(&sol.policy, cov_scale).map_err(fold_err)?;
                score_with(EvalPolicy::Linear(&p))
            }
            Method::Vanilla => {
                let sol = vanilla(&fold_model, &train_demos).map_err(fold_err)?;
                let p = scale_mixture_cov(&sol.policy, cov_scale).map_err(fold_err)?;
                score_with(EvalPolicy::Mixture(&p))
            }
        }
        .map_err(fold_err)?;
        for ((&demo, score), coverage) in test.iter().zip(scores).zip(covered) {
            out[demo] = Some(HeldOut {
                demo,
                fold,
                tuned: tuned.clone(),
                score,
                coverage,
            });
        }
        progress(fold as u64 + 1, k as u64);
    }
    Ok(out
        .into_iter()
        .map(|h| h.expect("every demonstration is in a fold"))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::{summarize_scores, DemoScore};

    fn score(ll: f64, rmse: Option<(f64, f64)>, steps: usize) -> DemoScore {
        DemoScore {
            log_likelihood: ll,
            log_likelihood_se: 0.0,
            rmse_mean_path: rmse.map(|r| r.0),
            rmse_from_start: rmse.map(|r| r.1),
            steps,
        }
    }

    #[test]
    fn the_means_leave_out_sequences_with_nothing_observed() {
        let scores = [
            score(-3.0, Some((1.0, 0.5)), 2),
            score(0.0, None, 0),
            score(-9.0, Some((3.0, 1.5)), 4),
        ];
        let s = summarize_scores(&scores).unwrap();
        // (-3 - 9) / (2 + 4); (0.5 + 1.5) / 2; (1 + 3) / 2.
        assert_eq!(s.mean_log_likelihood_per_step, -2.0);
        assert_eq!(s.mean_rmse, 1.0);
        assert_eq!(s.mean_rmse_mean_path, 2.0);
        assert_eq!((s.scored, s.skipped), (2, vec![1]));
    }

    #[test]
    fn a_summary_with_nothing_observed_is_an_error() {
        let e = summarize_scores(&[score(0.0, None, 0), score(0.0, None, 0)]).unwrap_err();
        assert!(e.to_string().contains("none of the 2 sequences"), "{e}");
        assert!(summarize_scores(&[]).is_err());
    }
}
