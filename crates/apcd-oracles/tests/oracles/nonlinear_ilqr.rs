//! The iLQR teacher (docs/nonlinear.md §9.7) against independent computations:
//!
//! - on short horizons, for the 2-link arm (hand tracking) and the pendulum (tip
//!   tracking, nonlinear dynamics), the converged nominal actions are a stationary point
//!   of the deterministic objective `J(u_{0:T})` (central finite-difference gradient of
//!   the test's own shooting of the model equations ≈ 0) and equal the minimiser found by
//!   a dense Levenberg–Marquardt solver over the stacked actions;
//! - on a linear system with identity features the feedback gains and nominal actions are
//!   the exact LQR tracking controller's (`apcd::lqr::lqr`);
//! - the objective trace never increases; the teacher policy's mean at the nominal state
//!   is the nominal action; bad costs are typed errors.

use crate::common;

use std::sync::Arc;

use apcd::linear::{InitialState, Prior};
use apcd::lqr::{lqr, TrackingProblem};
use apcd::nonlinear::{
    ilqr, IterationOptions, ModelFunctions, NonlinearModel, NonlinearParams, Pendulum, PlanarArm,
    TrackingCost,
};
use apcd::Steps;
use common::*;
use nalgebra::{DMatrix, DVector};

/// A function of `(x, u)`.
pub(crate) type Fun = Box<dyn Fn(&[f64], &[f64]) -> Vec<f64>>;

/// The test's own model equations.
pub(crate) struct Equations {
    pub(crate) n: usize,
    pub(crate) m: usize,
    pub(crate) x0: Vec<f64>,
    pub(crate) f: Fun,
    pub(crate) h: Fun,
}

pub(crate) fn model_of(
    functions: Arc<dyn ModelFunctions>,
    horizon: usize,
    x0: &[f64],
) -> NonlinearModel {
    let (n, m, p) = (
        functions.state_dim(),
        functions.action_dim(),
        functions.feature_dim(),
    );
    NonlinearModel::new(NonlinearParams {
        horizon,
        functions,
        initial: InitialState {
            mean: DVector::from_column_slice(x0),
            cov: DMatrix::identity(n, n) * 1e-4,
        },
        process_cov: Steps::Constant(DMatrix::identity(n, n) * 1e-6),
        prior: Prior {
            gain: Steps::Constant(DMatrix::zeros(m, n)),
            offset: Steps::Constant(DVector::zeros(m)),
            cov: Steps::Constant(DMatrix::identity(m, m)),
        },
        feature_cov: Steps::Constant(DMatrix::identity(p, p) * 1e-4),
    })
    .unwrap()
}

/// A 2-link arm (base `(0.1, −0.2)`, `Δt = 0.05`, `T = 12`) and a seeded random hand
/// reference: a wiggly arc near the initial hand position.
fn arm_case(seed: u64) -> (NonlinearModel, Equations, TrackingCost) {
    let (links, base, dt, horizon) = (vec![1.0, 0.8], [0.1, -0.2], 0.05, 12);
    let x0 = vec![0.4, -0.9, 0.1, 0.2];
    let arm = PlanarArm::new(links.clone(), base, dt).unwrap();
    let model = model_of(Arc::new(arm), horizon, &x0);
    let h = move |x: &[f64], _: &[f64]| {
        let (a, b) = (x[0], x[0] + x[1]);
        vec![
            base[0] + links[0] * a.cos() + links[1] * b.cos(),
            base[1] + links[0] * a.sin() + links[1] * b.sin(),
        ]
    };
    let start = h(&x0, &[]);
    let mut r = rng(seed);
    let (a, w) = (randv(&mut r, 2, 0.3), randv(&mut r, 2, 0.1));
    let reference = (0..=horizon)
        .map(|t| {
            let s = t as f64 * dt;
            DVector::from_vec(vec![
                start[0] + a[0] * s + w[0] * (6.0 * s).sin(),
                start[1] + a[1] * s + w[1] * (5.0 * s).cos() - w[1],
            ])
        })
        .collect();
    let wz = DMatrix::from_row_slice(2, 2, &[400.0, 50.0, 50.0, 300.0]);
    let wu = DMatrix::from_row_slice(2, 2, &[0.05, 0.01, 0.01, 0.08]);
    let cost = TrackingCost::new(reference, wz, wu).unwrap();
    let eq = Equations {
        n: 4,
        m: 2,
        x0,
        f: Box::new(move |x, u| {
            let mut out = vec![0.0; 4];
            for j in 0..2 {
                out[j] = x[j] + dt * x[2 + j] + dt * dt / 2.0 * u[j];
                out[2 + j] = x[2 + j] + dt * u[j];
            }
            out
        }),
        h: Box::new(h),
    };
    (model, eq, cost)
}

/// A damped pendulum (`Δt = 0.05`, `T = 15`) swinging its tip towards a seeded target
/// path from `θ_0 = 0.6`.
fn pendulum_case(seed: u64) -> (NonlinearModel, Equations, TrackingCost) {
    let (dt, l, mass, g, b, horizon) = (0.05, 0.8, 1.2, 9.81, 0.3, 15);
    let x0 = vec![0.6, 0.0];
    let pend = Pendulum::new(dt, l, mass, g, b).unwrap();
    let model = model_of(Arc::new(pend), horizon, &x0);
    let mut r = rng(seed);
    let target = 1.0 + 0.3 * normal(&mut r);
    let reference = (0..=horizon)
        .map(|t| {
            let th = 0.6 + (target - 0.6) * (t as f64 / horizon as f64);
            DVector::from_vec(vec![l * th.sin(), -l * th.cos()])
        })
        .collect();
    let wz = DMatrix::identity(2, 2) * 200.0;
    let wu = DMatrix::identity(1, 1) * 0.02;
    let cost = TrackingCost::new(reference, wz, wu).unwrap();
    let eq = Equations {
        n: 2,
        m: 1,
        x0,
        f: Box::new(move |x, u| {
            let acc = -(g / l) * x[0].sin() - b * x[1] / (mass * l * l) + u[0] / (mass * l * l);
            let w = x[1] + dt * acc;
            vec![x[0] + dt * w, w]
        }),
        h: Box::new(move |x, _| vec![l * x[0].sin(), -l * x[0].cos()]),
    };
    (model, eq, cost)
}

/// The whitened residuals `(W_z^{½}(h(x_t) − r_t), W_u^{½} u_t)_{t=0..T}` of the stacked
/// actions, shooting the test's own equations from `x_0`: `J(u) = ½‖r(u)‖²`.
fn residual(eq: &Equations, cost: &TrackingCost, us: &DVector<f64>) -> Vec<f64> {
    let lz = cost.feature_weight().clone().cholesky().unwrap().l();
    let lu = cost.action_weight().clone().cholesky().unwrap().l();
    let mut x = eq.x0.clone();
    let mut out = Vec::new();
    for (t, r) in cost.reference().iter().enumerate() {
        let u = &us.as_slice()[t * eq.m..(t + 1) * eq.m];
        let e = DVector::from_vec((eq.h)(&x, u)) - r;
        out.extend((lz.transpose() * e).iter());
        out.extend((lu.transpose() * DVector::from_column_slice(u)).iter());
        x = (eq.f)(&x, u);
    }
    let _ = eq.n;
    out
}

fn objective(eq: &Equations, cost: &TrackingCost, us: &DVector<f64>) -> f64 {
    0.5 * residual(eq, cost, us).iter().map(|r| r * r).sum::<f64>()
}

/// Central finite-difference gradient of `J(u)`.
fn fd_gradient(eq: &Equations, cost: &TrackingCost, us: &DVector<f64>) -> DVector<f64> {
    DVector::from_fn(us.len(), |j, _| {
        let h = 1e-6 * us[j].abs().max(1.0);
        let (mut p, mut m) = (us.clone(), us.clone());
        p[j] += h;
        m[j] -= h;
        (objective(eq, cost, &p) - objective(eq, cost, &m)) / (2.0 * h)
    })
}

/// Levenberg–Marquardt on `½‖r(u)‖²` with finite-difference Jacobians, from `u`.
fn dense_lm(eq: &Equations, cost: &TrackingCost, mut v: DVector<f64>) -> DVector<f64> {
    let res = |v: &DVector<f64>| DVector::from_vec(residual(eq, cost, v));
    let c = |v: &DVector<f64>| 0.5 * res(v).norm_squared();
    let mut lambda = 1e-6;
    for _ in 0..500 {
        let r0 = res(&v);
        let mut jac = DMatrix::zeros(r0.len(), v.len());
        for j in 0..v.len() {
            let h = 1e-6 * v[j].abs().max(1.0);
            let (mut p, mut m) = (v.clone(), v.clone());
            p[j] += h;
            m[j] -= h;
            jac.set_column(j, &((res(&p) - res(&m)) / (2.0 * h)));
        }
        let g = jac.transpose() * &r0;
        let hess = jac.transpose() * &jac;
        let c0 = c(&v);
        loop {
            let a = &hess + DMatrix::from_diagonal(&hess.diagonal()) * lambda;
            let step = a.cholesky().unwrap().solve(&(-&g));
            let cand = &v + &step;
            if c(&cand) <= c0 {
                let small = step.amax() <= 1e-13 * v.amax().max(1.0);
                v = cand;
                lambda = (lambda / 3.0).max(1e-12);
                if small {
                    return v;
                }
                break;
            }
            lambda *= 4.0;
            if lambda > 1e12 {
                return v;
            }
        }
    }
    v
}

fn stacked(actions: &[DVector<f64>]) -> DVector<f64> {
    DVector::from_iterator(
        actions.iter().map(|a| a.len()).sum(),
        actions.iter().flat_map(|a| a.iter().copied()),
    )
}

pub(crate) fn check_stationary(
    name: &str,
    (model, eq, cost): (NonlinearModel, Equations, TrackingCost),
) {
    let horizon = model.horizon();
    let zeros = vec![DVector::zeros(eq.m); horizon + 1];
    let sol = ilqr(&model, &cost, &zeros, &IterationOptions::default()).unwrap();
    assert!(sol.iteration.converged, "{name}: iLQR did not converge");
    assert!(
        sol.iteration
            .objective_trace
            .windows(2)
            .all(|w| w[1] <= w[0]),
        "{name}: objective increased: {:?}",
        sol.iteration.objective_trace
    );
    let u = stacked(&sol.iteration.nominal_action);
    let u0 = stacked(&zeros);
    // The test's own objective at the solution is the library's.
    let j = objective(&eq, &cost, &u);
    assert!(
        (j - sol.iteration.objective).abs() <= 1e-10 * j.abs(),
        "{name}: J {j} vs {}",
        sol.iteration.objective
    );
    // Stationary: the gradient is tiny compared with the gradient at the start.
    let g0 = fd_gradient(&eq, &cost, &u0).amax();
    let g = fd_gradient(&eq, &cost, &u).amax();
    assert!(g0 > 1.0, "{name}: the problem starts at a stationary point");
    assert!(
        g <= 1e-6 * g0,
        "{name}: gradient {g:e} at the solution (start {g0:e})"
    );
    // The dense solver from the same start finds the same actions.
    let dense = dense_lm(&eq, &cost, u0);
    let diff = (&dense - &u).amax();
    assert!(
        diff <= 1e-6 * u.amax().max(1.0),
        "{name}: iLQR and dense LM differ by {diff:e}"
    );
    // The nominal states are the shooting of the nominal actions.
    let mut x = eq.x0.clone();
    for t in 0..=horizon {
        let d = (DVector::from_column_slice(&x) - &sol.iteration.nominal_state[t]).amax();
        assert!(d <= 1e-12, "{name}: nominal state {t} off by {d:e}");
        // The teacher's mean action at the nominal state is the nominal action.
        let mean = sol.policy.mean_action(t, &sol.iteration.nominal_state[t]);
        let d = (mean - &sol.iteration.nominal_action[t]).amax();
        assert!(
            d <= 1e-10,
            "{name}: policy mean at the nominal off by {d:e}"
        );
        x = (eq.f)(&x, sol.iteration.nominal_action[t].as_slice());
    }
}

#[test]
fn ilqr_arm_is_a_stationary_point_and_the_dense_minimiser() {
    for seed in [1, 2, 3] {
        check_stationary(&format!("arm seed {seed}"), arm_case(seed));
    }
}

#[test]
fn ilqr_pendulum_is_a_stationary_point_and_the_dense_minimiser() {
    for seed in [4, 5] {
        check_stationary(&format!("pendulum seed {seed}"), pendulum_case(seed));
    }
}

/// `x_{t+1} = A x + B u`, `h(x, u) = x`.
#[derive(Debug)]
struct Linear {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
}

impl ModelFunctions for Linear {
    fn state_dim(&self) -> usize {
        self.a.nrows()
    }
    fn action_dim(&self) -> usize {
        self.b.ncols()
    }
    fn feature_dim(&self) -> usize {
        self.a.nrows()
    }
    fn transition(&self, _t: usize, x: &[f64], u: &[f64], out: &mut [f64]) {
        let y = &self.a * DVector::from_column_slice(x) + &self.b * DVector::from_column_slice(u);
        out.copy_from_slice(y.as_slice());
    }
    fn feature(&self, _t: usize, x: &[f64], _u: &[f64], out: &mut [f64]) {
        out.copy_from_slice(x);
    }
}

#[test]
fn ilqr_on_a_linear_system_is_the_lqr_tracking_controller() {
    let mut r = rng(9);
    let (n, m, horizon) = (3, 2, 20);
    let a = DMatrix::identity(n, n) + randn(&mut r, n, n, 0.1);
    let b = randn(&mut r, n, m, 0.5);
    let x0 = randv(&mut r, n, 1.0);
    let wx = random_psd(&mut r, n, n, 2.0);
    let wu = random_psd(&mut r, m, m, 0.5);
    let reference: Vec<DVector<f64>> = (0..=horizon).map(|_| randv(&mut r, n, 1.0)).collect();
    let model = model_of(
        Arc::new(Linear {
            a: a.clone(),
            b: b.clone(),
        }),
        horizon,
        x0.as_slice(),
    );
    let cost = TrackingCost::new(reference.clone(), wx.clone(), wu.clone()).unwrap();
    let sol = ilqr(
        &model,
        &cost,
        &vec![DVector::zeros(m); horizon + 1],
        &IterationOptions::default(),
    )
    .unwrap();
    assert!(sol.iteration.converged);
    let teacher = lqr(&TrackingProblem {
        a: Steps::Constant(a),
        b: Steps::Constant(b),
        noise_cov: Steps::Constant(DMatrix::zeros(n, n)),
        state_weight: wx,
        action_weight: wu,
        reference,
        risk: 0.0,
    })
    .unwrap();
    for t in 0..=horizon {
        let dk = (&sol.gains[t] - &teacher.gains[t]).amax();
        assert!(dk <= 1e-9, "gain {t} differs by {dk:e}");
        let du = (teacher.control(t, &sol.iteration.nominal_state[t])
            - &sol.iteration.nominal_action[t])
            .amax();
        assert!(du <= 1e-9, "action {t} differs by {du:e}");
    }
}

#[test]
fn bad_costs_are_typed_errors() {
    let (model, _, cost) = arm_case(1);
    let r = cost.reference().to_vec();
    let wz = cost.feature_weight().clone();
    let wu = cost.action_weight().clone();
    let e = TrackingCost::new(r.clone(), wz.clone(), DMatrix::zeros(2, 2)).unwrap_err();
    assert!(e.to_string().contains("action_weight"), "{e}");
    let e = TrackingCost::new(r.clone(), -wz.clone(), wu.clone()).unwrap_err();
    assert!(e.to_string().contains("feature_weight"), "{e}");
    let mut bad = r.clone();
    bad[3][0] = f64::NAN;
    let e = TrackingCost::new(bad, wz.clone(), wu.clone()).unwrap_err();
    assert!(e.to_string().contains("reference"), "{e}");
    // A reference of the wrong horizon does not fit the model.
    let short = TrackingCost::new(r[..5].to_vec(), wz, wu).unwrap();
    let zeros = vec![DVector::zeros(2); model.horizon() + 1];
    let e = ilqr(&model, &short, &zeros, &IterationOptions::default()).unwrap_err();
    assert!(e.to_string().contains("reference"), "{e}");
}
