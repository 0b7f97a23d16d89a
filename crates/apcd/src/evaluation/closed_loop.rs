//! The closed loop of a linear-Gaussian policy: exact `log p(Z; π)` by a Kalman filter on
//! the augmented `ξ_t = (x_t, u_t)` (docs/derivation.md §8.1), the prior evidence, the
//! posterior mean of `x_0` given the first features, and noise-free closed loops.

use nalgebra::{
    Cholesky, DMatrix, DVector, DVectorView, DefaultAllocator, Dim, Dyn, OMatrix, OVector, U1,
};

use crate::demos::Demonstrations;
use crate::error::{Error, Result};
use crate::linalg::{symmetrize, LN_2PI};
use crate::linear::dims::{dispatch, typed, typed_v, Alloc, Dims};
use crate::linear::{LinearGaussianModel, LinearGaussianPolicy, LinearGaussianStep};
use crate::policy::Policy;

/// A Gaussian belief `N(m, P)` about `x_t` or `ξ_t`.
#[derive(Debug, Clone)]
struct Belief {
    mean: DVector<f64>,
    cov: DMatrix<f64>,
}

/// Augments the belief `N(m, P)` about `x_t` with the policy's action
/// `u_t = K x_t + k + e`, `e ~ N(0, Σ)` (docs/derivation.md §8.1):
///
/// `m_ξ = (m, K m + k)`, `P_ξ = [[P, P Kᵀ], [K P, K P Kᵀ + Σ]]`.
fn augment(x: &Belief, gain: &DMatrix<f64>, offset: &DVector<f64>, cov: &DMatrix<f64>) -> Belief {
    Belief {
        mean: augment_mean(&x.mean, gain, offset),
        cov: augment_cov(&x.cov, gain, cov),
    }
}

/// The mean half of [`augment`]: `m_ξ = (m, K m + k)`.
pub(crate) fn augment_mean(
    x: &DVector<f64>,
    gain: &DMatrix<f64>,
    offset: &DVector<f64>,
) -> DVector<f64> {
    let n = x.len();
    let m = offset.len();
    let mut mean = DVector::zeros(n + m);
    mean.rows_mut(0, n).copy_from(x);
    mean.rows_mut(n, m).copy_from(&(gain * x + offset));
    mean
}

/// The covariance half of [`augment`]: `P_ξ = [[P, P Kᵀ], [K P, K P Kᵀ + Σ]]`.
pub(crate) fn augment_cov(
    x: &DMatrix<f64>,
    gain: &DMatrix<f64>,
    cov: &DMatrix<f64>,
) -> DMatrix<f64> {
    let n = x.nrows();
    let m = cov.nrows();
    let pk = x * gain.transpose();
    let mut c = DMatrix::zeros(n + m, n + m);
    c.view_mut((0, 0), (n, n)).copy_from(x);
    c.view_mut((0, n), (n, m)).copy_from(&pk);
    c.view_mut((n, 0), (m, n)).copy_from(&pk.transpose());
    c.view_mut((n, n), (m, m)).copy_from(&(gain * &pk + cov));
    symmetrize(&mut c);
    c
}

/// The data-independent half of conditioning on the observed entries `o` of `z_t`: the
/// rows `G_o`, `P_ξ G_oᵀ` and the Cholesky factor and log-determinant of
/// `S_y = G_o P_ξ G_oᵀ + R_oo` (docs/derivation.md §8.1). It depends on the model, the
/// step and which entries are observed, never on their values.
#[derive(Debug, Clone)]
struct Innovation {
    g: DMatrix<f64>,
    pg: DMatrix<f64>,
    chol: Cholesky<f64, Dyn>,
    log_det: f64,
}

/// The covariance half of [`condition`]: `P_ξ −= P_ξ G_oᵀ S_y⁻¹ G_o P_ξ`, returning the
/// [`Innovation`] the mean half needs (`None`, and no change, with no observed entry).
fn condition_cov(
    cov: &mut DMatrix<f64>,
    model: &LinearGaussianModel,
    t: usize,
    observed: &[usize],
    what: &dyn Fn() -> String,
) -> Result<Option<Innovation>> {
    if observed.is_empty() {
        return Ok(None);
    }
    let em = &model.params().emission;
    let g_full = em.matrix.at(t);
    let r_full = em.cov.at(t);
    let k = observed.len();
    let d = cov.nrows();
    let g = DMatrix::from_fn(k, d, |i, j| g_full[(observed[i], j)]);
    let r = DMatrix::from_fn(k, k, |i, j| r_full[(observed[i], observed[j])]);
    let pg = &*cov * g.transpose();
    let mut s = &g * &pg + r;
    symmetrize(&mut s);
    let chol = s.cholesky().ok_or_else(|| Error::not_pd(what(), Some(t)))?;
    let log_det = 2.0 * chol.l().diagonal().iter().map(|v| v.ln()).sum::<f64>();
    *cov -= &pg * chol.solve(&pg.transpose());
    symmetrize(cov);
    Ok(Some(Innovation {
        g,
        pg,
        chol,
        log_det,
    }))
}

/// The mean half of [`condition`]: `y = z_o − G_o m_ξ − g_o`, `m_ξ += P_ξ G_oᵀ S_y⁻¹ y`,
/// returning `log N(y; 0, S_y)`.
fn condition_mean(
    mean: &mut DVector<f64>,
    inn: &Innovation,
    model: &LinearGaussianModel,
    t: usize,
    observed: &[usize],
    row: &[f64],
) -> f64 {
    let g_off = model.params().emission.offset.at(t);
    let k = observed.len();
    let y = DVector::from_fn(k, |i, _| row[observed[i]] - g_off[observed[i]]) - &inn.g * &*mean;
    let sy = inn.chol.solve(&y);
    let term = -0.5 * (k as f64 * LN_2PI + inn.log_det + y.dot(&sy));
    *mean += &inn.pg * sy;
    term
}

/// Conditions the belief about `ξ_t` on the observed entries `o` of `z_t` and returns the
/// prediction-error term (docs/derivation.md §8.1):
///
/// `y = z_o − G_o m_ξ − g_o`, `S_y = G_o P_ξ G_oᵀ + R_oo`,
/// `log N(y; 0, S_y)`; `m_ξ += P_ξ G_oᵀ S_y⁻¹ y`, `P_ξ −= P_ξ G_oᵀ S_y⁻¹ G_o P_ξ`
/// ([`condition_cov`], then [`condition_mean`]).
///
/// With no observed entry nothing changes and the term is 0.
fn condition(
    xi: &mut Belief,
    model: &LinearGaussianModel,
    t: usize,
    observed: &[usize],
    row: &[f64],
    what: &dyn Fn() -> String,
) -> Result<f64> {
    Ok(
        match condition_cov(&mut xi.cov, model, t, observed, what)? {
            Some(inn) => condition_mean(&mut xi.mean, &inn, model, t, observed, row),
            None => 0.0,
        },
    )
}

/// Propagates the mean of the belief about `ξ_t` through the transition
/// (docs/derivation.md §8.1): `m' = F m_ξ + f`.
pub(crate) fn predict_mean(
    xi: &DVector<f64>,
    model: &LinearGaussianModel,
    t: usize,
) -> DVector<f64> {
    let tr = &model.params().transition;
    tr.matrix.at(t) * xi + tr.offset.at(t)
}

/// Propagates the covariance of the belief about `ξ_t` through the transition
/// (docs/derivation.md §8.1): `P' = F P_ξ Fᵀ + Q`.
pub(crate) fn predict_cov(
    xi: &DMatrix<f64>,
    model: &LinearGaussianModel,
    t: usize,
) -> DMatrix<f64> {
    let tr = &model.params().transition;
    let f = tr.matrix.at(t);
    let mut cov = f * xi * f.transpose() + tr.cov.at(t);
    symmetrize(&mut cov);
    cov
}

/// `a · b` summed in the order of nalgebra's dot product of dynamic vectors (entries
/// one after another from 0 for fewer than 8; its blocked sum otherwise), so that the
/// fixed-size filter of [`shared_log_likelihoods`] adds the terms exactly as
/// [`condition_mean`] does.
fn dyn_dot(a: &[f64], b: &[f64]) -> f64 {
    DVectorView::from_slice(a, a.len()).dot(&DVectorView::from_slice(b, b.len()))
}

/// `(F_t, f_t)`: the affine map `ξ ↦ F_t ξ + f_t` of a transition.
type AffineMap<N, D> = (OMatrix<f64, N, D>, OVector<f64, N>);

/// Whether one filter serves demonstration `seq`'s pattern in [`shared_log_likelihoods`]:
/// at every step all `p` features observed or none.
fn all_or_nothing(demos: &Demonstrations, seq: usize) -> bool {
    let p = demos.feature_dim();
    (0..demos.steps()).all(|t| {
        let k = demos.observed(seq, t).len();
        k == 0 || k == p
    })
}

/// `log p(Z^s; π)` for every demonstration `s` of `seqs`, which must all observe the same
/// entries at every step, and at each step all of them or none ([`all_or_nothing`]): the
/// filter of [`closed_loop_log_likelihood`] with its covariance half ([`augment_cov`],
/// [`condition_cov`], [`predict_cov`]) run once for all of them, since it does not depend
/// on the features' values, and its mean half ([`augment_mean`], [`condition_mean`],
/// [`predict_mean`]) per demonstration, on matrices of the dimension types of `dims`
/// (fixed sizes from the size table live on the stack).
///
/// The operations are those of the `Dyn` filter in the same order (nalgebra multiplies
/// these small matrices by the same column-by-column loop for both kinds of dimension, and
/// the dot product is summed as for dynamic vectors), so every value is the same bit for
/// bit as [`closed_loop_log_likelihood`]'s whenever `n, m, p ≤ 5` (beyond that nalgebra
/// hands dynamic products to a blocked kernel); the tests check it.
fn shared_log_likelihoods<N: Dim, M: Dim, D: Dim, P: Dim>(
    dims: Dims<N, M, D, P>,
    model: &LinearGaussianModel,
    policy: &LinearGaussianPolicy,
    demos: &Demonstrations,
    seqs: &[usize],
) -> Result<Vec<f64>>
where
    DefaultAllocator: Alloc<N, M, D, P>,
{
    let Dims { n, m, d, p } = dims;
    let (nv, horizon) = (n.value(), model.horizon());
    let pr = model.params();
    let (tr, em) = (&pr.transition, &pr.emission);
    let what = || format!("closed-loop innovation covariance (sequence {})", seqs[0]);
    let mut x_cov: OMatrix<f64, N, N> = typed(&pr.initial.cov, n, n);
    let mut means: Vec<OVector<f64, N>> = vec![typed_v(&pr.initial.mean, n); seqs.len()];
    let mut totals = vec![0.0; seqs.len()];
    for t in 0..=horizon {
        let gain: OMatrix<f64, M, N> =
            OMatrix::from_iterator_generic(m, n, policy.gain(t).iter().copied());
        let offset: OVector<f64, M> =
            OVector::from_iterator_generic(m, U1, policy.offset(t).iter().copied());
        let cov: OMatrix<f64, M, M> =
            OMatrix::from_iterator_generic(m, m, policy.cov(t).iter().copied());
        // augment_cov
        let pk: OMatrix<f64, N, M> = &x_cov * gain.transpose();
        let mut c = OMatrix::<f64, D, D>::zeros_generic(d, d);
        c.generic_view_mut((0, 0), (n, n)).copy_from(&x_cov);
        c.generic_view_mut((0, nv), (n, m)).copy_from(&pk);
        c.generic_view_mut((nv, 0), (m, n))
            .copy_from(&pk.transpose());
        c.generic_view_mut((nv, nv), (m, m))
            .copy_from(&(&gain * &pk + &cov));
        symmetrize(&mut c);
        // `F_t`, `f_t` before the horizon.
        let next: Option<AffineMap<N, D>> =
            (t < horizon).then(|| (typed(tr.matrix.at(t), n, d), typed_v(tr.offset.at(t), n)));
        let predict_mean = |xi: &OVector<f64, D>| next.as_ref().map(|(f, f_off)| f * xi + f_off);
        let augment_mean = |x: &OVector<f64, N>| {
            let mut xi = OVector::<f64, D>::zeros_generic(d, U1);
            xi.generic_view_mut((0, 0), (n, U1)).copy_from(x);
            xi.generic_view_mut((nv, 0), (m, U1))
                .copy_from(&(&gain * x + &offset));
            xi
        };
        if demos.observed(seqs[0], t).is_empty() {
            for x in &mut means {
                if let Some(next) = predict_mean(&augment_mean(x)) {
                    *x = next;
                }
            }
        } else {
            // condition_cov, with every feature observed
            let g: OMatrix<f64, P, D> = typed(em.matrix.at(t), p, d);
            let r: OMatrix<f64, P, P> = typed(em.cov.at(t), p, p);
            let pg: OMatrix<f64, D, P> = &c * g.transpose();
            let mut s = &g * &pg + r;
            symmetrize(&mut s);
            let chol = s.cholesky().ok_or_else(|| Error::not_pd(what(), Some(t)))?;
            let log_det = 2.0 * chol.l().diagonal().iter().map(|v| v.ln()).sum::<f64>();
            let g_off = em.offset.at(t);
            for ((x, total), &seq) in means.iter_mut().zip(&mut totals).zip(seqs) {
                // condition_mean
                let mut xi = augment_mean(x);
                let row = demos.row(seq, t);
                let y =
                    OVector::<f64, P>::from_fn_generic(p, U1, |i, _| row[i] - g_off[i]) - &g * &xi;
                let sy = chol.solve(&y);
                *total += -0.5
                    * (p.value() as f64 * LN_2PI + log_det + dyn_dot(y.as_slice(), sy.as_slice()));
                xi += &pg * sy;
                if let Some(next) = predict_mean(&xi) {
                    *x = next;
                }
            }
            c -= &pg * chol.solve(&pg.transpose());
            symmetrize(&mut c);
        }
        if let Some((f, _)) = &next {
            // predict_cov
            let q: OMatrix<f64, N, N> = typed(tr.cov.at(t), n, n);
            x_cov = f * &c * f.transpose() + q;
            symmetrize(&mut x_cov);
        }
    }
    Ok(totals)
}

/// The demonstrations `seqs` grouped by observation pattern: groups in the order of their
/// first member, members in the order given.
pub(crate) fn pattern_groups(demos: &Demonstrations, seqs: &[usize]) -> Vec<Vec<usize>> {
    let mut groups: Vec<Vec<usize>> = Vec::new();
    for &s in seqs {
        match groups.iter_mut().find(|g| same_pattern(demos, g[0], s)) {
            Some(g) => g.push(s),
            None => groups.push(vec![s]),
        }
    }
    groups
}

/// `log p(Z^s; π)` for the demonstrations `group` of one observation pattern (see
/// [`pattern_groups`]), the same values as [`closed_loop_log_likelihood`] for each:
/// one shared covariance pass ([`shared_log_likelihoods`]) when every step observes all
/// features or none, else the filter per demonstration. `demos` must fit the model and
/// `policy` the model.
///
/// # Errors
/// As [`closed_loop_log_likelihood`] for the group's first demonstration (the covariance
/// half, which alone can fail, is the same for all).
pub(crate) fn group_log_likelihoods(
    model: &LinearGaussianModel,
    policy: &LinearGaussianPolicy,
    demos: &Demonstrations,
    group: &[usize],
) -> Result<Vec<f64>> {
    if all_or_nothing(demos, group[0]) {
        let (n, m, p) = (model.state_dim(), model.action_dim(), model.feature_dim());
        return dispatch!(n, m, p, shared_log_likelihoods(model, policy, demos, group));
    }
    group
        .iter()
        .map(|&s| filter_log_likelihood(model, policy, demos, s))
        .collect()
}

/// Whether demonstrations `a` and `b` observe the same entries at every step.
pub(crate) fn same_pattern(demos: &Demonstrations, a: usize, b: usize) -> bool {
    (0..demos.steps()).all(|t| demos.pattern_id(a, t) == demos.pattern_id(b, t))
}

fn check_policy(model: &LinearGaussianModel, policy: &LinearGaussianPolicy) -> Result<()> {
    let checks = [
        ("policy horizon", model.horizon(), policy.horizon()),
        (
            "policy state dimension",
            model.state_dim(),
            policy.state_dim(),
        ),
        (
            "policy action dimension",
            model.action_dim(),
            policy.action_dim(),
        ),
    ];
    for (what, expected, found) in checks {
        if expected != found {
            return Err(Error::Invalid {
                what: what.into(),
                step: None,
                message: format!("is {found}, the model has {expected}"),
            });
        }
    }
    Ok(())
}

/// `log p(Z^seq; π)`: the exact log-likelihood of demonstration `seq` under the closed
/// loop of the linear-Gaussian policy `π` in `model` (docs/derivation.md §8.1).
///
/// The forward filter starts from `x_0 ~ N(m_0, P_0)`; at every step it augments the
/// belief with `u_t ~ π_t(·|x_t)` (`augment`), conditions on the observed entries of
/// `z_t` (`condition`, adding the prediction-error term) and propagates through `τ_t`
/// (`predict`). Missing entries are marginalised; a fully missing step adds nothing.
///
/// # Errors
/// Demonstrations or a policy that do not fit the model; an innovation covariance that is
/// not positive definite (naming the step).
pub fn closed_loop_log_likelihood(
    model: &LinearGaussianModel,
    policy: &LinearGaussianPolicy,
    demos: &Demonstrations,
    seq: usize,
) -> Result<f64> {
    demos.check_fits(model.feature_dim(), model.horizon())?;
    check_policy(model, policy)?;
    assert!(seq < demos.len(), "sequence {seq} out of range");
    filter_log_likelihood(model, policy, demos, seq)
}

/// The filter of [`closed_loop_log_likelihood`] (`demos` and `policy` checked).
fn filter_log_likelihood(
    model: &LinearGaussianModel,
    policy: &LinearGaussianPolicy,
    demos: &Demonstrations,
    seq: usize,
) -> Result<f64> {
    let what = || format!("closed-loop innovation covariance (sequence {seq})");
    let init = &model.params().initial;
    let mut x = Belief {
        mean: init.mean.clone(),
        cov: init.cov.clone(),
    };
    let mut total = 0.0;
    for t in 0..=model.horizon() {
        let gain = policy.gain(t).into_owned();
        let offset = policy.offset(t).into_owned();
        let cov = policy.cov(t).into_owned();
        let mut xi = augment(&x, &gain, &offset, &cov);
        total += condition(
            &mut xi,
            model,
            t,
            demos.observed(seq, t),
            demos.row(seq, t),
            &what,
        )?;
        if t < model.horizon() {
            x = Belief {
                mean: predict_mean(&xi.mean, model, t),
                cov: predict_cov(&xi.cov, model, t),
            };
        }
    }
    Ok(total)
}

/// The model's prior `ρ_t(u|x) = N(u; K_t x + k_t, S_t)` as a policy.
pub fn prior_policy(model: &LinearGaussianModel) -> LinearGaussianPolicy {
    let pr = &model.params().prior;
    let steps = (0..=model.horizon())
        .map(|t| {
            LinearGaussianStep::new(
                pr.gain.at(t).clone(),
                pr.offset.at(t).clone(),
                pr.cov.at(t).clone(),
            )
            .expect("a validated prior covariance is positive definite")
        })
        .collect();
    LinearGaussianPolicy::new(steps)
}

/// `log p(Z^n)` of every demonstration under the prior closed loop (`u ~ ρ`): the
/// evidence that `apcd tune` maximises (docs/derivation.md §8.1, §8.3).
///
/// # Errors
/// As [`closed_loop_log_likelihood`].
pub fn log_evidence(model: &LinearGaussianModel, demos: &Demonstrations) -> Result<Vec<f64>> {
    demos.check_fits(model.feature_dim(), model.horizon())?;
    let prior = prior_policy(model);
    let all: Vec<usize> = (0..demos.len()).collect();
    let mut out = vec![0.0; demos.len()];
    // Groups in the order of their first member: the first error is that of the first
    // failing demonstration, as one filter per demonstration would report.
    for group in pattern_groups(demos, &all) {
        let values = group_log_likelihoods(model, &prior, demos, &group)?;
        for (&s, v) in group.iter().zip(values) {
            out[s] = v;
        }
    }
    Ok(out)
}

/// `E[x_0 | z_0]`: the posterior mean of the initial state given demonstration `seq`'s
/// first features, under `x_0 ~ N(m_0, P_0)` and the prior action `u_0 ~ ρ_0`
/// (docs/derivation.md §8.2). With `z_0` fully missing it is `m_0`.
///
/// # Errors
/// As [`closed_loop_log_likelihood`].
pub fn posterior_initial_mean(
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    seq: usize,
) -> Result<DVector<f64>> {
    demos.check_fits(model.feature_dim(), model.horizon())?;
    assert!(seq < demos.len(), "sequence {seq} out of range");
    let p = model.params();
    let x = Belief {
        mean: p.initial.mean.clone(),
        cov: p.initial.cov.clone(),
    };
    let mut xi = augment(
        &x,
        p.prior.gain.at(0),
        p.prior.offset.at(0),
        p.prior.cov.at(0),
    );
    let what = || format!("initial-state posterior (sequence {seq})");
    condition(
        &mut xi,
        model,
        0,
        demos.observed(seq, 0),
        demos.row(seq, 0),
        &what,
    )?;
    Ok(xi.mean.rows(0, model.state_dim()).into_owned())
}

/// The noise-free closed loop from `x_0`: `u_t = π.action(t, x_t)` (the mean action),
/// `x_{t+1} = F_t ξ_t + f_t`; returns the states `x_0..x_T` and actions `u_0..u_T`.
///
/// For a linear-Gaussian policy started at `m_0` this is the closed loop's mean path.
pub fn noise_free_closed_loop<P>(
    model: &LinearGaussianModel,
    policy: &P,
    x0: &DVector<f64>,
) -> (Vec<DVector<f64>>, Vec<DVector<f64>>)
where
    P: Policy<State = DVector<f64>, Action = DVector<f64>> + ?Sized,
{
    let n = model.state_dim();
    let m = model.action_dim();
    let tr = &model.params().transition;
    let mut xs = Vec::with_capacity(model.horizon() + 1);
    let mut us = Vec::with_capacity(model.horizon() + 1);
    let mut x = x0.clone();
    for t in 0..=model.horizon() {
        let u = policy.action(t, &x);
        if t < model.horizon() {
            let mut xi = DVector::zeros(n + m);
            xi.rows_mut(0, n).copy_from(&x);
            xi.rows_mut(n, m).copy_from(&u);
            let next = tr.matrix.at(t) * &xi + tr.offset.at(t);
            xs.push(std::mem::replace(&mut x, next));
        } else {
            xs.push(x.clone());
        }
        us.push(u);
    }
    (xs, us)
}

/// The noise-free features `G_t ξ_t + g_t` of a path of states and actions.
pub fn feature_path(
    model: &LinearGaussianModel,
    states: &[DVector<f64>],
    actions: &[DVector<f64>],
) -> Vec<DVector<f64>> {
    let em = &model.params().emission;
    let n = model.state_dim();
    let m = model.action_dim();
    states
        .iter()
        .zip(actions)
        .enumerate()
        .map(|(t, (x, u))| {
            let mut xi = DVector::zeros(n + m);
            xi.rows_mut(0, n).copy_from(x);
            xi.rows_mut(n, m).copy_from(u);
            em.matrix.at(t) * xi + em.offset.at(t)
        })
        .collect()
}

/// `√(mean (ẑ_{t,i} − z_{t,i})²)` over the observed entries of demonstration `seq`
/// (NaN if nothing is observed).
pub fn feature_rmse(path: &[DVector<f64>], demos: &Demonstrations, seq: usize) -> f64 {
    let mut sum = 0.0;
    let mut count = 0usize;
    for (t, z) in path.iter().enumerate() {
        let row = demos.row(seq, t);
        for &i in demos.observed(seq, t) {
            sum += (z[i] - row[i]).powi(2);
            count += 1;
        }
    }
    (sum / count as f64).sqrt()
}

/// The number of steps of demonstration `seq` with at least one observed entry.
pub fn observed_steps(demos: &Demonstrations, seq: usize) -> usize {
    (0..demos.steps())
        .filter(|&t| !demos.observed(seq, t).is_empty())
        .count()
}
