//! Closed-loop simulation (`apcd::linear::simulate`): Monte Carlo moments against the
//! exact forward moments, common random numbers, the batched policy evaluations against
//! the per-state ones, the noise-free recursion, determinism and the cost helper.

use crate::common;

use apcd::linear::{
    simulate, tracking_costs, vanilla, ActionMode, BatchPolicy, Gaussian, LinearGaussianModel,
    LinearGaussianPolicy, LinearGaussianStep, Marginals, MixturePolicy, Noise, PerColumn, Rollout,
    RunShape, Simulator, ValueFunctions, VanillaComponent,
};
use apcd::{Error, Policy, Steps};
use common::{randn, random_demos, random_model, random_psd, randv, rng, ModelOptions};
use nalgebra::{DMatrix, DVector};
use rand_chacha::ChaCha8Rng;

fn options(n: usize, m: usize, p: usize, horizon: usize) -> ModelOptions {
    ModelOptions {
        n,
        m,
        p,
        horizon,
        time_varying: true,
        q_rank: n,
        p0_rank: n,
    }
}

/// A random time-varying linear-Gaussian policy.
fn random_policy(r: &mut ChaCha8Rng, n: usize, m: usize, horizon: usize) -> LinearGaussianPolicy {
    LinearGaussianPolicy::new(
        (0..=horizon)
            .map(|_| {
                LinearGaussianStep::new(
                    randn(r, m, n, 0.4),
                    randv(r, m, 0.5),
                    random_psd(r, m, m, 0.5),
                )
                .unwrap()
            })
            .collect(),
    )
}

/// Exact means and covariances of `x_t`, `u_t`, `z_t` under a linear-Gaussian policy,
/// propagated from scratch with the model's parameters.
struct Moments {
    x: Vec<(DVector<f64>, DMatrix<f64>)>,
    u: Vec<(DVector<f64>, DMatrix<f64>)>,
    z: Vec<(DVector<f64>, DMatrix<f64>)>,
}

fn exact_moments(model: &LinearGaussianModel, policy: &LinearGaussianPolicy) -> Moments {
    let pr = model.params();
    let (n, m) = (model.state_dim(), model.action_dim());
    let mut mean = pr.initial.mean.clone();
    let mut cov = pr.initial.cov.clone();
    let mut out = Moments {
        x: vec![],
        u: vec![],
        z: vec![],
    };
    for t in 0..=model.horizon() {
        let k = policy.gain(t).into_owned();
        let mu_u = &k * &mean + policy.offset(t);
        let kp = &k * &cov;
        let cov_u = &kp * k.transpose() + policy.cov(t);
        let mut m_xi = DVector::zeros(n + m);
        m_xi.rows_mut(0, n).copy_from(&mean);
        m_xi.rows_mut(n, m).copy_from(&mu_u);
        let mut p_xi = DMatrix::zeros(n + m, n + m);
        p_xi.view_mut((0, 0), (n, n)).copy_from(&cov);
        p_xi.view_mut((n, 0), (m, n)).copy_from(&kp);
        p_xi.view_mut((0, n), (n, m)).copy_from(&kp.transpose());
        p_xi.view_mut((n, n), (m, m)).copy_from(&cov_u);
        let g = pr.emission.matrix.at(t);
        out.z.push((
            g * &m_xi + pr.emission.offset.at(t),
            g * &p_xi * g.transpose() + pr.emission.cov.at(t),
        ));
        out.x.push((mean.clone(), cov.clone()));
        out.u.push((mu_u, cov_u));
        if t < model.horizon() {
            let f = pr.transition.matrix.at(t);
            mean = f * &m_xi + pr.transition.offset.at(t);
            cov = f * &p_xi * f.transpose() + pr.transition.cov.at(t);
        }
    }
    out
}

/// Sample mean and covariance of the columns of `xs`.
fn sample_moments(xs: &DMatrix<f64>) -> (DVector<f64>, DMatrix<f64>) {
    let r = xs.ncols() as f64;
    let mean = xs.column_mean();
    let c = xs - &mean * DVector::from_element(xs.ncols(), 1.0).transpose();
    (mean, &c * c.transpose() / (r - 1.0))
}

/// The largest deviation of the sample moments from `want`, in standard errors:
/// `se(x̄_i) = √(C_ii/R)`, `se(S_ij) = √((C_ii C_jj + C_ij²)/R)` for Gaussian data (floored
/// at rounding level for deterministic entries).
fn z_score(xs: &DMatrix<f64>, want: &(DVector<f64>, DMatrix<f64>)) -> f64 {
    let (mean, cov) = sample_moments(xs);
    let r = xs.ncols() as f64;
    let (wm, wc) = want;
    let floor = |v: f64| 1e-10 * (1.0 + v.abs());
    let mut worst: f64 = 0.0;
    for i in 0..mean.len() {
        let se = (wc[(i, i)] / r).sqrt().max(floor(wm[i]));
        worst = worst.max((mean[i] - wm[i]).abs() / se);
        for j in 0..=i {
            let se = ((wc[(i, i)] * wc[(j, j)] + wc[(i, j)].powi(2)) / r)
                .sqrt()
                .max(floor(wc[(i, j)]));
            worst = worst.max((cov[(i, j)] - wc[(i, j)]).abs() / se);
        }
    }
    worst
}

/// `[v_t of run 0, …, v_t of run R−1]` for one of the rollout's arrays.
fn at_step(
    rollout: &Rollout,
    t: usize,
    which: fn(&Rollout, usize, usize) -> DVector<f64>,
) -> DMatrix<f64> {
    let cols: Vec<DVector<f64>> = (0..rollout.shape().runs)
        .map(|r| which(rollout, r, t))
        .collect();
    DMatrix::from_columns(&cols)
}

fn x_of(r: &Rollout, run: usize, t: usize) -> DVector<f64> {
    r.state(run, t).into_owned()
}
fn u_of(r: &Rollout, run: usize, t: usize) -> DVector<f64> {
    r.action(run, t).into_owned()
}
fn z_of(r: &Rollout, run: usize, t: usize) -> DVector<f64> {
    r.feature(run, t).into_owned()
}

/// The worst z-score over all steps of states, actions and features.
fn worst_z(rollout: &Rollout, moments: &Moments) -> f64 {
    let mut worst: f64 = 0.0;
    for t in 0..=rollout.shape().horizon {
        worst = worst.max(z_score(&at_step(rollout, t, x_of), &moments.x[t]));
        worst = worst.max(z_score(&at_step(rollout, t, u_of), &moments.u[t]));
        worst = worst.max(z_score(&at_step(rollout, t, z_of), &moments.z[t]));
    }
    worst
}

#[test]
fn sampled_moments_match_the_exact_forward_moments() {
    // Full-rank and singular Q and P0; dimensions on and off the fixed-size table.
    for (seed, o) in [
        (1, options(3, 2, 2, 6)),
        (
            2,
            ModelOptions {
                q_rank: 1,
                p0_rank: 0,
                ..options(4, 2, 2, 5)
            },
        ),
        (
            3,
            ModelOptions {
                time_varying: false,
                ..options(2, 1, 1, 8)
            },
        ),
    ] {
        let mut r = rng(seed);
        let model = random_model(&mut r, o);
        let policy = random_policy(&mut r, o.n, o.m, o.horizon);
        let noise = Noise::for_model(&model, 20_000, 100 + seed);
        let rollout = simulate(&model, &policy, &noise, ActionMode::Sampled).unwrap();
        let exact = exact_moments(&model, &policy);
        let z = worst_z(&rollout, &exact);
        assert!(
            z < 5.0,
            "seed {seed}: worst deviation {z:.2} standard errors"
        );

        // Sanity: the same test detects a slightly different policy (offset shifted by 0.05,
        // covariance scaled by 1.2) and a different model (emission noise doubled).
        let mut steps: Vec<LinearGaussianStep> = (0..=o.horizon).map(|t| policy.step(t)).collect();
        steps = steps
            .iter()
            .map(|s| {
                LinearGaussianStep::new(
                    s.gain().clone(),
                    s.offset().add_scalar(0.05),
                    s.cov().clone(),
                )
                .unwrap()
            })
            .collect();
        let shifted = LinearGaussianPolicy::new(steps);
        let z = worst_z(&rollout, &exact_moments(&model, &shifted));
        assert!(
            z > 10.0,
            "seed {seed}: a shifted offset went unnoticed ({z:.2})"
        );
        let wider = LinearGaussianPolicy::new(
            (0..=o.horizon)
                .map(|t| {
                    let s = policy.step(t);
                    LinearGaussianStep::new(s.gain().clone(), s.offset().clone(), s.cov() * 1.2)
                        .unwrap()
                })
                .collect(),
        );
        let z = worst_z(&rollout, &exact_moments(&model, &wider));
        assert!(
            z > 10.0,
            "seed {seed}: a wider action noise went unnoticed ({z:.2})"
        );
        let mut params = model.params().clone();
        params.emission.cov = params.emission.cov.map(|c| c * 2.0);
        let noisier = LinearGaussianModel::new(params).unwrap();
        let z = worst_z(&rollout, &exact_moments(&noisier, &policy));
        assert!(z > 10.0, "seed {seed}: doubled R went unnoticed ({z:.2})");
    }
}

#[test]
fn mean_mode_moments_match_the_policy_without_action_noise() {
    let o = options(3, 2, 2, 5);
    let mut r = rng(7);
    let model = random_model(&mut r, o);
    let policy = random_policy(&mut r, o.n, o.m, o.horizon);
    let noise = Noise::for_model(&model, 20_000, 8);
    let rollout = simulate(&model, &policy, &noise, ActionMode::Mean).unwrap();
    // Mean mode is the same policy with Σ → 0 (a tiny covariance keeps it valid).
    let deterministic = LinearGaussianPolicy::new(
        (0..=o.horizon)
            .map(|t| {
                let s = policy.step(t);
                LinearGaussianStep::new(
                    s.gain().clone(),
                    s.offset().clone(),
                    DMatrix::identity(2, 2) * 1e-300,
                )
                .unwrap()
            })
            .collect(),
    );
    let z = worst_z(&rollout, &exact_moments(&model, &deterministic));
    assert!(z < 5.0, "worst deviation {z:.2} standard errors");
    for run in 0..20 {
        for t in 0..=o.horizon {
            assert_eq!(
                rollout.action(run, t).into_owned(),
                policy.mean_action(t, &rollout.state(run, t).into_owned())
            );
        }
    }
}

/// Per run and step: `u_t − (K x_t + k)`, `z_t − G ξ_t − g` and (before the horizon)
/// `x_{t+1} − F ξ_t − f`.
struct Residuals {
    action: Vec<DVector<f64>>,
    measurement: Vec<DVector<f64>>,
    process: Vec<DVector<f64>>,
}

fn residuals(model: &LinearGaussianModel, policy: &LinearGaussianPolicy, r: &Rollout) -> Residuals {
    let pr = model.params();
    let (n, m) = (model.state_dim(), model.action_dim());
    let mut out = Residuals {
        action: vec![],
        measurement: vec![],
        process: vec![],
    };
    let shape = r.shape();
    for run in 0..shape.runs {
        for t in 0..=shape.horizon {
            let x = r.state(run, t).into_owned();
            let u = r.action(run, t).into_owned();
            let mut xi = DVector::zeros(n + m);
            xi.rows_mut(0, n).copy_from(&x);
            xi.rows_mut(n, m).copy_from(&u);
            out.action.push(&u - policy.mean_action(t, &x));
            out.measurement.push(
                r.feature(run, t) - pr.emission.matrix.at(t) * &xi - pr.emission.offset.at(t),
            );
            if t < shape.horizon {
                out.process.push(
                    r.state(run, t + 1)
                        - pr.transition.matrix.at(t) * &xi
                        - pr.transition.offset.at(t),
                );
            }
        }
    }
    out
}

fn assert_same_draws(a: &[DVector<f64>], b: &[DVector<f64>]) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).amax() <= 1e-9 * (1.0 + x.amax()), "{x} vs {y}");
    }
}

#[test]
fn common_random_numbers_are_shared_across_policies() {
    let o = options(4, 2, 2, 12);
    let mut r = rng(11);
    let model = random_model(&mut r, o);
    let a = random_policy(&mut r, 4, 2, 12);
    let b = random_policy(&mut r, 4, 2, 12);
    // b with a's action covariances: the same action noise realisations.
    let b_same_cov = LinearGaussianPolicy::new(
        (0..=12)
            .map(|t| {
                let (sa, sb) = (a.step(t), b.step(t));
                LinearGaussianStep::new(sb.gain().clone(), sb.offset().clone(), sa.cov().clone())
                    .unwrap()
            })
            .collect(),
    );
    let noise = Noise::for_model(&model, 30, 5);
    let sim = Simulator::new(&model);
    for mode in [ActionMode::Mean, ActionMode::Sampled] {
        let ra = sim.run(&a, &noise, mode).unwrap();
        // The same noise and policy: bit-identical.
        assert_eq!(ra, sim.run(&a, &noise, mode).unwrap());
        assert_eq!(ra, simulate(&model, &a, &noise, mode).unwrap());
        let rb = sim.run(&b_same_cov, &noise, mode).unwrap();
        assert_ne!(ra.states(), rb.states());
        // Same initial states, and the same process, measurement and action noise
        // realisations whatever the policy.
        for run in 0..30 {
            assert_eq!(ra.state(run, 0), rb.state(run, 0));
        }
        let (ea, eb) = (
            residuals(&model, &a, &ra),
            residuals(&model, &b_same_cov, &rb),
        );
        assert_same_draws(&ea.action, &eb.action);
        assert_same_draws(&ea.measurement, &eb.measurement);
        assert_same_draws(&ea.process, &eb.process);
        if mode == ActionMode::Mean {
            assert!(ea.action.iter().all(|e| e.amax() == 0.0));
        } else {
            assert!(ea.action.iter().all(|e| e.amax() > 0.0));
        }
    }
    // A different seed gives different draws.
    let other = Noise::for_model(&model, 30, 6);
    assert_ne!(
        sim.run(&a, &noise, ActionMode::Mean).unwrap(),
        sim.run(&a, &other, ActionMode::Mean).unwrap()
    );
}

#[test]
fn the_draws_enter_through_the_documented_factors() {
    // x0 = m0 + chol(P0) e0; w = chol(Q) e; v = chol(R) e; u = K x + k + chol(Σ) e.
    let o = ModelOptions {
        time_varying: false,
        ..options(3, 2, 2, 3)
    };
    let mut r = rng(21);
    let model = random_model(&mut r, o);
    let policy = random_policy(&mut r, 3, 2, 3);
    let noise = Noise::for_model(&model, 4, 9);
    let roll = simulate(&model, &policy, &noise, ActionMode::Sampled).unwrap();
    let pr = model.params();
    let chol = |a: &DMatrix<f64>| a.clone().cholesky().unwrap().unpack();
    let res = residuals(&model, &policy, &roll);
    for run in 0..4 {
        let x0 = &pr.initial.mean + chol(&pr.initial.cov) * noise.initial().column(run);
        assert!((roll.state(run, 0) - x0).amax() < 1e-12);
        for t in 0..=3 {
            let u_noise = policy.cov_cholesky(t) * noise.action(t).column(run);
            assert!((&res.action[run * 4 + t] - u_noise).amax() < 1e-12);
            let v = chol(pr.emission.cov.at(t)) * noise.measurement(t).column(run);
            assert!((&res.measurement[run * 4 + t] - v).amax() < 1e-12);
            if t < 3 {
                let w = chol(pr.transition.cov.at(t)) * noise.process(t).column(run);
                assert!((&res.process[run * 3 + t] - w).amax() < 1e-12);
            }
        }
    }
}

#[test]
fn zero_noise_mean_mode_is_the_deterministic_recursion() {
    for (seed, o) in [(31, options(4, 2, 2, 20)), (32, options(5, 3, 2, 7))] {
        let mut r = rng(seed);
        let model = random_model(&mut r, o);
        let policy = random_policy(&mut r, o.n, o.m, o.horizon);
        let noise = Noise::zeros(RunShape::new(3, o.horizon, o.n, o.m, o.p));
        for mode in [ActionMode::Mean, ActionMode::Sampled] {
            let roll = simulate(&model, &policy, &noise, mode).unwrap();
            let pr = model.params();
            let mut x = pr.initial.mean.clone();
            for t in 0..=o.horizon {
                let u = policy.gain(t) * &x + policy.offset(t);
                let mut xi = DVector::zeros(o.n + o.m);
                xi.rows_mut(0, o.n).copy_from(&x);
                xi.rows_mut(o.n, o.m).copy_from(&u);
                let z = pr.emission.matrix.at(t) * &xi + pr.emission.offset.at(t);
                for run in 0..3 {
                    let tol = 1e-12 * (1.0 + x.amax());
                    assert!((roll.state(run, t) - &x).amax() <= tol, "x at {t}");
                    assert!((roll.action(run, t) - &u).amax() <= tol, "u at {t}");
                    assert!((roll.feature(run, t) - &z).amax() <= tol, "z at {t}");
                }
                if t < o.horizon {
                    x = pr.transition.matrix.at(t) * &xi + pr.transition.offset.at(t);
                }
            }
        }
    }
}

#[test]
fn noise_is_deterministic_and_prefix_stable() {
    let a = Noise::new(RunShape::new(20, 30, 4, 2, 3), 77);
    assert_eq!(a, Noise::new(RunShape::new(20, 30, 4, 2, 3), 77));
    assert_ne!(a, Noise::new(RunShape::new(20, 30, 4, 2, 3), 78));
    // Fewer runs or steps: a prefix of each kind of draw.
    let b = Noise::new(RunShape::new(7, 10, 4, 2, 3), 77);
    assert_eq!(b.initial(), a.initial().columns(0, 7));
    for t in 0..10 {
        assert_eq!(b.process(t), a.process(t).columns(0, 7));
    }
    for t in 0..=10 {
        assert_eq!(b.action(t), a.action(t).columns(0, 7));
        assert_eq!(b.measurement(t), a.measurement(t).columns(0, 7));
        assert_eq!(b.selection(t), &a.selection(t)[..7]);
    }
    // Other dimensions of one kind leave the other kinds' draws alone.
    let c = Noise::new(RunShape::new(20, 30, 4, 5, 3), 77);
    assert_eq!(c.process(4), a.process(4));
    assert_eq!(c.measurement(4), a.measurement(4));
    assert_ne!(c.action(4).rows(0, 2), a.action(4));
    // The draws look standard normal / uniform.
    let all: Vec<f64> = (0..30)
        .flat_map(|t| a.process(t).iter().copied().collect::<Vec<_>>())
        .collect();
    let mean = all.iter().sum::<f64>() / all.len() as f64;
    let var = all.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / all.len() as f64;
    assert!(mean.abs() < 5.0 / (all.len() as f64).sqrt(), "{mean}");
    assert!((var - 1.0).abs() < 0.1, "{var}");
    let u: Vec<f64> = (0..=30).flat_map(|t| a.selection(t).to_vec()).collect();
    assert!(u.iter().all(|&s| (0.0..1.0).contains(&s)));
    // Pinned values: the documented draw order (ChaCha8 streams, rand_distr's
    // StandardNormal) is part of the contract; a change here changes every experiment.
    assert_eq!(a.initial()[(0, 0)], -0.45622099743015365);
    assert_eq!(a.selection(3)[2], 0.5996854127561211);
    assert_eq!(a.process(29)[(3, 19)], -0.5120953985171953);
    assert_eq!(
        Noise::new(RunShape::new(1, 0, 4, 2, 3), 77).initial()[(0, 0)],
        a.initial()[(0, 0)]
    );
}

#[test]
fn batched_linear_mean_equals_mean_action() {
    for (n, m) in [(4, 2), (3, 2), (7, 3), (1, 1)] {
        let mut r = rng(40 + n as u64);
        let policy = random_policy(&mut r, n, m, 4);
        let xs = randn(&mut r, n, 37, 3.0);
        for t in 0..=4 {
            let mut out = DMatrix::zeros(0, 0);
            policy.mean_actions(t, &xs, &mut out);
            let mut via_trait = DMatrix::zeros(m, 37);
            BatchPolicy::mean_actions(&policy, t, &xs, &mut via_trait);
            assert_eq!(out, via_trait);
            for c in 0..37 {
                let x = xs.column(c).into_owned();
                assert_eq!(
                    out.column(c).into_owned(),
                    policy.mean_action(t, &x),
                    "n={n} t={t}"
                );
                let nalgebra = policy.gain(t) * &x + policy.offset(t);
                assert!((out.column(c) - nalgebra).amax() < 1e-12 * (1.0 + x.amax()));
            }
            // Generic per-column evaluation agrees.
            let mut generic = DMatrix::zeros(m, 37);
            PerColumn(&policy).mean_actions(t, &xs, &mut generic);
            assert_eq!(generic, out);
        }
    }
}

/// A V-APCD mixture from random demonstrations.
fn random_mixture(
    seed: u64,
    o: ModelOptions,
    sequences: usize,
) -> (LinearGaussianModel, MixturePolicy) {
    let mut r = rng(seed);
    let model = random_model(&mut r, o);
    let demos = random_demos(&mut r, sequences, o.horizon + 1, o.p, 0.2);
    let mix = vanilla(&model, &demos).unwrap().policy;
    (model, mix)
}

#[test]
fn batched_mixture_mean_equals_mean_action() {
    for (seed, o, seqs) in [
        (50, options(4, 2, 2, 10), 5),
        (51, options(2, 1, 1, 6), 3),
        (52, options(5, 3, 2, 4), 4),
        // Deterministic dynamics and a known initial state: singular marginals.
        (
            53,
            ModelOptions {
                q_rank: 0,
                p0_rank: 0,
                ..options(4, 2, 2, 6)
            },
            3,
        ),
    ] {
        let (_, mix) = random_mixture(seed, o, seqs);
        let mut r = rng(seed + 1000);
        // States spread widely (weights from balanced to underflowing) and at the marginal
        // means (on the support of singular marginals).
        let mut cols: Vec<DVector<f64>> = (0..40).map(|_| randv(&mut r, o.n, 2.0)).collect();
        for t in 0..=o.horizon {
            for c in mix.components() {
                cols.push(c.marginals.mean(t).into_owned());
            }
        }
        cols.push(DVector::from_element(o.n, 1e3));
        let xs = DMatrix::from_columns(&cols);
        for t in 0..=o.horizon {
            let mut out = DMatrix::zeros(o.m, xs.ncols());
            mix.mean_actions(t, &xs, &mut out);
            for c in 0..xs.ncols() {
                let x = xs.column(c).into_owned();
                let want = mix.mean_action(t, &x);
                assert_eq!(
                    out.column(c).into_owned(),
                    want,
                    "seed {seed} t {t} column {c}"
                );
                assert!(want.iter().all(|v| v.is_finite()));
                // And the mean is Σ_n w_n (K_n x + k_n) with the public log-weights.
                let lw = mix.log_weights(t, &x);
                let mut direct = DVector::zeros(o.m);
                for (comp, w) in mix.components().iter().zip(&lw) {
                    direct += comp.policy.mean_action(t, &x) * w.exp();
                }
                assert!(
                    (&direct - &want).amax() <= 1e-12 * (1.0 + want.amax()),
                    "{direct} vs {want}"
                );
            }
        }
    }
}

/// A component with the given marginal at every step and a constant policy `u = k`.
fn component(
    n: usize,
    horizon: usize,
    mean: DVector<f64>,
    cov: DMatrix<f64>,
    k: f64,
) -> VanillaComponent {
    let step = LinearGaussianStep::new(
        DMatrix::zeros(1, n),
        DVector::from_element(1, k),
        DMatrix::identity(1, 1),
    )
    .unwrap();
    let steps = horizon + 1;
    VanillaComponent {
        policy: LinearGaussianPolicy::new(vec![step; steps]),
        value: ValueFunctions::from_quadratics(&vec![
            apcd::linear::Quadratic {
                hessian: DMatrix::zeros(n, n),
                gradient: DVector::zeros(n),
            };
            steps
        ]),
        marginals: Marginals::from_gaussians(&vec![Gaussian { mean, cov }; steps]),
        log_likelihood: 0.0,
    }
}

#[test]
fn degenerate_marginals_and_the_uniform_fallback() {
    // Two components on the lines y = 0 and y = 1 (singular covariances).
    let a = component(
        2,
        2,
        DVector::from_vec(vec![0.0, 0.0]),
        DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 0.0])),
        1.0,
    );
    let b = component(
        2,
        2,
        DVector::from_vec(vec![0.0, 1.0]),
        DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 0.0])),
        3.0,
    );
    let mix = MixturePolicy::new(vec![a, b]);
    let xs = DMatrix::from_column_slice(2, 4, &[0.3, 0.0, -2.0, 1.0, 0.0, 0.5, 5.0, 0.0]);
    let mut out = DMatrix::zeros(1, 4);
    mix.mean_actions(1, &xs, &mut out);
    // On the first line, on the second, off both (uniform: mean 2), on the first again.
    assert_eq!(out.as_slice(), &[1.0, 3.0, 2.0, 1.0]);
    for c in 0..4 {
        assert_eq!(
            out.column(c).into_owned(),
            mix.mean_action(1, &xs.column(c).into_owned())
        );
    }
}

#[test]
fn sampled_mixture_picks_components_by_the_selection_draw() {
    // Two full-rank components with equal marginals: weights ½, ½.
    let cov = DMatrix::identity(2, 2);
    let a = component(2, 1, DVector::zeros(2), cov.clone(), -1.0);
    let b = component(2, 1, DVector::zeros(2), cov, 1.0);
    let mix = MixturePolicy::new(vec![a, b]);
    let xs = DMatrix::zeros(2, 4);
    let normals = [0.5, 0.5, -0.25, -0.25];
    let uniforms = [0.1, 0.6, 0.4999, 0.99];
    let mut out = DMatrix::zeros(1, 4);
    mix.sample_actions(0, &xs, &normals, &uniforms, &mut out);
    assert_eq!(out.as_slice(), &[-0.5, 1.5, -1.25, 0.75]);

    // Sampled rollouts of a mixture: the component frequencies follow the weights.
    let (model, mix) = random_mixture(60, options(4, 2, 2, 5), 3);
    let noise = Noise::for_model(&model, 500, 3);
    let s = simulate(&model, &mix, &noise, ActionMode::Sampled).unwrap();
    let m = simulate(&model, &mix, &noise, ActionMode::Mean).unwrap();
    assert_eq!(s.state(0, 0), m.state(0, 0));
    assert_ne!(s.actions(), m.actions());
    assert_eq!(
        s,
        simulate(&model, &mix, &noise, ActionMode::Sampled).unwrap()
    );
}

#[test]
fn a_generic_policy_runs_column_by_column() {
    /// `u = −x[0]`, deterministic.
    struct Brake(usize);
    impl Policy for Brake {
        type State = DVector<f64>;
        type Action = DVector<f64>;
        fn horizon(&self) -> usize {
            self.0
        }
        fn action(&self, _t: usize, x: &DVector<f64>) -> DVector<f64> {
            DVector::from_element(1, -x[0])
        }
        fn log_density(&self, _: usize, _: &DVector<f64>, _: &DVector<f64>) -> f64 {
            0.0
        }
        fn sample(&self, t: usize, x: &DVector<f64>, _: &mut dyn rand::Rng) -> DVector<f64> {
            self.action(t, x)
        }
    }
    impl BatchPolicy for Brake {}
    let o = options(2, 1, 1, 10);
    let model = random_model(&mut rng(70), o);
    let noise = Noise::for_model(&model, 10, 1);
    let direct = simulate(&model, &Brake(10), &noise, ActionMode::Sampled).unwrap();
    assert_eq!(
        direct,
        simulate(&model, &PerColumn(&Brake(10)), &noise, ActionMode::Mean).unwrap()
    );
    // The same as the equivalent linear-Gaussian policy.
    let step = LinearGaussianStep::new(
        DMatrix::from_row_slice(1, 2, &[-1.0, 0.0]),
        DVector::zeros(1),
        DMatrix::identity(1, 1),
    )
    .unwrap();
    let linear = LinearGaussianPolicy::new(vec![step; 11]);
    let lin = simulate(&model, &linear, &noise, ActionMode::Mean).unwrap();
    for (a, b) in lin.states().iter().zip(direct.states()) {
        assert!((a - b).abs() <= 1e-12 * (1.0 + a.abs()));
    }
}

#[test]
fn mismatches_are_errors() {
    let o = options(3, 2, 2, 5);
    let mut r = rng(80);
    let model = random_model(&mut r, o);
    let noise = Noise::for_model(&model, 4, 1);
    let short = random_policy(&mut r, 3, 2, 4);
    let e = simulate(&model, &short, &noise, ActionMode::Mean).unwrap_err();
    assert_eq!(
        e.to_string(),
        "policy: expected 6 per-step entries, found 5"
    );
    let wide = random_policy(&mut r, 4, 2, 5);
    let e = simulate(&model, &wide, &noise, ActionMode::Mean).unwrap_err();
    assert!(matches!(e, Error::Shape { .. }), "{e}");
    assert_eq!(e.to_string(), "policy gain: expected 2x3, found 2x4");
    let policy = random_policy(&mut r, 3, 2, 5);
    let e = simulate(
        &model,
        &policy,
        &Noise::new(RunShape::new(4, 6, 3, 2, 2), 1),
        ActionMode::Mean,
    )
    .unwrap_err();
    assert_eq!(e.to_string(), "noise: expected 6 per-step entries, found 7");
    let e = simulate(
        &model,
        &policy,
        &Noise::new(RunShape::new(4, 5, 3, 2, 1), 1),
        ActionMode::Mean,
    )
    .unwrap_err();
    assert_eq!(e.to_string(), "noise.measurement: expected 2x4, found 1x4");
    // Zero runs: an empty rollout.
    let empty = simulate(
        &model,
        &policy,
        &Noise::for_model(&model, 0, 1),
        ActionMode::Mean,
    )
    .unwrap();
    assert_eq!(
        (
            empty.shape().runs,
            empty.shape().horizon,
            empty.states().len()
        ),
        (0, 5, 0)
    );
}

#[test]
fn layout_and_feature_demonstrations() {
    let o = options(3, 2, 2, 4);
    let mut r = rng(90);
    let model = random_model(&mut r, o);
    let policy = random_policy(&mut r, 3, 2, 4);
    let roll = simulate(
        &model,
        &policy,
        &Noise::for_model(&model, 5, 2),
        ActionMode::Sampled,
    )
    .unwrap();
    assert_eq!(roll.states().len(), 5 * 5 * 3);
    assert_eq!(roll.actions().len(), 5 * 5 * 2);
    assert_eq!(roll.features().len(), 5 * 5 * 2);
    for run in 0..5 {
        for t in 0..5 {
            for i in 0..3 {
                assert_eq!(roll.states()[(t * 5 + run) * 3 + i], roll.state(run, t)[i]);
                assert_eq!(
                    roll.states_by_run()[(run * 5 + t) * 3 + i],
                    roll.state(run, t)[i]
                );
                assert_eq!(roll.states_at(t)[(i, run)], roll.state(run, t)[i]);
                assert_eq!(roll.run_states(run)[(i, t)], roll.state(run, t)[i]);
            }
            assert_eq!(roll.run_actions(run).column(t), roll.action(run, t));
            assert_eq!(roll.run_features(run).column(t), roll.feature(run, t));
            assert_eq!(roll.actions_at(t).column(run), roll.action(run, t));
            assert_eq!(roll.features_at(t).column(run), roll.feature(run, t));
            for i in 0..2 {
                assert_eq!(
                    roll.actions_by_run()[(run * 5 + t) * 2 + i],
                    roll.action(run, t)[i]
                );
                assert_eq!(
                    roll.features_by_run()[(run * 5 + t) * 2 + i],
                    roll.feature(run, t)[i]
                );
            }
        }
    }
    let demos = roll.feature_demonstrations(&[3, 1]).unwrap();
    assert_eq!((demos.len(), demos.steps(), demos.feature_dim()), (2, 5, 2));
    assert_eq!(demos.row(0, 2), roll.feature(3, 2).as_slice());
    assert_eq!(demos.row(1, 4), roll.feature(1, 4).as_slice());
    assert!(roll.feature_demonstrations(&[]).is_err());
    // Reusing a rollout's storage gives the same result.
    let sim = Simulator::new(&model);
    let mut reused = simulate(
        &model,
        &policy,
        &Noise::for_model(&model, 9, 3),
        ActionMode::Mean,
    )
    .unwrap();
    sim.run_into(
        &policy,
        &Noise::for_model(&model, 5, 2),
        ActionMode::Sampled,
        &mut reused,
    )
    .unwrap();
    assert_eq!(reused, roll);
}

#[test]
fn tracking_costs_match_a_direct_sum() {
    let o = options(4, 2, 2, 8);
    let mut r = rng(95);
    let model = random_model(&mut r, o);
    let policy = random_policy(&mut r, 4, 2, 8);
    let roll = simulate(
        &model,
        &policy,
        &Noise::for_model(&model, 6, 4),
        ActionMode::Sampled,
    )
    .unwrap();
    let wx = random_psd(&mut r, 4, 4, 2.0);
    let wu = random_psd(&mut r, 2, 2, 0.5);
    let reference: Vec<DVector<f64>> = (0..=8).map(|_| randv(&mut r, 4, 1.0)).collect();
    let costs = tracking_costs(&roll, &wx, &wu, &Steps::PerStep(reference.clone())).unwrap();
    assert_eq!(costs.len(), 6);
    for (run, j) in costs.iter().enumerate() {
        let want: f64 = (0..=8)
            .map(|t| {
                let e = roll.state(run, t) - &reference[t];
                let u = roll.action(run, t);
                (e.transpose() * &wx * &e)[0] + (u.transpose() * &wu * u)[0]
            })
            .sum();
        assert!((j - want).abs() <= 1e-12 * want.abs(), "{j} vs {want}");
    }
    let constant = tracking_costs(&roll, &wx, &wu, &Steps::Constant(DVector::zeros(4))).unwrap();
    assert!(constant.iter().all(|j| *j > 0.0));
    let e = tracking_costs(&roll, &wx, &wu, &Steps::PerStep(reference[..8].to_vec())).unwrap_err();
    assert_eq!(
        e.to_string(),
        "reference: expected 9 per-step entries, found 8"
    );
    let e = tracking_costs(&roll, &wu, &wu, &Steps::Constant(DVector::zeros(4))).unwrap_err();
    assert_eq!(e.to_string(), "Wx: expected 4x4, found 2x2");
    // The costs-only simulation gives the same costs and checks its arguments alike.
    let sim = Simulator::new(&model);
    let noise = Noise::for_model(&model, 6, 4);
    let direct = sim
        .tracking_costs(
            &policy,
            &noise,
            ActionMode::Sampled,
            &wx,
            &wu,
            &Steps::PerStep(reference.clone()),
        )
        .unwrap();
    assert_eq!(direct, costs);
    let e = sim
        .tracking_costs(
            &policy,
            &noise,
            ActionMode::Sampled,
            &wx,
            &wx,
            &Steps::PerStep(reference.clone()),
        )
        .unwrap_err();
    assert_eq!(e.to_string(), "Wu: expected 2x2, found 4x4");
    let e = sim
        .tracking_costs(
            &policy,
            &noise,
            ActionMode::Sampled,
            &wx,
            &wu,
            &Steps::PerStep(reference[..8].to_vec()),
        )
        .unwrap_err();
    assert_eq!(
        e.to_string(),
        "reference: expected 9 per-step entries, found 8"
    );
}

#[test]
fn an_lqr_teacher_runs_through_per_column_and_its_expected_cost_matches() {
    use apcd::linear::{Emission, InitialState, LinearGaussianParams, Prior, Transition};
    use apcd::lqr::{lqr, TrackingProblem};
    use nalgebra::{dmatrix, dvector};
    // A 1-D mass, x = (position, velocity), tracking a sine; E[J] = E[V_0(x_0)] for LQR.
    let (dt, horizon) = (0.1, 30);
    let a = dmatrix![1.0, dt; 0.0, 1.0];
    let b = dmatrix![dt * dt / 2.0; dt];
    let w = dmatrix![1e-3, 5e-4; 5e-4, 4e-3];
    let (wx, wu) = (dmatrix![100.0, 0.0; 0.0, 1.0], dmatrix![0.5]);
    let reference: Vec<DVector<f64>> = (0..=horizon)
        .map(|t| dvector![(t as f64 / 5.0).sin(), 0.0])
        .collect();
    let teacher = lqr(&TrackingProblem {
        a: Steps::Constant(a.clone()),
        b: Steps::Constant(b.clone()),
        noise_cov: Steps::Constant(w.clone()),
        state_weight: wx.clone(),
        action_weight: wu.clone(),
        reference: reference.clone(),
        risk: 0.0,
    })
    .unwrap();
    let (m0, p0) = (dvector![0.3, -0.1], dmatrix![0.05, 0.0; 0.0, 0.02]);
    let model = LinearGaussianModel::new(LinearGaussianParams {
        horizon,
        state_dim: 2,
        action_dim: 1,
        feature_dim: 1,
        initial: InitialState {
            mean: m0.clone(),
            cov: p0.clone(),
        },
        transition: Transition {
            matrix: Steps::Constant(dmatrix![1.0, dt, dt * dt / 2.0; 0.0, 1.0, dt]),
            offset: Steps::Constant(DVector::zeros(2)),
            cov: Steps::Constant(w),
        },
        prior: Prior {
            gain: Steps::Constant(DMatrix::zeros(1, 2)),
            offset: Steps::Constant(DVector::zeros(1)),
            cov: Steps::Constant(dmatrix![1.0]),
        },
        emission: Emission {
            matrix: Steps::Constant(dmatrix![1.0, 0.0, 0.0]),
            offset: Steps::Constant(DVector::zeros(1)),
            cov: Steps::Constant(dmatrix![0.01]),
        },
    })
    .unwrap();
    let noise = Noise::for_model(&model, 20_000, 17);
    let roll = simulate(&model, &PerColumn(&teacher), &noise, ActionMode::Mean).unwrap();
    for t in [0, 7, horizon] {
        let x = roll.state(5, t).into_owned();
        assert_eq!(roll.action(5, t).into_owned(), teacher.control(t, &x));
    }
    let j = tracking_costs(&roll, &wx, &wu, &Steps::PerStep(reference)).unwrap();
    let r = j.len() as f64;
    let mean = j.iter().sum::<f64>() / r;
    let sd = (j.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (r - 1.0)).sqrt();
    let (p, s, q) = (
        &teacher.value_hessians[0],
        &teacher.value_linear[0],
        teacher.value_constants[0],
    );
    let exact = (p * &p0).trace() + m0.dot(&(p * &m0)) - 2.0 * s.dot(&m0) + q;
    assert!(
        (mean - exact).abs() < 5.0 * sd / r.sqrt(),
        "mean J {mean} vs E[V_0(x_0)] {exact} (se {})",
        sd / r.sqrt()
    );
}

/// The runs of a rollout simulated in blocks of runs (`Noise::for_model_runs`) are those of
/// the whole experiment, bit for bit, for both kinds of policy and both action modes:
/// `apcd rollout` writes its output block by block.
#[test]
fn blocks_of_runs_simulate_exactly_as_the_whole_experiment() {
    for (seed, o) in [(70, options(4, 2, 2, 12)), (71, options(3, 1, 2, 7))] {
        let (model, mix) = random_mixture(seed, o, 4);
        let mut r = rng(seed + 100);
        let lin = random_policy(&mut r, o.n, o.m, o.horizon);
        let runs = 11;
        let whole_noise = Noise::for_model(&model, runs, 9);
        for mode in [ActionMode::Mean, ActionMode::Sampled] {
            let policies: [&dyn BatchPolicy; 2] = [&lin, &mix];
            for policy in policies {
                let whole = simulate(&model, policy, &whole_noise, mode).unwrap();
                let sim = Simulator::new(&model);
                let mut block = Rollout::new();
                for (first, count) in [(0, 4), (4, 1), (5, 6)] {
                    let noise = Noise::for_model_runs(&model, first, count, 9);
                    assert_eq!(noise.first_run(), first);
                    sim.run_into(policy, &noise, mode, &mut block).unwrap();
                    for b in 0..count {
                        let w = first + b;
                        assert_eq!(block.run_states(b), whole.run_states(w), "{mode:?} run {w}");
                        assert_eq!(block.run_actions(b), whole.run_actions(w));
                        assert_eq!(block.run_features(b), whole.run_features(w));
                    }
                }
            }
        }
    }
}

/// Which of a run's values first stops being finite, in the order the simulation checks
/// them: `x_0`, then per step `u_t`, `z_t`, `x_{t+1}`; as `(position, what, step)`.
type FirstBad = Option<(usize, &'static str, usize)>;

/// A run of the closed loop under a linear-Gaussian policy's mean actions, computed on its
/// own with nalgebra from the model's parameters and the run's draws (the Cholesky
/// factors of the positive definite covariances), reporting the first non-finite value.
fn first_non_finite_by_hand(
    model: &LinearGaussianModel,
    policy: &LinearGaussianPolicy,
    noise: &Noise,
    r: usize,
) -> FirstBad {
    let pr = model.params();
    let chol = |a: &DMatrix<f64>| a.clone().cholesky().unwrap().l();
    let finite = |v: &DVector<f64>| v.iter().all(|x| x.is_finite());
    let mut x = &pr.initial.mean + chol(&pr.initial.cov) * noise.initial().column(r);
    if !finite(&x) {
        return Some((0, "state", 0));
    }
    for t in 0..=model.horizon() {
        let u = policy.gain(t) * &x + policy.offset(t);
        if !finite(&u) {
            return Some((3 * t + 1, "action", t));
        }
        let xi = DVector::from_iterator(x.len() + u.len(), x.iter().chain(u.iter()).copied());
        let z = pr.emission.matrix.at(t) * &xi
            + pr.emission.offset.at(t)
            + chol(pr.emission.cov.at(t)) * noise.measurement(t).column(r);
        if !finite(&z) {
            return Some((3 * t + 2, "feature", t));
        }
        if t < model.horizon() {
            x = pr.transition.matrix.at(t) * &xi
                + pr.transition.offset.at(t)
                + chol(pr.transition.cov.at(t)) * noise.process(t).column(r);
            if !finite(&x) {
                return Some((3 * t + 3, "state", t + 1));
            }
        }
    }
    None
}

/// A closed loop that leaves the floats is an error naming the first run and step where a
/// state, action or feature stops being finite, as a by-hand simulation finds them: an
/// unstable model (`F = 1e7·[I 0]`) and a policy with an enormous gain (`1e308`). Runs are
/// named in the whole experiment when the noise is a block (`first_run = 5`).
#[test]
fn a_diverging_closed_loop_names_the_run_and_the_step() {
    let o = ModelOptions {
        time_varying: false,
        ..options(2, 1, 2, 60)
    };
    let mut r = rng(80);
    let base = random_model(&mut r, o);
    let mut unstable = base.params().clone();
    let mut f = DMatrix::zeros(2, 3);
    f[(0, 0)] = 1e7;
    f[(1, 1)] = 1e7;
    unstable.transition.matrix = Steps::Constant(f);
    let unstable = LinearGaussianModel::new(unstable).unwrap();
    let step = |k: f64| {
        LinearGaussianStep::new(
            DMatrix::from_element(1, 2, k),
            DVector::zeros(1),
            DMatrix::identity(1, 1),
        )
        .unwrap()
    };
    let calm = LinearGaussianPolicy::new(vec![step(0.0); 61]);
    let huge = LinearGaussianPolicy::new(vec![step(1e308); 61]);
    let mut seen = std::collections::HashSet::new();
    for (model, policy) in [(&unstable, &calm), (&base, &huge), (&unstable, &huge)] {
        for first in [0, 5] {
            let noise = Noise::for_model_runs(model, first, 8, 3);
            let expected = (0..8)
                .filter_map(|r| first_non_finite_by_hand(model, policy, &noise, r).map(|b| (b, r)))
                .min_by_key(|((pos, _, _), r)| (*pos, *r))
                .expect("the closed loop diverges");
            let ((_, what, step), run) = expected;
            let e = simulate(model, policy, &noise, ActionMode::Mean).unwrap_err();
            match &e {
                Error::SimulationNotFinite {
                    what: w,
                    run: found,
                    step: s,
                } => {
                    assert_eq!((w.as_str(), *found, *s), (what, first + run, step), "{e}");
                }
                other => panic!("expected SimulationNotFinite, got {other}"),
            }
            assert!(e
                .to_string()
                .contains(&format!("run {} at step {step}", first + run)));
            seen.insert(what);
        }
    }
    // The cases reach more than one kind of first non-finite value.
    assert!(seen.len() >= 2, "{seen:?}");
    // A stable loop is unaffected.
    assert!(simulate(
        &base,
        &calm,
        &Noise::for_model(&base, 8, 3),
        ActionMode::Mean
    )
    .is_ok());
}

/// The policy rebuilt from its gains, offsets and covariances alone (what a policy file
/// holds).
fn rebuilt(policy: &LinearGaussianPolicy) -> LinearGaussianPolicy {
    LinearGaussianPolicy::new(
        (0..=policy.horizon())
            .map(|t| {
                LinearGaussianStep::new(
                    policy.gain(t).into_owned(),
                    policy.offset(t).into_owned(),
                    policy.cov(t).into_owned(),
                )
                .expect("a positive definite covariance")
            })
            .collect(),
    )
}

#[test]
fn a_policy_rebuilt_from_its_covariances_samples_the_same_actions_bit_for_bit() {
    // The recursions' Cholesky factors of Σ*_t equal those of LinearGaussianStep::new, so
    // a policy read back from a file draws what the policy the recursions returned draws;
    // at a size of the fixed-size table and at one outside it.
    for (n, m, p, seed) in [(4, 2, 2, 120), (5, 3, 2, 121)] {
        let o = options(n, m, p, 12);
        let mut r = rng(seed);
        let model = random_model(&mut r, o);
        let demos = random_demos(&mut r, 3, o.horizon + 1, p, 0.2);
        let nat = apcd::linear::natural(&model, &demos).unwrap().policy;
        let comp = vanilla(&model, &demos).unwrap().components()[1]
            .policy
            .clone();
        for (what, policy) in [("natural", nat), ("vanilla component", comp)] {
            let again = rebuilt(&policy);
            for t in 0..=policy.horizon() {
                assert_eq!(
                    policy.cov_cholesky(t),
                    again.cov_cholesky(t),
                    "{what} ({n}, {m}, {p}) step {t}"
                );
            }
            let noise = Noise::for_model(&model, 5, 8);
            let a = simulate(&model, &policy, &noise, ActionMode::Sampled).unwrap();
            let b = simulate(&model, &again, &noise, ActionMode::Sampled).unwrap();
            assert_eq!(a, b, "{what} ({n}, {m}, {p})");
        }
    }
}
