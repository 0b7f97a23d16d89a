//! The natural APCD (N-APCD, I-projection) for linear-Gaussian models (SPEC §2, §3.1–3.3).

use nalgebra::{DMatrix, DVector};

use super::backward::{natural_q, policy_and_value, Quadratic};
use super::emission::EmissionTable;
use super::model::LinearGaussianModel;
use super::policy::LinearGaussianPolicy;
use crate::demos::Demonstrations;
use crate::error::Result;

/// The N-APCD: the policy and its value quadratics `V•_t`.
#[derive(Debug, Clone)]
pub struct NaturalSolution {
    /// `π•_t(u|x) = N(u; K*_t x + k*_t, Σ*_t)`, `t = 0..=T`.
    pub policy: LinearGaussianPolicy,
    /// `V•_t(x) = ½ xᵀ V2 x + V1ᵀ x (+ const)`, `t = 0..=T`.
    pub value: Vec<Quadratic>,
}

/// Per-step accumulator for the emission term averaged over sequences.
struct PatternSum {
    id: usize,
    count: usize,
    sum: Vec<f64>,
}

/// The emission term averaged over the `N` sequences at step `t` (SPEC §3.1):
///
/// `r2 = (1/N) Σ_n G_oᵀ R_oo⁻¹ G_o`,  `r1 = −(1/N) Σ_n G_oᵀ R_oo⁻¹ (z^n_o − g_o)`,
///
/// where `o` is the set of entries observed in `z^n_t`; a missing step adds zero but still
/// counts in `N`. Sequences sharing an observation pattern are summed first, so the cost
/// per sequence is one vector addition.
fn averaged_emission_term(
    table: &mut EmissionTable<'_>,
    demos: &Demonstrations,
    t: usize,
    d: usize,
    groups: &mut Vec<PatternSum>,
) -> Result<(DMatrix<f64>, DVector<f64>)> {
    groups.clear();
    let p = demos.feature_dim();
    for n in 0..demos.len() {
        let id = demos.pattern_id(n, t);
        let g = match groups.iter().position(|g| g.id == id) {
            Some(i) => &mut groups[i],
            None => {
                groups.push(PatternSum {
                    id,
                    count: 0,
                    sum: vec![0.0; p],
                });
                groups.last_mut().expect("just pushed")
            }
        };
        g.count += 1;
        for (s, z) in g.sum.iter_mut().zip(demos.row(n, t)) {
            *s += z;
        }
    }
    let inv_n = 1.0 / demos.len() as f64;
    let mut r2 = DMatrix::zeros(d, d);
    let mut r1 = DVector::zeros(d);
    for g in groups.iter() {
        let Some(f) = table.get(t, g.id)? else {
            continue;
        };
        let c = g.count as f64;
        // Σ_n (z_o − g_o) over the group = sum_o − count·g_o.
        let resid = DVector::from_fn(f.observed.len(), |i, _| {
            g.sum[f.observed[i]] - c * f.offset_o[i]
        });
        r2 += &f.r2 * (c * inv_n);
        r1 -= &f.gt_rinv * resid * inv_n;
    }
    Ok((r2, r1))
}

/// Learns the natural APCD (N-APCD) from `N ≥ 1` demonstrations (SPEC §2, §3):
///
/// `Q•_t(ξ) = (1/N) Σ_n l(z^n_t|ξ) + E_{τ_t}[V•_{t+1}]`,
/// `V•_t(x) = −log E_ρ[exp(−Q•_t)]`,  `π•_t = ρ_t exp(V•_t − Q•_t)`,
///
/// an entropy-regularised control problem whose cost is the features' negative
/// log-likelihood. It minimises `Σ_n KL(p(Ξ;π) ‖ p(Ξ|Z^n))` over all policies.
///
/// # Errors
/// Demonstrations that do not fit the model ([`crate::Error::DemonstrationMismatch`]);
/// a policy precision that is not positive definite at some step
/// ([`crate::Error::NotPositiveDefinite`] naming the step).
///
/// ```
/// # use apcd::linear::{Emission, InitialState, LinearGaussianModel, LinearGaussianParams, Prior, Transition};
/// # use apcd::{Demonstrations, Steps};
/// # use nalgebra::{dmatrix, dvector};
/// # let model = LinearGaussianModel::new(LinearGaussianParams {
/// #     horizon: 2, state_dim: 1, action_dim: 1, feature_dim: 1,
/// #     initial: InitialState { mean: dvector![0.0], cov: dmatrix![1.0] },
/// #     transition: Transition { matrix: Steps::Constant(dmatrix![1.0, 1.0]),
/// #         offset: Steps::Constant(dvector![0.0]), cov: Steps::Constant(dmatrix![0.01]) },
/// #     prior: Prior { gain: Steps::Constant(dmatrix![0.0]), offset: Steps::Constant(dvector![0.0]),
/// #         cov: Steps::Constant(dmatrix![1.0]) },
/// #     emission: Emission { matrix: Steps::Constant(dmatrix![1.0, 0.0]),
/// #         offset: Steps::Constant(dvector![0.0]), cov: Steps::Constant(dmatrix![0.1]) },
/// # })?;
/// // Demonstrations of the state walking 0 → 1 → 2.
/// let demos = Demonstrations::new(1, vec![vec![vec![Some(0.0)], vec![Some(1.0)], vec![Some(2.0)]]])?;
/// let sol = apcd::linear::natural(&model, &demos)?;
/// let u0 = sol.policy.mean_action(0, &dvector![0.0]);
/// assert!(u0[0] > 0.5); // pushes the state towards the demonstration
/// # Ok::<(), apcd::Error>(())
/// ```
pub fn natural(model: &LinearGaussianModel, demos: &Demonstrations) -> Result<NaturalSolution> {
    let horizon = model.horizon();
    demos.check_fits(model.feature_dim(), horizon)?;
    let n = model.state_dim();
    let d = n + model.action_dim();
    let tr = &model.params().transition;
    let mut table = EmissionTable::new(model, demos);
    let mut groups = Vec::new();
    let mut policy = Vec::with_capacity(horizon + 1);
    let mut value: Vec<Quadratic> = Vec::with_capacity(horizon + 1);
    for t in (0..=horizon).rev() {
        let (r2, r1) = averaged_emission_term(&mut table, demos, t, d, &mut groups)?;
        let q = match value.last() {
            None => Quadratic {
                hessian: r2,
                gradient: r1,
            },
            Some(next) => natural_q(&r2, &r1, tr.matrix.at(t), tr.offset.at(t), next),
        };
        let (step, v) = policy_and_value(&q, model.prior_terms(t), n, t)?;
        policy.push(step);
        value.push(v);
    }
    policy.reverse();
    value.reverse();
    Ok(NaturalSolution {
        policy: LinearGaussianPolicy::new(policy),
        value,
    })
}
