//! docs/derivation.md §3.6 facts 2 and 3, and the natural pass against the vanilla one where they must
//! coincide.

use crate::common;

use apcd::linear::{natural, vanilla, vanilla_component, NaturalSolution, VanillaComponent};
use apcd::Demonstrations;
use common::*;

const TOL: f64 = 1e-9;

fn opts(n: usize, m: usize, p: usize, horizon: usize, tv: bool, q_rank: usize) -> ModelOptions {
    ModelOptions {
        n,
        m,
        p,
        horizon,
        time_varying: tv,
        q_rank,
        p0_rank: n,
    }
}

fn assert_same_policy(a: &NaturalSolution, b: &VanillaComponent, ctx: &str) {
    for t in 0..a.value.len() {
        let (sa, sb) = (a.policy.step(t), b.policy.step(t));
        assert_close(sa.gain(), sb.gain(), TOL, &format!("{ctx}: gain at {t}"));
        assert_close_v(
            sa.offset(),
            sb.offset(),
            TOL,
            &format!("{ctx}: offset at {t}"),
        );
        assert_close(sa.cov(), sb.cov(), TOL, &format!("{ctx}: cov at {t}"));
        assert_close(
            &a.value.at(t).hessian,
            &b.value.at(t).hessian,
            TOL,
            &format!("{ctx}: V2 at {t}"),
        );
        assert_close_v(
            &a.value.at(t).gradient,
            &b.value.at(t).gradient,
            TOL,
            &format!("{ctx}: V1 at {t}"),
        );
    }
}

/// Fact 2: `Q_t = 0` for all `t` ⇒ V-APCD = N-APCD for one sequence.
#[test]
fn deterministic_dynamics_make_vanilla_and_natural_coincide() {
    for seed in 0..12 {
        let o = opts(
            2 + seed as usize % 3,
            1 + seed as usize % 2,
            2,
            5,
            seed % 2 == 0,
            0,
        );
        let mut r = rng(seed);
        let model = random_model(&mut r, o);
        assert!(model.is_deterministic());
        let demos = random_demos(
            &mut r,
            1,
            o.horizon + 1,
            o.p,
            if seed < 6 { 0.0 } else { 0.3 },
        );
        let nat = natural(&model, &demos).unwrap();
        let van = vanilla_component(&model, &demos, 0).unwrap();
        assert_same_policy(&nat, &van, &format!("seed {seed}"));
    }
}

/// The converse guard: with process noise the two differ (so fact 2 is not vacuous).
#[test]
fn process_noise_makes_vanilla_and_natural_differ() {
    let o = opts(2, 1, 2, 4, false, 2);
    let mut r = rng(99);
    let model = random_model(&mut r, o);
    let demos = random_demos(&mut r, 1, o.horizon + 1, o.p, 0.0);
    let nat = natural(&model, &demos).unwrap();
    let van = vanilla_component(&model, &demos, 0).unwrap();
    let diff = (nat.policy.step(0).gain() - van.policy.step(0).gain()).amax();
    assert!(diff > 1e-4, "gains differ by only {diff}");
}

fn mean_sequence(demos: &Demonstrations) -> Demonstrations {
    let (nseq, steps, p) = (demos.len(), demos.steps(), demos.feature_dim());
    let rows = (0..steps)
        .map(|t| {
            (0..p)
                .map(|i| Some((0..nseq).map(|s| demos.row(s, t)[i]).sum::<f64>() / nseq as f64))
                .collect()
        })
        .collect();
    Demonstrations::new(p, vec![rows]).unwrap()
}

/// Fact 3: with no missing entries, N-APCD on `N` sequences = N-APCD on their mean.
#[test]
fn natural_on_sequences_equals_natural_on_their_mean() {
    for seed in 0..10 {
        let o = opts(3, 2, 2, 6, seed % 2 == 1, if seed % 3 == 0 { 1 } else { 3 });
        let mut r = rng(1000 + seed);
        let model = random_model(&mut r, o);
        let demos = random_demos(&mut r, 1 + seed as usize, o.horizon + 1, o.p, 0.0);
        let a = natural(&model, &demos).unwrap();
        let b = natural(&model, &mean_sequence(&demos)).unwrap();
        for t in 0..=o.horizon {
            let ctx = format!("seed {seed} step {t}");
            assert_close(a.policy.step(t).gain(), b.policy.step(t).gain(), TOL, &ctx);
            assert_close_v(
                a.policy.step(t).offset(),
                b.policy.step(t).offset(),
                TOL,
                &ctx,
            );
            assert_close(a.policy.step(t).cov(), b.policy.step(t).cov(), TOL, &ctx);
            assert_close(&a.value.at(t).hessian, &b.value.at(t).hessian, TOL, &ctx);
            assert_close_v(&a.value.at(t).gradient, &b.value.at(t).gradient, TOL, &ctx);
        }
    }
}

/// With missing entries the average is not that of a mean sequence: a sequence missing
/// step `t` still counts in `N`. Duplicating a sequence must not change the N-APCD, and
/// a step missing in one of two sequences halves its weight: the natural pass on
/// `{Z, Z with step t missing}` equals the pass on `Z` with `R_t` doubled at `t`.
#[test]
fn missing_steps_still_count_in_n() {
    let o = opts(2, 1, 2, 4, false, 2);
    let mut r = rng(7);
    let model = random_model(&mut r, o);
    let demos = random_demos(&mut r, 1, o.horizon + 1, o.p, 0.0);
    let rows = demos.to_rows();
    let twice = Demonstrations::new(2, vec![rows[0].clone(), rows[0].clone()]).unwrap();
    let a = natural(&model, &demos).unwrap();
    let b = natural(&model, &twice).unwrap();
    for t in 0..=o.horizon {
        assert_close(
            a.policy.step(t).gain(),
            b.policy.step(t).gain(),
            TOL,
            "duplicate",
        );
    }
    let t_miss = 2;
    let mut holed = rows[0].clone();
    holed[t_miss] = vec![None, None];
    let half = Demonstrations::new(2, vec![rows[0].clone(), holed]).unwrap();
    let c = natural(&model, &half).unwrap();
    let mut params = model.params().clone();
    let r_t = params.emission.cov.at(0).clone();
    params.emission.cov = apcd::Steps::PerStep(
        (0..=o.horizon)
            .map(|t| if t == t_miss { &r_t * 2.0 } else { r_t.clone() })
            .collect(),
    );
    let doubled = apcd::linear::LinearGaussianModel::new(params).unwrap();
    let d = natural(&doubled, &demos).unwrap();
    for t in 0..=o.horizon {
        assert_close(
            c.policy.step(t).gain(),
            d.policy.step(t).gain(),
            TOL,
            "halved weight",
        );
        assert_close_v(
            c.policy.step(t).offset(),
            d.policy.step(t).offset(),
            TOL,
            "halved weight",
        );
    }
}

/// The vanilla mixture's components are the single-sequence V-APCDs.
#[test]
fn vanilla_components_are_single_sequence_solutions() {
    let o = opts(2, 1, 2, 4, true, 2);
    let mut r = rng(5);
    let model = random_model(&mut r, o);
    let demos = random_demos(&mut r, 3, o.horizon + 1, o.p, 0.2);
    let sol = vanilla(&model, &demos).unwrap();
    for s in 0..3 {
        let single = vanilla(&model, &demos.select(&[s]).unwrap()).unwrap();
        let (a, b) = (&sol.components()[s], &single.components()[0]);
        assert_eq!(a.log_likelihood, b.log_likelihood);
        for t in 0..=o.horizon {
            assert_eq!(a.policy.step(t), b.policy.step(t));
        }
    }
}
