//! The calibration recommended for recorded demonstrations (docs/derivation.md §8.6):
//! `σ²` by the evidence, then the policy's covariance factor `cov_scale` by the held-out
//! likelihood of the training demonstrations.

use crate::demos::Demonstrations;
use crate::error::Result;
use crate::linear::LinearGaussianModel;

use super::cv::Method;
use super::heldout::{tune_heldout, HeldOutSettings, HeldOutTuneResult};
use super::particle::ParticleSettings;
use super::tune::{tune, TuneParam, TuneResult, TuneSettings};

/// The `log10` range of `cov_scale` searched by the recommended calibration: `[10⁻², 10⁶]`.
pub const CALIBRATION_COV_SCALE_RANGE: (f64, f64) = (-2.0, 6.0);

/// The golden-section tolerance of the calibration's held-out search, in `log10`
/// (a factor of 1.02: finer than the objective's resolution with the particle filter).
pub const CALIBRATION_TOLERANCE: f64 = 1e-2;

/// What [`calibrate`] tunes and how it scores.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationSettings {
    /// The held-out objective's method, folds and particle filter.
    pub heldout: HeldOutSettings,
    /// The search of `σ²` by the evidence (`None`: `σ²` is left as the model has it).
    pub sigma2: Option<TuneSettings>,
    /// The search of `cov_scale` by the held-out objective.
    pub cov_scale: TuneSettings,
}

impl CalibrationSettings {
    /// The recommended calibration (docs/derivation.md §8.6): `σ²` by the evidence over
    /// its default range, then `cov_scale` in [`CALIBRATION_COV_SCALE_RANGE`] by inner
    /// leave-one-out (or `folds`) with tolerance [`CALIBRATION_TOLERANCE`].
    pub fn recommended(method: Method, folds: Option<usize>, particles: ParticleSettings) -> Self {
        let (lo, hi) = CALIBRATION_COV_SCALE_RANGE;
        Self {
            heldout: HeldOutSettings {
                method,
                folds,
                particles,
            },
            sigma2: Some(TuneSettings::default()),
            cov_scale: TuneSettings {
                tolerance: CALIBRATION_TOLERANCE,
                ranges: vec![(TuneParam::CovScale, lo, hi)],
                ..TuneSettings::default()
            },
        }
    }
}

/// The result of [`calibrate`].
#[derive(Debug, Clone)]
pub struct Calibration {
    /// The evidence search of `σ²` (`None` when not asked for).
    pub sigma2: Option<TuneResult>,
    /// The held-out search of `cov_scale` on the model with the tuned `σ²`.
    pub heldout: HeldOutTuneResult,
    /// The calibrated model (the tuned `σ²`).
    pub model: LinearGaussianModel,
    /// The factor on the learned policy's covariance.
    pub cov_scale: f64,
}

impl Calibration {
    /// Every tuned value, `σ²` first (if tuned and not flat), then `cov_scale` (if not flat).
    pub fn values(&self) -> Vec<(TuneParam, f64)> {
        let mut v: Vec<(TuneParam, f64)> = self
            .sigma2
            .as_ref()
            .map(|r| r.values.clone())
            .unwrap_or_default();
        v.extend(self.heldout.values.iter().copied());
        v
    }
}

/// The recommended calibration on `demos` (docs/derivation.md §8.6): tune `σ²` by the
/// evidence ([`tune`]), which sets the policy's mean (the path), then `cov_scale` by the
/// held-out objective ([`tune_heldout`]) on the model with that `σ²`, which sets its
/// spread and leaves the path alone. Only `demos` are used: inside cross-validation they
/// are the fold's training demonstrations.
///
/// # Errors
/// As [`tune`] and [`tune_heldout`].
pub fn calibrate(
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    settings: &CalibrationSettings,
) -> Result<Calibration> {
    let sigma2 = match &settings.sigma2 {
        Some(s) => Some(tune(model, demos, &[TuneParam::Sigma2], s)?),
        None => None,
    };
    let tuned = sigma2.as_ref().map_or(model, |r| &r.model);
    let heldout = tune_heldout(
        tuned,
        demos,
        &[TuneParam::CovScale],
        &settings.cov_scale,
        &settings.heldout,
    )?;
    Ok(Calibration {
        model: tuned.clone(),
        cov_scale: heldout.cov_scale,
        sigma2,
        heldout,
    })
}
