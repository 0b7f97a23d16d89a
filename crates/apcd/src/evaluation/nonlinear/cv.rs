//! Cross-validation of learning in a nonlinear model (docs/nonlinear.md §9.10): both
//! APCDs by iterated linearisation on the other folds, scored on the held-out fold.

use crate::demos::Demonstrations;
use crate::error::{Error, Result};
use crate::evaluation::cv::{CvSettings, DemoScore, EvalPolicy, Method};
use crate::nonlinear::{natural, vanilla, IterationOptions, NonlinearModel};

use super::scores::evaluate_nonlinear;

/// One held-out demonstration of [`cross_validate_nonlinear`]: its scores and how the
/// learning of its fold went (nothing is tuned).
#[derive(Debug, Clone, PartialEq)]
pub struct NonlinearHeldOut {
    /// The demonstration (0-based).
    pub demo: usize,
    /// Its fold.
    pub fold: usize,
    /// The scores under the policy learned without it.
    pub score: DemoScore,
    /// The linearised solves of the fold's learning (V-APCD: the most of any component).
    pub iterations: usize,
    /// Whether the fold's learning converged (V-APCD: every component).
    pub converged: bool,
}

/// `e` with `fold k: ` before the quantity it names.
fn in_fold(fold: usize, e: Error) -> Error {
    let name = |what: String| format!("fold {fold}: {what}");
    match e {
        Error::Invalid {
            what,
            step,
            message,
        } => Error::Invalid {
            what: name(what),
            step,
            message,
        },
        Error::NotPositiveDefinite { what, step } => Error::NotPositiveDefinite {
            what: name(what),
            step,
        },
        Error::NotFinite { what, step } => Error::NotFinite {
            what: name(what),
            step,
        },
        e => e,
    }
}

/// Cross-validation in a nonlinear model (docs/nonlinear.md §9.10): for each fold
/// (leave-one-out, or demonstration `n` in fold `n mod K`), learn the `settings.method`
/// APCD from the other folds' demonstrations by iterated linearisation with `options`,
/// and score the fold's demonstrations with [`evaluate_nonlinear`] (particle settings of
/// `settings`). `progress(done, K)` is called after each fold. Nothing is tuned: the
/// evidence of a nonlinear model has no closed form, so `settings.tune` must be empty.
///
/// # Errors
/// A non-empty `settings.tune`; fewer than 2 demonstrations, `K < 2` or `K > N`; any
/// learning or scoring error (naming the fold).
pub fn cross_validate_nonlinear(
    model: &NonlinearModel,
    demos: &Demonstrations,
    settings: &CvSettings,
    options: &IterationOptions,
    progress: &dyn Fn(u64, u64),
) -> Result<Vec<NonlinearHeldOut>> {
    demos.check_fits(model.feature_dim(), model.horizon())?;
    if !settings.tune.is_empty() {
        return Err(Error::Invalid {
            what: "cross-validation".into(),
            step: None,
            message: "tuning is for linear-Gaussian models only (a nonlinear model's evidence has no closed form)".into(),
        });
    }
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
    let mut out: Vec<Option<NonlinearHeldOut>> = vec![None; n];
    for fold in 0..k {
        let test: Vec<usize> = (0..n).filter(|i| i % k == fold).collect();
        let train: Vec<usize> = (0..n).filter(|i| i % k != fold).collect();
        let train_demos = demos.select(&train)?;
        let test_demos = demos.select(&test)?;
        let (scores, iterations, converged) = match settings.method {
            Method::Natural => {
                let sol = natural(model, &train_demos, options).map_err(|e| in_fold(fold, e))?;
                let s = evaluate_nonlinear(
                    model,
                    EvalPolicy::Linear(&sol.policy),
                    &test_demos,
                    settings.particles,
                );
                (s, sol.iteration.iterations, sol.iteration.converged)
            }
            Method::Vanilla => {
                let sol = vanilla(model, &train_demos, options).map_err(|e| in_fold(fold, e))?;
                let iterations = sol
                    .components()
                    .iter()
                    .map(|c| c.iteration.iterations)
                    .max()
                    .unwrap_or(0);
                let s = evaluate_nonlinear(
                    model,
                    EvalPolicy::Mixture(&sol.policy),
                    &test_demos,
                    settings.particles,
                );
                (s, iterations, sol.converged())
            }
        };
        let scores = scores.map_err(|e| in_fold(fold, e))?;
        for (&demo, score) in test.iter().zip(scores) {
            out[demo] = Some(NonlinearHeldOut {
                demo,
                fold,
                score,
                iterations,
                converged,
            });
        }
        progress(fold as u64 + 1, k as u64);
    }
    Ok(out
        .into_iter()
        .map(|h| h.expect("every demonstration is in a fold"))
        .collect())
}
