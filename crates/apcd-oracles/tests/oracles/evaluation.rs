//! The evaluation module against independent computations: the closed-loop
//! log-likelihood against the joint-Gaussian density of the stacked feature trajectory
//! (every variable an affine function of the independent noises), the particle estimate
//! against the exact value, the tuning against closed-form maximisers, and
//! cross-validation on data drawn from a known model.

use crate::common;

use apcd::evaluation::{
    closed_loop_log_likelihood, cross_validate, feature_path, log_evidence, noise_free_closed_loop,
    particle_log_likelihood, posterior_initial_mean, prior_policy, tune, CvSettings, Method,
    ParticleSettings, TuneParam, TuneSettings,
};
use apcd::linear::{
    vanilla_component, Emission, InitialState, LinearGaussianModel, LinearGaussianParams,
    LinearGaussianPolicy, LinearGaussianStep, MixturePolicy, Prior, Transition,
};
use apcd::{Demonstrations, Steps};
use common::*;
use nalgebra::{DMatrix, DVector};
use rand_chacha::ChaCha8Rng;

/// An affine function `a ε + b` of the stacked independent standard noises `ε`.
#[derive(Clone)]
pub(super) struct Aff {
    pub(super) a: DMatrix<f64>,
    pub(super) b: DVector<f64>,
}

/// Lower factor `L` with `C = L Lᵀ` for a PSD matrix (eigendecomposition).
fn psd_factor(c: &DMatrix<f64>) -> DMatrix<f64> {
    let e = c.clone().symmetric_eigen();
    let mut l = e.eigenvectors.clone();
    for j in 0..c.ncols() {
        let s = e.eigenvalues[j].max(0.0).sqrt();
        for i in 0..c.nrows() {
            l[(i, j)] *= s;
        }
    }
    l
}

/// The features `z_0..z_T` of the closed loop of `policy` in `model` as affine functions
/// of all noises, built by unrolling the equations directly (no filtering).
pub(super) fn unroll_features(
    model: &LinearGaussianModel,
    policy: &LinearGaussianPolicy,
) -> Vec<Aff> {
    let p = model.params();
    let (n, m, q, t_h) = (p.state_dim, p.action_dim, p.feature_dim, p.horizon);
    // Noise blocks: x_0 (n), then per step e_t (m), v_t (q), w_t (n).
    let total = n + (t_h + 1) * (m + q) + t_h * n;
    let mut next = 0usize;
    let mut block = |k: usize, factor: &DMatrix<f64>| -> DMatrix<f64> {
        let mut a = DMatrix::zeros(factor.nrows(), total);
        a.view_mut((0, next), (factor.nrows(), k)).copy_from(factor);
        next += k;
        a
    };
    let mut x = Aff {
        a: block(n, &psd_factor(&p.initial.cov)),
        b: p.initial.mean.clone(),
    };
    let mut zs = Vec::new();
    for t in 0..=t_h {
        let k = policy.gain(t).into_owned();
        let e = block(m, &psd_factor(&policy.cov(t).into_owned()));
        let u = Aff {
            a: &k * &x.a + e,
            b: &k * &x.b + policy.offset(t),
        };
        let mut xi = Aff {
            a: DMatrix::zeros(n + m, total),
            b: DVector::zeros(n + m),
        };
        xi.a.rows_mut(0, n).copy_from(&x.a);
        xi.a.rows_mut(n, m).copy_from(&u.a);
        xi.b.rows_mut(0, n).copy_from(&x.b);
        xi.b.rows_mut(n, m).copy_from(&u.b);
        let g = p.emission.matrix.at(t);
        let v = block(q, &psd_factor(p.emission.cov.at(t)));
        zs.push(Aff {
            a: g * &xi.a + v,
            b: g * &xi.b + p.emission.offset.at(t),
        });
        if t < t_h {
            let f = p.transition.matrix.at(t);
            let w = block(n, &psd_factor(p.transition.cov.at(t)));
            x = Aff {
                a: f * &xi.a + w,
                b: f * &xi.b + p.transition.offset.at(t),
            };
        }
    }
    zs
}

/// `log N(Z_obs; mean, cov)` of the stacked observed entries of sequence `seq`.
pub(super) fn joint_log_density(zs: &[Aff], demos: &Demonstrations, seq: usize) -> f64 {
    let mut rows = Vec::new();
    let mut means = Vec::new();
    let mut values = Vec::new();
    for (t, z) in zs.iter().enumerate() {
        for &i in demos.observed(seq, t) {
            rows.push(z.a.row(i).into_owned());
            means.push(z.b[i]);
            values.push(demos.row(seq, t)[i]);
        }
    }
    if rows.is_empty() {
        return 0.0;
    }
    let a = DMatrix::from_rows(&rows);
    let cov = &a * a.transpose();
    let r = DVector::from_vec(values) - DVector::from_vec(means);
    let k = r.len() as f64;
    let lu = cov.clone().lu();
    let det = lu.determinant();
    let sol = lu.solve(&r).unwrap();
    -0.5 * (k * (2.0 * std::f64::consts::PI).ln() + det.ln() + r.dot(&sol))
}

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

pub(super) const OPTIONS: [ModelOptions; 4] = [
    ModelOptions {
        n: 2,
        m: 1,
        p: 2,
        horizon: 4,
        time_varying: true,
        q_rank: 2,
        p0_rank: 2,
    },
    ModelOptions {
        n: 3,
        m: 2,
        p: 2,
        horizon: 5,
        time_varying: false,
        q_rank: 1,
        p0_rank: 0,
    },
    ModelOptions {
        n: 2,
        m: 2,
        p: 3,
        horizon: 3,
        time_varying: true,
        q_rank: 0,
        p0_rank: 1,
    },
    ModelOptions {
        n: 1,
        m: 1,
        p: 1,
        horizon: 6,
        time_varying: false,
        q_rank: 1,
        p0_rank: 1,
    },
];

#[test]
fn closed_loop_log_likelihood_is_the_joint_density() {
    for (i, o) in OPTIONS.iter().enumerate() {
        for missing in [0.0, 0.3] {
            let seed = 100 + i as u64 * 10 + (missing * 10.0) as u64;
            let mut r = rng(seed);
            let model = random_model(&mut r, *o);
            let policy = random_policy(&mut r, o.n, o.m, o.horizon);
            let demos = random_demos(&mut r, 3, o.horizon + 1, o.p, missing);
            let zs = unroll_features(&model, &policy);
            for s in 0..3 {
                let got = closed_loop_log_likelihood(&model, &policy, &demos, s).unwrap();
                let want = joint_log_density(&zs, &demos, s);
                assert!(
                    (got - want).abs() <= 1e-8 * (1.0 + want.abs()),
                    "seed {seed} {o:?} missing {missing} seq {s}: {got} vs {want}"
                );
            }
        }
    }
}

#[test]
fn prior_evidence_is_the_joint_density_and_the_vanilla_component_evidence() {
    for (i, o) in OPTIONS.iter().enumerate() {
        let mut r = rng(200 + i as u64);
        let model = random_model(&mut r, *o);
        let demos = random_demos(&mut r, 2, o.horizon + 1, o.p, 0.2);
        let zs = unroll_features(&model, &prior_policy(&model));
        let ev = log_evidence(&model, &demos).unwrap();
        for (s, e) in ev.iter().enumerate() {
            let want = joint_log_density(&zs, &demos, s);
            assert!(
                (e - want).abs() <= 1e-8 * (1.0 + want.abs()),
                "{o:?}: {e} vs {want}"
            );
            let c = vanilla_component(&model, &demos, s).unwrap();
            assert!((e - c.log_likelihood).abs() <= 1e-8 * (1.0 + want.abs()));
        }
    }
}

#[test]
fn mean_path_and_initial_posterior_match_the_joint() {
    for (i, o) in OPTIONS.iter().enumerate() {
        let mut r = rng(300 + i as u64);
        let model = random_model(&mut r, *o);
        let policy = random_policy(&mut r, o.n, o.m, o.horizon);
        let zs = unroll_features(&model, &policy);
        let m0 = model.params().initial.mean.clone();
        let (xs, us) = noise_free_closed_loop(&model, &policy, &m0);
        let path = feature_path(&model, &xs, &us);
        for (t, z) in path.iter().enumerate() {
            assert_close_v(z, &zs[t].b, 1e-10, &format!("{o:?}: mean feature at {t}"));
        }
        // E[x_0 | z_0] under the prior, from the joint of (x_0, z_0).
        let demos = random_demos(&mut r, 1, o.horizon + 1, o.p, 0.0);
        let prior = prior_policy(&model);
        let zp = unroll_features(&model, &prior);
        let n = o.n;
        let l0 = psd_factor(&model.params().initial.cov);
        let total = zp[0].a.ncols();
        let mut ax = DMatrix::zeros(n, total);
        ax.view_mut((0, 0), (n, n)).copy_from(&l0);
        let czz = &zp[0].a * zp[0].a.transpose();
        let cxz = &ax * zp[0].a.transpose();
        let z0 = DVector::from_row_slice(demos.row(0, 0));
        let want = &m0 + cxz * czz.lu().solve(&(z0 - &zp[0].b)).unwrap();
        let got = posterior_initial_mean(&model, &demos, 0).unwrap();
        assert_close_v(&got, &want, 1e-8, &format!("{o:?}: E[x_0 | z_0]"));
    }
}

#[test]
fn particle_estimate_agrees_with_the_exact_value_within_its_standard_error() {
    let o = ModelOptions {
        n: 2,
        m: 1,
        p: 2,
        horizon: 5,
        time_varying: true,
        q_rank: 2,
        p0_rank: 2,
    };
    let mut r = rng(400);
    let model = random_model(&mut r, o);
    let policy = random_policy(&mut r, o.n, o.m, o.horizon);
    // Demonstrations drawn near the closed loop's mean, so that the filter is not starved.
    let zs = unroll_features(&model, &policy);
    let rows: Vec<Vec<Option<f64>>> = zs
        .iter()
        .enumerate()
        .map(|(t, z)| {
            (0..o.p)
                .map(|i| (t != 2 || i == 0).then_some(z.b[i] + 0.5 * normal(&mut r)))
                .collect()
        })
        .collect();
    let demos = Demonstrations::new(o.p, vec![rows]).unwrap();
    let exact = closed_loop_log_likelihood(&model, &policy, &demos, 0).unwrap();
    let settings = ParticleSettings {
        particles: 2000,
        replicas: 16,
        seed: 1,
    };
    let est = particle_log_likelihood(&model, &policy, &demos, 0, settings).unwrap();
    assert!(
        est.standard_error > 0.0 && est.standard_error < 0.05,
        "se {}",
        est.standard_error
    );
    assert!(
        (est.log_likelihood - exact).abs() <= 3.0 * est.standard_error,
        "estimate {} ± {} vs exact {exact}",
        est.log_likelihood,
        est.standard_error
    );
    // The same through a one-component mixture (the V-APCD code path): its only component
    // is the V-APCD of this demonstration, whose closed loop is scored exactly too.
    let comp = vanilla_component(&model, &demos, 0).unwrap();
    let exact_c = closed_loop_log_likelihood(&model, &comp.policy, &demos, 0).unwrap();
    let mix = MixturePolicy::new(vec![comp]);
    let est_c = particle_log_likelihood(&model, &mix, &demos, 0, settings).unwrap();
    assert!(
        (est_c.log_likelihood - exact_c).abs() <= 3.0 * est_c.standard_error,
        "mixture: estimate {} ± {} vs exact {exact_c}",
        est_c.log_likelihood,
        est_c.standard_error
    );
    // Seeded: the same settings give the same numbers.
    let again = particle_log_likelihood(&model, &policy, &demos, 0, settings).unwrap();
    assert_eq!(again, est);
}

/// A scalar model whose evidence is in closed form: `x` is irrelevant (`F = 0`, `x_0 = 0`
/// known), feature 0 is the action plus noise (`z = u + v`, `u ~ N(0, σ²)`,
/// `v ~ N(0, r)`), feature 1 is the state plus noise (`z' = x + v'`, `x_{t+1} = w_t`,
/// `w ~ N(0, q)`). So `z_t ~ N(0, σ² + r)` for all `t` and `z'_t ~ N(0, c q + r')` for
/// `t ≥ 1` independently, and the evidence is maximised at `σ² = mean z² − r` and
/// `c = (mean_{t≥1} z'² − r')/q`.
fn closed_form_model(horizon: usize, sigma2: f64, r: f64, q: f64, r2: f64) -> LinearGaussianModel {
    LinearGaussianModel::new(LinearGaussianParams {
        horizon,
        state_dim: 1,
        action_dim: 1,
        feature_dim: 2,
        initial: InitialState {
            mean: DVector::zeros(1),
            cov: DMatrix::zeros(1, 1),
        },
        transition: Transition {
            matrix: Steps::Constant(DMatrix::zeros(1, 2)),
            offset: Steps::Constant(DVector::zeros(1)),
            cov: Steps::Constant(DMatrix::from_element(1, 1, q)),
        },
        prior: Prior {
            gain: Steps::Constant(DMatrix::zeros(1, 1)),
            offset: Steps::Constant(DVector::zeros(1)),
            cov: Steps::Constant(DMatrix::from_element(1, 1, sigma2)),
        },
        emission: Emission {
            matrix: Steps::Constant(DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 1.0, 0.0])),
            offset: Steps::Constant(DVector::zeros(2)),
            cov: Steps::Constant(DMatrix::from_row_slice(2, 2, &[r, 0.0, 0.0, r2])),
        },
    })
    .unwrap()
}

fn closed_form_demos(seed: u64, n: usize, horizon: usize, s1: f64, s2: f64) -> Demonstrations {
    let mut r = rng(seed);
    let seqs = (0..n)
        .map(|_| {
            (0..=horizon)
                .map(|_| vec![Some(s1 * normal(&mut r)), Some(s2 * normal(&mut r))])
                .collect()
        })
        .collect();
    Demonstrations::new(2, seqs).unwrap()
}

#[test]
fn tuning_finds_the_closed_form_maximisers() {
    let (horizon, r, q, r2) = (30, 0.5, 2.0, 0.3);
    let demos = closed_form_demos(500, 6, horizon, 2.0, 1.5);
    let mut sum0 = 0.0;
    let mut sum1 = 0.0;
    let mut count1 = 0usize;
    for s in 0..demos.len() {
        for t in 0..=horizon {
            sum0 += demos.row(s, t)[0].powi(2);
            if t >= 1 {
                sum1 += demos.row(s, t)[1].powi(2);
                count1 += 1;
            }
        }
    }
    let want_sigma2 = sum0 / (demos.len() * (horizon + 1)) as f64 - r;
    let want_c = (sum1 / count1 as f64 - r2) / q;
    let model = closed_form_model(horizon, 1.0, r, q, r2);
    let settings = TuneSettings::default();

    let one = tune(&model, &demos, &[TuneParam::Sigma2], &settings).unwrap();
    let got = one.values[0].1;
    assert!(
        (got / want_sigma2 - 1.0).abs() < 1e-3,
        "sigma2 {got} vs {want_sigma2}"
    );
    assert!(one.at_bound.is_empty());

    let both = tune(
        &model,
        &demos,
        &[TuneParam::ProcessScale, TuneParam::Sigma2],
        &settings,
    )
    .unwrap();
    assert_eq!(both.values[0].0, TuneParam::ProcessScale);
    let (c, s2) = (both.values[0].1, both.values[1].1);
    assert!(
        (c / want_c - 1.0).abs() < 1e-3,
        "process_scale {c} vs {want_c}"
    );
    assert!(
        (s2 / want_sigma2 - 1.0).abs() < 1e-3,
        "sigma2 {s2} vs {want_sigma2}"
    );
    // The reported evidence is the tuned model's, and the maximum.
    let ev: f64 = log_evidence(&both.model, &demos).unwrap().iter().sum();
    assert!((ev - both.log_evidence).abs() < 1e-9 * ev.abs());
    for f in [0.9, 1.1] {
        let m = closed_form_model(horizon, want_sigma2 * f, r, q * want_c, r2);
        let e: f64 = log_evidence(&m, &demos).unwrap().iter().sum();
        assert!(e < both.log_evidence);
    }

    // A factor on R in the same model: with σ² fixed, c_R = (mean z² − σ²)/r for the
    // first feature would be confounded with the second, so fix the second's noise by
    // giving it no data: the rows' second entries missing.
    let rows: Vec<Vec<Vec<Option<f64>>>> = demos
        .to_rows()
        .into_iter()
        .map(|s| s.into_iter().map(|row| vec![row[0], None]).collect())
        .collect();
    let first_only = Demonstrations::new(2, rows).unwrap();
    let model = closed_form_model(horizon, 1.0, r, q, r2);
    let fs = tune(&model, &first_only, &[TuneParam::FeatureScale], &settings).unwrap();
    let want_fs = (sum0 / (demos.len() * (horizon + 1)) as f64 - 1.0) / r;
    assert!(
        (fs.values[0].1 / want_fs - 1.0).abs() < 1e-3,
        "feature_scale {} vs {want_fs}",
        fs.values[0].1
    );
}

#[test]
fn tuning_reports_the_bound_and_rejects_bad_requests() {
    // Features of pure noise with variance below R: the evidence grows as σ² → 0.
    let demos = closed_form_demos(501, 3, 10, 0.1, 0.1);
    let model = closed_form_model(10, 1.0, 0.5, 2.0, 0.3);
    let res = tune(
        &model,
        &demos,
        &[TuneParam::Sigma2],
        &TuneSettings::default(),
    )
    .unwrap();
    assert_eq!(res.at_bound, vec![TuneParam::Sigma2]);
    assert!(tune(&model, &demos, &[], &TuneSettings::default()).is_err());
    assert!(tune(
        &model,
        &demos,
        &[TuneParam::Sigma2, TuneParam::Sigma2],
        &TuneSettings::default()
    )
    .is_err());
}

/// A point mass on a line, position observed, demonstrations drawn from the prior
/// closed loop with a known `σ²`.
fn point_mass(horizon: usize, sigma2: f64) -> LinearGaussianModel {
    let dt = 0.1;
    LinearGaussianModel::new(LinearGaussianParams {
        horizon,
        state_dim: 2,
        action_dim: 1,
        feature_dim: 1,
        initial: InitialState {
            mean: DVector::zeros(2),
            cov: DMatrix::identity(2, 2) * 0.1,
        },
        transition: Transition {
            matrix: Steps::Constant(DMatrix::from_row_slice(
                2,
                3,
                &[1.0, dt, 0.5 * dt * dt, 0.0, 1.0, dt],
            )),
            offset: Steps::Constant(DVector::zeros(2)),
            cov: Steps::Constant(DMatrix::identity(2, 2) * 1e-4),
        },
        prior: Prior {
            gain: Steps::Constant(DMatrix::zeros(1, 2)),
            offset: Steps::Constant(DVector::zeros(1)),
            cov: Steps::Constant(DMatrix::from_element(1, 1, sigma2)),
        },
        emission: Emission {
            matrix: Steps::Constant(DMatrix::from_row_slice(1, 3, &[1.0, 0.0, 0.0])),
            offset: Steps::Constant(DVector::zeros(1)),
            cov: Steps::Constant(DMatrix::from_element(1, 1, 0.01)),
        },
    })
    .unwrap()
}

/// Draws `n` feature sequences from the prior closed loop of `model`.
fn draw(model: &LinearGaussianModel, n: usize, seed: u64) -> Demonstrations {
    let noise = apcd::linear::Noise::for_model(model, n, seed);
    let prior = prior_policy(model);
    let roll =
        apcd::linear::simulate(model, &prior, &noise, apcd::linear::ActionMode::Sampled).unwrap();
    roll.feature_demonstrations(&(0..n).collect::<Vec<_>>())
        .unwrap()
}

#[test]
fn cross_validation_prefers_the_true_sigma2() {
    let true_sigma2 = 30.0;
    let truth = point_mass(40, true_sigma2);
    let demos = draw(&truth, 12, 9);
    let start = point_mass(40, 1.0);
    let settings = CvSettings {
        method: Method::Natural,
        tune: vec![TuneParam::Sigma2],
        tune_settings: TuneSettings::default(),
        folds: Some(4),
        particles: ParticleSettings::default(),
        calibrate: None,
    };
    let cv = cross_validate(&start, &demos, &settings).unwrap();
    assert_eq!(cv.len(), 12);
    for h in &cv {
        assert_eq!(h.fold, h.demo % 4);
        let s2 = h.tuned[0].1;
        assert!(
            (s2 / true_sigma2).ln().abs() < 0.3_f64.ln_1p(),
            "fold {}: sigma2 {s2}",
            h.fold
        );
        assert!(h.score.log_likelihood.is_finite() && h.score.log_likelihood_se == 0.0);
        assert_eq!(h.score.steps, 41);
    }
    // Held out, the evidence of the demonstrations is highest at the true σ² among
    // candidates a decade either side.
    let held = |s2: f64| -> f64 {
        log_evidence(&point_mass(40, s2), &demos)
            .unwrap()
            .iter()
            .sum()
    };
    assert!(held(true_sigma2) > held(true_sigma2 * 10.0));
    assert!(held(true_sigma2) > held(true_sigma2 / 10.0));
}

/// A parameter the evidence does not depend on is reported flat and left as the model has
/// it: `σ²` when the feature that sees the action is never observed (the action moves
/// nothing else: `F = 0`), and every parameter when nothing at all is observed. The model's
/// `S` stays `σ² = 1` (it was set to the middle of the search range, 10², before).
#[test]
fn tuning_reports_flat_parameters_and_leaves_them_alone() {
    let horizon = 12;
    let demos = closed_form_demos(7, 4, horizon, 2.0, 1.5);
    let second_only: Vec<Vec<Vec<Option<f64>>>> = demos
        .to_rows()
        .into_iter()
        .map(|s| s.into_iter().map(|row| vec![None, row[1]]).collect())
        .collect();
    let second_only = Demonstrations::new(2, second_only).unwrap();
    let model = closed_form_model(horizon, 1.0, 0.5, 2.0, 0.3);
    let settings = TuneSettings::default();

    let res = tune(&model, &second_only, &[TuneParam::Sigma2], &settings).unwrap();
    assert_eq!(res.flat, vec![TuneParam::Sigma2]);
    assert!(res.values.is_empty() && res.at_bound.is_empty() && res.ridges.is_empty());
    assert_eq!(res.model.params(), model.params(), "the model is unchanged");

    // With a parameter that matters beside it, that one is tuned, the flat one left.
    let res = tune(
        &model,
        &second_only,
        &[TuneParam::Sigma2, TuneParam::ProcessScale],
        &settings,
    )
    .unwrap();
    assert_eq!(res.flat, vec![TuneParam::Sigma2]);
    assert_eq!(res.values.len(), 1);
    assert_eq!(res.values[0].0, TuneParam::ProcessScale);
    assert_eq!(res.model.params().prior.cov, model.params().prior.cov);

    // Nothing observed: every parameter is flat, the evidence is log 1 = 0.
    let nothing = Demonstrations::new(2, vec![vec![vec![None, None]; horizon + 1]; 2]).unwrap();
    let all = [
        TuneParam::Sigma2,
        TuneParam::FeatureScale,
        TuneParam::ProcessScale,
    ];
    let res = tune(&model, &nothing, &all, &settings).unwrap();
    assert_eq!(res.flat, all.to_vec());
    assert_eq!(res.log_evidence, 0.0);
    assert_eq!(res.model.params(), model.params());
}

/// `σ²` and a factor on `R` that only ever add up (`z = u + v`, the other feature never
/// observed, so `var z = σ² + c r`) are one identified combination: both orders of the
/// parameters reach the closed-form maximum of the evidence (`σ² + c r = mean z²`) and
/// report the ridge, whose direction is the tangent of `σ² + c r = const`.
#[test]
fn tuning_reports_parameters_that_are_not_separately_identified() {
    let (horizon, r) = (20, 0.5);
    let demos = closed_form_demos(11, 5, horizon, 2.0, 1.5);
    let first_only: Vec<Vec<Vec<Option<f64>>>> = demos
        .to_rows()
        .into_iter()
        .map(|s| s.into_iter().map(|row| vec![row[0], None]).collect())
        .collect();
    let first_only = Demonstrations::new(2, first_only).unwrap();
    let mut sum = 0.0;
    for s in 0..first_only.len() {
        for t in 0..=horizon {
            sum += first_only.row(s, t)[0].powi(2);
        }
    }
    let variance = sum / (first_only.len() * (horizon + 1)) as f64;
    let model = closed_form_model(horizon, 1.0, r, 2.0, 0.3);
    let best = {
        // The maximum: any (σ², c) with σ² + c r = mean z², e.g. c = 1.
        let m = closed_form_model(horizon, variance - r, r, 2.0, 0.3);
        log_evidence(&m, &first_only).unwrap().iter().sum::<f64>()
    };
    for params in [
        [TuneParam::Sigma2, TuneParam::FeatureScale],
        [TuneParam::FeatureScale, TuneParam::Sigma2],
    ] {
        let res = tune(&model, &first_only, &params, &TuneSettings::default()).unwrap();
        assert!(
            (res.log_evidence - best).abs() <= 1e-9 * best.abs(),
            "{params:?}: {} vs the maximum {best}",
            res.log_evidence
        );
        let value = |p| res.values.iter().find(|v| v.0 == p).unwrap().1;
        let total = value(TuneParam::Sigma2) + value(TuneParam::FeatureScale) * r;
        assert!(
            (total / variance - 1.0).abs() < 1e-4,
            "{params:?}: σ² + c r = {total}"
        );
        assert_eq!(res.ridges.len(), 1, "{params:?}: {:?}", res.ridges);
        // The ridge σ² + c r = const in log10 units: its tangent (v_σ, v_c) satisfies
        // v_σ σ² + v_c c r = 0.
        let along = |p| res.ridges[0].iter().find(|v| v.0 == p).unwrap().1;
        let (s2, c) = (value(TuneParam::Sigma2), value(TuneParam::FeatureScale));
        let tangent = along(TuneParam::Sigma2) * s2 + along(TuneParam::FeatureScale) * c * r;
        assert!(tangent.abs() < 1e-2 * total, "{params:?}: {:?}", res.ridges);
    }
}

/// A point mass `x = (p, v)` pushed by its action and by Brownian force noise, its
/// position observed: the prior's `σ²` and the factor on `Q` both drive the force, so the
/// evidence has a long curved ridge between them. The joint search finds the same `σ²`
/// whichever parameter comes first (the coordinate search stopped at 47 in one order and
/// 98 in the other on the point-mass example), and no point of a fine brute-force grid
/// around its answer has a higher evidence.
#[test]
fn joint_tuning_does_not_depend_on_the_order_of_the_parameters() {
    let (horizon, dt, r) = (30, 0.1, 0.01);
    let model_with = |sigma2: f64, q: f64| {
        LinearGaussianModel::new(LinearGaussianParams {
            horizon,
            state_dim: 2,
            action_dim: 1,
            feature_dim: 1,
            initial: InitialState {
                mean: DVector::zeros(2),
                cov: DMatrix::identity(2, 2) * 0.01,
            },
            transition: Transition {
                matrix: Steps::Constant(DMatrix::from_row_slice(
                    2,
                    3,
                    &[1.0, dt, dt * dt / 2.0, 0.0, 1.0, dt],
                )),
                offset: Steps::Constant(DVector::zeros(2)),
                cov: Steps::Constant(DMatrix::from_row_slice(
                    2,
                    2,
                    &[
                        q * dt.powi(3) / 3.0,
                        q * dt * dt / 2.0,
                        q * dt * dt / 2.0,
                        q * dt,
                    ],
                )),
            },
            prior: Prior {
                gain: Steps::Constant(DMatrix::zeros(1, 2)),
                offset: Steps::Constant(DVector::zeros(1)),
                cov: Steps::Constant(DMatrix::from_element(1, 1, sigma2)),
            },
            emission: Emission {
                matrix: Steps::Constant(DMatrix::from_row_slice(1, 3, &[1.0, 0.0, 0.0])),
                offset: Steps::Constant(DVector::zeros(1)),
                cov: Steps::Constant(DMatrix::from_element(1, 1, r)),
            },
        })
        .unwrap()
    };
    // Demonstrations drawn here (σ² = 4, q = 1), independently of the library's simulation.
    let mut g = rng(2026);
    let seqs = (0..6)
        .map(|_| {
            let (mut p, mut v) = (0.1 * normal(&mut g), 0.1 * normal(&mut g));
            (0..=horizon)
                .map(|_| {
                    let z = p + r.sqrt() * normal(&mut g);
                    let u = 2.0 * normal(&mut g);
                    // Brownian force over dt: the exact (p, v) increments of Q = [dt³/3, dt²/2; dt²/2, dt].
                    let (a, b) = (normal(&mut g), normal(&mut g));
                    let wv = dt.sqrt() * a;
                    let wp = dt.powf(1.5) * (a / 2.0 + b / (2.0 * 3f64.sqrt()));
                    p += dt * v + dt * dt / 2.0 * u + wp;
                    v += dt * u + wv;
                    vec![Some(z)]
                })
                .collect()
        })
        .collect();
    let demos = Demonstrations::new(1, seqs).unwrap();
    let model = model_with(1.0, 1.0);
    let settings = TuneSettings::default();
    let a = tune(
        &model,
        &demos,
        &[TuneParam::Sigma2, TuneParam::ProcessScale],
        &settings,
    )
    .unwrap();
    let b = tune(
        &model,
        &demos,
        &[TuneParam::ProcessScale, TuneParam::Sigma2],
        &settings,
    )
    .unwrap();
    let value =
        |res: &apcd::evaluation::TuneResult, p| res.values.iter().find(|v| v.0 == p).unwrap().1;
    let (sa, sb) = (value(&a, TuneParam::Sigma2), value(&b, TuneParam::Sigma2));
    assert!((sa / sb - 1.0).abs() < 0.01, "sigma2 {sa} vs {sb}");
    assert!((a.log_evidence - b.log_evidence).abs() < 1e-6 * a.log_evidence.abs());
    // Brute force: a grid of 0.02 decades over ±1 decade around a's answer.
    let (ls, lq) = (sa.log10(), value(&a, TuneParam::ProcessScale).log10());
    let mut grid_best = f64::NEG_INFINITY;
    for i in -50..=50 {
        for j in -50..=50 {
            let m = model_with(
                10f64.powf(ls + 0.02 * i as f64),
                10f64.powf((lq + 0.02 * j as f64).max(-8.0)),
            );
            grid_best = grid_best.max(log_evidence(&m, &demos).unwrap().iter().sum());
        }
    }
    assert!(
        a.log_evidence >= grid_best - 1e-6 * grid_best.abs(),
        "tuned {} below the grid's {grid_best}",
        a.log_evidence
    );
}
