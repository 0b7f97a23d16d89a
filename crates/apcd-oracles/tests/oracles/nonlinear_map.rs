//! The converged nonlinear APCDs against independent dense solvers (docs/nonlinear.md
//! §9.6): V-APCD's smoothed mean is the MAP of `p(x, u | Z)`, N-APCD's nominal the
//! solution of the deterministic problem, each found by a Levenberg–Marquardt solver over
//! the whole stacked trajectory with finite-difference Jacobians and its own model
//! equations (the library's `f`, `h` are not used here), on short horizons, for both
//! built-in models. Also: analytic Jacobians equal finite differences.

use crate::common;

use std::sync::Arc;

use apcd::linear::{InitialState, Prior};
use apcd::nonlinear::{
    self, jacobian_error, IterationOptions, ModelFunctions, NonlinearModel, NonlinearParams,
    Pendulum, PlanarArm,
};
use apcd::{Demonstrations, Steps};
use common::*;
use nalgebra::{DMatrix, DVector};

/// A function of `(x, u)`.
pub(crate) type Fun = Box<dyn Fn(&[f64], &[f64]) -> Vec<f64>>;

/// The test's own model equations: `f(x, u)` and `h(x, u)` (`p` features).
pub(crate) struct Equations {
    pub(crate) n: usize,
    pub(crate) m: usize,
    pub(crate) p: usize,
    pub(crate) f: Fun,
    pub(crate) h: Fun,
}

fn arm_equations(links: Vec<f64>, base: [f64; 2], dt: f64) -> Equations {
    let l = links.len();
    Equations {
        n: 2 * l,
        m: l,
        p: 2,
        f: Box::new(move |x, u| {
            let mut out = vec![0.0; 2 * l];
            for j in 0..l {
                out[j] = x[j] + dt * x[l + j] + dt * dt / 2.0 * u[j];
                out[l + j] = x[l + j] + dt * u[j];
            }
            out
        }),
        h: Box::new(move |x, _| {
            let (mut a, mut px, mut py) = (0.0, base[0], base[1]);
            for (i, li) in links.iter().enumerate() {
                a += x[i];
                px += li * a.cos();
                py += li * a.sin();
            }
            vec![px, py]
        }),
    }
}

fn pendulum_equations(dt: f64, l: f64, mass: f64, g: f64, b: f64) -> Equations {
    Equations {
        n: 2,
        m: 1,
        p: 2,
        f: Box::new(move |x, u| {
            let acc = -(g / l) * x[0].sin() - b * x[1] / (mass * l * l) + u[0] / (mass * l * l);
            let w = x[1] + dt * acc;
            vec![x[0] + dt * w, w]
        }),
        h: Box::new(move |x, _| vec![l * x[0].sin(), -l * x[0].cos()]),
    }
}

/// A problem: the library model, the test's equations, demonstrations.
pub(crate) struct Case {
    pub(crate) name: &'static str,
    pub(crate) model: NonlinearModel,
    pub(crate) eq: Equations,
    pub(crate) demos: Demonstrations,
}

fn chol_lower(a: &DMatrix<f64>) -> DMatrix<f64> {
    a.clone().cholesky().unwrap().l()
}

/// `L⁻¹ e` with `A = L Lᵀ`.
fn whiten(l: &DMatrix<f64>, e: &[f64]) -> Vec<f64> {
    let v = l
        .solve_lower_triangular(&DVector::from_column_slice(e))
        .unwrap();
    v.as_slice().to_vec()
}

/// Simulates `sequences` demonstrations: the true system driven by `drive(t)` plus prior
/// noise, features with noise; step 2 of the last sequence is missing.
pub(crate) fn simulate(
    model: &NonlinearModel,
    eq: &Equations,
    sequences: usize,
    seed: u64,
    drive: impl Fn(usize) -> Vec<f64>,
) -> Demonstrations {
    let mut r = rng(seed);
    let p = model.params();
    let lq = chol_lower(p.process_cov.at(0));
    let lr = chol_lower(p.feature_cov.at(0));
    let l0 = chol_lower(&p.initial.cov);
    let seqs = (0..sequences)
        .map(|s| {
            let mut x = (&p.initial.mean + &l0 * randv(&mut r, eq.n, 1.0))
                .as_slice()
                .to_vec();
            (0..=p.horizon)
                .map(|t| {
                    let u = drive(t);
                    let h = DVector::from_vec((eq.h)(&x, &u)) + &lr * randv(&mut r, eq.p, 1.0);
                    let fx = DVector::from_vec((eq.f)(&x, &u)) + &lq * randv(&mut r, eq.n, 1.0);
                    x = fx.as_slice().to_vec();
                    if s + 1 == sequences && s > 0 && t == 2 {
                        vec![None; eq.p]
                    } else {
                        h.iter().map(|&v| Some(v)).collect()
                    }
                })
                .collect()
        })
        .collect();
    Demonstrations::new(eq.p, seqs).unwrap()
}

/// `P_0 = 0.01 I`, `Q = diag(q)`, the prior `u = K x + 0.1 + N(0, s I)` (`K` couples the
/// first action to `x_1` and `x_{n/2+1}`), `R = r I` with `0.3 r` between the first two
/// features.
pub(crate) fn gaussian_parts(
    n: usize,
    m: usize,
    p: usize,
    mean: Vec<f64>,
    q: Vec<f64>,
    s: f64,
    r: f64,
) -> (
    InitialState,
    Steps<DMatrix<f64>>,
    Prior,
    Steps<DMatrix<f64>>,
) {
    let mut gain = DMatrix::zeros(m, n);
    gain[(0, 0)] = -0.5;
    gain[(0, n / 2)] = -0.2;
    (
        InitialState {
            mean: DVector::from_vec(mean),
            cov: DMatrix::identity(n, n) * 0.01,
        },
        Steps::Constant(DMatrix::from_diagonal(&DVector::from_vec(q))),
        Prior {
            gain: Steps::Constant(gain),
            offset: Steps::Constant(DVector::from_element(m, 0.1)),
            cov: Steps::Constant(DMatrix::identity(m, m) * s),
        },
        Steps::Constant({
            let mut c = DMatrix::identity(p, p) * r;
            c[(0, 1)] = 0.3 * r;
            c[(1, 0)] = 0.3 * r;
            c
        }),
    )
}

fn arm_case(sequences: usize, links: Vec<f64>) -> Case {
    let (dt, base, horizon) = (0.05, [0.1, -0.2], 10);
    let l = links.len();
    let arm = PlanarArm::new(links.clone(), base, dt).unwrap();
    let mut mean = vec![0.3; l];
    mean.extend(vec![0.0; l]);
    let mut q = vec![1e-4; l];
    q.extend(vec![1e-3; l]);
    let (initial, process_cov, prior, feature_cov) =
        gaussian_parts(2 * l, l, 2, mean, q, 4.0, 0.01);
    let model = NonlinearModel::new(NonlinearParams {
        horizon,
        functions: Arc::new(arm),
        initial,
        process_cov,
        prior,
        feature_cov,
    })
    .unwrap();
    let eq = arm_equations(links, base, dt);
    let demos = simulate(&model, &eq, sequences, 7, |t| {
        let s = t as f64 * dt;
        (0..l).map(|j| 3.0 * (2.0 * s + j as f64).sin()).collect()
    });
    Case {
        name: "arm",
        model,
        eq,
        demos,
    }
}

fn pendulum_case(sequences: usize) -> Case {
    let (dt, l, mass, g, b, horizon) = (0.05, 0.8, 1.2, 9.81, 0.3, 12);
    let pend = Pendulum::new(dt, l, mass, g, b).unwrap();
    let (initial, process_cov, prior, feature_cov) =
        gaussian_parts(2, 1, 2, vec![0.8, 0.0], vec![1e-5, 1e-3], 2.0, 0.005);
    let model = NonlinearModel::new(NonlinearParams {
        horizon,
        functions: Arc::new(pend),
        initial,
        process_cov,
        prior,
        feature_cov,
    })
    .unwrap();
    let eq = pendulum_equations(dt, l, mass, g, b);
    let demos = simulate(&model, &eq, sequences, 11, |t| {
        vec![2.0 * (t as f64 * 0.3).cos()]
    });
    Case {
        name: "pendulum",
        model,
        eq,
        demos,
    }
}

/// Levenberg–Marquardt on `½‖r(v)‖²` with central finite-difference Jacobians, from `v`,
/// until the step is below `1e-13` relative; returns the minimiser and the gradient norm.
fn dense_lm(
    mut v: DVector<f64>,
    residual: impl Fn(&DVector<f64>) -> Vec<f64>,
) -> (DVector<f64>, f64) {
    let cost = |v: &DVector<f64>| 0.5 * residual(v).iter().map(|r| r * r).sum::<f64>();
    let mut lambda = 1e-6;
    let mut grad_norm = f64::INFINITY;
    for _ in 0..500 {
        let r0 = DVector::from_vec(residual(&v));
        let mut jac = DMatrix::zeros(r0.len(), v.len());
        for j in 0..v.len() {
            let h = 1e-6 * v[j].abs().max(1.0);
            let mut vp = v.clone();
            vp[j] += h;
            let mut vm = v.clone();
            vm[j] -= h;
            let d =
                (DVector::from_vec(residual(&vp)) - DVector::from_vec(residual(&vm))) / (2.0 * h);
            jac.set_column(j, &d);
        }
        let g = jac.transpose() * &r0;
        grad_norm = g.amax();
        let h = jac.transpose() * &jac;
        let c0 = cost(&v);
        loop {
            let a = &h + DMatrix::from_diagonal(&h.diagonal()) * lambda;
            let step = a.cholesky().unwrap().solve(&(-&g));
            let cand = &v + &step;
            if cost(&cand) <= c0 {
                let small = step.amax() <= 1e-13 * v.amax().max(1.0);
                v = cand;
                lambda = (lambda / 3.0).max(1e-12);
                if small {
                    return (v, grad_norm);
                }
                break;
            }
            lambda *= 4.0;
            if lambda > 1e12 {
                return (v, grad_norm);
            }
        }
    }
    (v, grad_norm)
}

/// Whitened residuals of the negative log-posterior of sequence `seq` over the stacked
/// `(x_0, u_0, …, x_T, u_T)`.
fn posterior_residual(case: &Case, seq: usize, v: &DVector<f64>) -> Vec<f64> {
    let p = case.model.params();
    let (n, m) = (case.eq.n, case.eq.m);
    let d = n + m;
    let at = |t: usize| &v.as_slice()[t * d..(t + 1) * d];
    let mut r = Vec::new();
    let x0: Vec<f64> = (0..n).map(|i| at(0)[i] - p.initial.mean[i]).collect();
    r.extend(whiten(&chol_lower(&p.initial.cov), &x0));
    for t in 0..=p.horizon {
        let (x, u) = at(t).split_at(n);
        if t < p.horizon {
            let fx = (case.eq.f)(x, u);
            let e: Vec<f64> = (0..n).map(|i| at(t + 1)[i] - fx[i]).collect();
            r.extend(whiten(&chol_lower(p.process_cov.at(t)), &e));
        }
        let ku = p.prior.gain.at(t) * DVector::from_column_slice(x) + p.prior.offset.at(t);
        let e: Vec<f64> = (0..m).map(|i| u[i] - ku[i]).collect();
        r.extend(whiten(&chol_lower(p.prior.cov.at(t)), &e));
        if !case.demos.observed(seq, t).is_empty() {
            let h = (case.eq.h)(x, u);
            let z = case.demos.row(seq, t);
            let e: Vec<f64> = (0..case.eq.p).map(|i| z[i] - h[i]).collect();
            r.extend(whiten(&chol_lower(p.feature_cov.at(t)), &e));
        }
    }
    r
}

/// Rolls `u_{0:T}` (stacked) through the test's dynamics from `m_0`.
fn shoot(case: &Case, us: &DVector<f64>) -> Vec<(Vec<f64>, Vec<f64>)> {
    let p = case.model.params();
    let m = case.eq.m;
    let mut x = p.initial.mean.as_slice().to_vec();
    (0..=p.horizon)
        .map(|t| {
            let u = us.as_slice()[t * m..(t + 1) * m].to_vec();
            let out = (x.clone(), u.clone());
            x = (case.eq.f)(&x, &u);
            out
        })
        .collect()
}

/// Whitened residuals of the deterministic problem over the stacked actions (single
/// shooting): `√(1/N) L_R⁻¹ (z^n_t − h(x_t, u_t))` and `L_S⁻¹ (u_t − K x_t − k)`.
fn control_residual(case: &Case, us: &DVector<f64>) -> Vec<f64> {
    let p = case.model.params();
    let w = (1.0 / case.demos.len() as f64).sqrt();
    let mut r = Vec::new();
    for (t, (x, u)) in shoot(case, us).iter().enumerate() {
        let ku = p.prior.gain.at(t) * DVector::from_column_slice(x) + p.prior.offset.at(t);
        let e: Vec<f64> = (0..case.eq.m).map(|i| u[i] - ku[i]).collect();
        r.extend(whiten(&chol_lower(p.prior.cov.at(t)), &e));
        let h = (case.eq.h)(x, u);
        for n in 0..case.demos.len() {
            if !case.demos.observed(n, t).is_empty() {
                let z = case.demos.row(n, t);
                let e: Vec<f64> = (0..case.eq.p).map(|i| w * (z[i] - h[i])).collect();
                r.extend(whiten(&chol_lower(p.feature_cov.at(t)), &e));
            }
        }
    }
    r
}

/// The Laplace approximation of `log p(Z)` with the Gauss–Newton Hessian, computed densely
/// at the MAP `v`: `log p(Z, v) + (D/2) log 2π − ½ log det(JᵀJ)`, `J` the whitened
/// residuals' Jacobian (central differences), `log p(Z, v) = −½‖r‖² − Σ ½ log det(2π Σ_i)`
/// over every Gaussian factor of the joint.
fn laplace_log_evidence(case: &Case, seq: usize, v: &DVector<f64>) -> f64 {
    let res = |v: &DVector<f64>| DVector::from_vec(posterior_residual(case, seq, v));
    let r0 = res(v);
    let mut jac = DMatrix::zeros(r0.len(), v.len());
    for j in 0..v.len() {
        let h = 1e-6 * v[j].abs().max(1.0);
        let (mut vp, mut vm) = (v.clone(), v.clone());
        vp[j] += h;
        vm[j] -= h;
        jac.set_column(j, &((res(&vp) - res(&vm)) / (2.0 * h)));
    }
    let ln2pi = (2.0 * std::f64::consts::PI).ln();
    let log_det = |a: &DMatrix<f64>| 2.0 * chol_lower(a).diagonal().map(|x| x.ln()).sum();
    let norm = |a: &DMatrix<f64>| -0.5 * (log_det(a) + a.nrows() as f64 * ln2pi);
    let p = case.model.params();
    let mut lz = -0.5 * r0.norm_squared() + norm(&p.initial.cov);
    for t in 0..=p.horizon {
        if t < p.horizon {
            lz += norm(p.process_cov.at(t));
        }
        lz += norm(p.prior.cov.at(t));
        if !case.demos.observed(seq, t).is_empty() {
            lz += norm(p.feature_cov.at(t));
        }
    }
    let h = jac.transpose() * &jac;
    lz + 0.5 * v.len() as f64 * ln2pi - 0.5 * log_det(&h)
}

pub(crate) fn check_vanilla(case: Case) {
    let sol = nonlinear::vanilla(&case.model, &case.demos, &IterationOptions::default()).unwrap();
    let (n, m) = (case.eq.n, case.eq.m);
    for (k, c) in sol.components().iter().enumerate() {
        let ctx = format!("{} sequence {k}", case.name);
        assert!(
            c.iteration.converged,
            "{ctx}: not converged in {} iterations",
            c.iteration.iterations
        );
        for w in c.iteration.objective_trace.windows(2) {
            assert!(w[1] <= w[0], "{ctx}: objective increased");
        }
        // The dense solver starts from the prior's mean rollout, as the iteration does.
        let start: Vec<f64> = case
            .model
            .prior_rollout()
            .unwrap()
            .iter()
            .flat_map(|v| v.iter().copied().collect::<Vec<_>>())
            .collect();
        let (map, grad) = dense_lm(DVector::from_vec(start), |v| {
            posterior_residual(&case, k, v)
        });
        assert!(
            grad < 1e-6,
            "{ctx}: dense solver did not converge (gradient {grad:.2e})"
        );
        let mut err: f64 = 0.0;
        for t in 0..=case.model.horizon() {
            let x = map.rows(t * (n + m), n);
            let u = map.rows(t * (n + m) + n, m);
            err = err.max((&c.iteration.nominal_state[t] - x).amax());
            err = err.max((&c.iteration.nominal_action[t] - u).amax());
            err = err.max((c.component.marginals.mean(t) - x).amax());
        }
        // Both stop at a stationary point of the same objective: the difference is the
        // solvers' residual error (the dense one's finite-difference gradient is good to
        // ~1e-9), far below the posterior spread (≥ 1e-3 here).
        let laplace = laplace_log_evidence(&case, k, &map);
        let ll = c.component.log_likelihood;
        eprintln!(
            "{ctx}: {} iterations, |MAP error| {err:.2e}, log p(Z) {ll} vs Laplace {laplace}",
            c.iteration.iterations
        );
        // The linearised model's evidence about the MAP is the Laplace approximation with
        // the Gauss–Newton Hessian (docs/nonlinear.md §9.3).
        assert!(
            (ll - laplace).abs() < 1e-6 * (1.0 + laplace.abs()),
            "{ctx}: log p(Z) {ll} vs Laplace {laplace}"
        );
        // A genuinely nonlinear problem: Gauss–Newton needs more than one step.
        assert!(
            c.iteration.iterations > 3,
            "{ctx}: only {} iterations",
            c.iteration.iterations
        );
        assert!(
            err < 1e-6,
            "{ctx}: smoothed mean differs from the dense MAP by {err:.2e}"
        );
        // At the library's own smoothed trajectory: no random perturbation (of 10⁻³ per
        // entry, far above the MAP error) lowers the exact negative log-posterior.
        let star: DVector<f64> = DVector::from_iterator(
            (n + m) * (case.model.horizon() + 1),
            (0..=case.model.horizon()).flat_map(|t| {
                c.iteration.nominal_state[t]
                    .iter()
                    .chain(c.iteration.nominal_action[t].iter())
                    .copied()
                    .collect::<Vec<_>>()
            }),
        );
        let j = |v: &DVector<f64>| {
            0.5 * posterior_residual(&case, k, v)
                .iter()
                .map(|r| r * r)
                .sum::<f64>()
        };
        let j0 = j(&star);
        let mut r = rng(1000 + k as u64);
        for _ in 0..40 {
            let d = randv(&mut r, star.len(), 1e-3);
            assert!(
                j(&(&star + &d)) > j0 && j(&(&star - &d)) > j0,
                "{ctx}: a perturbation lowers J"
            );
        }
    }
}

pub(crate) fn check_natural(case: Case) {
    let sol = nonlinear::natural(&case.model, &case.demos, &IterationOptions::default()).unwrap();
    let ctx = case.name;
    assert!(
        sol.iteration.converged,
        "{ctx}: not converged in {} iterations",
        sol.iteration.iterations
    );
    for w in sol.iteration.objective_trace.windows(2) {
        assert!(w[1] <= w[0], "{ctx}: cost increased");
    }
    let m = case.eq.m;
    let start: Vec<f64> = case
        .model
        .prior_rollout()
        .unwrap()
        .iter()
        .flat_map(|v| v.as_slice()[case.eq.n..].to_vec())
        .collect();
    let (us, grad) = dense_lm(DVector::from_vec(start), |v| control_residual(&case, v));
    assert!(
        grad < 1e-6,
        "{ctx}: dense solver did not converge (gradient {grad:.2e})"
    );
    let traj = shoot(&case, &us);
    let mut err: f64 = 0.0;
    for (t, (x, u)) in traj.iter().enumerate() {
        err = err.max((&sol.iteration.nominal_state[t] - DVector::from_column_slice(x)).amax());
        err = err.max((&sol.iteration.nominal_action[t] - DVector::from_column_slice(u)).amax());
        assert_eq!(u.len(), m);
    }
    eprintln!(
        "{ctx}: {} iterations, |optimum error| {err:.2e}",
        sol.iteration.iterations
    );
    assert!(
        sol.iteration.iterations > 3,
        "{ctx}: only {} iterations",
        sol.iteration.iterations
    );
    assert!(
        err < 1e-6,
        "{ctx}: nominal differs from the dense optimum by {err:.2e}"
    );
    // The final policy's mean at the nominal reproduces the nominal action.
    for t in 0..=case.model.horizon() {
        let u = sol.policy.step(t).mean(&sol.iteration.nominal_state[t]);
        assert!(
            (&u - &sol.iteration.nominal_action[t]).amax() < 1e-6,
            "{ctx}: policy off nominal at {t}"
        );
    }
}

#[test]
fn vanilla_arm_is_the_map() {
    check_vanilla(arm_case(2, vec![1.0, 0.8]));
}

#[test]
fn vanilla_three_link_arm_is_the_map() {
    check_vanilla(arm_case(1, vec![0.6, 0.5, 0.3]));
}

#[test]
fn vanilla_pendulum_is_the_map() {
    check_vanilla(pendulum_case(2));
}

#[test]
fn natural_arm_solves_the_deterministic_problem() {
    check_natural(arm_case(3, vec![1.0, 0.8]));
}

#[test]
fn natural_pendulum_solves_the_deterministic_problem() {
    check_natural(pendulum_case(3));
}

#[test]
fn analytic_jacobians_equal_finite_differences() {
    let mut r = rng(5);
    let models: Vec<Box<dyn ModelFunctions>> = vec![
        Box::new(PlanarArm::new(vec![1.0, 0.7], [0.2, 0.1], 0.01).unwrap()),
        Box::new(PlanarArm::new(vec![0.5, 0.4, 0.3], [0.0, 0.0], 0.1).unwrap()),
        Box::new(Pendulum::new(0.02, 0.9, 1.5, 9.81, 0.4).unwrap()),
    ];
    for f in &models {
        for _ in 0..20 {
            let x = randv(&mut r, f.state_dim(), 2.0);
            let u = randv(&mut r, f.action_dim(), 2.0);
            let (ef, eh) = jacobian_error(f.as_ref(), 0, x.as_slice(), u.as_slice()).unwrap();
            // Central differences: error O(ε^{2/3}) ≈ 4·10⁻¹¹ times the third derivative.
            assert!(
                ef.unwrap() < 1e-8,
                "{f:?}: transition Jacobian error {ef:?}"
            );
            assert!(eh.unwrap() < 1e-8, "{f:?}: feature Jacobian error {eh:?}");
        }
    }
}

#[test]
fn builtin_models_follow_their_equations() {
    let arm = PlanarArm::new(vec![1.0, 0.8], [0.1, -0.2], 0.05).unwrap();
    let eq = arm_equations(vec![1.0, 0.8], [0.1, -0.2], 0.05);
    let pend = Pendulum::new(0.05, 0.8, 1.2, 9.81, 0.3).unwrap();
    let peq = pendulum_equations(0.05, 0.8, 1.2, 9.81, 0.3);
    let mut r = rng(9);
    for (f, eq) in [(&arm as &dyn ModelFunctions, &eq), (&pend, &peq)] {
        for _ in 0..10 {
            let x = randv(&mut r, eq.n, 1.0);
            let u = randv(&mut r, eq.m, 1.0);
            let mut fx = vec![0.0; eq.n];
            f.transition(0, x.as_slice(), u.as_slice(), &mut fx);
            let mut h = vec![0.0; 2];
            f.feature(0, x.as_slice(), u.as_slice(), &mut h);
            let want_f = (eq.f)(x.as_slice(), u.as_slice());
            let want_h = (eq.h)(x.as_slice(), u.as_slice());
            for (a, b) in fx.iter().zip(&want_f).chain(h.iter().zip(&want_h)) {
                assert!((a - b).abs() < 1e-14, "{f:?}: {a} vs {b}");
            }
        }
    }
}

/// The nonlinear rollout of the learned N-APCD policy equals the test's own simulation
/// of `x_0 = m_0 + chol(P_0) e⁰`, `u_t = K x_t + k (+ chol(Σ_t) eᵘ_t)`,
/// `z_t = h(x_t, u_t) + chol(R) eᵛ_t`, `x_{t+1} = f(x_t, u_t) + chol(Q) eʷ_t` with the
/// test's model equations and the same draws, to `1e-12`.
#[test]
fn nonlinear_rollout_follows_the_model_equations() {
    use apcd::linear::{ActionMode, Noise, RunShape};
    for case in [arm_case(2, vec![1.0, 0.7]), pendulum_case(2)] {
        let p = case.model.params();
        let policy = nonlinear::natural(&case.model, &case.demos, &IterationOptions::default())
            .unwrap()
            .policy;
        let (n, m) = (case.eq.n, case.eq.m);
        let runs = 4;
        let noise = Noise::new(RunShape::new(runs, p.horizon, n, m, 2), 5);
        let (l0, lq, lr) = (
            chol_lower(&p.initial.cov),
            chol_lower(p.process_cov.at(0)),
            chol_lower(p.feature_cov.at(0)),
        );
        for mode in [ActionMode::Mean, ActionMode::Sampled] {
            let got = nonlinear::simulate(&case.model, &policy, &noise, mode).unwrap();
            for r in 0..runs {
                let col = |v: nalgebra::DMatrixView<'_, f64>| DVector::from(v.column(r));
                let mut x = &p.initial.mean + &l0 * col(noise.initial());
                for t in 0..=p.horizon {
                    let s = policy.step(t);
                    let mut u = s.gain() * &x + s.offset();
                    if mode == ActionMode::Sampled {
                        u += s.cov().clone().cholesky().unwrap().l() * col(noise.action(t));
                    }
                    let z = DVector::from_vec((case.eq.h)(x.as_slice(), u.as_slice()))
                        + &lr * col(noise.measurement(t));
                    let ctx = format!("{} {mode:?} run {r} step {t}", case.name);
                    assert_close_v(&got.state(r, t).into_owned(), &x, 1e-12, &ctx);
                    assert_close_v(&got.action(r, t).into_owned(), &u, 1e-12, &ctx);
                    assert_close_v(&got.feature(r, t).into_owned(), &z, 1e-12, &ctx);
                    if t < p.horizon {
                        x = DVector::from_vec((case.eq.f)(x.as_slice(), u.as_slice()))
                            + &lq * col(noise.process(t));
                    }
                }
            }
        }
    }
}

/// The shipped example `examples/arm/` (`model.json`, `demos.json`), read with the test's
/// own parsing of the JSON (a `planar_arm` with constant matrices and a prior of `S` only).
fn shipped_arm_case() -> Case {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../examples/arm");
    let read = |name: &str| -> serde_json::Value {
        let text = std::fs::read_to_string(format!("{dir}/{name}")).unwrap();
        serde_json::from_str(&text).unwrap()
    };
    let (model, demos) = (read("model.json"), read("demos.json"));
    let vector = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    let matrix = |v: &serde_json::Value| {
        let rows: Vec<Vec<f64>> = v.as_array().unwrap().iter().map(vector).collect();
        DMatrix::from_fn(rows.len(), rows[0].len(), |i, j| rows[i][j])
    };
    let links = vector(&model["links"]);
    let base = vector(&model["base"]);
    let base = [base[0], base[1]];
    let dt = model["dt"].as_f64().unwrap();
    let l = links.len();
    let s = matrix(&model["prior"]["S"]);
    let model = NonlinearModel::new(NonlinearParams {
        horizon: model["horizon"].as_u64().unwrap() as usize,
        functions: Arc::new(PlanarArm::new(links.clone(), base, dt).unwrap()),
        initial: InitialState {
            mean: DVector::from_vec(vector(&model["initial"]["mean"])),
            cov: matrix(&model["initial"]["cov"]),
        },
        process_cov: Steps::Constant(matrix(&model["process_cov"])),
        prior: Prior {
            gain: Steps::Constant(DMatrix::zeros(l, 2 * l)),
            offset: Steps::Constant(DVector::zeros(l)),
            cov: Steps::Constant(s),
        },
        feature_cov: Steps::Constant(matrix(&model["feature_cov"])),
    })
    .unwrap();
    let seqs = demos["sequences"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            s.as_array()
                .unwrap()
                .iter()
                .map(|row| row.as_array().unwrap().iter().map(|v| v.as_f64()).collect())
                .collect()
        })
        .collect();
    Case {
        name: "examples/arm",
        model,
        eq: arm_equations(links, base, dt),
        demos: Demonstrations::new(2, seqs).unwrap(),
    }
}

/// Stationarity of `½‖r(v)‖²` (the negative log-posterior `J` of sequence `seq`, with the
/// test's own equations, `posterior_residual`) at the stacked trajectory `v`: with the
/// gradient `g_j = Σ_i r_i ∂r_i/∂v_j` and the Gauss–Newton curvature
/// `H_jj = Σ_i (∂r_i/∂v_j)²` (central differences), `Σ_j g_j² / (2 H_jj)`, what Newton
/// steps along the coordinates one at a time would lower `J` by, relative to `J`.
fn relative_decrease(case: &Case, seq: usize, v: &DVector<f64>) -> f64 {
    let res = |v: &DVector<f64>| DVector::from_vec(posterior_residual(case, seq, v));
    let r0 = res(v);
    let mut decrease = 0.0;
    for j in 0..v.len() {
        let h = 1e-6 * v[j].abs().max(1.0);
        let (mut vp, mut vm) = (v.clone(), v.clone());
        vp[j] += h;
        vm[j] -= h;
        let col = (res(&vp) - res(&vm)) / (2.0 * h);
        let g = col.dot(&r0);
        decrease += g * g / (2.0 * col.norm_squared());
    }
    decrease / (0.5 * r0.norm_squared())
}

/// The shipped arm example converges with the default options (issue 23 item 10), to a
/// stationary point of each demonstration's negative log-posterior (the test's own
/// equations) on the demonstrations' branch of the inverse kinematics: elbow down
/// (`q_2 < 0`) as `m_0` and the teacher, with the hand within 5 cm of every demonstrated
/// position (the noise is 1 cm per coordinate, so the farthest of 201 is about 3.3 cm;
/// the elbow-up local minimum that the iteration used to find is 11 cm off at step 30).
#[test]
fn shipped_arm_example_converges_with_the_defaults() {
    let case = shipped_arm_case();
    let options = IterationOptions::default();
    let sol = nonlinear::vanilla(&case.model, &case.demos, &options).unwrap();
    let n = case.eq.n;
    for (k, c) in sol.components().iter().enumerate() {
        let it = &c.iteration;
        let ctx = format!("examples/arm sequence {k}");
        assert!(
            it.converged,
            "{ctx}: {:?} after {} iterations",
            it.outcome(options.max_iterations),
            it.iterations
        );
        let v = DVector::from_iterator(
            it.nominal_state.len() * (n + case.eq.m),
            it.nominal_state
                .iter()
                .zip(&it.nominal_action)
                .flat_map(|(x, u)| x.iter().chain(u.iter()).copied().collect::<Vec<_>>()),
        );
        let j = 0.5 * DVector::from_vec(posterior_residual(&case, k, &v)).norm_squared();
        let decrease = relative_decrease(&case, k, &v);
        let mut far: f64 = 0.0;
        for (t, x) in it.nominal_state.iter().enumerate() {
            assert!(x[1] < 0.0, "{ctx}: elbow up at step {t}: {x}");
            let h = (case.eq.h)(x.as_slice(), &[]);
            let z = case.demos.row(k, t);
            far = far.max(((z[0] - h[0]).powi(2) + (z[1] - h[1]).powi(2)).sqrt());
        }
        eprintln!(
            "{ctx}: {} iterations, J {j:.6} (iteration's {:.6}), coordinate-wise Newton decrease {decrease:.2e} of J, \
             farthest hand {far:.4} m",
            it.iterations, it.objective
        );
        assert!(
            (j - it.objective).abs() < 1e-9 * j,
            "{ctx}: J {j} vs {}",
            it.objective
        );
        assert!(
            decrease < 1e-12,
            "{ctx}: Newton steps would lower J by {decrease:.2e} of it"
        );
        assert!(
            far < 0.05,
            "{ctx}: hand {far} m from a demonstrated position"
        );
    }
}
