//! `apcd tune --objective heldout` and `apcd tune --calibrate`: scalars chosen by the
//! held-out likelihood of the training demonstrations (docs/derivation.md §8.6).

use anyhow::{bail, Context};

use apcd::evaluation::{
    calibrate, tune_heldout, CalibrationSettings, HeldOutSettings, HeldOutTuneResult, Method,
    TuneParam, TuneSettings, CALIBRATION_TOLERANCE,
};
use apcd::linear::{natural, vanilla, LinearGaussianModel};
use apcd::Demonstrations;
use apcd_formats::linear::{read_demonstrations_for, write_model, write_policy, PolicyArrays};

use crate::learn::Method as LearnMethod;
use crate::tune::{parse_params, Args};

/// The library's method of a command-line one.
pub fn library_method(m: LearnMethod) -> Method {
    match m {
        LearnMethod::Natural => Method::Natural,
        LearnMethod::Vanilla => Method::Vanilla,
    }
}

/// `--folds K` checked against the number of demonstrations `n` (`None`: leave-one-out).
///
/// # Errors
/// `K < 2` or `K > n`, or fewer than 2 demonstrations, naming the flag.
pub fn check_folds(folds: Option<i64>, n: usize, what: &str) -> anyhow::Result<Option<usize>> {
    if n < 2 {
        bail!("{what}: held-out likelihood needs at least 2 demonstrations, found {n}");
    }
    match folds {
        None => Ok(None),
        Some(k) if k >= 2 && k <= n as i64 => Ok(Some(k as usize)),
        Some(k) => bail!("--folds {k}: must be between 2 and the number of demonstrations ({n})"),
    }
}

/// The policy of `method` learned from `demos` on `model`, as the arrays of its file with
/// `cov_scale` (none when it is 1 and was not tuned).
fn learned_policy(
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    method: Method,
    cov_scale: Option<f64>,
) -> anyhow::Result<PolicyArrays> {
    let mut arrays = match method {
        Method::Natural => PolicyArrays::natural(&natural(model, demos)?)?,
        Method::Vanilla => PolicyArrays::vanilla(&vanilla(model, demos)?)?,
    };
    arrays.cov_scale = cov_scale;
    Ok(arrays)
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    let flag = if args.calibrate {
        "--calibrate"
    } else {
        "--objective heldout"
    };
    let Some(method) = args.method.map(library_method) else {
        bail!("{flag} needs --method natural or --method vanilla (the APCD whose held-out likelihood is maximised)");
    };
    crate::outputs::refuse_same_file(&[
        ("--out", Some(args.out.as_path())),
        ("--report", args.report.as_deref()),
        ("--policy-out", args.policy_out.as_deref()),
    ])?;
    let particles = args.particles.settings()?;
    let params = match &args.params {
        Some(list) => parse_params(list, "--params")?,
        None => vec![TuneParam::Sigma2, TuneParam::CovScale],
    };
    if params.contains(&TuneParam::CovScale) && args.policy_out.is_none() {
        bail!("{flag}: cov_scale is a scalar of the learned policy; give --policy-out FILE to write the policy with it");
    }
    let model = crate::evaluate::read_linear_gaussian(&args.model, "tune")?;
    let demos = read_demonstrations_for(&args.demos, model.feature_dim(), model.horizon())?;
    let folds = check_folds(args.folds, demos.len(), &args.demos.display().to_string())?;
    let heldout = HeldOutSettings {
        method,
        folds,
        particles,
    };
    let what = || {
        format!(
            "tuning {} of {} on {} by held-out likelihood",
            params
                .iter()
                .map(|p| p.name())
                .collect::<Vec<_>>()
                .join(","),
            args.model.display(),
            args.demos.display()
        )
    };
    let (res, values, evidence): (HeldOutTuneResult, Vec<(TuneParam, f64)>, Option<f64>) = if args
        .calibrate
    {
        let mut settings = CalibrationSettings::recommended(method, folds, particles);
        settings.heldout = heldout;
        let c = calibrate(&model, &demos, &settings).with_context(what)?;
        let values = c.values();
        let evidence = c.sigma2.as_ref().map(|r| r.log_evidence);
        let mut res = c.heldout;
        res.model = c.model;
        (res, values, evidence)
    } else {
        let settings = TuneSettings {
            tolerance: CALIBRATION_TOLERANCE,
            ..TuneSettings::default()
        };
        let r = tune_heldout(&model, &demos, &params, &settings, &heldout).with_context(what)?;
        let values = r.values.clone();
        (r, values, None)
    };
    let per_step = res.log_likelihood / res.steps.max(1) as f64;
    let text = if values.is_empty() {
        "nothing".to_string()
    } else {
        values
            .iter()
            .map(|(p, v)| format!("{} = {v:.6e}", p.name()))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let method_name = match method {
        Method::Natural => "natural",
        Method::Vanilla => "vanilla",
    };
    if let Some(path) = &args.report {
        let mut named = serde_json::Map::new();
        for (p, v) in &values {
            named.insert(p.name().into(), serde_json::json!(v));
        }
        let report = serde_json::json!({
            "objective": if args.calibrate { "calibrate" } else { "heldout" },
            "method": method_name,
            "folds": folds.unwrap_or(demos.len()),
            "params": named,
            "heldout_log_likelihood": res.log_likelihood,
            "heldout_log_likelihood_per_step": per_step,
            "log_evidence": evidence,
            "cov_scale": res.cov_scale,
            "at_bound": res.at_bound.iter().map(|p| p.name()).collect::<Vec<_>>(),
            "flat": res.flat.iter().map(|p| p.name()).collect::<Vec<_>>(),
            "evaluations": res.evaluations,
        });
        apcd_formats::write_atomic(path, format!("{report:#}\n").as_bytes())?;
    }
    let description = format!(
        "tuned by apcd tune {flag} on {}: {text}",
        args.demos.display()
    );
    write_model(&args.out, res.model.params(), Some(&description))?;
    if let Some(path) = &args.policy_out {
        let scaled = params
            .contains(&TuneParam::CovScale)
            .then_some(res.cov_scale);
        let arrays = learned_policy(&res.model, &demos, method, scaled)
            .with_context(|| format!("learning the {method_name} APCD on the tuned model"))?;
        write_policy(path, &arrays)?;
    }
    let bound = if res.at_bound.is_empty() {
        String::new()
    } else {
        format!(
            " (at the end of the search range: {})",
            res.at_bound
                .iter()
                .map(|p| p.name())
                .collect::<Vec<_>>()
                .join(", ")
        )
    };
    eprintln!(
        "apcd: tuned {text} by {}-fold held-out likelihood of the {method_name} APCD: {:.4e} ({per_step:.4} per step, {} sequences, {} evaluations){bound} -> {}{}",
        folds.unwrap_or(demos.len()),
        res.log_likelihood,
        demos.len(),
        res.evaluations,
        args.out.display(),
        args.policy_out
            .as_ref()
            .map_or(String::new(), |p| format!(", {}", p.display()))
    );
    Ok(())
}
