//! Tuning by held-out likelihood, the calibrated policies and the coverage of held-out
//! features (docs/derivation.md §8.6, §8.7) against independent computations: the
//! held-out objective against an explicit leave-one-out loop scored by the joint-Gaussian
//! density of the stacked features; the tuned `cov_scale` against a brute-force grid; the
//! calibration inside cross-validation against the held-out data it must not see; the
//! predictive of the features against the unrolled joint and Monte Carlo, and the
//! coverage of closed-loop draws against the chi-square shares.

use crate::common;
use crate::evaluation::{joint_log_density, unroll_features, OPTIONS};

use apcd::evaluation::{
    calibrate, coverage, cross_validate, feature_predictive, heldout_log_likelihood,
    particle_log_likelihood, sampled_feature_predictive, tune_heldout, CalibrationSettings,
    CvSettings, HeldOutSettings, Method, ParticleSettings, TuneParam, TuneSettings,
};
use apcd::linear::{
    natural, vanilla, LinearGaussianModel, LinearGaussianPolicy, LinearGaussianStep, MixturePolicy,
    VanillaComponent,
};
use apcd::Demonstrations;
use common::*;

/// `policy` with every covariance multiplied by `c`, built step by step.
fn scaled(policy: &LinearGaussianPolicy, c: f64) -> LinearGaussianPolicy {
    LinearGaussianPolicy::new(
        (0..=policy.horizon())
            .map(|t| {
                LinearGaussianStep::new(
                    policy.gain(t).into_owned(),
                    policy.offset(t).into_owned(),
                    policy.cov(t).into_owned() * c,
                )
                .unwrap()
            })
            .collect(),
    )
}

/// The model with `Q_t ← c Q_t`, built from its parameters.
fn with_process_scale(model: &LinearGaussianModel, c: f64) -> LinearGaussianModel {
    let mut p = model.params().clone();
    p.transition.cov = p.transition.cov.map(|q| q * c);
    LinearGaussianModel::new(p).unwrap()
}

/// The folds `n mod K`, as lists of (test, train).
fn folds(n: usize, k: usize) -> Vec<(Vec<usize>, Vec<usize>)> {
    (0..k)
        .map(|f| {
            (
                (0..n).filter(|i| i % k == f).collect(),
                (0..n).filter(|i| i % k != f).collect(),
            )
        })
        .collect()
}

#[test]
fn the_heldout_objective_is_an_explicit_leave_one_out_loop() {
    for (case, o) in OPTIONS.iter().enumerate() {
        let mut r = rng(900 + case as u64);
        let model = random_model(&mut r, *o);
        let demos = random_demos(&mut r, 5, o.horizon + 1, o.p, 0.2);
        for (k, c, q) in [(None, 1.0, 1.0), (None, 6.5, 1.0), (Some(2), 0.3, 2.5)] {
            let n = demos.len();
            let explicit_model = with_process_scale(&model, q);
            // Learn on the N − 1 (or the other folds), score the ones left out by the
            // joint density of their stacked features under the scaled closed loop.
            let mut want = 0.0;
            for (test, train) in folds(n, k.unwrap_or(n)) {
                let sol = natural(&explicit_model, &demos.select(&train).unwrap()).unwrap();
                let zs = unroll_features(&explicit_model, &scaled(&sol.policy, c));
                for &i in &test {
                    want += joint_log_density(&zs, &demos, i);
                }
            }
            let got = heldout_log_likelihood(
                &model,
                &demos,
                &[(TuneParam::CovScale, c), (TuneParam::ProcessScale, q)],
                &HeldOutSettings {
                    method: Method::Natural,
                    folds: k,
                    particles: ParticleSettings::default(),
                },
            )
            .unwrap();
            assert!(
                (got - want).abs() <= 1e-8 * want.abs().max(1.0),
                "case {case} K {k:?} c {c} q {q}: {got} vs {want}"
            );
        }
    }
}

/// V-APCD: the same loop with the particle filter, each left-out demonstration scored
/// with its own streams (its index among all demonstrations), so the sums agree exactly.
#[test]
fn the_vanilla_heldout_objective_is_an_explicit_leave_one_out_loop() {
    let o = OPTIONS[0];
    let mut r = rng(911);
    let model = random_model(&mut r, o);
    let demos = random_demos(&mut r, 4, o.horizon + 1, o.p, 0.1);
    let particles = ParticleSettings {
        particles: 64,
        replicas: 2,
        seed: 5,
    };
    let c = 3.0;
    let mut want = 0.0;
    for (test, train) in folds(4, 4) {
        let sol = vanilla(&model, &demos.select(&train).unwrap()).unwrap();
        let mixture = MixturePolicy::new(
            sol.components()
                .iter()
                .map(|p| VanillaComponent {
                    policy: scaled(&p.policy, c),
                    value: p.value.clone(),
                    marginals: p.marginals.clone(),
                    log_likelihood: p.log_likelihood,
                })
                .collect(),
        );
        for &i in &test {
            want += particle_log_likelihood(&model, &mixture, &demos, i, particles)
                .unwrap()
                .log_likelihood;
        }
    }
    let got = heldout_log_likelihood(
        &model,
        &demos,
        &[(TuneParam::CovScale, c)],
        &HeldOutSettings {
            method: Method::Vanilla,
            folds: None,
            particles,
        },
    )
    .unwrap();
    assert_eq!(got, want);
}

/// The tuned `cov_scale` is the maximum of the objective: no point of a grid of 0.01
/// decades over two decades around it is higher, and the result reports the objective
/// there.
#[test]
fn tune_heldout_finds_the_maximum_of_a_brute_force_grid() {
    for (case, o) in OPTIONS.iter().enumerate().take(3) {
        let mut r = rng(930 + case as u64);
        let model = random_model(&mut r, *o);
        let demos = random_demos(&mut r, 4, o.horizon + 1, o.p, 0.0);
        let settings = HeldOutSettings {
            method: Method::Natural,
            folds: None,
            particles: ParticleSettings::default(),
        };
        let res = tune_heldout(
            &model,
            &demos,
            &[TuneParam::CovScale],
            &TuneSettings::default(),
            &settings,
        )
        .unwrap();
        let at = |c: f64| {
            heldout_log_likelihood(&model, &demos, &[(TuneParam::CovScale, c)], &settings).unwrap()
        };
        assert!((res.log_likelihood - at(res.cov_scale)).abs() < 1e-9 * res.log_likelihood.abs());
        let l0 = res.cov_scale.log10();
        for i in -100..=100 {
            let v = at(10f64.powf(l0 + 0.01 * i as f64));
            assert!(
                v <= res.log_likelihood + 1e-9 * v.abs().max(1.0),
                "case {case}: grid point {i} beats the optimum: {v} > {}",
                res.log_likelihood
            );
        }
        assert_eq!(res.steps, demos.len() * (o.horizon + 1));
    }
}

/// `cv` with `calibrate` tunes each fold on its training demonstrations only: changing the
/// held-out demonstration of fold 0 leaves fold 0's values exactly as they were (and they
/// are those of `calibrate` on its training demonstrations), while the folds that train on
/// it change — the check would see a calibration that used the held-out data.
#[test]
fn the_calibration_inside_cv_never_sees_the_held_out_demonstration() {
    let o = OPTIONS[1];
    let mut r = rng(950);
    let model = random_model(&mut r, o);
    let demos = random_demos(&mut r, 5, o.horizon + 1, o.p, 0.0);
    let particles = ParticleSettings::default();
    let settings = CvSettings {
        method: Method::Natural,
        tune: Vec::new(),
        tune_settings: TuneSettings::default(),
        folds: None,
        particles,
        calibrate: Some(CalibrationSettings::recommended(
            Method::Natural,
            None,
            particles,
        )),
    };
    let before = cross_validate(&model, &demos, &settings).unwrap();
    // Demonstration 0 (fold 0's held-out one) replaced by something far away.
    let rows: Vec<Vec<Vec<Option<f64>>>> = (0..demos.len())
        .map(|n| {
            (0..demos.steps())
                .map(|t| {
                    demos
                        .row(n, t)
                        .iter()
                        .map(|&v| Some(if n == 0 { 40.0 * v + 25.0 } else { v }))
                        .collect()
                })
                .collect()
        })
        .collect();
    let changed = Demonstrations::new(demos.feature_dim(), rows).unwrap();
    let after = cross_validate(&model, &changed, &settings).unwrap();
    assert_eq!(
        before[0].tuned, after[0].tuned,
        "fold 0 saw its held-out demonstration"
    );
    assert!(before[0]
        .tuned
        .iter()
        .any(|(p, _)| *p == TuneParam::CovScale));
    assert_ne!(before[0].score, after[0].score);
    assert!(
        (1..5).all(|f| before[f].tuned != after[f].tuned),
        "the folds training on demonstration 0 should change"
    );
    let direct = calibrate(
        &model,
        &demos.select(&[1, 2, 3, 4]).unwrap(),
        &CalibrationSettings::recommended(Method::Natural, None, particles),
    )
    .unwrap();
    assert_eq!(before[0].tuned, direct.values());
}

/// The exact predictive of the features is the marginal of the unrolled joint at each
/// step (`E[z_t]`, `Cov[z_t]`), and the sampled one agrees with it within Monte Carlo error.
#[test]
fn the_feature_predictive_is_the_marginal_of_the_joint_and_of_monte_carlo() {
    for (case, o) in OPTIONS.iter().enumerate() {
        let mut r = rng(970 + case as u64);
        let model = random_model(&mut r, *o);
        let demos = random_demos(&mut r, 3, o.horizon + 1, o.p, 0.0);
        let policy = natural(&model, &demos).unwrap().policy;
        let exact = feature_predictive(&model, &policy);
        let zs = unroll_features(&model, &policy);
        for (t, z) in zs.iter().enumerate() {
            assert_close_v(&exact.mean[t], &z.b, 1e-10, "predictive mean");
            assert_close(
                &exact.cov[t],
                &(&z.a * z.a.transpose()),
                1e-10,
                "predictive cov",
            );
        }
        let samples = 40_000;
        let mc = sampled_feature_predictive(&model, &policy, samples, 3).unwrap();
        for t in 0..=o.horizon {
            let c = &exact.cov[t];
            for i in 0..o.p {
                let sd = c[(i, i)].sqrt();
                let se = sd / (samples as f64).sqrt();
                assert!(
                    (mc.mean[t][i] - exact.mean[t][i]).abs() < 5.0 * se,
                    "case {case} t {t}: mean {} vs {}",
                    mc.mean[t][i],
                    exact.mean[t][i]
                );
                for j in 0..o.p {
                    // SE of a sample covariance ≈ √((c_ii c_jj + c_ij²) / S).
                    let se = ((c[(i, i)] * c[(j, j)] + c[(i, j)].powi(2)) / samples as f64).sqrt();
                    assert!(
                        (mc.cov[t][(i, j)] - c[(i, j)]).abs() < 5.0 * se,
                        "case {case} t {t}: cov ({i},{j}) {} vs {}",
                        mc.cov[t][(i, j)],
                        c[(i, j)]
                    );
                }
            }
        }
    }
}

/// Features drawn from the closed loop itself (Monte Carlo) fall inside the `1σ` and `2σ`
/// ellipses in the chi-square shares `P(χ²_k ≤ 1)`, `P(χ²_k ≤ 4)` (39.3 % and 86.5 % for
/// k = 2), with entries missing at random (each point its own `k`); a policy with a
/// covariance 100× too small covers far less.
#[test]
fn closed_loop_draws_are_covered_in_the_chi_square_shares() {
    // Closed forms of P(χ²_k ≤ x), independent of the series in the library.
    let erf = |x: f64| {
        let mut s = 0.0;
        let mut term = x;
        for n in 0..200 {
            s += term / (2 * n + 1) as f64;
            term *= -x * x / (n + 1) as f64;
        }
        2.0 / std::f64::consts::PI.sqrt() * s
    };
    let cdf = |k: usize, x: f64| match k {
        1 => erf((x / 2.0).sqrt()),
        2 => 1.0 - (-x / 2.0).exp(),
        3 => erf((x / 2.0).sqrt()) - (2.0 * x / std::f64::consts::PI).sqrt() * (-x / 2.0).exp(),
        _ => unreachable!(),
    };
    for (case, o) in OPTIONS.iter().enumerate() {
        let mut r = rng(990 + case as u64);
        let model = random_model(&mut r, *o);
        let train = random_demos(&mut r, 3, o.horizon + 1, o.p, 0.0);
        let policy = natural(&model, &train).unwrap().policy;
        let runs = 1500;
        let noise = apcd::linear::Noise::for_model(&model, runs, 77 + case as u64);
        let roll =
            apcd::linear::simulate(&model, &policy, &noise, apcd::linear::ActionMode::Sampled)
                .unwrap();
        let full = roll
            .feature_demonstrations(&(0..runs).collect::<Vec<_>>())
            .unwrap();
        // Every entry missing with probability 0.3 (a fixed pattern from the seed).
        let rows: Vec<Vec<Vec<Option<f64>>>> = (0..runs)
            .map(|n| {
                (0..full.steps())
                    .map(|t| {
                        full.row(n, t)
                            .iter()
                            .map(|&v| (rand::RngExt::random::<f64>(&mut r) >= 0.3).then_some(v))
                            .collect()
                    })
                    .collect()
            })
            .collect();
        let drawn = Demonstrations::new(o.p, rows).unwrap();
        let predictive = feature_predictive(&model, &policy);
        let (mut in1, mut in2, mut want1, mut want2, mut points) = (0.0, 0.0, 0.0, 0.0, 0usize);
        for n in 0..runs {
            let c = coverage(&predictive, &drawn, n).unwrap();
            if c.points == 0 {
                continue;
            }
            let k = c.points as f64;
            in1 += k * c.within_1sigma;
            in2 += k * c.within_2sigma;
            want1 += k * c.ideal_1sigma;
            want2 += k * c.ideal_2sigma;
            points += c.points;
            // The ideal shares, recomputed from each point's number of observed entries.
            let mut i1 = 0.0;
            for t in 0..drawn.steps() {
                let kt = drawn.observed(n, t).len();
                if kt > 0 {
                    i1 += cdf(kt, 1.0);
                }
            }
            assert!((c.ideal_1sigma * k - i1).abs() < 1e-9 * k);
        }
        let k = points as f64;
        let (s1, s2, w1, w2) = (in1 / k, in2 / k, want1 / k, want2 / k);
        // Points of one run are correlated: a generous 6 binomial standard errors.
        for (s, w) in [(s1, w1), (s2, w2)] {
            let se = (w * (1.0 - w) / k).sqrt();
            assert!(
                (s - w).abs() < 6.0 * se,
                "case {case}: share {s} vs ideal {w}"
            );
        }
        // Over-confident: the same draws against a closed loop with Σ/100 and R/100.
        let mut p = model.params().clone();
        p.emission.cov = p.emission.cov.map(|c| c / 100.0);
        p.transition.cov = p.transition.cov.map(|c| c / 100.0);
        p.initial.cov /= 100.0;
        let tight_model = LinearGaussianModel::new(p).unwrap();
        let tight = feature_predictive(
            &tight_model,
            &LinearGaussianPolicy::new(
                (0..=o.horizon)
                    .map(|t| {
                        LinearGaussianStep::new(
                            policy.gain(t).into_owned(),
                            policy.offset(t).into_owned(),
                            policy.cov(t).into_owned() / 100.0,
                        )
                        .unwrap()
                    })
                    .collect(),
            ),
        );
        let mut total1 = 0.0;
        for n in 0..runs {
            let c = coverage(&tight, &drawn, n).unwrap();
            if c.points > 0 {
                total1 += c.points as f64 * c.within_1sigma;
            }
        }
        assert!(
            total1 / k < 0.5 * w1,
            "case {case}: {} vs ideal {w1}",
            total1 / k
        );
    }
}
