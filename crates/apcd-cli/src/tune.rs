//! `apcd tune`: choose σ² and noise factors by the evidence of the demonstrations.

use std::path::PathBuf;

use anyhow::{bail, Context};

use apcd::evaluation::{tune, TuneParam, TuneResult, TuneSettings};
use apcd_formats::linear::{read_demonstrations_for, write_model};

pub const LONG_ABOUT: &str = "\
Maximise the evidence sum_n log p(Z^n) of the demonstrations under the model's prior
closed loop (u ~ rho; exact, by a Kalman filter) over the named scalars, on a log10 scale
(a coarse grid per parameter, then golden-section search, coordinate after coordinate;
for several parameters then joint Newton steps, so that the order of --params does not
matter):

  sigma2          the prior covariance becomes S_t = sigma2 I at every step
                  (searched in [1e-6, 1e10])
  feature_scale   a factor c on the feature noise, R_t <- c R_t     ([1e-8, 1e8])
  process_scale   a factor c on the process noise, Q_t <- c Q_t     ([1e-8, 1e8])

--params is a comma-separated list, e.g. sigma2 or sigma2,feature_scale. The tuned model
(a normal model file) is written atomically to --out; the values and the evidence go to
standard error as one line, and with --report as JSON
{\"params\": {name: value}, \"log_evidence\", \"log_evidence_per_step\", \"at_bound\": [names],
 \"flat\": [names], \"ridges\": [{name: direction}], \"evaluations\"}. A value at an end of
its range is reported (the evidence keeps growing beyond it). A parameter the evidence does
not depend on (no observed feature sees it, or nothing is observed) is flat: not tuned and
left as the model has it. A ridge is a direction in log10 along which the evidence changes
by less than 0.5 over a decade: the parameters it mixes are not separately identified by
these demonstrations (docs/derivation.md 8.3).

--objective heldout --method natural|vanilla maximises instead the held-out likelihood
sum_n log p(Z^n; pi_{-n}) of each demonstration under the policy learned from the others
(inner leave-one-out, or --folds K: demonstration n in fold n mod K; exact for natural,
the particle filter --particles/--replicas/--seed for vanilla), over the same scalars and

  cov_scale       a factor c on the learned policy's covariance, Sigma*_t <- c Sigma*_t
                  (every component's for vanilla; [1e-4, 1e8]): the path is unchanged,
                  the closed loop's spread scales

--calibrate (with --method; no --params) runs the calibration recommended for recorded
demonstrations: sigma2 by the evidence, then cov_scale in [1e-2, 1e6] by the held-out
likelihood (docs/derivation.md 8.6). When cov_scale is tuned, --policy-out FILE is
required: the policy learned from all demonstrations on the tuned model, with
\"cov_scale\" in the file (evaluate, rollout --sample and Python apply it). The report
then has {\"objective\": \"heldout\" or \"calibrate\", \"method\", \"folds\", \"params\",
 \"heldout_log_likelihood\", \"heldout_log_likelihood_per_step\", \"cov_scale\", ...}.";

/// What `apcd tune` maximises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Objective {
    /// The evidence `sum_n log p(Z^n)` under the prior closed loop (the default).
    Evidence,
    /// The held-out likelihood of each demonstration under the policy learned from the others.
    Heldout,
}

/// `apcd tune` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The model file (JSON, linear-Gaussian; nonlinear kinds are refused).
    #[arg(long, value_name = "FILE")]
    pub model: PathBuf,
    /// The demonstrations (.json, .npy or .csv).
    #[arg(long, value_name = "FILE")]
    pub demos: PathBuf,
    /// Comma-separated scalars to tune: sigma2, feature_scale, process_scale (and, with
    /// --objective heldout, cov_scale).
    #[arg(
        long,
        value_name = "LIST",
        required_unless_present = "calibrate",
        conflicts_with = "calibrate"
    )]
    pub params: Option<String>,
    /// Where to write the tuned model (atomically).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// Also write the values and the evidence as JSON to FILE.
    #[arg(long, value_name = "FILE")]
    pub report: Option<PathBuf>,
    /// The objective: the evidence (default) or the held-out likelihood.
    #[arg(long, value_enum, default_value = "evidence")]
    pub objective: Objective,
    /// The recommended calibration (sigma2 by the evidence, cov_scale by held-out likelihood).
    #[arg(long)]
    pub calibrate: bool,
    /// The APCD of the held-out objective and the calibration.
    #[arg(long, value_enum)]
    pub method: Option<crate::learn::Method>,
    /// K folds of the held-out objective (default: leave-one-out).
    #[arg(long, value_name = "K", allow_negative_numbers = true)]
    pub folds: Option<i64>,
    /// Where to write the policy learned with a tuned cov_scale (required then).
    #[arg(long, value_name = "FILE")]
    pub policy_out: Option<PathBuf>,
    #[command(flatten)]
    pub particles: crate::evaluate::ParticleArgs,
}

/// Parses `sigma2,feature_scale,...`.
pub fn parse_params(list: &str, option: &str) -> anyhow::Result<Vec<TuneParam>> {
    let mut out = Vec::new();
    for name in list.split(',') {
        let Some(p) = TuneParam::parse(name) else {
            bail!(
                "{option}: unknown parameter {:?} (expected sigma2, feature_scale, process_scale or cov_scale)",
                name.trim()
            );
        };
        if out.contains(&p) {
            bail!("{option}: {} named twice", p.name());
        }
        out.push(p);
    }
    Ok(out)
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    if args.calibrate || args.objective == Objective::Heldout {
        return crate::tune_heldout::run(args);
    }
    for (flag, given) in [
        ("--method", args.method.is_some()),
        ("--folds", args.folds.is_some()),
        ("--policy-out", args.policy_out.is_some()),
    ] {
        if given {
            bail!("{flag} is for --objective heldout or --calibrate");
        }
    }
    crate::outputs::refuse_same_file(&[
        ("--out", Some(args.out.as_path())),
        ("--report", args.report.as_deref()),
    ])?;
    let list = args.params.as_deref().unwrap_or_default();
    let params = parse_params(list, "--params")?;
    if let Some(p) = params.iter().find(|p| p.is_policy_scalar()) {
        bail!(
            "--params: {} scales the learned policy, which the evidence does not see; use --objective heldout --method natural|vanilla",
            p.name()
        );
    }
    let model = crate::evaluate::read_linear_gaussian(&args.model, "tune")?;
    let demos = read_demonstrations_for(&args.demos, model.feature_dim(), model.horizon())?;
    let res = tune(&model, &demos, &params, &TuneSettings::default()).with_context(|| {
        format!(
            "tuning {} of {} on {}",
            list,
            args.model.display(),
            args.demos.display()
        )
    })?;
    let steps: usize = (0..demos.len())
        .map(|n| apcd::evaluation::observed_steps(&demos, n))
        .sum();
    let description = format!(
        "tuned by apcd tune on {}: {}",
        args.demos.display(),
        values_text(&res)
    );
    if let Some(path) = &args.report {
        let mut values = serde_json::Map::new();
        for (p, v) in &res.values {
            values.insert(p.name().into(), serde_json::json!(v));
        }
        let report = serde_json::json!({
            "params": values,
            "log_evidence": res.log_evidence,
            "log_evidence_per_step": res.log_evidence / steps.max(1) as f64,
            "at_bound": res.at_bound.iter().map(|p| p.name()).collect::<Vec<_>>(),
            "flat": res.flat.iter().map(|p| p.name()).collect::<Vec<_>>(),
            "ridges": res.ridges.iter().map(|r| {
                r.iter().map(|(p, c)| (p.name().to_string(), serde_json::json!(c)))
                    .collect::<serde_json::Map<_, _>>()
            }).collect::<Vec<_>>(),
            "evaluations": res.evaluations,
        });
        apcd_formats::write_atomic(path, format!("{report:#}\n").as_bytes())?;
    }
    write_model(&args.out, res.model.params(), Some(&description))?;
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
        "apcd: tuned {}; log evidence {:.4e} ({:.4e} per step, {} sequences, {} evaluations){}{}{} -> {}",
        values_text(&res),
        res.log_evidence,
        res.log_evidence / steps.max(1) as f64,
        demos.len(),
        res.evaluations,
        bound,
        flat_text(&res),
        ridges_text(&res),
        args.out.display()
    );
    Ok(())
}

/// `sigma2 = 4.8135e1, feature_scale = 9.7172e-1`, or `nothing` when every parameter is
/// flat.
fn values_text(res: &TuneResult) -> String {
    if res.values.is_empty() {
        return "nothing".into();
    }
    res.values
        .iter()
        .map(|(p, v)| format!("{} = {v:.6e}", p.name()))
        .collect::<Vec<_>>()
        .join(", ")
}

/// ` (flat, left as in the model: sigma2)` for the parameters the evidence does not depend
/// on (docs/derivation.md §8.3), or nothing.
fn flat_text(res: &TuneResult) -> String {
    if res.flat.is_empty() {
        return String::new();
    }
    let names: Vec<&str> = res.flat.iter().map(|p| p.name()).collect();
    format!(
        " (the evidence does not depend on {}: left as in the model)",
        names.join(", ")
    )
}

/// ` (not separately identified: sigma2 and process_scale, along (0.707, -0.707) in
/// log10)` for each ridge at the optimum (docs/derivation.md §8.3), or nothing.
fn ridges_text(res: &TuneResult) -> String {
    res.ridges
        .iter()
        .map(|r| {
            let mixed: Vec<&str> = r
                .iter()
                .filter(|(_, c)| c.abs() > 0.1)
                .map(|(p, _)| p.name())
                .collect();
            // (A component that rounds to zero is printed as 0.000, not -0.000.)
            let direction: Vec<String> = r
                .iter()
                .map(|&(_, c)| format!("{:.3}", if c.abs() < 5e-4 { 0.0 } else { c }))
                .collect();
            format!(
                " (not identified by the demonstrations: {} along ({}) in log10 changes the evidence by less than {} a decade)",
                mixed.join(" and "),
                direction.join(", "),
                apcd::evaluation::IDENTIFIED
            )
        })
        .collect()
}
