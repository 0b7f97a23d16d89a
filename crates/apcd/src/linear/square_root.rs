//! The V-APCD component in square-root information form (docs/derivation.md §3.7): every
//! density of the recursion is carried as a *data equation* `½‖A θ − b‖²` and every
//! conditioning and marginalisation is an orthogonal triangularisation of `[A | b]`, so
//! nothing is ever subtracted from a number of the size of the precisions. This is the
//! form [`super::vanilla_component`] falls back to when the standard form of §3.2–3.5
//! loses precision (near-exact features, broad initial covariances).

use nalgebra::{DMatrix, DVector};

use super::model::LinearGaussianModel;
use super::policy::{LinearGaussianPolicy, Marginals, ValueFunctions, VanillaComponent};
use crate::demos::Demonstrations;
use crate::error::{Error, Result};
use crate::linalg::{symmetrize, LN_2PI};

/// Triangularises the first `cols` columns of `a` in place by Householder reflections
/// with row pivoting (docs/derivation.md §3.7): at column `j`, the row `i ≥ j` with the
/// largest `|a_ij|` is swapped into row `j`, then a reflection `I − β v vᵀ` zeroes
/// `a_ij`, `i > j`, and is applied to every later column (the right-hand sides too).
///
/// Afterwards `a = Θ [A | b]` with `Θ` orthogonal and a permutation, so
/// `‖A θ − b‖² = ‖a_{:, :cols} θ − a_{:, cols:}‖²` for every `θ`: the quadratic is unchanged.
/// Householder QR with row pivoting is backward stable row by row (each row perturbed
/// relative to its own size, Powell & Reid 1969; Cox & Higham 1998), which is what
/// keeps rows of `10¹⁴⁵` (features with `R = 10⁻²⁹⁰`) from swamping rows of `1`. Each
/// column is scaled by its largest entry before its norm is taken, so no square overflows.
pub(crate) fn triangularize(a: &mut DMatrix<f64>, cols: usize) {
    let (rows, total) = a.shape();
    let mut v = vec![0.0; rows];
    for j in 0..cols.min(rows) {
        let (mut piv, mut big) = (j, 0.0f64);
        for i in j..rows {
            let x = a[(i, j)].abs();
            if x > big {
                big = x;
                piv = i;
            }
        }
        if big == 0.0 || !big.is_finite() {
            continue;
        }
        if piv != j {
            a.swap_rows(j, piv);
        }
        let mut s2 = 0.0;
        for i in j..rows {
            v[i] = a[(i, j)] / big;
            s2 += v[i] * v[i];
        }
        // |v_j| = 1 (the pivot is the largest entry), so v_j − α adds two numbers of one sign.
        let norm = s2.sqrt();
        let alpha = if v[j] > 0.0 { -norm } else { norm };
        v[j] -= alpha;
        let vtv: f64 = v[j..rows].iter().map(|x| x * x).sum();
        let beta = 2.0 / vtv;
        for c in j + 1..total {
            let mut dot = 0.0;
            for i in j..rows {
                dot += v[i] * a[(i, c)];
            }
            let f = beta * dot;
            for i in j..rows {
                a[(i, c)] -= f * v[i];
            }
        }
        a[(j, j)] = alpha * big;
        for i in j + 1..rows {
            a[(i, j)] = 0.0;
        }
    }
}

/// `V_t(x) = ½‖U x − v‖² + κ` (docs/derivation.md §3.7), `exp(−V_t(x)) = p(z_t..z_T | x_t = x)`.
struct DataValue {
    u: DMatrix<f64>,
    v: DVector<f64>,
    kappa: f64,
}

/// The posterior transition `x_{t+1} | ξ_t, Z = J ξ_t + j + B e`, `e ~ N(0, I)`
/// (docs/derivation.md §3.7), `ξ = (x, u)`.
struct PosteriorTransition {
    j: DMatrix<f64>,
    j0: DVector<f64>,
    b: DMatrix<f64>,
}

/// The observed rows of step `t`'s emission, whitened (docs/derivation.md §3.1, §3.7):
/// with `R_oo = L_R L_Rᵀ`, the rows `L_R⁻¹ G_o` (columns `(x, u)`), the right-hand side
/// `L_R⁻¹ (z_o − g_o)` and `log det L_R`; `None` if nothing is observed.
fn whitened_emission(
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    seq: usize,
    t: usize,
) -> Result<Option<WhitenedRows>> {
    let observed = demos.observed(seq, t);
    if observed.is_empty() {
        return Ok(None);
    }
    let em = &model.params().emission;
    let (g, r, off) = (em.matrix.at(t), em.cov.at(t), em.offset.at(t));
    let z = demos.row(seq, t);
    let k = observed.len();
    let g_o = DMatrix::from_fn(k, g.ncols(), |i, j| g[(observed[i], j)]);
    let r_oo = DMatrix::from_fn(k, k, |i, j| r[(observed[i], observed[j])]);
    let y = DVector::from_fn(k, |i, _| z[observed[i]] - off[observed[i]]);
    let step = (!em.cov.is_constant()).then_some(t);
    let l = nalgebra::Cholesky::new(r_oo)
        .ok_or_else(|| Error::not_pd("emission.R", step))?
        .l();
    let rows = l
        .solve_lower_triangular(&g_o)
        .ok_or_else(|| Error::not_pd("emission.R", step))?;
    let rhs = l
        .solve_lower_triangular(&y)
        .ok_or_else(|| Error::not_pd("emission.R", step))?;
    let log_det = l.diagonal().iter().map(|d| d.ln()).sum();
    Ok(Some((rows, rhs, log_det)))
}

/// Whitened rows, their right-hand side and `log det L_R` (see [`whitened_emission`]).
type WhitenedRows = (DMatrix<f64>, DVector<f64>, f64);

/// `Σ log |diag(R)|` of a square triangular block.
fn log_abs_det(r: &DMatrix<f64>) -> f64 {
    r.diagonal().iter().map(|d| d.abs().ln()).sum()
}

/// An error if any entry is not finite: the scale left double precision (the model's
/// entries go to the overflow's cause at the entry point).
fn check_finite<'a>(what: &str, step: usize, xs: impl IntoIterator<Item = &'a f64>) -> Result<()> {
    let xs: Vec<&f64> = xs.into_iter().collect();
    if xs.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(Error::not_pd_or_overflow(what, Some(step), xs))
    }
}

/// The backward step of both methods' rows in one triangularisation (docs/derivation.md
/// §3.7): with `θ = (η, u, x)`, `x_{t+1} = F ξ + f + L η`, `η ~ N(0, I)`, `Q_t = L Lᵀ`,
///
/// `−log [ρ(u|x) p(z_t|ξ) N(η; 0, I) exp(−V_{t+1}(x_{t+1}))] = ½‖A θ − b‖² + const`,
///
/// `A θ − b` stacking the rows `η` (prior of the noise), `U (L η + F ξ + f) − v`
/// (the next value), `L_R⁻¹ (G_o ξ + g_o − z_o)` (the features) and
/// `L_S⁻¹ (u − K x − k)` (the prior policy). Triangularising in the order `η, u, x`
/// integrates `η` out (the vanilla row: `E_τ[exp(−V_{t+1})]`), then conditions `u` on `x`
/// (the policy, `π* ∝ ρ exp(−Q)`), and leaves `V_t`:
///
/// `R_uu u + R_ux x − c_u`:  `K* = −R_uu⁻¹ R_ux`,  `k* = R_uu⁻¹ c_u`,  `Σ* = R_uu⁻¹ R_uu⁻ᵀ`;
/// `R_xx x − c_x`:  `V2 = R_xxᵀ R_xx`,  `V1 = −R_xxᵀ c_x`;
/// `κ_t = κ_{t+1} + log det L_S + log det L_R + ½|o| log 2π + log|det R_ηη| + log|det R_uu| + ½‖b_rest‖²`.
///
/// The `η` rows give the posterior transition `η | ξ, Z ~ N(R_ηη⁻¹ (c_η − R_ηξ ξ), (R_ηηᵀR_ηη)⁻¹)`.
fn backward_step(
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    seq: usize,
    t: usize,
    next: Option<&DataValue>,
) -> Result<StepResult> {
    let pr = model.params();
    let (n, m) = (pr.state_dim, pr.action_dim);
    let last = t == pr.horizon;
    let empty = DMatrix::zeros(n, 0);
    let noise = if last { &empty } else { model.noise_factor(t) };
    let q = noise.ncols();
    let r = next.map_or(0, |v| v.u.nrows());
    let emission = whitened_emission(model, demos, seq, t)?;
    let k_obs = emission.as_ref().map_or(0, |e| e.0.nrows());
    let rows = q + r + k_obs + m;
    let cols = q + m + n;
    let rhs = cols;
    let mut a = DMatrix::zeros(rows, cols + 1);
    // Columns: η (0..q), u (q..q+m), x (q+m..q+m+n), right-hand side.
    let put_xi = |a: &mut DMatrix<f64>, row: usize, coef: &DMatrix<f64>| {
        a.view_mut((row, q), (coef.nrows(), m))
            .copy_from(&coef.columns(n, m));
        a.view_mut((row, q + m), (coef.nrows(), n))
            .copy_from(&coef.columns(0, n));
    };
    for i in 0..q {
        a[(i, i)] = 1.0;
    }
    let mut kappa = 0.0;
    if let Some(val) = next {
        let (f, f_off) = (pr.transition.matrix.at(t), pr.transition.offset.at(t));
        a.view_mut((q, 0), (r, q)).copy_from(&(&val.u * noise));
        put_xi(&mut a, q, &(&val.u * f));
        a.view_mut((q, rhs), (r, 1))
            .copy_from(&(&val.v - &val.u * f_off));
        kappa += val.kappa;
    }
    if let Some((g_w, y_w, log_det)) = &emission {
        put_xi(&mut a, q + r, g_w);
        a.view_mut((q + r, rhs), (k_obs, 1)).copy_from(y_w);
        kappa += log_det + 0.5 * k_obs as f64 * LN_2PI;
    }
    let (gain, off, s) = (
        pr.prior.gain.at(t),
        pr.prior.offset.at(t),
        pr.prior.cov.at(t),
    );
    let step = (!pr.prior.cov.is_constant()).then_some(t);
    let ls = nalgebra::Cholesky::new(s.clone())
        .ok_or_else(|| Error::not_pd("prior.S", step))?
        .l();
    let ls_inv = ls
        .solve_lower_triangular(&DMatrix::identity(m, m))
        .ok_or_else(|| Error::not_pd("prior.S", step))?;
    let p0 = q + r + k_obs;
    a.view_mut((p0, q), (m, m)).copy_from(&ls_inv);
    a.view_mut((p0, q + m), (m, n))
        .copy_from(&(-(&ls_inv * gain)));
    a.view_mut((p0, rhs), (m, 1)).copy_from(&(&ls_inv * off));
    kappa += log_abs_det(&ls);

    triangularize(&mut a, cols);
    check_finite("square-root backward step", t, a.iter())?;

    let r_eta = a.view((0, 0), (q, q)).into_owned();
    let r_uu = a.view((q, q), (m, m)).into_owned();
    let r_ux = a.view((q, q + m), (m, n)).into_owned();
    let c_u = a.view((q, rhs), (m, 1)).column(0).into_owned();
    let nx = (rows - q - m).min(n);
    let u_t = a.view((q + m, q + m), (nx, n)).into_owned();
    let v_t = a.view((q + m, rhs), (nx, 1)).column(0).into_owned();
    let rest: f64 = (q + m + nx..rows).map(|i| a[(i, rhs)].powi(2)).sum();
    kappa += log_abs_det(&r_eta) + log_abs_det(&r_uu) + 0.5 * rest;

    let singular = || Error::not_pd("policy precision (square-root form)", Some(t));
    let k_star = -r_uu.solve_upper_triangular(&r_ux).ok_or_else(singular)?;
    let k_off = r_uu.solve_upper_triangular(&c_u).ok_or_else(singular)?;
    let r_inv = r_uu
        .solve_upper_triangular(&DMatrix::identity(m, m))
        .ok_or_else(singular)?;
    let mut cov = &r_inv * r_inv.transpose();
    symmetrize(&mut cov);
    let chol = lower_factor(&r_inv);
    check_finite(
        "policy (square-root form)",
        t,
        k_star.iter().chain(k_off.iter()).chain(cov.iter()),
    )?;

    let transition = (!last).then(|| {
        let (f, f_off) = (pr.transition.matrix.at(t), pr.transition.offset.at(t));
        if q == 0 {
            return PosteriorTransition {
                j: f.clone(),
                j0: f_off.clone(),
                b: DMatrix::zeros(n, 0),
            };
        }
        // B = L R_ηη⁻¹ (solve R_ηηᵀ Bᵀ = Lᵀ), J = F − B R_ηξ, j = f + B c_η.
        let b = r_eta
            .tr_solve_upper_triangular(&noise.transpose())
            .map(|bt| bt.transpose())
            .unwrap_or_else(|| DMatrix::from_element(n, q, f64::NAN));
        let r_xi = a.view((0, q), (q, m + n)).into_owned();
        let br = &b * r_xi;
        let mut j = f.clone();
        j.columns_mut(n, m)
            .zip_apply(&br.columns(0, m), |a, b| *a -= b);
        j.columns_mut(0, n)
            .zip_apply(&br.columns(m, n), |a, b| *a -= b);
        let c_eta = a.view((0, rhs), (q, 1)).column(0).into_owned();
        PosteriorTransition {
            j,
            j0: f_off + &b * c_eta,
            b,
        }
    });
    let value = DataValue {
        u: u_t,
        v: v_t,
        kappa,
    };
    Ok(StepResult {
        gain: k_star,
        offset: k_off,
        cov,
        chol,
        value,
        transition,
    })
}

/// What [`backward_step`] gives of step `t`.
struct StepResult {
    /// `K*`, `k*`, `Σ*` and its lower Cholesky factor.
    gain: DMatrix<f64>,
    offset: DVector<f64>,
    cov: DMatrix<f64>,
    chol: DMatrix<f64>,
    /// `V_t`.
    value: DataValue,
    /// `x_{t+1} | ξ_t, Z` (`None` at `t = T`).
    transition: Option<PosteriorTransition>,
}

/// The lower Cholesky factor `L` of `Σ = W Wᵀ` for an upper triangular `W` (here
/// `W = R_uu⁻¹`), without forming `Σ`: the QR factorisation `Wᵀ = Θ T` gives
/// `Σ = Tᵀ T`, so `L = Tᵀ` with its columns' signs made positive.
fn lower_factor(w: &DMatrix<f64>) -> DMatrix<f64> {
    let mut t = w.transpose();
    let m = t.ncols();
    triangularize(&mut t, m);
    let mut l = t.transpose();
    for j in 0..m {
        if l[(j, j)] < 0.0 {
            l.column_mut(j).neg_mut();
        }
    }
    l
}

/// The V-APCD component of sequence `seq` in square-root information form
/// (docs/derivation.md §3.7): the backward pass of [`backward_step`] from `V_{T+1} = 0`,
/// then the smoothing marginals forward along the posterior:
///
/// `p(x_0 | Z) ∝ N(x_0; m_0, P_0) exp(−V_0(x_0))`: with `x_0 = m_0 + S_0 η_0`, `P_0 = S_0 S_0ᵀ`,
/// triangularise `[I | 0; U_0 S_0 | v_0 − U_0 m_0]` to `[R_0 | c_0]`:
/// `μ_0 = m_0 + S_0 R_0⁻¹ c_0`,  `C_0 = (S_0 R_0⁻¹)(S_0 R_0⁻¹)ᵀ`,
/// `log p(Z) = −κ_0 − log|det R_0| − ½‖b_rest‖²`;
///
/// then `ξ_t | Z` from `x_t | Z` and `π*_t`, and `x_{t+1} | Z` from the posterior
/// transition: `μ_{t+1} = J ξ̄_t + j`,  `C_{t+1} = J C_ξ Jᵀ + B Bᵀ` (sums of positive
/// semidefinite terms only).
///
/// # Errors
/// A non-finite intermediate (an overflow, named by the entry point), a covariance that
/// is not positive definite.
pub(crate) fn vanilla_component_square_root_impl(
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    seq: usize,
) -> Result<VanillaComponent> {
    let pr = model.params();
    let (n, m, horizon) = (pr.state_dim, pr.action_dim, pr.horizon);
    let mut policy = LinearGaussianPolicy::zeros(n, m, horizon + 1);
    let mut value = ValueFunctions::zeros(n, horizon + 1);
    let mut values: Vec<Option<DataValue>> = (0..=horizon).map(|_| None).collect();
    let mut transitions: Vec<Option<PosteriorTransition>> = (0..=horizon).map(|_| None).collect();
    let mut gains = vec![
        (
            DMatrix::zeros(0, 0),
            DVector::zeros(0),
            DMatrix::zeros(0, 0)
        );
        horizon + 1
    ];
    for t in (0..=horizon).rev() {
        let next = values.get(t + 1).and_then(|v| v.as_ref());
        let st = backward_step(model, demos, seq, t, next)?;
        policy.set(
            t,
            st.gain.as_slice(),
            st.offset.as_slice(),
            st.cov.as_slice(),
            st.chol.as_slice(),
        );
        let val = st.value;
        let mut v2 = val.u.tr_mul(&val.u);
        symmetrize(&mut v2);
        let v1 = -val.u.tr_mul(&val.v);
        check_finite("value (square-root form)", t, v2.iter().chain(v1.iter()))?;
        value.set(t, v2.as_slice(), v1.as_slice());
        gains[t] = (st.gain, st.offset, st.cov);
        values[t] = Some(val);
        transitions[t] = st.transition;
    }

    // p(x_0 | Z) and log p(Z).
    let v0 = values[0]
        .as_ref()
        .expect("the backward pass reached step 0");
    let s0 = model.initial_factor();
    let m0 = &pr.initial.mean;
    let r0 = s0.ncols();
    let rows = r0 + v0.u.nrows();
    let mut a = DMatrix::zeros(rows, r0 + 1);
    a.view_mut((0, 0), (r0, r0)).fill_with_identity();
    a.view_mut((r0, 0), (v0.u.nrows(), r0))
        .copy_from(&(&v0.u * s0));
    a.view_mut((r0, r0), (v0.u.nrows(), 1))
        .copy_from(&(&v0.v - &v0.u * m0));
    triangularize(&mut a, r0);
    check_finite(
        "smoothing at the initial state (square-root form)",
        0,
        a.iter(),
    )?;
    let r_0 = a.view((0, 0), (r0, r0)).into_owned();
    let c_0 = a.view((0, r0), (r0, 1)).column(0).into_owned();
    let rest: f64 = (r0..rows).map(|i| a[(i, r0)].powi(2)).sum();
    let log_likelihood = -v0.kappa - log_abs_det(&r_0) - 0.5 * rest;
    let singular = || Error::not_pd("smoothing at the initial state (square-root form)", Some(0));
    let eta = r_0.solve_upper_triangular(&c_0).ok_or_else(singular)?;
    let g0 = r_0
        .tr_solve_upper_triangular(&s0.transpose())
        .ok_or_else(singular)?
        .transpose();
    let mut mean = m0 + s0 * eta;
    let mut cov = &g0 * g0.transpose();
    symmetrize(&mut cov);

    let mut marginals = Marginals::zeros(n, horizon + 1);
    for t in 0..=horizon {
        check_finite(
            "smoothing marginal (square-root form)",
            t,
            mean.iter().chain(cov.iter()),
        )?;
        marginals.set(t, mean.as_slice(), cov.as_slice());
        let Some(tr) = &transitions[t] else { break };
        let (k_star, k_off, sigma) = &gains[t];
        // ξ_t | Z: mean (μ, K*μ + k*), covariance [[C, C K*ᵀ], [K* C, K* C K*ᵀ + Σ*]].
        let d = n + m;
        let mut xi = DVector::zeros(d);
        xi.rows_mut(0, n).copy_from(&mean);
        xi.rows_mut(n, m).copy_from(&(k_star * &mean + k_off));
        let ck = &cov * k_star.transpose();
        let mut c_xi = DMatrix::zeros(d, d);
        c_xi.view_mut((0, 0), (n, n)).copy_from(&cov);
        c_xi.view_mut((0, n), (n, m)).copy_from(&ck);
        c_xi.view_mut((n, 0), (m, n)).copy_from(&ck.transpose());
        c_xi.view_mut((n, n), (m, m))
            .copy_from(&(k_star * &ck + sigma));
        mean = &tr.j * xi + &tr.j0;
        cov = &tr.j * c_xi * tr.j.transpose() + &tr.b * tr.b.transpose();
        symmetrize(&mut cov);
    }
    Ok(VanillaComponent {
        policy,
        value,
        marginals,
        log_likelihood,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn triangularize_keeps_the_quadratic_and_zeroes_below_the_diagonal() {
        // A graded matrix: rows of 1e150 and of 1.
        let a0 = DMatrix::from_row_slice(
            4,
            3,
            &[
                1e150, 2e150, 3e150, //
                1.0, -1.0, 0.5, //
                0.25, 2.0, -1.0, //
                0.0, 1.0, 4.0,
            ],
        );
        let mut a = a0.clone();
        triangularize(&mut a, 2);
        for j in 0..2 {
            for i in j + 1..4 {
                assert_eq!(a[(i, j)], 0.0);
            }
        }
        // ‖A θ − b‖² at a few θ, relative to its size.
        for th in [[1.0, 0.0], [0.3, -2.0], [-1.5, 1.5e0]] {
            let q = |m: &DMatrix<f64>| {
                (0..4)
                    .map(|i| (m[(i, 0)] * th[0] + m[(i, 1)] * th[1] - m[(i, 2)]).powi(2))
                    .sum::<f64>()
            };
            let (x, y) = (q(&a0), q(&a));
            assert!((x - y).abs() <= 1e-14 * x, "{x} vs {y}");
        }
    }
}
