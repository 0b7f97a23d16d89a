//! The vanilla APCD (V-APCD, M-projection) for finite spaces (docs/derivation.md §2).

use nalgebra::{DMatrix, DMatrixView};

use super::demos::SymbolDemonstrations;
use super::kernels::{
    add_soft_expectation_from_sums, log_propagate, log_propagate_from_sums, log_propagate_shifted,
    policy_and_value, row_sums, shifted_weights,
};
use super::model::DiscreteModel;
use super::policy::{ImpossibleStates, StateMarginals, TabularPolicy, ValueTables};
use crate::error::{Error, Result};
use crate::policy::{log_sum_exp_iter, normalize_log_weights};

/// One V-APCD component: the policy conditioned on one demonstration `Z^n`, with its
/// value tables, smoothing marginals and evidence.
#[derive(Debug, Clone)]
pub struct VanillaComponent {
    /// `π*^n_t(u|x) = p(u_t = u | x_t = x, z^n_t..z^n_T)` under the prior closed loop;
    /// `ρ_t(·|x)` where `V*^n_t(x) = ∞`.
    pub policy: TabularPolicy,
    /// `Q*^n_t(x,u) = l(z^n_t..z^n_T | x, u)`, `V*^n_t(x) = l(z^n_t..z^n_T | x)`; `+∞` where the
    /// rest of the demonstration is impossible.
    pub value: ValueTables,
    /// The smoothing marginals `p(x_t = x | Z^n)` under the prior closed loop.
    pub marginals: StateMarginals,
    /// `log p(Z^n)` under the prior closed loop (finite: an impossible demonstration is
    /// an error).
    pub log_likelihood: f64,
    /// The `(t, x)` with `V*^n_t(x) = ∞`, where the component policy is the prior.
    pub impossible: ImpossibleStates,
}

/// The V-APCD for a set of demonstrations: the mixture policy (materialised as a table),
/// its value, and every component.
#[derive(Debug, Clone)]
pub struct VanillaSolution {
    /// `π*_t(u|x) = Σ_n w_{n,t}(x) π*^n_t(u|x)`, `w_{n,t}(x) = p(x_t=x|Z^n) / Σ_k p(x_t=x|Z^k)`,
    /// equivalently `Σ_n p(x_t=x, u_t=u | Z^n) / Σ_n p(x_t=x | Z^n)`; `ρ_t(·|x)` where
    /// `p(x_t=x|Z^n) = 0` for every `n`.
    pub policy: TabularPolicy,
    /// The components, one per demonstration, in order.
    components: Vec<VanillaComponent>,
    /// The `(t, x)` with `p(x_t = x | Z^n) = 0` for every `n`, where the mixture is the
    /// prior.
    pub impossible: ImpossibleStates,
    /// `V̄_t(x)` at `[t·X + x]`.
    value: Vec<f64>,
    states: usize,
}

impl VanillaSolution {
    /// The per-demonstration components, in the order of the demonstrations.
    pub fn components(&self) -> &[VanillaComponent] {
        &self.components
    }

    /// The value of the mixture, `V̄_t(x) = −log((1/N) Σ_n exp(−V*^n_t(x)))`: the negative
    /// log-likelihood of the remaining features `z_t..z_T` of a demonstration drawn
    /// uniformly from the `N`, given `x_t = x`; `+∞` iff every demonstration is impossible
    /// from `x`. For one demonstration it is `V*_t`.
    pub fn value(&self, t: usize) -> &[f64] {
        &self.value[t * self.states..(t + 1) * self.states]
    }

    /// `log w_{n,t}(x)` for every component `n` (normalised by log-sum-exp); `None` where
    /// `p(x_t = x | Z^n) = 0` for every `n`.
    pub fn log_weights(&self, t: usize, x: usize) -> Option<Vec<f64>> {
        let lp: Vec<f64> = self
            .components
            .iter()
            .map(|c| c.marginals.log_probabilities(t)[x])
            .collect();
        let mut lw = lp;
        normalize_log_weights(&mut lw).then_some(lw)
    }

    /// The mixture of components computed separately (e.g. with [`vanilla_component`],
    /// once per demonstration, for a sweep over subsets of demonstrations).
    ///
    /// # Errors
    /// No component ([`Error::NoSequences`]); components that do not fit the model
    /// ([`Error::Invalid`]).
    pub fn from_components(
        model: &DiscreteModel,
        components: Vec<VanillaComponent>,
    ) -> Result<Self> {
        if components.is_empty() {
            return Err(Error::NoSequences);
        }
        let (nx, nu, steps) = (model.state_dim(), model.action_dim(), model.horizon() + 1);
        for (n, c) in components.iter().enumerate() {
            if c.policy.state_dim() != nx
                || c.policy.action_dim() != nu
                || c.policy.horizon() + 1 != steps
                || c.marginals.len() != steps
                || c.value.len() != steps
            {
                return Err(Error::Invalid {
                    what: format!("vanilla component {n}"),
                    step: None,
                    message: "does not fit the model (states, actions or horizon differ)".into(),
                });
            }
        }
        Ok(mix(model, components))
    }
}

/// The error for sequence `n` if it is impossible under the model (`p(Z^n) = 0` under
/// the prior closed loop), naming the first step `t` with `p(z_0..z_t) = 0`.
pub(crate) fn impossible_sequence(
    model: &DiscreteModel,
    demos: &SymbolDemonstrations,
    n: usize,
) -> Option<Error> {
    let (nx, nu) = (model.state_dim(), model.action_dim());
    let xu = nx * nu;
    let mut a = model.log_initial().to_vec();
    let mut a_next = vec![0.0; nx];
    let mut j = vec![0.0; xu];
    let mut e = vec![0.0; xu];
    for t in 0..=model.horizon() {
        joint(model, demos.get(n, t), t, &a, &mut j);
        if j.iter().all(|&l| l == f64::NEG_INFINITY) {
            let z = demos
                .get(n, t)
                .expect("a missing step cannot make a sequence impossible");
            return Some(Error::Invalid {
                what: format!("demonstrations: sequence {n}"),
                step: Some(t),
                message: format!(
                    "impossible under the model: no state and action reachable under the prior \
                     emits symbol {z} here (p(z_0..z_{t}) = 0)"
                ),
            });
        }
        if t < model.horizon() {
            log_propagate(model.transition(t), &j, &mut e, &mut a_next);
            std::mem::swap(&mut a, &mut a_next);
        }
    }
    None
}

/// `j[x·U + u] = a[x] + log ρ_t(u|x) + log ε_t(z_t|x,u)` (no emission term if missing).
fn joint(model: &DiscreteModel, z: Option<usize>, t: usize, a: &[f64], j: &mut [f64]) {
    let nu = model.action_dim();
    let lr = model.log_prior(t);
    for ((jx, lx), &ax) in j.chunks_exact_mut(nu).zip(lr.chunks_exact(nu)).zip(a) {
        for (jr, &l) in jx.iter_mut().zip(lx) {
            *jr = ax + l;
        }
    }
    if let Some(z) = z {
        for (jr, &le) in j.iter_mut().zip(model.log_emission_of(t, z)) {
            *jr += le;
        }
    }
}

/// `e[x·U + u] = exp(a[x] − a_max) ρ_t(u|x) ε_t(z_t|x,u)` in probability space (one `exp`
/// per state); returns the shift `a_max`. Where a product underflows, `j` (log space)
/// still has it for the exact fallback of the contraction.
fn shifted_joint(
    model: &DiscreteModel,
    z: Option<usize>,
    t: usize,
    a: &[f64],
    e: &mut [f64],
) -> f64 {
    let (nu, nz) = (model.action_dim(), model.feature_dim());
    let amax = a.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let rho = model.prior(t);
    for ((ex, rx), &ax) in e.chunks_exact_mut(nu).zip(rho.chunks_exact(nu)).zip(a) {
        let w = (ax - amax).exp();
        for (er, &r) in ex.iter_mut().zip(rx) {
            *er = w * r;
        }
    }
    if let Some(z) = z {
        let eps = model.emission(t);
        for (r, er) in e.iter_mut().enumerate() {
            *er *= eps[r * nz + z];
        }
    }
    amax
}

/// Learns the vanilla APCD (V-APCD) from `N ≥ 1` demonstrations (docs/derivation.md §2), exactly: per
/// sequence (see [`vanilla_component`])
///
/// `Q*_t(x,u) = l(z_t|x,u) − log Σ_{x'} τ_t(x'|x,u) exp(−V*_{t+1}(x'))`,
/// `V*_t(x) = −log Σ_u ρ_t(u|x) exp(−Q*_t(x,u))`,  `π*_t(u|x) = ρ_t(u|x) exp(V*_t(x) − Q*_t(x,u))`,
///
/// then the mixture `π*_t(u|x) = Σ_n w_{n,t}(x) π*^n_t(u|x)` with
/// `w_{n,t}(x) = p(x_t=x|Z^n) / Σ_k p(x_t=x|Z^k)`, the smoothing marginals of the prior
/// closed loop. It minimises `Σ_n KL(p(Ξ|Z^n) ‖ p(Ξ;π))`. Where no demonstration passes
/// through `x` at step `t` the mixture is the prior, reported in
/// [`VanillaSolution::impossible`]. Cost `O(N·T·X·U·X)`.
///
/// # Errors
/// Demonstrations that do not fit the model; a demonstration impossible under the model
/// (`p(Z^n) = 0`), naming the sequence and the first step that cannot be emitted.
///
/// ```
/// use apcd::discrete::{vanilla, DiscreteModel, DiscreteParams, SymbolDemonstrations};
/// use apcd::{Policy, Steps};
///
/// // Two states, two actions: "stay" and "switch" (switching fails 20 % of the time);
/// // the feature is the state, read without error.
/// let model = DiscreteModel::new(DiscreteParams {
///     horizon: 2, state_dim: 2, action_dim: 2, feature_dim: 2,
///     initial: vec![0.5, 0.5],
///     transition: Steps::Constant(vec![1.0, 0.0, 0.2, 0.8, 0.0, 1.0, 0.8, 0.2]),
///     prior: Steps::Constant(vec![0.5; 4]),
///     emission: Steps::Constant(vec![1.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 1.0]),
/// })?;
/// let demos = SymbolDemonstrations::new(2, vec![
///     vec![Some(0), Some(1), Some(1)],   // switches once
///     vec![Some(1), Some(1), Some(1)],   // stays
/// ])?;
/// let sol = vanilla(&model, &demos)?;
/// assert_eq!(sol.components().len(), 2);
/// assert!(sol.components()[0].log_likelihood.is_finite());
/// // In state 0 at t = 0 only the first demonstration is possible: switch for sure.
/// assert_eq!(sol.policy.probability(0, 0, 1), 1.0);
/// // In state 1 at t = 1 both are: stay, mostly.
/// assert_eq!(sol.policy.action(1, &1), 0);
/// # Ok::<(), apcd::Error>(())
/// ```
pub fn vanilla(model: &DiscreteModel, demos: &SymbolDemonstrations) -> Result<VanillaSolution> {
    demos.check_fits(model.feature_dim(), model.horizon())?;
    let all: Vec<usize> = (0..demos.len()).collect();
    let mut components = Vec::with_capacity(all.len());
    for block in all.chunks(BLOCK) {
        components.extend(components_of(model, demos, block)?);
    }
    Ok(mix(model, components))
}

/// The V-APCD component of sequence `seq` alone: the backward pass above, then the
/// forward filter of the prior closed loop,
///
/// `α_0(x) = p(x_0 = x)`,  `α_{t+1}(x') = Σ_{x,u} α_t(x) ρ_t(u|x) ε_t(z_t|x,u) τ_t(x'|x,u)`
///
/// (`α_t(x) = p(x_t = x, z_0..z_{t−1})`), giving `log p(Z) = log Σ_x p(x_0=x) exp(−V*_0(x))`
/// and the smoothing marginals `p(x_t = x | Z) = α_t(x) exp(−V*_t(x)) / p(Z)` (normalised
/// per step: `Σ_x α_t(x) exp(−V*_t(x)) = p(Z)` at every `t`); all in log space. Cost
/// `O(T·X·U·X)`.
///
/// # Errors
/// As [`vanilla`].
///
/// # Panics
/// If `seq` is out of range.
pub fn vanilla_component(
    model: &DiscreteModel,
    demos: &SymbolDemonstrations,
    seq: usize,
) -> Result<VanillaComponent> {
    demos.check_fits(model.feature_dim(), model.horizon())?;
    assert!(seq < demos.len(), "sequence {seq} out of range");
    Ok(components_of(model, demos, &[seq])?
        .pop()
        .expect("one component"))
}

/// Sequences processed together: their contractions with `τ_t` are one matrix product.
const BLOCK: usize = 16;

/// Below this many sequences (or states) per block the per-sequence kernels are used:
/// the matrix product only pays off (and is only dispatched to the optimised kernel by
/// nalgebra) above 5 columns.
const MIN_GEMM: usize = 6;

/// The storage of one component while it is computed.
struct Pass {
    seq: usize,
    q: Vec<f64>,
    v: Vec<f64>,
    log_pi: Vec<f64>,
    impossible: ImpossibleStates,
    /// `log α_t` and `log α_{t+1}` of the forward filter.
    a: Vec<f64>,
    a_next: Vec<f64>,
    /// The joint log weights `j` of the current step.
    j: Vec<f64>,
}

/// The V-APCD components of the sequences `seqs` (backward pass, then forward filter and
/// smoothing marginals), computed together: at every step the contractions of all of
/// them with `τ_t` are one dense matrix product (`τ_t W`, `W` the `X × B` shifted weights,
/// backward; `τ_tᵀ E` forward), each sequence keeping its own shift and exact fallback.
fn components_of(
    model: &DiscreteModel,
    demos: &SymbolDemonstrations,
    seqs: &[usize],
) -> Result<Vec<VanillaComponent>> {
    let (nx, nu, horizon) = (model.state_dim(), model.action_dim(), model.horizon());
    let xu = nx * nu;
    let steps = horizon + 1;
    let b = seqs.len();
    let batched = b >= MIN_GEMM && nx >= MIN_GEMM;
    let mut passes: Vec<Pass> = seqs
        .iter()
        .map(|&seq| Pass {
            seq,
            q: vec![0.0; steps * xu],
            v: vec![0.0; steps * nx],
            log_pi: vec![0.0; steps * xu],
            impossible: ImpossibleStates::with_steps(steps),
            a: Vec::new(),
            a_next: vec![0.0; nx],
            j: vec![0.0; xu],
        })
        .collect();
    // Scratch: shifted weights and sums, per sequence (columns) or for one.
    let (w_rows, s_rows) = if batched { (nx, xu) } else { (0, 0) };
    let mut w = DMatrix::<f64>::zeros(w_rows, b);
    let mut sums = DMatrix::<f64>::zeros(s_rows, b);
    let mut e = DMatrix::<f64>::zeros(s_rows, b);
    let mut acc = DMatrix::<f64>::zeros(w_rows, b);
    let mut shift = vec![0.0; b];
    let mut w1 = vec![0.0; nx];
    let mut e1 = vec![0.0; xu];
    let mut sums1 = vec![0.0; xu];
    let mut beta = vec![0.0; xu];
    let nz = model.feature_dim();
    let mut imp = Vec::new();

    // Backward pass: Q*_t, V*_t, π*_t.
    for t in (0..=horizon).rev() {
        for p in &mut passes {
            let q_t = &mut p.q[t * xu..(t + 1) * xu];
            match demos.get(p.seq, t) {
                Some(z) => {
                    for (qr, &le) in q_t.iter_mut().zip(model.log_emission_of(t, z)) {
                        *qr = -le;
                    }
                }
                None => q_t.fill(0.0),
            }
        }
        let tau = (t < horizon).then(|| model.transition(t));
        if let (Some(tau), true) = (tau, batched) {
            for (k, p) in passes.iter().enumerate() {
                let v_next = &p.v[(t + 1) * nx..(t + 2) * nx];
                shift[k] = shifted_weights(v_next, &mut w.as_mut_slice()[k * nx..(k + 1) * nx]);
            }
            // sums (XU × B) = τ_t (XU × X, row-major) · W (X × B).
            let tau_rows = DMatrixView::from_slice_with_strides(tau, xu, nx, nx, 1);
            sums.gemm(1.0, &tau_rows, &w, 0.0);
        }
        for (k, p) in passes.iter_mut().enumerate() {
            let z = demos.get(p.seq, t);
            let (v_head, v_tail) = p.v.split_at_mut((t + 1) * nx);
            let q_t = &mut p.q[t * xu..(t + 1) * xu];
            // β = ε_t(z_t|ξ) · (shifted sum), so that exp(−Q*_t) = β exp(−c).
            let c = match tau {
                Some(tau) => {
                    let v_next = &v_tail[..nx];
                    let (vmin, s_k): (f64, &[f64]) = if batched {
                        (shift[k], &sums.as_slice()[k * xu..(k + 1) * xu])
                    } else {
                        let vmin = shifted_weights(v_next, &mut w1);
                        row_sums(tau, &w1, q_t, &mut sums1);
                        (vmin, &sums1)
                    };
                    add_soft_expectation_from_sums(tau, v_next, vmin, s_k, q_t);
                    beta.copy_from_slice(s_k);
                    vmin
                }
                None => {
                    beta.fill(1.0);
                    0.0
                }
            };
            if let Some(z) = z {
                let eps = model.emission(t);
                for (r, b) in beta.iter_mut().enumerate() {
                    *b *= eps[r * nz + z];
                }
            }
            policy_and_value(
                model.log_prior(t),
                q_t,
                nu,
                Some((model.prior(t), &beta, c)),
                &mut v_head[t * nx..],
                &mut p.log_pi[t * xu..(t + 1) * xu],
                &mut imp,
            );
            p.impossible.set(t, &imp);
        }
    }

    let evidence = evidence_of(model, demos, &passes)?;

    // Forward filter and smoothing marginals.
    let mut posts: Vec<Vec<f64>> = vec![vec![0.0; steps * nx]; b];
    for p in &mut passes {
        p.a = model.log_initial().to_vec();
    }
    for t in 0..=horizon {
        for (p, post) in passes.iter().zip(&mut posts) {
            smoothing_marginal(
                &p.a,
                &p.v[t * nx..(t + 1) * nx],
                &mut post[t * nx..(t + 1) * nx],
            );
        }
        if t == horizon {
            break;
        }
        let tau = model.transition(t);
        for (k, p) in passes.iter_mut().enumerate() {
            let z = demos.get(p.seq, t);
            joint(model, z, t, &p.a, &mut p.j);
            let e_k = if batched {
                &mut e.as_mut_slice()[k * xu..(k + 1) * xu]
            } else {
                &mut e1[..]
            };
            shift[k] = shifted_joint(model, z, t, &p.a, e_k);
            if !batched {
                log_propagate_shifted(tau, &p.j, e_k, shift[k], &mut p.a_next);
                std::mem::swap(&mut p.a, &mut p.a_next);
            }
        }
        if batched {
            // acc (X × B) = τ_tᵀ (X × XU, column-major view of the row-major τ) · E.
            let tau_cols = DMatrixView::from_slice(tau, nx, xu);
            acc.gemm(1.0, &tau_cols, &e, 0.0);
            for (k, p) in passes.iter_mut().enumerate() {
                log_propagate_from_sums(
                    tau,
                    &p.j,
                    shift[k],
                    &acc.as_slice()[k * nx..(k + 1) * nx],
                    &mut p.a_next,
                );
                std::mem::swap(&mut p.a, &mut p.a_next);
            }
        }
    }

    Ok(assemble(nx, nu, passes, posts, evidence))
}

/// The evidence of every pass: `log p(Z) = log Σ_x p(x_0) exp(−V*_0(x))`
/// (docs/derivation.md §3.5).
///
/// # Errors
/// A sequence impossible under the model (`p(Z) = 0`), naming it.
fn evidence_of(
    model: &DiscreteModel,
    demos: &SymbolDemonstrations,
    passes: &[Pass],
) -> Result<Vec<f64>> {
    let nx = model.state_dim();
    let mut evidence = Vec::with_capacity(passes.len());
    for p in passes {
        let l = log_sum_exp_iter(
            model
                .log_initial()
                .iter()
                .zip(&p.v[..nx])
                .map(|(a, v)| a - v),
        );
        if l == f64::NEG_INFINITY {
            let seq = p.seq;
            return Err(
                impossible_sequence(model, demos, seq).unwrap_or_else(|| Error::Invalid {
                    what: format!("demonstrations: sequence {seq}"),
                    step: None,
                    message: "impossible under the model (p(Z) = 0)".into(),
                }),
            );
        }
        evidence.push(l);
    }
    Ok(evidence)
}

/// The smoothing marginal of one step, `log p(x_t = x | Z) = log α_t(x) − V*_t(x) −
/// log Σ_x α_t(x) exp(−V*_t(x))` (docs/derivation.md §3.5), into `post_t`.
///
/// The sum is `p(Z)` at every step; normalising by the step's own sum keeps the rounding
/// of the long sums `α`, `V` out of the marginal.
fn smoothing_marginal(log_alpha: &[f64], v_t: &[f64], post_t: &mut [f64]) {
    for ((o, &at), &vt) in post_t.iter_mut().zip(log_alpha).zip(v_t) {
        // −∞ where α = 0 or V = ∞ (never ∞ − ∞: α ≤ 0 in log space, V ≥ 0).
        *o = at - vt;
    }
    let norm = log_sum_exp_iter(post_t.iter().copied());
    post_t.iter_mut().for_each(|o| *o -= norm);
}

/// The components from the finished passes, their smoothing marginals and evidence.
fn assemble(
    nx: usize,
    nu: usize,
    passes: Vec<Pass>,
    posts: Vec<Vec<f64>>,
    evidence: Vec<f64>,
) -> Vec<VanillaComponent> {
    passes
        .into_iter()
        .zip(posts)
        .zip(evidence)
        .map(|((p, post), log_likelihood)| VanillaComponent {
            policy: TabularPolicy::from_parts(nx, nu, p.log_pi),
            value: ValueTables::new(nx, nu, p.q, p.v),
            marginals: StateMarginals::new(nx, post),
            log_likelihood,
            impossible: p.impossible,
        })
        .collect()
}

/// The mixture of components that fit the model (checked by the callers).
fn mix(model: &DiscreteModel, components: Vec<VanillaComponent>) -> VanillaSolution {
    let (nx, nu, steps) = (model.state_dim(), model.action_dim(), model.horizon() + 1);
    let xu = nx * nu;
    let ln_n = (components.len() as f64).ln();
    let mut log_pi = vec![0.0; steps * xu];
    let mut value = vec![0.0; steps * nx];
    let mut impossible = ImpossibleStates::with_steps(steps);
    let mut imp = Vec::new();
    // (log w_n, component index) of the components with positive weight.
    let mut active: Vec<(f64, usize)> = Vec::with_capacity(components.len());
    for t in 0..steps {
        imp.clear();
        let lr = model.log_prior(t);
        for x in 0..nx {
            let out = &mut log_pi[(t * nx + x) * nu..(t * nx + x + 1) * nu];
            value[t * nx + x] =
                ln_n - log_sum_exp_iter(components.iter().map(|c| -c.value.v_at(t, x)));
            active.clear();
            for (n, c) in components.iter().enumerate() {
                let lp = c.marginals.log_probabilities(t)[x];
                if lp > f64::NEG_INFINITY {
                    active.push((lp, n));
                }
            }
            let total = log_sum_exp_iter(active.iter().map(|&(lp, _)| lp));
            if total == f64::NEG_INFINITY {
                out.copy_from_slice(&lr[x * nu..(x + 1) * nu]);
                imp.push(x as u32);
                continue;
            }
            if let [(_, n)] = active[..] {
                out.copy_from_slice(components[n].policy.log_probabilities(t, x));
                continue;
            }
            for (u, o) in out.iter_mut().enumerate() {
                *o =
                    log_sum_exp_iter(active.iter().map(|&(lp, n)| {
                        lp - total + components[n].policy.log_probabilities(t, x)[u]
                    }));
            }
        }
        impossible.set(t, &imp);
    }
    VanillaSolution {
        policy: TabularPolicy::from_parts(nx, nu, log_pi),
        components,
        impossible,
        value,
        states: nx,
    }
}
