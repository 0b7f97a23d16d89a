//! Evaluating and tuning learned policies on demonstrations (docs/derivation.md §8).
//!
//! - [`closed_loop`]: the exact `log p(Z; π)` of a demonstration under the closed loop of a
//!   linear-Gaussian policy (a Kalman filter on the augmented `ξ_t = (x_t, u_t)`, missing
//!   entries marginalised), the prior evidence `log p(Z)` (the same filter under `ρ`), the
//!   posterior mean of `x_0` given the first features, and noise-free closed loops;
//! - [`particle`]: a seeded bootstrap particle-filter estimate of `log p(Z; π)` with its
//!   standard error, for any policy (V-APCD mixtures);
//! - [`path_metrics`]: DTW, discrete Fréchet and swept-area distances between an executed
//!   path and a demonstration (docs/path_metrics.md); [`path_scores`](mod@path_scores):
//!   them per demonstration with missing entries, and the executed paths of `apcd evaluate`;
//! - [`tune`](mod@tune): maximising `Σ_n log p(Z^n)` over log-scale scalars (`σ²`, factors on `R_t`
//!   and `Q_t`);
//! - [`heldout`]: maximising the held-out likelihood of the training demonstrations (inner
//!   leave-one-out or `K` folds) over the same scalars and the policy's `cov_scale`;
//! - [`calibration`]: the calibration recommended for recorded demonstrations;
//! - [`coverage`]: the share of held-out feature points inside the closed loop's `1σ` and
//!   `2σ` predictive ellipses;
//! - [`nonlinear`](mod@nonlinear): the same scores for a policy acting in a nonlinear
//!   model (docs/nonlinear.md §9.10) and its cross-validation;
//! - [`cv`]: held-out scores of a learned policy and leave-one-out / K-fold
//!   cross-validation with tuning inside each fold.

pub mod calibration;
pub mod closed_loop;
pub mod coverage;
pub mod cv;
pub mod heldout;
pub mod nonlinear;
pub mod particle;
pub mod path_metrics;
pub mod path_scores;
pub mod tune;

pub use calibration::{
    calibrate, Calibration, CalibrationSettings, CALIBRATION_COV_SCALE_RANGE, CALIBRATION_TOLERANCE,
};
pub use closed_loop::{
    closed_loop_log_likelihood, feature_path, feature_rmse, log_evidence, noise_free_closed_loop,
    observed_steps, posterior_initial_mean, prior_policy,
};
pub use coverage::{
    chi_square_cdf, coverage, feature_predictive, policy_predictive, sampled_feature_predictive,
    summarize_coverage, Coverage, FeaturePredictive,
};
pub use cv::{
    cross_validate, cross_validate_with_progress, evaluate, evaluate_with_progress,
    evaluation_units, summarize_scores, CvSettings, DemoScore, EvalPolicy, HeldOut, Method,
    ScoreSummary,
};
pub use heldout::{
    folds_of, heldout_log_likelihood, learn_fold, score_fold, tune_heldout, FoldPolicy,
    HeldOutSettings, HeldOutTuneResult,
};
pub use nonlinear::{
    cross_validate_nonlinear, evaluate_nonlinear, evaluate_nonlinear_with_progress,
    initial_state_map, nonlinear_closed_loop, nonlinear_feature_path,
    nonlinear_particle_log_likelihood, NonlinearHeldOut,
};
pub use particle::{
    particle_log_likelihood, particle_log_likelihood_with_progress, ParticleEstimate,
    ParticleSettings,
};
pub use path_metrics::{dtw, frechet, swept_area};
pub use path_scores::{executed_path, path_scores, summarize_path_scores, PathScores, PathSummary};
pub use tune::{
    apply_params, tune, EvidenceCache, TuneParam, TuneResult, TuneSettings, IDENTIFIED,
};
