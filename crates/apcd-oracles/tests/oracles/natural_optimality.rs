//! docs/derivation.md §3.6 fact 4: the N-APCD minimises, over linear-Gaussian policies
//! `π_t(u|x) = N(u; K_t x + k_t, Σ_t)`,
//!
//! `J(π) = E_π[(1/N) Σ_n l(Z^n|Ξ) + Σ_t log π_t(u_t|x_t)/ρ_t(u_t|x_t)]`.
//!
//! `J` is evaluated here in closed form, independently of the library, from the exact
//! forward moments of `ξ_t = (x_t, u_t)` under the closed loop of `π` with the model's
//! dynamics (`x_0 ~ N(m_0, P_0)`):
//!
//! - `μ_u = K μ_x + k`, `Σ_ξ = [[P, P Kᵀ], [K P, K P Kᵀ + Σ]]`,
//!   `μ_x' = F μ_ξ + f`, `P' = F Σ_ξ Fᵀ + Q`;
//! - emission, for the observed entries `o` of `z^n_t`:
//!   `E[l(z|ξ)] = ½[(z_o − G_o μ_ξ − g_o)ᵀ R_oo⁻¹ (…) + tr(R_oo⁻¹ G_o Σ_ξ G_oᵀ) + log det(2π R_oo)]`;
//! - `E_x[KL(N(Kx+k, Σ) ‖ N(K_ρx+k_ρ, S))]`, `x ~ N(μ, P)`:
//!   `½[tr(S⁻¹Σ) + δᵀS⁻¹δ + tr(S⁻¹ ΔK P ΔKᵀ) − m + log det S − log det Σ]`,
//!   `ΔK = K − K_ρ`, `δ = ΔK μ + k − k_ρ`.
//!
//! Checks, on seeded random models (n = 2..3, m = 1..2, p = 1..2, T = 2..5, constant,
//! per-step and mixed parameters, N = 1..3 sequences with missing entries and steps,
//! singular and zero `Q` and `P_0`):
//!
//! (a) `J(π•) < J(π)` for perturbations of the gains, the offsets, the covariances (kept
//!     SPD as `M Σ Mᵀ`, `M = I + εE`), each separately and jointly, in several random
//!     directions, both signs, magnitudes 1e-3, 1e-2, 1e-1. The increase must stand above
//!     the rounding floor of `J` and must equal — exactly in exact arithmetic — the
//!     Bellman identity `J(π) − J(π•) = Σ_t E_π[KL(π_t ‖ π•_t)]` (which holds only if `π•`
//!     is the soft-optimal policy), to within that floor.
//! (b) The gradient of `J` w.r.t. every gain, offset and covariance entry at `π•` vanishes:
//!     Richardson-extrapolated central differences (step `1e-4·unit`, `unit = max(1, |θ_i|)`
//!     for gains and offsets, `√(Σ_ii Σ_jj)` for covariance entries) must satisfy
//!     `|∂J/∂θ_i| ≤ STATIONARITY · H_ii · unit + floor`, `H_ii` the second difference along
//!     `θ_i` (a candidate displaced by `δ` along `θ_i` has gradient `H_ii δ`, so this says
//!     that the stationary point is within `1e-6·unit` of the N-APCD along each coordinate)
//!     and `floor` the rounding error of the difference quotient.
//! (c) (test of the oracle) the closed form of `J` agrees with a Monte Carlo estimate.
//!
//! Sanity: the same checks reject the N-APCD with one gain entry changed by 1e-2 ((a) even
//! without the KL identity), and (b) rejects a gain, offset or covariance changed by 1e-5.

use apcd::linear::{
    natural, Emission, InitialState, LinearGaussianModel, LinearGaussianParams, Prior, Transition,
};
use apcd::{Demonstrations, Steps};
use nalgebra::{DMatrix, DVector};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

const LN_2PI: f64 = 1.837_877_066_409_345_5;
const EPS: f64 = f64::EPSILON;
/// The rounding floor of a difference of two evaluations of `J`: `FLOOR · ε · scale`,
/// `scale` the sum of the magnitudes of the terms of `J`.
const FLOOR: f64 = 1e3;
/// Allowed displacement (relative, in the metric of each coordinate's curvature) of the
/// stationary point from the N-APCD, see (b).
const STATIONARITY: f64 = 1e-6;
/// Perturbation magnitudes for (a).
const MAGNITUDES: [f64; 3] = [1e-3, 1e-2, 1e-1];
/// Random directions per kind of perturbation.
const DIRECTIONS: usize = 4;

// ---------------------------------------------------------------------------------------
// The model as the test sees it: every parameter listed per step.

#[derive(Clone, Copy, Debug)]
enum Kind {
    /// Every parameter the same at every step (`Steps::Constant`).
    Constant,
    /// Every parameter given per step.
    PerStep,
    /// Each parameter independently constant or per step.
    Mixed,
}

#[derive(Clone, Debug)]
struct Config {
    seed: u64,
    n: usize,
    m: usize,
    p: usize,
    horizon: usize,
    kind: Kind,
    sequences: usize,
    /// Probability that an entry of a demonstration is missing.
    missing: f64,
    /// Rank of every `Q_t` (0: deterministic dynamics).
    q_rank: usize,
    /// Rank of `P_0` (0: known initial state).
    p0_rank: usize,
}

struct Model {
    n: usize,
    m: usize,
    p: usize,
    horizon: usize,
    m0: DVector<f64>,
    p0: DMatrix<f64>,
    f: Vec<DMatrix<f64>>,
    f_off: Vec<DVector<f64>>,
    q: Vec<DMatrix<f64>>,
    prior_gain: Vec<DMatrix<f64>>,
    prior_off: Vec<DVector<f64>>,
    prior_cov: Vec<DMatrix<f64>>,
    g: Vec<DMatrix<f64>>,
    g_off: Vec<DVector<f64>>,
    r: Vec<DMatrix<f64>>,
    /// Which parameters are passed as `Steps::Constant` (in field order).
    constant: Vec<bool>,
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    <StandardNormal as Distribution<f64>>::sample(&StandardNormal, rng)
}

fn random_matrix(rng: &mut ChaCha8Rng, r: usize, c: usize, scale: f64) -> DMatrix<f64> {
    DMatrix::from_fn(r, c, |_, _| scale * normal(rng))
}

fn random_vector(rng: &mut ChaCha8Rng, r: usize, scale: f64) -> DVector<f64> {
    DVector::from_fn(r, |_, _| scale * normal(rng))
}

fn sym(a: &DMatrix<f64>) -> DMatrix<f64> {
    (a + a.transpose()) * 0.5
}

/// A random positive semidefinite matrix of the given rank (exactly symmetric).
fn random_psd(rng: &mut ChaCha8Rng, n: usize, rank: usize, scale: f64) -> DMatrix<f64> {
    let l = random_matrix(rng, n, rank, scale);
    sym(&(&l * l.transpose()))
}

/// A random positive definite matrix, eigenvalues bounded away from zero.
fn random_pd(rng: &mut ChaCha8Rng, n: usize, scale: f64) -> DMatrix<f64> {
    random_psd(rng, n, n, scale * 0.7) + DMatrix::identity(n, n) * (0.3 * scale * scale)
}

/// `count` values drawn by `draw`, or one value repeated if `constant`.
fn per_step<T: Clone>(count: usize, constant: bool, mut draw: impl FnMut() -> T) -> Vec<T> {
    if constant {
        vec![draw(); count]
    } else {
        (0..count).map(|_| draw()).collect()
    }
}

fn steps<T: Clone>(values: &[T], constant: bool) -> Steps<T> {
    if constant {
        Steps::Constant(values[0].clone())
    } else {
        Steps::PerStep(values.to_vec())
    }
}

impl Model {
    fn random(cfg: &Config, rng: &mut ChaCha8Rng) -> Self {
        let (n, m, p, th) = (cfg.n, cfg.m, cfg.p, cfg.horizon);
        let d = n + m;
        let constant: Vec<bool> = (0..9)
            .map(|_| match cfg.kind {
                Kind::Constant => true,
                Kind::PerStep => false,
                Kind::Mixed => rng.random::<f64>() < 0.5,
            })
            .collect();
        let m0 = random_vector(rng, n, 1.0);
        let p0 = random_psd(rng, n, cfg.p0_rank, 0.7);
        let f = per_step(th, constant[0], || {
            let mut f = random_matrix(rng, n, d, 0.5);
            for i in 0..n {
                f[(i, i)] += 0.5;
            }
            f
        });
        let f_off = per_step(th, constant[1], || random_vector(rng, n, 0.3));
        let q = per_step(th, constant[2], || random_psd(rng, n, cfg.q_rank, 0.4));
        let prior_gain = per_step(th + 1, constant[3], || random_matrix(rng, m, n, 0.5));
        let prior_off = per_step(th + 1, constant[4], || random_vector(rng, m, 0.5));
        let prior_cov = per_step(th + 1, constant[5], || random_pd(rng, m, 1.0));
        let g = per_step(th + 1, constant[6], || random_matrix(rng, p, d, 1.0));
        let g_off = per_step(th + 1, constant[7], || random_vector(rng, p, 0.3));
        let r = per_step(th + 1, constant[8], || random_pd(rng, p, 0.6));
        Self {
            n,
            m,
            p,
            horizon: th,
            m0,
            p0,
            f,
            f_off,
            q,
            prior_gain,
            prior_off,
            prior_cov,
            g,
            g_off,
            r,
            constant,
        }
    }

    fn library(&self) -> LinearGaussianModel {
        let c = &self.constant;
        LinearGaussianModel::new(LinearGaussianParams {
            horizon: self.horizon,
            state_dim: self.n,
            action_dim: self.m,
            feature_dim: self.p,
            initial: InitialState {
                mean: self.m0.clone(),
                cov: self.p0.clone(),
            },
            transition: Transition {
                matrix: steps(&self.f, c[0]),
                offset: steps(&self.f_off, c[1]),
                cov: steps(&self.q, c[2]),
            },
            prior: Prior {
                gain: steps(&self.prior_gain, c[3]),
                offset: steps(&self.prior_off, c[4]),
                cov: steps(&self.prior_cov, c[5]),
            },
            emission: Emission {
                matrix: steps(&self.g, c[6]),
                offset: steps(&self.g_off, c[7]),
                cov: steps(&self.r, c[8]),
            },
        })
        .expect("valid model")
    }
}

type Rows = Vec<Vec<Vec<Option<f64>>>>;

/// Demonstrations: a noisy rollout of the prior closed loop per sequence (so the features
/// are on the model's scale), entries missing with probability `missing`; with `missing >
/// 0` one step of the first sequence is missing altogether.
fn random_demos(cfg: &Config, model: &Model, rng: &mut ChaCha8Rng) -> Rows {
    let mut rows = Vec::new();
    for s in 0..cfg.sequences {
        let mut x = &model.m0 + random_vector(rng, model.n, 0.5);
        let mut seq = Vec::new();
        for t in 0..=model.horizon {
            let u =
                &model.prior_gain[t] * &x + &model.prior_off[t] + random_vector(rng, model.m, 0.5);
            let xi = DVector::from_iterator(model.n + model.m, x.iter().chain(u.iter()).copied());
            let z = &model.g[t] * &xi + &model.g_off[t] + random_vector(rng, model.p, 0.5);
            let mut row: Vec<Option<f64>> = z
                .iter()
                .map(|&v| (rng.random::<f64>() >= cfg.missing).then_some(v))
                .collect();
            if cfg.missing > 0.0 && s == 0 && t == model.horizon / 2 {
                row = vec![None; model.p];
            }
            seq.push(row);
            if t < model.horizon {
                x = &model.f[t] * &xi + &model.f_off[t] + random_vector(rng, model.n, 0.3);
            }
        }
        rows.push(seq);
    }
    rows
}

// ---------------------------------------------------------------------------------------
// Policies and the closed form of J.

#[derive(Clone, Debug)]
struct Policy {
    gain: Vec<DMatrix<f64>>,
    offset: Vec<DVector<f64>>,
    cov: Vec<DMatrix<f64>>,
}

fn n_apcd(model: &Model, rows: &Rows) -> Policy {
    let demos = Demonstrations::new(model.p, rows.clone()).expect("demonstrations");
    let sol = natural(&model.library(), &demos).expect("natural APCD");
    let steps: Vec<_> = (0..=sol.policy.horizon())
        .map(|t| sol.policy.step(t))
        .collect();
    assert_eq!(steps.len(), model.horizon + 1);
    Policy {
        gain: steps.iter().map(|s| s.gain().clone()).collect(),
        offset: steps.iter().map(|s| s.offset().clone()).collect(),
        cov: steps.iter().map(|s| s.cov().clone()).collect(),
    }
}

/// `log det A` of a symmetric positive definite `A`.
fn log_det(a: &DMatrix<f64>) -> f64 {
    let l = sym(a).cholesky().expect("positive definite").unpack();
    2.0 * l.diagonal().iter().map(|d| d.ln()).sum::<f64>()
}

/// A value with the sum of the magnitudes of the terms it was summed from.
#[derive(Clone, Copy, Debug, Default)]
struct Sum {
    value: f64,
    scale: f64,
}

impl Sum {
    fn add(&mut self, terms: &[f64], weight: f64) {
        for t in terms {
            self.value += weight * t;
            self.scale += (weight * t).abs();
        }
    }
}

/// `E_{x~N(μ,P)}[KL(N(K₁x + k₁, Σ₁) ‖ N(K₂x + k₂, Σ₂))]`.
#[allow(clippy::too_many_arguments)]
fn expected_kl(
    gain1: &DMatrix<f64>,
    off1: &DVector<f64>,
    cov1: &DMatrix<f64>,
    gain2: &DMatrix<f64>,
    off2: &DVector<f64>,
    cov2: &DMatrix<f64>,
    mu: &DVector<f64>,
    p: &DMatrix<f64>,
    out: &mut Sum,
) {
    let m = off1.len() as f64;
    let chol = sym(cov2).cholesky().expect("positive definite");
    let dk = gain1 - gain2;
    let delta = &dk * mu + off1 - off2;
    let tr_cov = chol.solve(cov1).trace();
    let mean_term = delta.dot(&chol.solve(&delta));
    let gain_term = chol.solve(&(&dk * p * dk.transpose())).trace();
    out.add(
        &[
            tr_cov,
            mean_term,
            gain_term,
            -m,
            log_det(cov2),
            -log_det(cov1),
        ],
        0.5,
    );
}

/// The forward moments `(μ_x, P_x)` of `x_t`, `t = 0..=T`, under the closed loop of `π`,
/// and `(μ_ξ, Σ_ξ)` of `ξ_t`.
#[allow(clippy::type_complexity)]
fn moments(
    model: &Model,
    pol: &Policy,
) -> Vec<(DVector<f64>, DMatrix<f64>, DVector<f64>, DMatrix<f64>)> {
    let (n, m) = (model.n, model.m);
    let mut mu = model.m0.clone();
    let mut p = model.p0.clone();
    let mut out = Vec::new();
    for t in 0..=model.horizon {
        let k = &pol.gain[t];
        let mu_u = k * &mu + &pol.offset[t];
        let pk = &p * k.transpose();
        let mut s_xi = DMatrix::zeros(n + m, n + m);
        s_xi.view_mut((0, 0), (n, n)).copy_from(&p);
        s_xi.view_mut((0, n), (n, m)).copy_from(&pk);
        s_xi.view_mut((n, 0), (m, n)).copy_from(&pk.transpose());
        s_xi.view_mut((n, n), (m, m))
            .copy_from(&sym(&(k * &pk + &pol.cov[t])));
        let mu_xi = DVector::from_iterator(n + m, mu.iter().chain(mu_u.iter()).copied());
        out.push((mu.clone(), p.clone(), mu_xi.clone(), s_xi.clone()));
        if t < model.horizon {
            mu = &model.f[t] * &mu_xi + &model.f_off[t];
            p = sym(&(&model.f[t] * &s_xi * model.f[t].transpose() + &model.q[t]));
        }
    }
    out
}

/// `J(π)` in closed form, with the magnitude of its terms.
fn objective(model: &Model, rows: &Rows, pol: &Policy) -> Sum {
    let mut j = Sum::default();
    let inv_n = 1.0 / rows.len() as f64;
    for (t, (mu, p, mu_xi, s_xi)) in moments(model, pol).iter().enumerate() {
        for seq in rows {
            let obs: Vec<usize> = (0..model.p).filter(|&i| seq[t][i].is_some()).collect();
            if obs.is_empty() {
                continue;
            }
            let k = obs.len();
            let g = &model.g[t];
            let g_o = DMatrix::from_fn(k, g.ncols(), |i, c| g[(obs[i], c)]);
            let r_oo = DMatrix::from_fn(k, k, |i, c| model.r[t][(obs[i], obs[c])]);
            let resid =
                DVector::from_fn(k, |i, _| seq[t][obs[i]].unwrap() - model.g_off[t][obs[i]])
                    - &g_o * mu_xi;
            let chol = r_oo.clone().cholesky().expect("R_oo positive definite");
            let quad = resid.dot(&chol.solve(&resid));
            let tr = chol.solve(&(&g_o * s_xi * g_o.transpose())).trace();
            j.add(&[quad, tr, k as f64 * LN_2PI, log_det(&r_oo)], 0.5 * inv_n);
        }
        expected_kl(
            &pol.gain[t],
            &pol.offset[t],
            &pol.cov[t],
            &model.prior_gain[t],
            &model.prior_off[t],
            &model.prior_cov[t],
            mu,
            p,
            &mut j,
        );
    }
    j
}

/// `Σ_t E_π[KL(π_t(·|x_t) ‖ π•_t(·|x_t))]`, moments under `π`.
fn kl_sum(model: &Model, pol: &Policy, reference: &Policy) -> Sum {
    let mut s = Sum::default();
    for (t, (mu, p, _, _)) in moments(model, pol).iter().enumerate() {
        expected_kl(
            &pol.gain[t],
            &pol.offset[t],
            &pol.cov[t],
            &reference.gain[t],
            &reference.offset[t],
            &reference.cov[t],
            mu,
            p,
            &mut s,
        );
    }
    s
}

// ---------------------------------------------------------------------------------------
// Perturbations.

#[derive(Clone, Copy, Debug, PartialEq)]
enum Part {
    Gains,
    Offsets,
    Covariances,
    Joint,
}

/// A direction: increments of gains and offsets, and `E_t` for `Σ_t → (I + εE_t) Σ_t (…)ᵀ`;
/// unit Frobenius norm over everything it perturbs.
struct Direction {
    gain: Vec<DMatrix<f64>>,
    offset: Vec<DVector<f64>>,
    cov: Vec<DMatrix<f64>>,
}

fn random_direction(rng: &mut ChaCha8Rng, pol: &Policy, part: Part) -> Direction {
    let on = |p: Part| part == p || part == Part::Joint;
    let mut dir = Direction {
        gain: pol
            .gain
            .iter()
            .map(|g| random_matrix(rng, g.nrows(), g.ncols(), on(Part::Gains) as u8 as f64))
            .collect(),
        offset: pol
            .offset
            .iter()
            .map(|o| random_vector(rng, o.len(), on(Part::Offsets) as u8 as f64))
            .collect(),
        cov: pol
            .cov
            .iter()
            .map(|c| {
                random_matrix(
                    rng,
                    c.nrows(),
                    c.ncols(),
                    on(Part::Covariances) as u8 as f64,
                )
            })
            .collect(),
    };
    let norm2: f64 = dir.gain.iter().map(|g| g.norm_squared()).sum::<f64>()
        + dir.offset.iter().map(|o| o.norm_squared()).sum::<f64>()
        + dir.cov.iter().map(|c| c.norm_squared()).sum::<f64>();
    let s = 1.0 / norm2.sqrt();
    dir.gain.iter_mut().for_each(|g| *g *= s);
    dir.offset.iter_mut().for_each(|o| *o *= s);
    dir.cov.iter_mut().for_each(|c| *c *= s);
    dir
}

fn perturbed(pol: &Policy, dir: &Direction, eps: f64) -> Policy {
    Policy {
        gain: pol
            .gain
            .iter()
            .zip(&dir.gain)
            .map(|(g, d)| g + d * eps)
            .collect(),
        offset: pol
            .offset
            .iter()
            .zip(&dir.offset)
            .map(|(o, d)| o + d * eps)
            .collect(),
        cov: pol
            .cov
            .iter()
            .zip(&dir.cov)
            .map(|(c, e)| {
                let mm = DMatrix::identity(c.nrows(), c.ncols()) + e * eps;
                sym(&(&mm * c * mm.transpose()))
            })
            .collect(),
    }
}

// ---------------------------------------------------------------------------------------
// The checks, returning an error message instead of panicking so that the sanity test can
// assert that they fail.

#[derive(Debug, Default)]
struct MinimumStats {
    perturbations: usize,
    /// Smallest `(J(π) − J(π•)) / floor` seen.
    min_increase_over_floor: f64,
    /// Largest `|J(π) − J(π•) − ΣKL| / floor` seen.
    max_identity_error_over_floor: f64,
    /// Smallest relative increase `(J(π) − J(π•)) / |J(π•)|` seen.
    min_relative_increase: f64,
}

/// (a): every perturbation of `candidate` increases `J` by more than the rounding floor,
/// and (if `identity`) by `Σ_t E_π KL(π_t ‖ candidate_t)` to within the floor.
fn check_minimum(
    model: &Model,
    rows: &Rows,
    candidate: &Policy,
    rng: &mut ChaCha8Rng,
    identity: bool,
) -> Result<MinimumStats, String> {
    let j0 = objective(model, rows, candidate);
    let mut stats = MinimumStats {
        min_increase_over_floor: f64::INFINITY,
        min_relative_increase: f64::INFINITY,
        ..Default::default()
    };
    for part in [Part::Gains, Part::Offsets, Part::Covariances, Part::Joint] {
        for _ in 0..DIRECTIONS {
            let dir = random_direction(rng, candidate, part);
            for eps in MAGNITUDES {
                for sign in [1.0, -1.0] {
                    let pol = perturbed(candidate, &dir, sign * eps);
                    let j = objective(model, rows, &pol);
                    let kl = kl_sum(model, &pol, candidate);
                    let floor = FLOOR * EPS * (j.scale + j0.scale + kl.scale);
                    let inc = j.value - j0.value;
                    stats.perturbations += 1;
                    stats.min_increase_over_floor = stats.min_increase_over_floor.min(inc / floor);
                    stats.min_relative_increase =
                        stats.min_relative_increase.min(inc / j0.value.abs());
                    let id_err = (inc - kl.value).abs();
                    stats.max_identity_error_over_floor =
                        stats.max_identity_error_over_floor.max(id_err / floor);
                    if inc <= floor {
                        return Err(format!(
                            "{part:?} perturbation of size {:e}: J − J• = {inc:e} ≤ floor {floor:e} (J• = {})",
                            sign * eps,
                            j0.value
                        ));
                    }
                    if identity && id_err > floor {
                        return Err(format!(
                            "{part:?} perturbation of size {:e}: J − J• = {inc:e} but Σ E KL(π ‖ π•) = {:e} (floor {floor:e})",
                            sign * eps,
                            kl.value
                        ));
                    }
                }
            }
        }
    }
    Ok(stats)
}

#[derive(Debug, Default)]
struct GradientStats {
    coordinates: usize,
    /// Largest `|g_i| / tol_i`.
    max_ratio: f64,
    /// Largest `|g_i| / (H_ii max(1,|θ_i|))`, the relative distance to the stationary point.
    max_relative_step: f64,
}

/// One coordinate of a policy: a gain entry, an offset entry or a (symmetric pair of)
/// covariance entries.
#[derive(Clone, Copy, Debug)]
enum Coord {
    Gain(usize, usize, usize),
    Offset(usize, usize),
    Cov(usize, usize, usize),
}

fn coordinates(pol: &Policy) -> Vec<Coord> {
    let mut c = Vec::new();
    for t in 0..pol.gain.len() {
        let (m, n) = pol.gain[t].shape();
        for i in 0..m {
            for j in 0..n {
                c.push(Coord::Gain(t, i, j));
            }
            c.push(Coord::Offset(t, i));
            for j in 0..=i {
                c.push(Coord::Cov(t, i, j));
            }
        }
    }
    c
}

fn get(pol: &Policy, c: Coord) -> f64 {
    match c {
        Coord::Gain(t, i, j) => pol.gain[t][(i, j)],
        Coord::Offset(t, i) => pol.offset[t][i],
        Coord::Cov(t, i, j) => pol.cov[t][(i, j)],
    }
}

fn shifted(pol: &Policy, c: Coord, h: f64) -> Policy {
    let mut p = pol.clone();
    match c {
        Coord::Gain(t, i, j) => p.gain[t][(i, j)] += h,
        Coord::Offset(t, i) => p.offset[t][i] += h,
        Coord::Cov(t, i, j) => {
            p.cov[t][(i, j)] += h;
            if i != j {
                p.cov[t][(j, i)] += h;
            }
        }
    }
    p
}

/// The natural scale of a coordinate: `max(1, |θ|)` for gains and offsets,
/// `√(Σ_ii Σ_jj)` for covariance entry `(i, j)`.
fn unit(pol: &Policy, c: Coord) -> f64 {
    match c {
        Coord::Cov(t, i, j) => (pol.cov[t][(i, i)] * pol.cov[t][(j, j)]).sqrt(),
        _ => get(pol, c).abs().max(1.0),
    }
}

/// (b): the gradient of `J` at `candidate` vanishes. Central differences with step
/// `h = 1e-4·unit`, Richardson-extrapolated (`(4 D(h/2) − D(h))/3`, error `O(h⁴)`);
/// the curvature `H_ii` from the second difference.
fn check_stationary(
    model: &Model,
    rows: &Rows,
    candidate: &Policy,
) -> Result<GradientStats, String> {
    let j0 = objective(model, rows, candidate);
    let mut stats = GradientStats::default();
    for c in coordinates(candidate) {
        let unit = unit(candidate, c);
        let h = 1e-4 * unit;
        let eval = |h: f64| objective(model, rows, &shifted(candidate, c, h));
        let (jp, jm) = (eval(h), eval(-h));
        let (jp2, jm2) = (eval(0.5 * h), eval(-0.5 * h));
        let d1 = (jp.value - jm.value) / (2.0 * h);
        let d2 = (jp2.value - jm2.value) / h;
        let grad = (4.0 * d2 - d1) / 3.0;
        let curv = (jp.value - 2.0 * j0.value + jm.value) / (h * h);
        // Each J carries an error ≤ FLOOR·ε·scale: |error of grad| ≤ 3·that / h.
        let scale = [jp, jm, jp2, jm2]
            .iter()
            .map(|j| j.scale)
            .fold(0.0, f64::max);
        let floor = 3.0 * FLOOR * EPS * scale / h;
        let tol = STATIONARITY * curv.max(0.0) * unit + floor;
        stats.coordinates += 1;
        stats.max_ratio = stats.max_ratio.max(grad.abs() / tol);
        if curv > 0.0 {
            stats.max_relative_step = stats.max_relative_step.max(grad.abs() / (curv * unit));
        }
        if grad.abs() > tol {
            return Err(format!(
                "{c:?}: ∂J/∂θ = {grad:e} > {tol:e} (curvature {curv:e}, floor {floor:e})"
            ));
        }
    }
    Ok(stats)
}

// ---------------------------------------------------------------------------------------
// The tests.

fn configs() -> Vec<Config> {
    let c = |seed, n, m, p, horizon, kind, sequences, missing, q_rank, p0_rank| Config {
        seed,
        n,
        m,
        p,
        horizon,
        kind,
        sequences,
        missing,
        q_rank,
        p0_rank,
    };
    vec![
        // seed, n, m, p, T, kind, N, missing, rank Q, rank P_0
        c(1, 2, 1, 1, 2, Kind::Constant, 1, 0.0, 2, 2),
        c(2, 3, 2, 2, 5, Kind::PerStep, 3, 0.25, 1, 1),
        c(3, 2, 2, 2, 3, Kind::Constant, 2, 0.25, 0, 0),
        c(4, 3, 1, 2, 4, Kind::PerStep, 1, 0.2, 3, 0),
        c(5, 3, 2, 1, 3, Kind::Mixed, 3, 0.3, 2, 3),
        c(6, 2, 1, 2, 5, Kind::Mixed, 2, 0.2, 0, 1),
        c(7, 3, 2, 2, 2, Kind::Mixed, 2, 0.0, 1, 2),
        c(8, 2, 2, 1, 4, Kind::PerStep, 1, 0.0, 1, 0),
    ]
}

#[test]
fn n_apcd_is_a_strict_local_minimum_of_j() {
    for cfg in configs() {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let model = Model::random(&cfg, &mut rng);
        let rows = random_demos(&cfg, &model, &mut rng);
        let pol = n_apcd(&model, &rows);
        let stats = check_minimum(&model, &rows, &pol, &mut rng, true)
            .unwrap_or_else(|e| panic!("{cfg:?}: {e}"));
        let j = objective(&model, &rows, &pol);
        eprintln!(
            "seed {} n={} m={} p={} T={} {:?} N={}: J•={:.6e} (scale {:.2e}) {} perturbations, \
             min ΔJ/floor={:.2e}, min ΔJ/|J•|={:.2e}, max |ΔJ−ΣKL|/floor={:.2e}",
            cfg.seed,
            cfg.n,
            cfg.m,
            cfg.p,
            cfg.horizon,
            cfg.kind,
            cfg.sequences,
            j.value,
            j.scale,
            stats.perturbations,
            stats.min_increase_over_floor,
            stats.min_relative_increase,
            stats.max_identity_error_over_floor
        );
    }
}

#[test]
fn gradient_of_j_vanishes_at_n_apcd() {
    for cfg in configs() {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let model = Model::random(&cfg, &mut rng);
        let rows = random_demos(&cfg, &model, &mut rng);
        let pol = n_apcd(&model, &rows);
        let stats =
            check_stationary(&model, &rows, &pol).unwrap_or_else(|e| panic!("{cfg:?}: {e}"));
        eprintln!(
            "seed {}: {} coordinates, max |g|/tol={:.2e}, max |g|/(H·unit)={:.2e}",
            cfg.seed, stats.coordinates, stats.max_ratio, stats.max_relative_step
        );
    }
}

/// The closed form of `J` agrees with a Monte Carlo estimate for an arbitrary policy (a
/// check of the test's own oracle, not of the library).
#[test]
fn closed_form_j_matches_monte_carlo() {
    let cfg = configs()[1].clone();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let model = Model::random(&cfg, &mut rng);
    let rows = random_demos(&cfg, &model, &mut rng);
    let pol = perturbed(
        &n_apcd(&model, &rows),
        &random_direction(&mut rng, &n_apcd(&model, &rows), Part::Joint),
        0.3,
    );
    let exact = objective(&model, &rows, &pol).value;
    let (n, m) = (model.n, model.m);
    let samples = 200_000;
    let l0 = factor(&model.p0);
    let lq: Vec<DMatrix<f64>> = model.q.iter().map(factor).collect();
    let ls: Vec<DMatrix<f64>> = pol.cov.iter().map(factor).collect();
    let mut sum = 0.0;
    let mut sum2 = 0.0;
    for _ in 0..samples {
        let mut x = &model.m0 + &l0 * random_vector(&mut rng, n, 1.0);
        let mut c = 0.0;
        for t in 0..=model.horizon {
            let mean = &pol.gain[t] * &x + &pol.offset[t];
            let u = &mean + &ls[t] * random_vector(&mut rng, m, 1.0);
            let xi = DVector::from_iterator(n + m, x.iter().chain(u.iter()).copied());
            for seq in &rows {
                let obs: Vec<usize> = (0..model.p).filter(|&i| seq[t][i].is_some()).collect();
                if obs.is_empty() {
                    continue;
                }
                let k = obs.len();
                let zhat = &model.g[t] * &xi + &model.g_off[t];
                let r = DVector::from_fn(k, |i, _| seq[t][obs[i]].unwrap() - zhat[obs[i]]);
                let r_oo = DMatrix::from_fn(k, k, |i, j| model.r[t][(obs[i], obs[j])]);
                let quad = r.dot(&r_oo.clone().cholesky().unwrap().solve(&r));
                c += 0.5 * (quad + k as f64 * LN_2PI + log_det(&r_oo)) / rows.len() as f64;
            }
            let pm = &model.prior_gain[t] * &x + &model.prior_off[t];
            c += log_gauss(&u, &mean, &pol.cov[t]) - log_gauss(&u, &pm, &model.prior_cov[t]);
            if t < model.horizon {
                x = &model.f[t] * &xi
                    + &model.f_off[t]
                    + &lq[t] * random_vector(&mut rng, lq[t].ncols(), 1.0);
            }
        }
        sum += c;
        sum2 += c * c;
    }
    let mean = sum / samples as f64;
    let se = ((sum2 / samples as f64 - mean * mean) / samples as f64).sqrt();
    eprintln!("J closed form {exact:.6}, Monte Carlo {mean:.6} ± {se:.2e}");
    assert!(
        (mean - exact).abs() < 5.0 * se,
        "closed form {exact} vs MC {mean} ± {se}"
    );
}

/// A factor `L` (n × n) with `A = L Lᵀ` for a positive semidefinite `A`.
fn factor(a: &DMatrix<f64>) -> DMatrix<f64> {
    let eig = nalgebra::SymmetricEigen::new(sym(a));
    let mut l = eig.eigenvectors.clone();
    for j in 0..a.ncols() {
        let s = eig.eigenvalues[j].max(0.0).sqrt();
        l.column_mut(j).scale_mut(s);
    }
    l
}

fn log_gauss(u: &DVector<f64>, mean: &DVector<f64>, cov: &DMatrix<f64>) -> f64 {
    let r = u - mean;
    let chol = cov.clone().cholesky().unwrap();
    -0.5 * (r.dot(&chol.solve(&r)) + log_det(cov) + u.len() as f64 * LN_2PI)
}

/// Sanity: the checks can fail. The N-APCD with one gain entry changed by 1e-2 is rejected
/// by (a) — by the plain comparison `J(π•) < J(π)` alone, without the KL identity — and by
/// (b), on every configuration; (b) also rejects a gain, an offset or a covariance entry
/// changed by 1e-5 (relative to its unit), at a time step chosen per configuration.
#[test]
fn sanity_the_checks_reject_a_wrong_policy() {
    for cfg in configs() {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let model = Model::random(&cfg, &mut rng);
        let rows = random_demos(&cfg, &model, &mut rng);
        let good = n_apcd(&model, &rows);
        let t = (cfg.seed as usize) % (cfg.horizon + 1);
        let mut wrong = good.clone();
        wrong.gain[t][(0, 0)] += 1e-2;
        let plain = check_minimum(&model, &rows, &wrong, &mut rng, false);
        let a = check_minimum(&model, &rows, &wrong, &mut rng, true);
        let b = check_stationary(&model, &rows, &wrong);
        eprintln!(
            "seed {} (gain at t={t} off by 1e-2): (a) plain: {:?}; (a): {:?}; (b): {:?}",
            cfg.seed,
            plain.as_ref().err(),
            a.as_ref().err(),
            b.as_ref().err()
        );
        assert!(
            plain.is_err(),
            "seed {}: (a) without the identity accepts a wrong policy",
            cfg.seed
        );
        assert!(a.is_err(), "seed {}: (a) accepts a wrong policy", cfg.seed);
        assert!(b.is_err(), "seed {}: (b) accepts a wrong policy", cfg.seed);
        for (what, c) in [
            ("gain", Coord::Gain(t, 0, 0)),
            ("offset", Coord::Offset(t, 0)),
            ("covariance", Coord::Cov(t, 0, 0)),
        ] {
            let slightly = shifted(&good, c, 1e-5 * unit(&good, c));
            let b = check_stationary(&model, &rows, &slightly);
            assert!(
                b.is_err(),
                "seed {}: (b) accepts a {what} off by 1e-5",
                cfg.seed
            );
        }
    }
}
