//! Dense log-space contractions of the discrete recursions.
//!
//! Every contraction with a transition tensor runs in probability space on a shifted
//! vector (one `exp` per state, then a plain dot product or axpy per row, which the
//! compiler vectorises), and falls back to an exact log-sum-exp for the few rows whose
//! shifted sum is too small to trust. So a long horizon (values growing like `T`) and
//! tiny probabilities (`1e-300`) keep full relative precision, and the cost stays that of
//! the dense products, `O(X·U·X)` per step.

/// A shifted sum below this is recomputed exactly in log space: above it, every term lost
/// to underflow (each `< 1e-308`) is negligible relative to the sum.
const EXACT_BELOW: f64 = 1e-280;

const INF: f64 = f64::INFINITY;
const NEG_INF: f64 = f64::NEG_INFINITY;

/// `Σ_i a_i b_i` with eight independent accumulators (vectorisable).
#[inline]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    debug_assert_eq!(a.len(), b.len());
    let mut acc = [0.0f64; 8];
    let ca = a.chunks_exact(8);
    let cb = b.chunks_exact(8);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut tail = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        tail += x * y;
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// `y += a·x`.
#[inline]
fn axpy(y: &mut [f64], a: f64, x: &[f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}

/// `w[x'] = exp(v_min − v[x'])` (`0` where `v = ∞`); returns `v_min` (`∞` if every `v`
/// is).
pub(crate) fn shifted_weights(v: &[f64], w: &mut [f64]) -> f64 {
    let vmin = v.iter().copied().fold(INF, f64::min);
    for (wi, &vi) in w.iter_mut().zip(v) {
        *wi = (vmin - vi).exp();
    }
    vmin
}

/// `q[r] += −log Σ_{x'} τ[r, x'] exp(−v[x'])` for one row, from the shifted sum
/// `s = Σ_{x'} τ[r, x'] w[x']` (exact log-sum-exp if `s` is too small to trust).
#[inline]
fn add_soft_row(q: &mut f64, s: f64, row: &[f64], v: &[f64], vmin: f64) {
    *q += if s >= EXACT_BELOW {
        vmin - s.ln()
    } else {
        exact_soft_expectation(row, v)
    };
}

/// The shifted sums `sums[r] = Σ_{x'} τ[r, x'] w[x']` of the rows with `q[r] < ∞` (`0`
/// for the others).
pub(crate) fn row_sums(tau: &[f64], w: &[f64], q: &[f64], sums: &mut [f64]) {
    let n = w.len();
    for ((s, &qr), row) in sums.iter_mut().zip(q).zip(tau.chunks_exact(n)) {
        *s = if qr < INF { dot(row, w) } else { 0.0 };
    }
}

/// The vanilla backward contraction: for every row `r = x·U + u` with `q[r] < ∞`,
///
/// `q[r] += −log Σ_{x'} τ[r, x'] exp(−v[x'])`,
///
/// the soft expectation of `V*_{t+1}` (`+∞` when every successor of positive probability
/// has `v = ∞`), given `v_min` and the shifted sums `sums[r] = Σ_{x'} τ[r, x'] w[x']` of
/// [`shifted_weights`] (from [`row_sums`], or one matrix product for a batch of
/// sequences).
pub(crate) fn add_soft_expectation_from_sums(
    tau: &[f64],
    v: &[f64],
    vmin: f64,
    sums: &[f64],
    q: &mut [f64],
) {
    let n = v.len();
    if vmin == INF {
        q.fill(INF);
        return;
    }
    for ((qr, &s), row) in q.iter_mut().zip(sums).zip(tau.chunks_exact(n)) {
        if *qr < INF {
            add_soft_row(qr, s, row, v, vmin);
        }
    }
}

/// `−log Σ_i p_i exp(−v_i)` by log-sum-exp over the terms with `p_i > 0`, `v_i < ∞`.
fn exact_soft_expectation(p: &[f64], v: &[f64]) -> f64 {
    let mut m = NEG_INF;
    for (&pi, &vi) in p.iter().zip(v) {
        if pi > 0.0 && vi < INF {
            m = m.max(pi.ln() - vi);
        }
    }
    if m == NEG_INF {
        return INF;
    }
    let mut s = 0.0;
    for (&pi, &vi) in p.iter().zip(v) {
        if pi > 0.0 && vi < INF {
            s += (pi.ln() - vi - m).exp();
        }
    }
    -(m + s.ln())
}

/// The natural backward contraction: for every row `r` with `q[r] < ∞`,
///
/// `q[r] += Σ_{x'} τ[r, x'] v[x']`,
///
/// `+∞` if a successor of positive probability has `v = ∞` (`0·∞ = 0`: an impossible
/// successor costs nothing). `vfin` and `inf_states` are scratch.
pub(crate) fn add_expectation(
    tau: &[f64],
    v: &[f64],
    vfin: &mut [f64],
    inf_states: &mut Vec<usize>,
    q: &mut [f64],
) {
    let n = v.len();
    inf_states.clear();
    for (i, (f, &vi)) in vfin.iter_mut().zip(v).enumerate() {
        if vi == INF {
            *f = 0.0;
            inf_states.push(i);
        } else {
            *f = vi;
        }
    }
    for (qr, row) in q.iter_mut().zip(tau.chunks_exact(n)) {
        if *qr == INF {
            continue;
        }
        if inf_states.iter().any(|&k| row[k] > 0.0) {
            *qr = INF;
        } else {
            *qr += dot(row, vfin);
        }
    }
}

/// `e[r] = exp(j[r] − j_max)` (`0` where `j = −∞`); returns `j_max` (`−∞` if every `j` is).
pub(crate) fn shifted_exp(j: &[f64], e: &mut [f64]) -> f64 {
    let jmax = j.iter().copied().fold(NEG_INF, f64::max);
    for (er, &jr) in e.iter_mut().zip(j) {
        *er = (jr - jmax).exp();
    }
    jmax
}

/// The forward contraction of the filter: for every next state `x'`,
///
/// `a_next[x'] = log Σ_r exp(j[r]) τ[r, x']`
///
/// (`−∞` where no row of positive weight reaches `x'`). `e` is scratch of `X·U` entries.
pub(crate) fn log_propagate(tau: &[f64], j: &[f64], e: &mut [f64], a_next: &mut [f64]) {
    let jmax = shifted_exp(j, e);
    log_propagate_shifted(tau, j, e, jmax, a_next);
}

/// [`log_propagate`] given the shifted weights `e[r] ≈ exp(j[r] − shift)` (accurate
/// wherever they are normal numbers) computed elsewhere.
pub(crate) fn log_propagate_shifted(
    tau: &[f64],
    j: &[f64],
    e: &[f64],
    shift: f64,
    a_next: &mut [f64],
) {
    let n = a_next.len();
    if shift == NEG_INF {
        a_next.fill(NEG_INF);
        return;
    }
    a_next.fill(0.0);
    for (&er, row) in e.iter().zip(tau.chunks_exact(n)) {
        if er > 0.0 {
            axpy(a_next, er, row);
        }
    }
    for (xn, acc) in a_next.iter_mut().enumerate() {
        *acc = finish_log_column(*acc, shift, tau, n, xn, j);
    }
}

/// [`log_propagate`] given the shifted sums `sums[x'] = Σ_r e[r] τ[r, x']` computed
/// elsewhere (by one matrix product for a batch of sequences).
pub(crate) fn log_propagate_from_sums(
    tau: &[f64],
    j: &[f64],
    jmax: f64,
    sums: &[f64],
    a_next: &mut [f64],
) {
    let n = a_next.len();
    if jmax == NEG_INF {
        a_next.fill(NEG_INF);
        return;
    }
    for (xn, (a, &s)) in a_next.iter_mut().zip(sums).enumerate() {
        *a = finish_log_column(s, jmax, tau, n, xn, j);
    }
}

#[inline]
fn finish_log_column(s: f64, jmax: f64, tau: &[f64], n: usize, xn: usize, j: &[f64]) -> f64 {
    if s >= EXACT_BELOW {
        jmax + s.ln()
    } else {
        exact_log_column(tau, n, xn, j)
    }
}

/// `log Σ_r exp(j[r]) τ[r, x']` by log-sum-exp over the rows with `j[r] > −∞`, `τ > 0`.
fn exact_log_column(tau: &[f64], n: usize, xn: usize, j: &[f64]) -> f64 {
    let mut m = NEG_INF;
    for (r, &jr) in j.iter().enumerate() {
        let p = tau[r * n + xn];
        if jr > NEG_INF && p > 0.0 {
            m = m.max(jr + p.ln());
        }
    }
    if m == NEG_INF {
        return NEG_INF;
    }
    let mut s = 0.0;
    for (r, &jr) in j.iter().enumerate() {
        let p = tau[r * n + xn];
        if jr > NEG_INF && p > 0.0 {
            s += (jr + p.ln() - m).exp();
        }
    }
    m + s.ln()
}

/// A per-state sum `Σ_u ρ β` below this is recomputed exactly in log space (it may hold
/// terms of rows whose shifted sums were already below [`EXACT_BELOW`]).
const EXACT_BELOW_STATE: f64 = 1e-250;

/// The policy-and-value step shared by both methods, for one step `t`:
///
/// `V_t(x) = −log Σ_u ρ_t(u|x) exp(−Q_t(x,u))`,  `log π_t(u|x) = log ρ_t(u|x) − Q_t(x,u) + V_t(x)`,
///
/// and, where `V_t(x) = ∞` (every action impossible), `π_t(·|x) = ρ_t(·|x)` with `x` pushed
/// to `impossible`.
///
/// With `shifted = Some((ρ, β, c))`, `β[r] = exp(c − Q[r])` in probability space (the
/// vanilla pass has it for free: emission probability times shifted sum), the sum over
/// actions needs no `exp`: `V_t(x) = c − log Σ_u ρ β` wherever that sum is large enough to
/// trust; the exact log-sum-exp otherwise.
pub(crate) fn policy_and_value(
    log_rho: &[f64],
    q: &[f64],
    actions: usize,
    shifted: Option<(&[f64], &[f64], f64)>,
    v: &mut [f64],
    log_pi: &mut [f64],
    impossible: &mut Vec<u32>,
) {
    impossible.clear();
    for (x, (vx, (lp, (lr, qx)))) in v
        .iter_mut()
        .zip(
            log_pi
                .chunks_exact_mut(actions)
                .zip(log_rho.chunks_exact(actions).zip(q.chunks_exact(actions))),
        )
        .enumerate()
    {
        if let Some((rho, beta, c)) = shifted {
            let range = x * actions..(x + 1) * actions;
            let s = dot(&rho[range.clone()], &beta[range]);
            if s >= EXACT_BELOW_STATE && c < INF {
                let value = c - s.ln();
                *vx = value;
                for (l, (&r, &cost)) in lp.iter_mut().zip(lr.iter().zip(qx)) {
                    *l = r - cost + value; // −∞ for ρ = 0 or Q = ∞
                }
                continue;
            }
        }
        let mut m = NEG_INF;
        for (l, (&r, &c)) in lp.iter_mut().zip(lr.iter().zip(qx)) {
            *l = r - c; // −∞ for ρ = 0 or Q = ∞ (Q ≥ 0, never −∞)
            m = m.max(*l);
        }
        if m == NEG_INF {
            *vx = INF;
            lp.copy_from_slice(lr);
            impossible.push(x as u32);
            continue;
        }
        let s: f64 = lp.iter().map(|&l| (l - m).exp()).sum();
        let lse = m + s.ln();
        *vx = -lse;
        for l in lp.iter_mut() {
            *l -= lse;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The whole vanilla contraction for one sequence.
    fn add_soft_expectation(tau: &[f64], v: &[f64], w: &mut [f64], q: &mut [f64]) {
        let vmin = shifted_weights(v, w);
        let mut sums = vec![0.0; q.len()];
        row_sums(tau, w, q, &mut sums);
        add_soft_expectation_from_sums(tau, v, vmin, &sums, q);
    }

    #[test]
    fn dot_matches_naive_sum() {
        let a: Vec<f64> = (0..21).map(|i| i as f64 * 0.5).collect();
        let b: Vec<f64> = (0..21).map(|i| 1.0 / (1.0 + i as f64)).collect();
        let naive: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        assert!((dot(&a, &b) - naive).abs() < 1e-12);
    }

    #[test]
    fn soft_expectation_keeps_precision_far_below_underflow() {
        // Two rows over three states; the successors of row 1 are 2000 nats above the
        // minimum, far beyond the range of a shifted exp.
        let tau = [0.5, 0.5, 0.0, 0.0, 0.25, 0.75];
        let v = [1.0, 2000.0, 2001.0];
        let mut q = [0.0, 3.0];
        let mut w = [0.0; 3];
        add_soft_expectation(&tau, &v, &mut w, &mut q);
        let want0 = -((0.5f64.ln() - 1.0).exp() + (0.5f64.ln() - 2000.0).exp()).ln();
        assert!((q[0] - want0).abs() < 1e-12);
        // −log(0.25 e^−2000 + 0.75 e^−2001) = 2000 − log(0.25 + 0.75/e)
        let want1 = 3.0 + 2000.0 - (0.25 + 0.75 * (-1.0f64).exp()).ln();
        assert!((q[1] - want1).abs() < 1e-9, "{} vs {want1}", q[1]);
        // A row whose only successor is impossible.
        let mut q = [0.0, 0.0];
        add_soft_expectation(&tau, &[1.0, 2.0, INF], &mut w, &mut q);
        assert!(q[0].is_finite());
        let want = -(0.25 * (-2.0f64).exp()).ln();
        assert!((q[1] - want).abs() < 1e-12);
        let mut q = [0.0, 0.0];
        add_soft_expectation(&tau, &[1.0, INF, INF], &mut w, &mut q);
        assert_eq!(q[1], INF);
    }

    #[test]
    fn propagate_keeps_precision_and_zeros() {
        let tau = [0.5, 0.5, 0.0, 0.0, 0.25, 0.75];
        let mut e = [0.0; 2];
        let mut a = [0.0; 3];
        log_propagate(&tau, &[0.0, -3000.0], &mut e, &mut a);
        assert!((a[0] - 0.5f64.ln()).abs() < 1e-15);
        assert!((a[2] - (-3000.0 + 0.75f64.ln())).abs() < 1e-9, "{}", a[2]);
        log_propagate(&tau, &[0.0, NEG_INF], &mut e, &mut a);
        assert_eq!(a[2], NEG_INF);
    }

    #[test]
    fn natural_expectation_ignores_impossible_successors_of_probability_zero() {
        let tau = [0.5, 0.5, 0.0, 0.0, 0.25, 0.75];
        let mut q = [1.0, 1.0];
        let (mut f, mut k) = ([0.0; 3], Vec::new());
        add_expectation(&tau, &[2.0, 4.0, INF], &mut f, &mut k, &mut q);
        assert_eq!(q, [4.0, INF]);
    }

    #[test]
    fn policy_step_falls_back_to_the_prior() {
        let lr = [0.5f64.ln(), 0.5f64.ln(), 0.25f64.ln(), 0.75f64.ln()];
        let q = [INF, INF, 1.0, INF];
        let (mut v, mut lp, mut imp) = ([0.0; 2], [0.0; 4], Vec::new());
        policy_and_value(&lr, &q, 2, None, &mut v, &mut lp, &mut imp);
        assert_eq!(imp, vec![0]);
        assert_eq!(v[0], INF);
        assert_eq!(&lp[..2], &lr[..2]);
        assert!((v[1] - (1.0 - 0.25f64.ln())).abs() < 1e-15);
        assert_eq!(lp[2], 0.0);
        assert_eq!(lp[3], NEG_INF);
    }
}
