//! `apcd evaluate` for a nonlinear model (`planar_arm`, `pendulum`, `serial_arm`;
//! docs/nonlinear.md §9.10): the report of the linear case for the nonlinear closed loop,
//! and for a `serial_arm` with limits the joint-limit violations of its closed loops
//! (§9.11).

use anyhow::Context;
use nalgebra::DVector;

use apcd::evaluation::{
    evaluate_nonlinear_with_progress, initial_state_map, nonlinear_closed_loop, DemoScore,
    EvalPolicy, ParticleSettings, ScoreSummary,
};
use apcd::nonlinear::{LimitViolations, NonlinearModel, SerialArm};
use apcd::{Demonstrations, Policy};
use apcd_formats::linear::{read_demonstrations_for, LoadedPolicy};
use apcd_formats::nonlinear::{read_nonlinear_policy, Nonlinear};

use crate::evaluate::{emit, score_json, summary, Args};
use crate::joint_limits::{limited_arm, violations_json, Tally};
use crate::progress::Progress;

/// The violations of the noise-free closed loops from `m_0` and from the MAP start of
/// every demonstration, `(mean_path, from_start)` per demonstration.
fn closed_loop_limits(
    arm: &SerialArm,
    model: &NonlinearModel,
    policy: &LoadedPolicy,
    demos: &Demonstrations,
) -> anyhow::Result<Vec<[LimitViolations; 2]>> {
    let check = |p: &dyn Policy<State = DVector<f64>, Action = DVector<f64>>,
                 x0: &DVector<f64>|
     -> anyhow::Result<LimitViolations> {
        let (xs, _) = nonlinear_closed_loop(model, p, x0)?;
        Ok(arm.limit_violations(xs.iter().map(|x| x.as_slice())))
    };
    let m0 = &model.params().initial.mean;
    (0..demos.len())
        .map(|seq| {
            let start = initial_state_map(model, demos, seq)?;
            let p: &dyn Policy<State = DVector<f64>, Action = DVector<f64>> = match policy {
                LoadedPolicy::Natural(p) => p,
                LoadedPolicy::Vanilla(p) => p,
            };
            Ok([check(p, m0)?, check(p, &start)?])
        })
        .collect()
}

/// `apcd evaluate` of a policy file in the nonlinear model `model` (docs/nonlinear.md
/// §9.10).
///
/// # Errors
/// An unreadable policy or demonstrations file, or one that does not fit the model; a
/// closed loop that leaves the finite numbers; the particle filter's errors.
pub fn run(args: &Args, model: &Nonlinear, particles: ParticleSettings) -> anyhow::Result<()> {
    let nl = &model.model;
    let policy = read_nonlinear_policy(&args.policy, nl)?;
    let demos = read_demonstrations_for(&args.demos, nl.feature_dim(), nl.horizon())?;
    let what = || {
        format!(
            "evaluating {} on {} in the {} model {}",
            args.policy.display(),
            args.demos.display(),
            model.kind.name(),
            args.model.display()
        )
    };
    let eval_policy = match &policy {
        LoadedPolicy::Natural(p) => EvalPolicy::Linear(p),
        LoadedPolicy::Vanilla(p) => EvalPolicy::Mixture(p),
    };
    let progress = Progress::new("evaluate", "particle-filter replicas")?;
    let scores = evaluate_nonlinear_with_progress(nl, eval_policy, &demos, particles, &|d, t| {
        progress.set(d, t)
    });
    progress.finish();
    let scores = scores.with_context(what)?;
    let limits = match limited_arm(model) {
        Some(arm) => Some(closed_loop_limits(arm, nl, &policy, &demos).with_context(what)?),
        None => None,
    };
    let refs: Vec<&DemoScore> = scores.iter().collect();
    let ScoreSummary {
        mean_log_likelihood_per_step: ll,
        mean_rmse: rmse,
        mean_rmse_mean_path: rmse_mean,
        ..
    } = summary(&refs, &args.demos)?;
    let demo_json = scores
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let mut extra = serde_json::Map::new();
            if let Some(l) = &limits {
                extra.insert(
                    "joint_limits".into(),
                    serde_json::json!({
                        "mean_path": violations_json(&l[i][0]),
                        "from_start": violations_json(&l[i][1]),
                    }),
                );
            }
            score_json(s, extra)
        })
        .collect::<Vec<_>>();
    let mut report = serde_json::json!({
        "method": policy.method(),
        "exact": false,
        "demos": demo_json,
        "mean_log_likelihood_per_step": ll,
        "mean_rmse": rmse,
        "mean_rmse_mean_path": rmse_mean,
    });
    let mut tallies = None;
    if let Some(l) = limits {
        let (mut mean_path, mut from_start) = (Tally::default(), Tally::default());
        for (i, [a, b]) in l.into_iter().enumerate() {
            mean_path.add(i, a);
            from_start.add(i, b);
        }
        report["joint_limits"] = serde_json::json!({
            "mean_path": mean_path.json("demo"),
            "from_start": from_start.json("demo"),
        });
        tallies = Some((mean_path, from_start));
    }
    let target = emit(args.out.as_ref(), &report)?;
    eprintln!(
        "apcd: evaluated {} policy on {} demonstrations in the {} model: log-likelihood {ll:.4} per step (particle estimate), RMSE from start {rmse:.4}, mean path {rmse_mean:.4} -> {target}",
        policy.method(),
        scores.len(),
        model.kind.name(),
    );
    if let Some((mean_path, from_start)) = tallies {
        eprintln!(
            "{}; from m_0: {} steps outside a limit",
            from_start.note(
                "closed loops from the demonstrations' starts",
                nl.horizon() + 1,
                "demonstration"
            ),
            mean_path.total.steps
        );
    }
    Ok(())
}
