//! Shared helpers of the discrete tests: seeded random tabular models and demonstrations,
//! and brute force by enumeration of every trajectory.
#![allow(dead_code)]

use apcd::discrete::{simulate, DiscreteModel, DiscreteParams, SymbolDemonstrations};
use apcd::Steps;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// A random distribution over `k` outcomes; each outcome is zero with probability `zeros`
/// (at least one stays positive).
pub fn random_distribution(rng: &mut ChaCha8Rng, k: usize, zeros: f64) -> Vec<f64> {
    let keep = rng.random_range(0..k);
    let mut w: Vec<f64> = (0..k)
        .map(|i| {
            if i != keep && rng.random::<f64>() < zeros {
                0.0
            } else {
                0.05 + rng.random::<f64>()
            }
        })
        .collect();
    let s: f64 = w.iter().sum();
    w.iter_mut().for_each(|p| *p /= s);
    w
}

/// `rows` random distributions of `k` outcomes, flattened.
pub fn random_table(rng: &mut ChaCha8Rng, rows: usize, k: usize, zeros: f64) -> Vec<f64> {
    (0..rows)
        .flat_map(|_| random_distribution(rng, k, zeros))
        .collect()
}

/// A random tensor, constant or per step (chosen at random) with `count` steps.
fn random_steps(
    rng: &mut ChaCha8Rng,
    count: usize,
    rows: usize,
    k: usize,
    zeros: f64,
) -> Steps<Vec<f64>> {
    if rng.random::<f64>() < 0.5 {
        Steps::Constant(random_table(rng, rows, k, zeros))
    } else {
        Steps::PerStep(
            (0..count)
                .map(|_| random_table(rng, rows, k, zeros))
                .collect(),
        )
    }
}

/// The sizes and sparsity of a random model.
#[derive(Debug, Clone, Copy)]
pub struct Shape {
    pub states: usize,
    pub actions: usize,
    pub features: usize,
    pub horizon: usize,
    /// The probability that an entry of a distribution is zero.
    pub zeros: f64,
}

pub fn random_params(rng: &mut ChaCha8Rng, s: Shape) -> DiscreteParams {
    let (x, u, z, t) = (s.states, s.actions, s.features, s.horizon);
    DiscreteParams {
        horizon: t,
        state_dim: x,
        action_dim: u,
        feature_dim: z,
        initial: random_distribution(rng, x, s.zeros),
        transition: random_steps(rng, t, x * u, x, s.zeros),
        prior: random_steps(rng, t + 1, x, u, s.zeros),
        emission: random_steps(rng, t + 1, x * u, z, s.zeros),
    }
}

pub fn random_model(rng: &mut ChaCha8Rng, s: Shape) -> DiscreteModel {
    DiscreteModel::new(random_params(rng, s)).expect("a valid random model")
}

/// A random shape with `|X|, |U|, |Z| ≤ 3`, `T ≤ 4`.
pub fn small_shape(rng: &mut ChaCha8Rng, zeros: f64) -> Shape {
    Shape {
        states: rng.random_range(1..=3),
        actions: rng.random_range(1..=3),
        features: rng.random_range(1..=3),
        horizon: rng.random_range(0..=4),
        zeros,
    }
}

/// `n` demonstrations sampled from the prior closed loop (so each is possible), each
/// step missing with probability `missing`.
pub fn sampled_demos(
    rng: &mut ChaCha8Rng,
    model: &DiscreteModel,
    n: usize,
    missing: f64,
) -> SymbolDemonstrations {
    let prior = model.prior_policy();
    let seqs = (0..n)
        .map(|_| {
            simulate(model, &prior, rng)
                .unwrap()
                .features
                .into_iter()
                .map(|z| (rng.random::<f64>() >= missing).then_some(z))
                .collect()
        })
        .collect();
    SymbolDemonstrations::new(model.feature_dim(), seqs).unwrap()
}

/// Every trajectory `(x_0, u_0, …, x_T, u_T)` with its prior probability
/// `p(x_0) Π_t ρ_t(u_t|x_t) Π_{t<T} τ_t(x_{t+1}|x_t,u_t)` (zero-probability ones included).
pub struct Enumeration {
    pub states: Vec<Vec<usize>>,
    pub actions: Vec<Vec<usize>>,
}

pub fn enumerate(model: &DiscreteModel) -> Enumeration {
    let (nx, nu, steps) = (model.state_dim(), model.action_dim(), model.horizon() + 1);
    let total = (nx * nu).pow(steps as u32);
    let mut e = Enumeration {
        states: Vec::with_capacity(total),
        actions: Vec::with_capacity(total),
    };
    for mut k in 0..total {
        let mut xs = Vec::with_capacity(steps);
        let mut us = Vec::with_capacity(steps);
        for _ in 0..steps {
            let xu = k % (nx * nu);
            k /= nx * nu;
            xs.push(xu / nu);
            us.push(xu % nu);
        }
        e.states.push(xs);
        e.actions.push(us);
    }
    e
}

/// `p(Ξ)` under a policy given as `policy(t, x, u)`.
pub fn path_probability(
    model: &DiscreteModel,
    xs: &[usize],
    us: &[usize],
    policy: &dyn Fn(usize, usize, usize) -> f64,
) -> f64 {
    let mut p = model.initial()[xs[0]];
    for t in 0..xs.len() {
        p *= policy(t, xs[t], us[t]);
        if t + 1 < xs.len() {
            p *= model.transition_row(t, xs[t], us[t])[xs[t + 1]];
        }
    }
    p
}

/// `p(Z^n | Ξ) = Π_{t observed} ε_t(z_t | x_t, u_t)`.
pub fn likelihood(
    model: &DiscreteModel,
    demos: &SymbolDemonstrations,
    n: usize,
    xs: &[usize],
    us: &[usize],
) -> f64 {
    (0..xs.len())
        .map(|t| match demos.get(n, t) {
            Some(z) => model.emission_row(t, xs[t], us[t])[z],
            None => 1.0,
        })
        .product()
}

/// The prior policy as a closure.
pub fn prior_fn(model: &DiscreteModel) -> impl Fn(usize, usize, usize) -> f64 + '_ {
    move |t, x, u| model.prior_row(t, x)[u]
}

/// `p(z_t..z_T | x_t = x, u_t = u)` under the prior, by depth-first enumeration of every
/// continuation (no dynamic programming).
pub fn future_likelihood(
    model: &DiscreteModel,
    demos: &SymbolDemonstrations,
    n: usize,
    t: usize,
    x: usize,
    u: usize,
) -> f64 {
    let e = match demos.get(n, t) {
        Some(z) => model.emission_row(t, x, u)[z],
        None => 1.0,
    };
    if t == model.horizon() {
        return e;
    }
    let mut s = 0.0;
    for x2 in 0..model.state_dim() {
        let p = model.transition_row(t, x, u)[x2];
        for u2 in 0..model.action_dim() {
            s += p
                * model.prior_row(t + 1, x2)[u2]
                * future_likelihood(model, demos, n, t + 1, x2, u2);
        }
    }
    e * s
}

pub fn close(a: f64, b: f64, tol: f64) -> bool {
    if a == b {
        return true; // equal infinities
    }
    (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}
