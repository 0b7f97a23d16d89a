//! V-APCD marginals of a mildly nonlinear model against a large particle smoother
//! (docs/nonlinear.md §9.6).
//!
//! The model is the pendulum swinging at ~0.8 rad with hand (tip) noise of 5 cm: the
//! posterior is close to Gaussian but not exactly, so the Laplace marginals `N(μ_t, C_t)`
//! of the V-APCD are compared with a forward-filter backward-smoother (FFBSm) reference
//! with `M = 3000` bootstrap particles.
//!
//! Tolerances and why: with an effective sample size of several hundred, the Monte Carlo
//! standard error of a smoothed mean is ≈ 0.05 σ_t and of a variance ≈ 7 %; the Laplace
//! bias for this curvature (σ_θ ≈ 0.05 rad against a feature curvature of O(1)) is an
//! order of magnitude smaller. We require every mean within 0.25 σ_t and every variance
//! within 30 % — about 4–5 standard errors, so the test is stable across seeds yet fails
//! if the marginals are off by a fraction of their width (as a filter-only marginal
//! or a wrong covariance would be).

use crate::common;

use std::sync::Arc;

use apcd::linear::{InitialState, Prior};
use apcd::nonlinear::{self, NonlinearModel, NonlinearParams, Pendulum};
use apcd::{Demonstrations, Steps};
use common::*;
use nalgebra::{DMatrix, DVector, Matrix2, Vector2};
use rand::RngExt;

const DT: f64 = 0.05;
const T: usize = 10;

fn model() -> NonlinearModel {
    let pend = Pendulum::new(DT, 0.8, 1.2, 9.81, 0.3).unwrap();
    NonlinearModel::new(NonlinearParams {
        horizon: T,
        functions: Arc::new(pend),
        initial: InitialState {
            mean: DVector::from_vec(vec![0.8, 0.0]),
            cov: DMatrix::from_diagonal(&DVector::from_vec(vec![0.01, 0.04])),
        },
        process_cov: Steps::Constant(DMatrix::from_diagonal(&DVector::from_vec(vec![1e-5, 1e-3]))),
        prior: Prior {
            gain: Steps::Constant(DMatrix::from_row_slice(1, 2, &[-0.5, -0.2])),
            offset: Steps::Constant(DVector::from_vec(vec![0.3])),
            cov: Steps::Constant(DMatrix::from_element(1, 1, 1.0)),
        },
        feature_cov: Steps::Constant(DMatrix::identity(2, 2) * 0.0025),
    })
    .unwrap()
}

#[test]
fn vanilla_marginals_match_a_particle_smoother() {
    let model = model();
    let f = model.functions();
    let p = model.params();
    let mut r = rng(42);
    // One demonstration from the model itself.
    let mut x = vec![0.85, 0.1];
    let mut rows = Vec::new();
    for t in 0..=T {
        let u = [0.3 - 0.5 * x[0] - 0.2 * x[1] + normal(&mut r)];
        let mut z = [0.0; 2];
        f.feature(t, &x, &u, &mut z);
        rows.push(z.iter().map(|v| Some(v + 0.05 * normal(&mut r))).collect());
        let mut next = [0.0; 2];
        f.transition(t, &x, &u, &mut next);
        x = vec![
            next[0] + 1e-5f64.sqrt() * normal(&mut r),
            next[1] + 1e-3f64.sqrt() * normal(&mut r),
        ];
    }
    let demos = Demonstrations::new(2, vec![rows]).unwrap();
    let c = nonlinear::vanilla_component(&model, &demos, 0, &Default::default()).unwrap();
    assert!(c.iteration.converged);

    // The pendulum is affine in u, so with u ~ ρ marginalised the transition of x is
    // Gaussian: x' ~ N(f(x, Kx + k), b S bᵀ + Q), b = ∂f/∂u.
    let b = Vector2::new(DT * DT / (1.2 * 0.64), DT / (1.2 * 0.64));
    let trans_cov = b * b.transpose() + Matrix2::new(1e-5, 0.0, 0.0, 1e-3);
    let trans_prec = trans_cov.try_inverse().unwrap();
    let mean_next = |x: &Vector2<f64>| {
        let u = [0.3 - 0.5 * x[0] - 0.2 * x[1]];
        let mut out = [0.0; 2];
        f.transition(0, x.as_slice(), &u, &mut out);
        Vector2::new(out[0], out[1])
    };
    let ltrans = trans_cov.cholesky().unwrap().l();
    let r_inv = 1.0 / 0.0025;
    let loglik = |t: usize, x: &Vector2<f64>| {
        let z = demos.row(0, t);
        let mut h = [0.0; 2];
        f.feature(t, x.as_slice(), &[0.0], &mut h);
        -0.5 * r_inv * ((z[0] - h[0]).powi(2) + (z[1] - h[1]).powi(2))
    };

    // Bootstrap filter, keeping every step's weighted particles.
    const M: usize = 3000;
    let l0 = p.initial.cov.clone().cholesky().unwrap().l();
    let mut parts: Vec<Vec<Vector2<f64>>> = Vec::new();
    let mut weights: Vec<Vec<f64>> = Vec::new();
    let mut cur: Vec<Vector2<f64>> = (0..M)
        .map(|_| {
            let e = &l0 * randv(&mut r, 2, 1.0);
            Vector2::new(0.8 + e[0], e[1])
        })
        .collect();
    for t in 0..=T {
        let lw: Vec<f64> = cur.iter().map(|x| loglik(t, x)).collect();
        let mx = lw.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let mut w: Vec<f64> = lw.iter().map(|l| (l - mx).exp()).collect();
        let s: f64 = w.iter().sum();
        w.iter_mut().for_each(|v| *v /= s);
        parts.push(cur.clone());
        weights.push(w.clone());
        if t < T {
            // Systematic resampling, then propagation.
            let u0: f64 = r.random::<f64>() / M as f64;
            let mut cum = 0.0;
            let mut i = 0;
            let mut next = Vec::with_capacity(M);
            for k in 0..M {
                let target = u0 + k as f64 / M as f64;
                while cum + w[i] < target && i + 1 < M {
                    cum += w[i];
                    i += 1;
                }
                let e = ltrans * Vector2::new(normal(&mut r), normal(&mut r));
                next.push(mean_next(&cur[i]) + e);
            }
            cur = next;
        }
    }
    // FFBSm: w_{t|T}^i ∝ w_t^i Σ_j w_{t+1|T}^j p(x_{t+1}^j | x_t^i) / Σ_k w_t^k p(x_{t+1}^j | x_t^k).
    let mut smooth = vec![vec![0.0; M]; T + 1];
    smooth[T] = weights[T].clone();
    for t in (0..T).rev() {
        let means: Vec<Vector2<f64>> = parts[t].iter().map(mean_next).collect();
        let dens = |j: usize, i: usize| {
            let e = parts[t + 1][j] - means[i];
            (-0.5 * e.dot(&(trans_prec * e))).exp()
        };
        let mut acc = vec![0.0; M];
        let next = smooth[t + 1].clone();
        for (j, wj) in next.iter().enumerate() {
            let col: Vec<f64> = (0..M).map(|i| weights[t][i] * dens(j, i)).collect();
            let norm: f64 = col.iter().sum();
            if norm > 0.0 {
                let s = wj / norm;
                for (a, c) in acc.iter_mut().zip(&col) {
                    *a += c * s;
                }
            }
        }
        let s: f64 = acc.iter().sum();
        smooth[t] = acc.iter().map(|v| v / s).collect();
    }
    for t in 0..=T {
        let w = &smooth[t];
        let ess = 1.0 / w.iter().map(|v| v * v).sum::<f64>();
        let mean: Vector2<f64> = parts[t].iter().zip(w).map(|(x, w)| x * *w).sum();
        let cov: Matrix2<f64> = parts[t]
            .iter()
            .zip(w)
            .map(|(x, w)| (x - mean) * (x - mean).transpose() * *w)
            .sum();
        let mu = c.component.marginals.mean(t);
        let cm = c.component.marginals.cov(t);
        for i in 0..2 {
            let sd = cm[(i, i)].sqrt();
            let dm = (mu[i] - mean[i]).abs() / sd;
            let dv = (cm[(i, i)] / cov[(i, i)] - 1.0).abs();
            eprintln!("t {t} x{i}: ESS {ess:.0}, mean off by {dm:.3} σ, variance off by {dv:.3}");
            assert!(
                dm < 0.25,
                "t {t} x{i}: mean off by {dm:.3} σ (ESS {ess:.0})"
            );
            assert!(
                dv < 0.30,
                "t {t} x{i}: variance off by {dv:.3} (ESS {ess:.0})"
            );
        }
    }
}
