//! Shared test helpers: seeded random models and a brute-force joint-Gaussian oracle.
#![allow(dead_code)]

use apcd::linear::{
    Emission, InitialState, LinearGaussianModel, LinearGaussianParams, Prior, Transition,
};
use apcd::{Demonstrations, Steps};
use nalgebra::{DMatrix, DVector};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

pub fn normal(rng: &mut ChaCha8Rng) -> f64 {
    <StandardNormal as Distribution<f64>>::sample(&StandardNormal, rng)
}

pub fn randn(rng: &mut ChaCha8Rng, r: usize, c: usize, scale: f64) -> DMatrix<f64> {
    DMatrix::from_fn(r, c, |_, _| scale * normal(rng))
}

pub fn randv(rng: &mut ChaCha8Rng, r: usize, scale: f64) -> DVector<f64> {
    DVector::from_fn(r, |_, _| scale * normal(rng))
}

/// A random symmetric positive semidefinite matrix of the given rank (`rank == n`: SPD,
/// with eigenvalues bounded away from zero).
pub fn random_psd(rng: &mut ChaCha8Rng, n: usize, rank: usize, scale: f64) -> DMatrix<f64> {
    let l = randn(rng, n, rank, 1.0);
    let mut a = &l * l.transpose();
    if rank == n {
        a += DMatrix::identity(n, n) * 0.3;
    }
    let a = a * scale;
    (&a + a.transpose()) * 0.5
}

#[derive(Clone, Copy, Debug)]
pub struct ModelOptions {
    pub n: usize,
    pub m: usize,
    pub p: usize,
    pub horizon: usize,
    pub time_varying: bool,
    /// Rank of Q (n = full, 0 = deterministic).
    pub q_rank: usize,
    /// Rank of P0.
    pub p0_rank: usize,
}

fn steps<T>(
    rng: &mut ChaCha8Rng,
    tv: bool,
    count: usize,
    mut f: impl FnMut(&mut ChaCha8Rng) -> T,
) -> Steps<T> {
    if tv {
        Steps::PerStep((0..count).map(|_| f(rng)).collect())
    } else {
        Steps::Constant(f(rng))
    }
}

/// A random linear-Gaussian model; dynamics scaled to stay O(1) over short horizons.
pub fn random_model(rng: &mut ChaCha8Rng, o: ModelOptions) -> LinearGaussianModel {
    let ModelOptions {
        n,
        m,
        p,
        horizon,
        time_varying: tv,
        q_rank,
        p0_rank,
    } = o;
    let d = n + m;
    let params = LinearGaussianParams {
        horizon,
        state_dim: n,
        action_dim: m,
        feature_dim: p,
        initial: InitialState {
            mean: randv(rng, n, 1.0),
            cov: random_psd(rng, n, p0_rank, 0.5),
        },
        transition: Transition {
            matrix: steps(rng, tv, horizon, |r| {
                let mut f = randn(r, n, d, 0.4);
                for i in 0..n {
                    f[(i, i)] += 0.6;
                }
                f
            }),
            offset: steps(rng, tv, horizon, |r| randv(r, n, 0.3)),
            cov: steps(rng, tv, horizon, |r| random_psd(r, n, q_rank, 0.2)),
        },
        prior: Prior {
            gain: steps(rng, tv, horizon + 1, |r| randn(r, m, n, 0.3)),
            offset: steps(rng, tv, horizon + 1, |r| randv(r, m, 0.3)),
            cov: steps(rng, tv, horizon + 1, |r| random_psd(r, m, m, 0.7)),
        },
        emission: Emission {
            matrix: steps(rng, tv, horizon + 1, |r| randn(r, p, d, 0.8)),
            offset: steps(rng, tv, horizon + 1, |r| randv(r, p, 0.3)),
            cov: steps(rng, tv, horizon + 1, |r| random_psd(r, p, p, 0.3)),
        },
    };
    LinearGaussianModel::new(params).expect("random model is valid")
}

/// Random demonstrations; each entry is missing with probability `missing`, and each
/// step is missing entirely with probability `missing / 2`.
pub fn random_demos(
    rng: &mut ChaCha8Rng,
    sequences: usize,
    steps: usize,
    p: usize,
    missing: f64,
) -> Demonstrations {
    let seqs = (0..sequences)
        .map(|_| {
            (0..steps)
                .map(|_| {
                    let whole = rng.random::<f64>() < missing / 2.0;
                    (0..p)
                        .map(|_| {
                            let v = 1.5 * normal(rng);
                            (!whole && rng.random::<f64>() >= missing).then_some(v)
                        })
                        .collect()
                })
                .collect()
        })
        .collect();
    Demonstrations::new(p, seqs).unwrap()
}

/// Relative closeness: `max |a − b| ≤ tol · max(1, max |b|)`.
pub fn assert_close(a: &DMatrix<f64>, b: &DMatrix<f64>, tol: f64, what: &str) {
    assert_eq!(a.shape(), b.shape(), "{what}: shapes differ");
    let scale = b.amax().max(1.0);
    let err = (a - b).amax();
    assert!(
        err <= tol * scale,
        "{what}: max error {err:.3e} > {tol:.1e}·{scale:.3}\n got {a}\n want {b}"
    );
}

pub fn assert_close_v(a: &DVector<f64>, b: &DVector<f64>, tol: f64, what: &str) {
    assert_close(
        &DMatrix::from_column_slice(a.len(), 1, a.as_slice()),
        &DMatrix::from_column_slice(b.len(), 1, b.as_slice()),
        tol,
        what,
    );
}

/// An affine-Gaussian variable `v = mean + A ε`, `ε ~ N(0, blockdiag(noise covs))`.
#[derive(Clone)]
pub struct Affine {
    pub mean: DVector<f64>,
    pub coef: DMatrix<f64>,
}

/// The joint Gaussian of a closed loop unrolled from step `t0`, built from scratch:
/// every variable is an affine function of the stacked independent noises.
pub struct Joint {
    pub noise_cov: Vec<DMatrix<f64>>,
    pub x: Vec<Affine>,
    pub u: Vec<Affine>,
    pub z: Vec<Affine>,
}

impl Joint {
    fn total(&self) -> usize {
        self.noise_cov.iter().map(|c| c.nrows()).sum()
    }
    fn noise_matrix(&self) -> DMatrix<f64> {
        let k = self.total();
        let mut s = DMatrix::zeros(k, k);
        let mut o = 0;
        for c in &self.noise_cov {
            s.view_mut((o, o), c.shape()).copy_from(c);
            o += c.nrows();
        }
        s
    }
}

fn pad(a: &DMatrix<f64>, cols: usize) -> DMatrix<f64> {
    let mut b = DMatrix::zeros(a.nrows(), cols);
    b.view_mut((0, 0), a.shape()).copy_from(a);
    b
}

/// Unrolls the prior closed loop (`u ~ ρ`) from step `t0` with `x_{t0} ~ N(m, P)` to `T`.
pub fn unroll(model: &LinearGaussianModel, t0: usize, m: &DVector<f64>, p: &DMatrix<f64>) -> Joint {
    let pr = model.params();
    let (n, mm, pp, horizon) = (pr.state_dim, pr.action_dim, pr.feature_dim, pr.horizon);
    let mut j = Joint {
        noise_cov: vec![p.clone()],
        x: vec![],
        u: vec![],
        z: vec![],
    };
    let mut x = Affine {
        mean: m.clone(),
        coef: DMatrix::identity(n, n),
    };
    for t in t0..=horizon {
        // u = K x + k + e_u
        let k = pr.prior.gain.at(t);
        j.noise_cov.push(pr.prior.cov.at(t).clone());
        let tot = j.total();
        let xc = pad(&x.coef, tot);
        let mut uc = k * &xc;
        uc.view_mut((0, tot - mm), (mm, mm))
            .copy_from(&DMatrix::identity(mm, mm));
        let u = Affine {
            mean: k * &x.mean + pr.prior.offset.at(t),
            coef: uc,
        };
        // z = G ξ + g + e_v
        j.noise_cov.push(pr.emission.cov.at(t).clone());
        let tot = j.total();
        let xi_mean = DVector::from_iterator(n + mm, x.mean.iter().chain(u.mean.iter()).copied());
        let mut xi_coef = DMatrix::zeros(n + mm, tot);
        xi_coef
            .view_mut((0, 0), (n, x.coef.ncols()))
            .copy_from(&x.coef);
        xi_coef
            .view_mut((n, 0), (mm, u.coef.ncols()))
            .copy_from(&u.coef);
        let g = pr.emission.matrix.at(t);
        let mut zc = g * &xi_coef;
        zc.view_mut((0, tot - pp), (pp, pp))
            .copy_from(&DMatrix::identity(pp, pp));
        let z = Affine {
            mean: g * &xi_mean + pr.emission.offset.at(t),
            coef: zc,
        };
        j.x.push(x.clone());
        j.u.push(u);
        j.z.push(z);
        if t < horizon {
            j.noise_cov.push(pr.transition.cov.at(t).clone());
            let tot = j.total();
            let f = pr.transition.matrix.at(t);
            let mut xc = f * pad(&xi_coef, tot);
            xc.view_mut((0, tot - n), (n, n))
                .copy_from(&DMatrix::identity(n, n));
            x = Affine {
                mean: f * &xi_mean + pr.transition.offset.at(t),
                coef: xc,
            };
        }
    }
    j
}

/// Stacks the observed entries of `z^seq_{t0..T}` into one affine variable and its value.
pub fn observed_features(
    j: &Joint,
    demos: &Demonstrations,
    seq: usize,
    t0: usize,
) -> (Affine, DVector<f64>) {
    let tot = j.total();
    let mut rows_mean = vec![];
    let mut rows_coef: Vec<DMatrix<f64>> = vec![];
    let mut vals = vec![];
    for (k, z) in j.z.iter().enumerate() {
        let t = t0 + k;
        for &i in demos.observed(seq, t) {
            rows_mean.push(z.mean[i]);
            rows_coef.push(pad(&z.coef.rows(i, 1).into_owned(), tot));
            vals.push(demos.row(seq, t)[i]);
        }
    }
    let mut coef = DMatrix::zeros(rows_coef.len(), tot);
    for (r, c) in rows_coef.iter().enumerate() {
        coef.row_mut(r).copy_from(&c.row(0));
    }
    (
        Affine {
            mean: DVector::from_vec(rows_mean),
            coef,
        },
        DVector::from_vec(vals),
    )
}

/// `(mean, cov)` of `a` given `b = value` (the covariance of `b` must be positive definite),
/// and `log N(value; E b, Cov b)`.
pub fn condition(
    j: &Joint,
    a: &Affine,
    b: &Affine,
    value: &DVector<f64>,
) -> (DVector<f64>, DMatrix<f64>, f64) {
    let s = j.noise_matrix();
    let tot = j.total();
    let ac = pad(&a.coef, tot);
    if b.mean.is_empty() {
        let cov = &ac * &s * ac.transpose();
        return (a.mean.clone(), cov, 0.0);
    }
    let bc = pad(&b.coef, tot);
    let sab = &ac * &s * bc.transpose();
    let sbb = &bc * &s * bc.transpose();
    let saa = &ac * &s * ac.transpose();
    let chol = sbb.clone().cholesky().expect("observed covariance is PD");
    let r = value - &b.mean;
    let mean = &a.mean + &sab * chol.solve(&r);
    let cov = saa - &sab * chol.solve(&sab.transpose());
    let w = chol.l().solve_lower_triangular(&r).unwrap();
    let logdet = 2.0 * chol.l().diagonal().iter().map(|d| d.ln()).sum::<f64>();
    let ll =
        -0.5 * (w.norm_squared() + logdet + r.len() as f64 * (2.0 * std::f64::consts::PI).ln());
    (mean, (&cov + cov.transpose()) * 0.5, ll)
}

/// `(K, k, Σ, V2, V1)` of a brute-force conditional policy and value.
pub type Conditional = (
    DMatrix<f64>,
    DVector<f64>,
    DMatrix<f64>,
    DMatrix<f64>,
    DVector<f64>,
);

/// Per step `(μ_t, C_t)`, and `log p(Z)`.
pub type MarginalsAndEvidence = (Vec<(DVector<f64>, DMatrix<f64>)>, f64);

/// Brute-force `p(u_t | x_t = x, z_t..z_T)` for one sequence, as `(K, k, Σ)`, and the
/// value `V_t(x) = l(z_t..z_T | x_t = x)` as `(V2, V1)` up to a constant: obtained by
/// unrolling the prior closed loop from a known `x_t` and conditioning.
pub fn brute_force_conditional(
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    seq: usize,
    t: usize,
) -> Conditional {
    let n = model.state_dim();
    let m = model.action_dim();
    let zero = DMatrix::zeros(n, n);
    let eval = |x: &DVector<f64>| {
        let j = unroll(model, t, x, &zero);
        let (b, val) = observed_features(&j, demos, seq, t);
        let (mean, cov, _) = condition(&j, &j.u[0], &b, &val);
        (mean, cov, b, val, j)
    };
    let x0 = DVector::zeros(n);
    let (k0, cov, b0, val, j0) = eval(&x0);
    let mut gain = DMatrix::zeros(m, n);
    let mut jac = DMatrix::zeros(b0.mean.len(), n);
    for i in 0..n {
        let mut e = DVector::zeros(n);
        e[i] = 1.0;
        let (ki, _, bi, _, _) = eval(&e);
        gain.set_column(i, &(ki - &k0));
        jac.set_column(i, &(bi.mean - &b0.mean));
    }
    // z_obs | x ~ N(jac x + c, Σ_z) with Σ_z independent of x.
    let (v2, v1) = if b0.mean.is_empty() {
        (DMatrix::zeros(n, n), DVector::zeros(n))
    } else {
        let s = j0.noise_matrix();
        let tot = s.nrows();
        let bc = pad(&b0.coef, tot);
        let sz = &bc * s * bc.transpose();
        let chol = sz.cholesky().unwrap();
        let v2 = jac.transpose() * chol.solve(&jac);
        let v1 = -(jac.transpose() * chol.solve(&(val - &b0.mean)));
        (v2, v1)
    };
    (gain, k0, cov, v2, v1)
}

/// Brute-force `p(x_t | Z)` and `log p(Z)` under the prior closed loop from `x_0`.
pub fn brute_force_marginals(
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    seq: usize,
) -> MarginalsAndEvidence {
    let init = &model.params().initial;
    let j = unroll(model, 0, &init.mean, &init.cov);
    let (b, val) = observed_features(&j, demos, seq, 0);
    let mut ll = 0.0;
    let marg =
        j.x.iter()
            .map(|x| {
                let (m, c, l) = condition(&j, x, &b, &val);
                ll = l;
                (m, c)
            })
            .collect();
    (marg, ll)
}
