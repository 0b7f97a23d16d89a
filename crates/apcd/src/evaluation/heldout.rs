//! Tuning by held-out likelihood (docs/derivation.md §8.6): the closed-loop log-likelihood
//! of each training demonstration under the policy learned from the others (inner
//! leave-one-out or `K` folds), summed, maximised over log-scale scalars of the model and
//! the policy's covariance factor `cov_scale`.

use std::cell::RefCell;

use crate::demos::Demonstrations;
use crate::error::{Error, Result};
use crate::linear::{
    natural, scale_mixture_cov, scale_policy_cov, vanilla, LinearGaussianModel,
    LinearGaussianPolicy, MixturePolicy,
};

use super::closed_loop::{closed_loop_log_likelihood, observed_steps};
use super::cv::Method;
use super::particle::{particle_log_likelihood, ParticleSettings};
use super::tune::{check_params, model_at, search, TuneParam, TuneSettings};

/// How the held-out objective splits and scores the demonstrations.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HeldOutSettings {
    /// The APCD learned from each fold's training demonstrations.
    pub method: Method,
    /// `K` folds (`None`: leave-one-out, `K = N`); demonstration `n` is in fold `n mod K`.
    pub folds: Option<usize>,
    /// The particle filter of V-APCD scores (seeded: the same draws at every point of the
    /// search, so the objective is a smooth function of the scalars up to resampling).
    pub particles: ParticleSettings,
}

/// A policy learned on one fold's training demonstrations, before scaling.
#[derive(Debug, Clone)]
pub enum FoldPolicy {
    /// N-APCD.
    Linear(LinearGaussianPolicy),
    /// V-APCD.
    Mixture(MixturePolicy),
}

/// The folds of `N` demonstrations: fold `f` holds the demonstrations `n` with
/// `n mod K = f` (`K = N` without `folds`), as `apcd cv` splits them.
///
/// # Errors
/// Fewer than 2 demonstrations, `K < 2` or `K > N`.
pub fn folds_of(n: usize, folds: Option<usize>) -> Result<Vec<Vec<usize>>> {
    let k = folds.unwrap_or(n);
    if n < 2 || k < 2 || k > n {
        return Err(Error::Invalid {
            what: "held-out folds".into(),
            step: None,
            message: format!(
                "needs 2 <= folds <= demonstrations, found {k} folds and {n} demonstrations"
            ),
        });
    }
    Ok((0..k)
        .map(|f| (0..n).filter(|i| i % k == f).collect())
        .collect())
}

/// The complement of `test` in `0..n`.
fn training(n: usize, test: &[usize]) -> Vec<usize> {
    (0..n).filter(|i| !test.contains(i)).collect()
}

/// The APCD of `method` learned from `train` on `model`, unscaled.
///
/// # Errors
/// As [`natural`] or [`vanilla`].
pub fn learn_fold(
    model: &LinearGaussianModel,
    train: &Demonstrations,
    method: Method,
) -> Result<FoldPolicy> {
    Ok(match method {
        Method::Natural => FoldPolicy::Linear(natural(model, train)?.policy),
        Method::Vanilla => FoldPolicy::Mixture(vanilla(model, train)?.policy),
    })
}

/// `Σ_{n ∈ test} log p(Z^n; π_c)`: the closed-loop log-likelihood of the demonstrations
/// `test` (indices into `demos`) under `policy` with its covariance scaled by `c`
/// (docs/derivation.md §8.6): exact (§8.1) for N-APCD, the particle estimate (§8.4, the
/// demonstration's index in `demos` choosing its streams) for V-APCD.
///
/// # Errors
/// A factor that is not finite and positive; a failing filter.
pub fn score_fold(
    model: &LinearGaussianModel,
    policy: &FoldPolicy,
    cov_scale: f64,
    demos: &Demonstrations,
    test: &[usize],
    particles: ParticleSettings,
) -> Result<f64> {
    let mut total = 0.0;
    match policy {
        FoldPolicy::Linear(p) => {
            let p = scale_policy_cov(p, cov_scale)?;
            for &n in test {
                total += closed_loop_log_likelihood(model, &p, demos, n)?;
            }
        }
        FoldPolicy::Mixture(p) => {
            let p = scale_mixture_cov(p, cov_scale)?;
            for &n in test {
                total += particle_log_likelihood(model, &p, demos, n, particles)?.log_likelihood;
            }
        }
    }
    Ok(total)
}

/// The held-out objective (docs/derivation.md §8.6):
/// `L(θ) = Σ_f Σ_{n ∈ f} log p(Z^n; π_{θ, −f})`, with `π_{θ, −f}` the APCD learned from the
/// demonstrations outside fold `f` in the model with the model scalars of `values` set
/// ([`super::apply_params`]), its covariance scaled by `cov_scale` (1 when not named).
///
/// # Errors
/// A value that is not finite and positive; fewer than 2 demonstrations or a bad fold
/// count; any learning or scoring error.
pub fn heldout_log_likelihood(
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    values: &[(TuneParam, f64)],
    settings: &HeldOutSettings,
) -> Result<f64> {
    demos.check_fits(model.feature_dim(), model.horizon())?;
    let folds = folds_of(demos.len(), settings.folds)?;
    let tuned = super::tune::apply_params(model.params(), values)?;
    let c = values
        .iter()
        .find(|(p, _)| p.is_policy_scalar())
        .map_or(1.0, |v| v.1);
    let mut total = 0.0;
    for test in &folds {
        let train = demos.select(&training(demos.len(), test))?;
        let policy = learn_fold(&tuned, &train, settings.method)?;
        total += score_fold(&tuned, &policy, c, demos, test, settings.particles)?;
    }
    Ok(total)
}

/// The result of [`tune_heldout`].
#[derive(Debug, Clone)]
pub struct HeldOutTuneResult {
    /// The value of every tuned parameter (not its logarithm), in the order asked for,
    /// the flat ones left out.
    pub values: Vec<(TuneParam, f64)>,
    /// The held-out objective `L(θ)` at the tuned values.
    pub log_likelihood: f64,
    /// `Σ_n` (steps of demonstration `n` with an observed entry): `L / steps` is the
    /// held-out log-likelihood per step.
    pub steps: usize,
    /// The parameters whose optimum lies at an end of the search range.
    pub at_bound: Vec<TuneParam>,
    /// The parameters the objective does not depend on (not tuned).
    pub flat: Vec<TuneParam>,
    /// Directions in `log10` along which the objective hardly changes (as
    /// [`super::TuneResult::ridges`]).
    pub ridges: Vec<Vec<(TuneParam, f64)>>,
    /// The number of objective evaluations.
    pub evaluations: usize,
    /// The model with the tuned model scalars.
    pub model: LinearGaussianModel,
    /// The tuned `cov_scale` (1 when it is not tuned or flat): the learned policy's
    /// covariance is to be multiplied by it.
    pub cov_scale: f64,
}

/// Maximises the held-out objective [`heldout_log_likelihood`] over the named scalars on
/// a `log10` scale with the search of [`super::tune`] (docs/derivation.md §8.3, §8.6). The
/// policies of the folds are learned once per value of the model scalars and only
/// rescaled along `cov_scale`, so tuning `cov_scale` alone learns each fold once.
///
/// # Errors
/// No parameter or one named twice; fewer than 2 demonstrations or a bad fold count;
/// demonstrations that do not fit; no finite objective anywhere in the search range.
pub fn tune_heldout(
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    params: &[TuneParam],
    settings: &TuneSettings,
    heldout: &HeldOutSettings,
) -> Result<HeldOutTuneResult> {
    demos.check_fits(model.feature_dim(), model.horizon())?;
    check_params(params)?;
    let folds = folds_of(demos.len(), heldout.folds)?;
    let trains = folds
        .iter()
        .map(|test| demos.select(&training(demos.len(), test)))
        .collect::<Result<Vec<_>>>()?;
    let base = model.params();
    let model_params: Vec<(usize, TuneParam)> = params
        .iter()
        .copied()
        .enumerate()
        .filter(|(_, p)| !p.is_policy_scalar())
        .collect();
    let scale_at = params.iter().position(|p| p.is_policy_scalar());
    // The fold policies at the last model point (its log10 values' bits).
    type Learned = (Vec<u64>, Option<(LinearGaussianModel, Vec<FoldPolicy>)>);
    let cache: RefCell<Option<Learned>> = RefCell::new(None);
    let mut eval = |x: &[f64]| -> f64 {
        let key: Vec<u64> = model_params.iter().map(|&(k, _)| x[k].to_bits()).collect();
        let fresh = cache.borrow().as_ref().is_none_or(|(k, _)| *k != key);
        if fresh {
            let mp: Vec<TuneParam> = model_params.iter().map(|&(_, p)| p).collect();
            let mx: Vec<f64> = model_params.iter().map(|&(k, _)| x[k]).collect();
            let learned = model_at(base, &mp, &mx).ok().and_then(|m| {
                trains
                    .iter()
                    .map(|t| learn_fold(&m, t, heldout.method))
                    .collect::<Result<Vec<_>>>()
                    .ok()
                    .map(|ps| (m, ps))
            });
            *cache.borrow_mut() = Some((key, learned));
        }
        let c = scale_at.map_or(1.0, |k| 10f64.powf(x[k]));
        let guard = cache.borrow();
        let Some((_, Some((m, policies)))) = guard.as_ref() else {
            return f64::NEG_INFINITY;
        };
        let mut total = 0.0;
        for (test, policy) in folds.iter().zip(policies) {
            match score_fold(m, policy, c, demos, test, heldout.particles) {
                Ok(v) => total += v,
                Err(_) => return f64::NEG_INFINITY,
            }
        }
        if total.is_nan() {
            f64::NEG_INFINITY
        } else {
            total
        }
    };
    let r = search(base, params, settings, &mut eval)?;
    let cov_scale = r
        .values
        .iter()
        .find(|(p, _)| p.is_policy_scalar())
        .map_or(1.0, |v| v.1);
    Ok(HeldOutTuneResult {
        values: r.values,
        log_likelihood: r.log_evidence,
        steps: (0..demos.len()).map(|n| observed_steps(demos, n)).sum(),
        at_bound: r.at_bound,
        flat: r.flat,
        ridges: r.ridges,
        evaluations: r.evaluations,
        model: r.model,
        cov_scale,
    })
}
