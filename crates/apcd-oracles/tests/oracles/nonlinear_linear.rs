//! A linear-Gaussian model written as a nonlinear one (docs/nonlinear.md §9.6): one
//! iteration of either method gives the exact linear APCDs (to 1e-10), converged runs
//! stay there, finite differences (the fallback) agree, and the objective never increases.

use crate::common;

use std::sync::Arc;

use apcd::linear::{self, LinearGaussianModel};
use apcd::nonlinear::{self, IterationOptions, ModelFunctions, NonlinearModel, NonlinearParams};
use apcd::{Demonstrations, Steps};
use common::*;
use nalgebra::{DMatrix, DVector};

/// `f_t(ξ) = F_t ξ + f_t`, `h_t(ξ) = G_t ξ + g_t`, with or without analytic Jacobians.
#[derive(Debug)]
struct AffineFunctions {
    n: usize,
    m: usize,
    p: usize,
    f: Steps<DMatrix<f64>>,
    f_off: Steps<DVector<f64>>,
    g: Steps<DMatrix<f64>>,
    g_off: Steps<DVector<f64>>,
    analytic: bool,
}

fn xi(x: &[f64], u: &[f64]) -> DVector<f64> {
    DVector::from_iterator(x.len() + u.len(), x.iter().chain(u).copied())
}

impl ModelFunctions for AffineFunctions {
    fn state_dim(&self) -> usize {
        self.n
    }
    fn action_dim(&self) -> usize {
        self.m
    }
    fn feature_dim(&self) -> usize {
        self.p
    }
    fn transition(&self, t: usize, x: &[f64], u: &[f64], out: &mut [f64]) {
        let v = self.f.at(t) * xi(x, u) + self.f_off.at(t);
        out.copy_from_slice(v.as_slice());
    }
    fn feature(&self, t: usize, x: &[f64], u: &[f64], out: &mut [f64]) {
        let v = self.g.at(t) * xi(x, u) + self.g_off.at(t);
        out.copy_from_slice(v.as_slice());
    }
    fn transition_jacobian(&self, t: usize, _: &[f64], _: &[f64], jac: &mut DMatrix<f64>) -> bool {
        if self.analytic {
            jac.copy_from(self.f.at(t));
        }
        self.analytic
    }
    fn feature_jacobian(&self, t: usize, _: &[f64], _: &[f64], jac: &mut DMatrix<f64>) -> bool {
        if self.analytic {
            jac.copy_from(self.g.at(t));
        }
        self.analytic
    }
}

pub(crate) fn as_nonlinear(model: &LinearGaussianModel, analytic: bool) -> NonlinearModel {
    let p = model.params();
    NonlinearModel::new(NonlinearParams {
        horizon: p.horizon,
        functions: Arc::new(AffineFunctions {
            n: p.state_dim,
            m: p.action_dim,
            p: p.feature_dim,
            f: p.transition.matrix.clone(),
            f_off: p.transition.offset.clone(),
            g: p.emission.matrix.clone(),
            g_off: p.emission.offset.clone(),
            analytic,
        }),
        initial: p.initial.clone(),
        process_cov: p.transition.cov.clone(),
        prior: p.prior.clone(),
        feature_cov: p.emission.cov.clone(),
    })
    .unwrap()
}

fn one_iteration() -> IterationOptions {
    IterationOptions {
        max_iterations: 1,
        ..Default::default()
    }
}

fn check_component(
    got: &linear::VanillaComponent,
    want: &linear::VanillaComponent,
    tol: f64,
    ctx: &str,
) {
    let ll = want.log_likelihood;
    assert!(
        (got.log_likelihood - ll).abs() <= tol * (1.0 + ll.abs()),
        "{ctx}: log p(Z) {} vs {ll}",
        got.log_likelihood
    );
    for t in 0..=want.policy.horizon() {
        let (a, b) = (got.policy.step(t), want.policy.step(t));
        assert_close(a.gain(), b.gain(), tol, &format!("{ctx}: gain at {t}"));
        assert_close_v(
            a.offset(),
            b.offset(),
            tol,
            &format!("{ctx}: offset at {t}"),
        );
        assert_close(a.cov(), b.cov(), tol, &format!("{ctx}: cov at {t}"));
        let (a, b) = (got.value.at(t), want.value.at(t));
        assert_close(&a.hessian, &b.hessian, tol, &format!("{ctx}: V2 at {t}"));
        assert_close_v(&a.gradient, &b.gradient, tol, &format!("{ctx}: V1 at {t}"));
        let (a, b) = (got.marginals.at(t), want.marginals.at(t));
        assert_close_v(&a.mean, &b.mean, tol, &format!("{ctx}: μ at {t}"));
        assert_close(&a.cov, &b.cov, tol, &format!("{ctx}: C at {t}"));
    }
}

fn cases() -> Vec<(ModelOptions, u64)> {
    let o = |n, m, p, horizon, time_varying, q_rank, p0_rank| ModelOptions {
        n,
        m,
        p,
        horizon,
        time_varying,
        q_rank,
        p0_rank,
    };
    vec![
        (o(2, 1, 1, 6, false, 2, 2), 1),
        (o(3, 2, 2, 5, true, 3, 1), 2),
        (o(4, 2, 2, 8, true, 4, 4), 3),
        (o(2, 2, 3, 4, true, 1, 0), 4),
    ]
}

fn non_increasing(trace: &[f64], ctx: &str) {
    for w in trace.windows(2) {
        assert!(
            w[1] <= w[0],
            "{ctx}: objective increased {} → {}",
            w[0],
            w[1]
        );
    }
}

#[test]
fn one_iteration_is_the_exact_linear_vanilla_apcd() {
    for (o, seed) in cases() {
        for missing in [0.0, 0.3] {
            let mut r = rng(seed);
            let model = random_model(&mut r, o);
            let demos = random_demos(&mut r, 2, o.horizon + 1, o.p, missing);
            let nl = as_nonlinear(&model, true);
            let want = linear::vanilla(&model, &demos).unwrap();
            let got = nonlinear::vanilla(&nl, &demos, &one_iteration()).unwrap();
            for n in 0..demos.len() {
                let ctx = format!("{o:?} seed {seed} missing {missing} seq {n}");
                let c = &got.components()[n];
                assert_eq!(c.iteration.iterations, 1, "{ctx}");
                check_component(&c.component, &want.components()[n], 1e-10, &ctx);
            }
        }
    }
}

#[test]
fn converged_vanilla_stays_exact_and_its_objective_never_increases() {
    for (o, seed) in cases() {
        let mut r = rng(seed + 10);
        let model = random_model(&mut r, o);
        let demos = random_demos(&mut r, 1, o.horizon + 1, o.p, 0.2);
        let nl = as_nonlinear(&model, true);
        let want = linear::vanilla_component(&model, &demos, 0).unwrap();
        let got = nonlinear::vanilla_component(&nl, &demos, 0, &Default::default()).unwrap();
        let ctx = format!("{o:?} seed {seed}");
        assert!(got.iteration.converged, "{ctx}: not converged");
        // One Gauss–Newton step solves a linear problem; the second confirms it.
        assert!(
            got.iteration.iterations <= 3,
            "{ctx}: {} iterations",
            got.iteration.iterations
        );
        non_increasing(&got.iteration.objective_trace, &ctx);
        check_component(&got.component, &want, 1e-10, &ctx);
        for t in 0..=o.horizon {
            let mu = want.marginals.at(t).mean;
            assert_close_v(
                &got.iteration.nominal_state[t],
                &mu,
                1e-10,
                &format!("{ctx}: x̂ at {t}"),
            );
            let u = want.policy.step(t).mean(&mu);
            assert_close_v(
                &got.iteration.nominal_action[t],
                &u,
                1e-10,
                &format!("{ctx}: û at {t}"),
            );
        }
    }
}

#[test]
fn finite_difference_fallback_matches_the_analytic_jacobians() {
    for (o, seed) in cases() {
        let mut r = rng(seed + 20);
        let model = random_model(&mut r, o);
        let demos = random_demos(&mut r, 1, o.horizon + 1, o.p, 0.0);
        let with =
            nonlinear::vanilla(&as_nonlinear(&model, true), &demos, &one_iteration()).unwrap();
        let without =
            nonlinear::vanilla(&as_nonlinear(&model, false), &demos, &one_iteration()).unwrap();
        // Central differences of an affine function are exact up to rounding,
        // `ε |f| / h ≈ 2·10⁻¹¹` relative with `h = ε^{1/3}`.
        check_component(
            &without.components()[0].component,
            &with.components()[0].component,
            1e-8,
            &format!("{o:?} seed {seed}"),
        );
    }
}

/// The mean trajectory of a linear-Gaussian policy through the noiseless linear dynamics.
fn mean_rollout(
    model: &LinearGaussianModel,
    policy: &linear::LinearGaussianPolicy,
) -> (Vec<DVector<f64>>, Vec<DVector<f64>>) {
    let p = model.params();
    let mut x = p.initial.mean.clone();
    let (mut xs, mut us) = (vec![], vec![]);
    for t in 0..=p.horizon {
        let u = policy.step(t).mean(&x);
        xs.push(x.clone());
        us.push(u.clone());
        if t < p.horizon {
            x = p.transition.matrix.at(t) * xi(x.as_slice(), u.as_slice())
                + p.transition.offset.at(t);
        }
    }
    (xs, us)
}

#[test]
fn one_iteration_is_the_exact_linear_natural_apcd_and_the_nominal_its_mean() {
    for (o, seed) in cases() {
        for missing in [0.0, 0.3] {
            let mut r = rng(seed + 30);
            let model = random_model(&mut r, o);
            let demos: Demonstrations = random_demos(&mut r, 3, o.horizon + 1, o.p, missing);
            let nl = as_nonlinear(&model, true);
            let want = linear::natural(&model, &demos).unwrap();
            let ctx = format!("{o:?} seed {seed} missing {missing}");
            let one = nonlinear::natural(&nl, &demos, &one_iteration()).unwrap();
            assert_eq!(one.iteration.iterations, 1, "{ctx}");
            let conv = nonlinear::natural(&nl, &demos, &Default::default()).unwrap();
            assert!(conv.iteration.converged, "{ctx}: not converged");
            assert!(
                conv.iteration.iterations <= 3,
                "{ctx}: {} iterations",
                conv.iteration.iterations
            );
            non_increasing(&conv.iteration.objective_trace, &ctx);
            let (xs, us) = mean_rollout(&model, &want.policy);
            for (sol, what) in [(&one, "one"), (&conv, "converged")] {
                for t in 0..=o.horizon {
                    let (a, b) = (sol.policy.step(t), want.policy.step(t));
                    let c = format!("{ctx} {what} at {t}");
                    assert_close(a.gain(), b.gain(), 1e-10, &format!("{c}: gain"));
                    assert_close_v(a.offset(), b.offset(), 1e-10, &format!("{c}: offset"));
                    assert_close(a.cov(), b.cov(), 1e-10, &format!("{c}: cov"));
                    let (a, b) = (sol.value.at(t), want.value.at(t));
                    assert_close(&a.hessian, &b.hessian, 1e-10, &format!("{c}: V2"));
                    assert_close_v(&a.gradient, &b.gradient, 1e-10, &format!("{c}: V1"));
                }
            }
            for t in 0..=o.horizon {
                let c = format!("{ctx} at {t}");
                assert_close_v(
                    &conv.iteration.nominal_state[t],
                    &xs[t],
                    1e-10,
                    &format!("{c}: x̄"),
                );
                assert_close_v(
                    &conv.iteration.nominal_action[t],
                    &us[t],
                    1e-10,
                    &format!("{c}: ū"),
                );
            }
        }
    }
}

/// The largest difference between two arrays relative to `max(1, |b|)`.
fn max_rel(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(a, b)| (a - b).abs() / b.abs().max(1.0))
        .fold(0.0, f64::max)
}

fn assert_same_rollout(got: &linear::Rollout, want: &linear::Rollout, ctx: &str) {
    let s = max_rel(&got.states_by_run(), &want.states_by_run());
    let a = max_rel(&got.actions_by_run(), &want.actions_by_run());
    let z = max_rel(&got.features_by_run(), &want.features_by_run());
    assert!(
        s <= 1e-12 && a <= 1e-12 && z <= 1e-12,
        "{ctx}: states {s:.1e}, actions {a:.1e}, features {z:.1e}"
    );
}

/// The nonlinear simulation of a linear model written as a nonlinear one is the linear
/// simulation, draw for draw (same seed): natural and vanilla policies, mean and sampled
/// actions, singular `Q_t` and `P_0` (padded factors), time-varying models.
#[test]
fn rollout_of_a_linear_model_is_the_linear_rollout() {
    use linear::{ActionMode, Noise};
    for (o, seed) in cases() {
        let mut r = rng(seed + 60);
        let model = random_model(&mut r, o);
        let demos = random_demos(&mut r, 3, o.horizon + 1, o.p, 0.2);
        let nl = as_nonlinear(&model, true);
        let nat = linear::natural(&model, &demos).unwrap().policy;
        let van = linear::vanilla(&model, &demos).unwrap().policy;
        let noise = Noise::for_model(&model, 7, seed + 100);
        for mode in [ActionMode::Mean, ActionMode::Sampled] {
            let ctx = format!("{o:?} seed {seed} {mode:?}");
            let want = linear::simulate(&model, &nat, &noise, mode).unwrap();
            let got = nonlinear::simulate(&nl, &nat, &noise, mode).unwrap();
            assert_same_rollout(&got, &want, &format!("{ctx} natural"));
            let want = linear::simulate(&model, &van, &noise, mode).unwrap();
            let got = nonlinear::simulate(&nl, &van, &noise, mode).unwrap();
            assert_same_rollout(&got, &want, &format!("{ctx} vanilla"));
        }
    }
}

/// An unstable closed loop stops with an error naming the run and the step where the
/// state first stops being finite, found here independently by iterating the scalar
/// recursion `x' = 1e60 x` of every run.
#[test]
fn a_diverging_rollout_names_the_run_and_the_step() {
    use linear::{ActionMode, Emission, InitialState, LinearGaussianParams, Prior, Transition};
    use nalgebra::{dmatrix, dvector};
    let model = LinearGaussianModel::new(LinearGaussianParams {
        horizon: 10,
        state_dim: 1,
        action_dim: 1,
        feature_dim: 1,
        initial: InitialState {
            mean: dvector![0.0],
            cov: dmatrix![1.0],
        },
        transition: Transition {
            matrix: Steps::Constant(dmatrix![1e60, 0.0]),
            offset: Steps::Constant(dvector![0.0]),
            cov: Steps::Constant(dmatrix![0.0]),
        },
        prior: Prior {
            gain: Steps::Constant(dmatrix![0.0]),
            offset: Steps::Constant(dvector![0.0]),
            cov: Steps::Constant(dmatrix![1.0]),
        },
        emission: Emission {
            matrix: Steps::Constant(dmatrix![1.0, 0.0]),
            offset: Steps::Constant(dvector![0.0]),
            cov: Steps::Constant(dmatrix![1.0]),
        },
    })
    .unwrap();
    let nl = as_nonlinear(&model, true);
    let policy = linear::LinearGaussianPolicy::new(vec![
        linear::LinearGaussianStep::new(
            dmatrix![0.0],
            dvector![0.0],
            dmatrix![1.0]
        )
        .unwrap();
        11
    ]);
    let noise = linear::Noise::for_model(&model, 5, 3);
    // Independently: x_t = 1e60^t x_0; the first (step, run) with a non-finite x_t, in
    // step order and within a step in run order.
    let mut first = None;
    'outer: for t in 1..=10 {
        for r in 0..5 {
            let mut x = noise.initial()[(0, r)];
            for _ in 0..t {
                x *= 1e60;
            }
            if !x.is_finite() {
                first = Some((r, t));
                break 'outer;
            }
        }
    }
    let (run, step) = first.expect("the recursion overflows");
    let err = nonlinear::simulate(&nl, &policy, &noise, ActionMode::Mean).unwrap_err();
    // The feature at the same step overflows only after the state: the state is named.
    assert_eq!(
        err,
        apcd::Error::SimulationNotFinite {
            what: "state".into(),
            run,
            step
        },
        "{err}"
    );
    assert_eq!(
        err.to_string(),
        format!(
            "simulation: run {run} at step {step}: the state is not finite (the closed loop diverged)"
        )
    );
}
