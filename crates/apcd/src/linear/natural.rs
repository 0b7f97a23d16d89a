//! The natural APCD (N-APCD, I-projection) for linear-Gaussian models (docs/derivation.md §2, §3.1–3.3).

use nalgebra::{DefaultAllocator, Dim, OMatrix, OVector, U1};

use super::backward::Backward;
use super::dims::{dispatch, Alloc, Dims};
use super::emission::EmissionTable;
use super::model::LinearGaussianModel;
use super::policy::{LinearGaussianPolicy, ValueFunctions};
use super::typed::TypedModel;
use crate::demos::Demonstrations;
use crate::error::Result;

/// The N-APCD: the policy and its value quadratics `V•_t`.
#[derive(Debug, Clone)]
pub struct NaturalSolution {
    /// `π•_t(u|x) = N(u; K*_t x + k*_t, Σ*_t)`, `t = 0..=T`.
    pub policy: LinearGaussianPolicy,
    /// `V•_t(x) = ½ xᵀ V2 x + V1ᵀ x (+ const)`, `t = 0..=T`.
    pub value: ValueFunctions,
}

/// Per-step accumulator for the emission term averaged over sequences.
struct PatternSum<P: Dim>
where
    DefaultAllocator: nalgebra::allocator::Allocator<P>,
{
    id: usize,
    count: usize,
    sum: OVector<f64, P>,
}

/// The running sum of pattern `id` among the first `used` groups, or a new empty one
/// (reusing the allocation of an earlier step's group where there is one).
fn group_of<'g, P: Dim>(
    groups: &'g mut Vec<PatternSum<P>>,
    used: &mut usize,
    id: usize,
    p_dim: P,
) -> &'g mut PatternSum<P>
where
    DefaultAllocator: nalgebra::allocator::Allocator<P>,
{
    if let Some(i) = groups[..*used].iter().position(|g| g.id == id) {
        return &mut groups[i];
    }
    if *used == groups.len() {
        groups.push(PatternSum {
            id,
            count: 0,
            sum: OVector::zeros_generic(p_dim, U1),
        });
    }
    let g = &mut groups[*used];
    g.id = id;
    g.count = 0;
    g.sum.fill(0.0);
    *used += 1;
    g
}

/// The emission term averaged over the `N` sequences at step `t` (docs/derivation.md §3.1):
///
/// `r2 = (1/N) Σ_n G_oᵀ R_oo⁻¹ G_o`,  `r1 = −(1/N) Σ_n G_oᵀ R_oo⁻¹ (z^n_o − g_o)`,
///
/// where `o` is the set of entries observed in `z^n_t`; a missing step adds zero but still
/// counts in `N`. Sequences sharing an observation pattern are summed first, so the cost
/// per sequence is one vector addition.
fn averaged_emission_term<N: Dim, M: Dim, D: Dim, P: Dim>(
    table: &mut EmissionTable<'_, N, M, D, P>,
    demos: &Demonstrations,
    t: usize,
    groups: &mut Vec<PatternSum<P>>,
    r2: &mut OMatrix<f64, D, D>,
    r1: &mut OVector<f64, D>,
) -> Result<()>
where
    DefaultAllocator: Alloc<N, M, D, P>,
{
    let p_dim = table.dims().p;
    let mut used = 0;
    if demos.pattern_count() == 1 {
        // One observation pattern at every step (the common case of recorded data): one
        // group of all `N` sequences, without a lookup per sequence.
        let g = group_of(groups, &mut used, 0, p_dim);
        g.count = demos.len();
        for n in 0..demos.len() {
            for (s, z) in g.sum.iter_mut().zip(demos.row(n, t)) {
                *s += z;
            }
        }
    } else {
        for n in 0..demos.len() {
            let g = group_of(groups, &mut used, demos.pattern_id(n, t), p_dim);
            g.count += 1;
            for (s, z) in g.sum.iter_mut().zip(demos.row(n, t)) {
                *s += z;
            }
        }
    }
    let inv_n = 1.0 / demos.len() as f64;
    r2.fill(0.0);
    r1.fill(0.0);
    for g in groups[..used].iter() {
        let Some(f) = table.get(t, g.id)? else {
            continue;
        };
        let c = g.count as f64;
        // Σ_n (z_o − g_o) over the group = sum − count·g (missing entries are zero in both).
        let resid = &g.sum - &f.offset * c;
        *r2 += &f.r2 * (c * inv_n);
        r1.gemv(-inv_n, &f.gt_rinv, &resid, 1.0);
    }
    Ok(())
}

/// Learns the natural APCD (N-APCD) from `N ≥ 1` demonstrations (docs/derivation.md §2, §3):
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
    demos.check_fits(model.feature_dim(), model.horizon())?;
    dispatch!(
        model.state_dim(),
        model.action_dim(),
        model.feature_dim(),
        natural_impl(model, demos)
    )
    .map_err(|e| e.with_overflow_cause(|| model.params().most_extreme_field()))
}

pub(super) fn natural_impl<N: Dim, M: Dim, D: Dim, P: Dim>(
    dims: Dims<N, M, D, P>,
    model: &LinearGaussianModel,
    demos: &Demonstrations,
) -> Result<NaturalSolution>
where
    DefaultAllocator: Alloc<N, M, D, P>,
{
    let horizon = model.horizon();
    let tm = TypedModel::new(dims, model);
    let mut table = EmissionTable::new(dims, model, demos);
    let mut groups = Vec::new();
    let mut r2 = OMatrix::zeros_generic(dims.d, dims.d);
    let mut r1 = OVector::zeros_generic(dims.d, U1);
    let mut pass = Backward::new(dims);
    let mut policy =
        LinearGaussianPolicy::zeros(model.state_dim(), model.action_dim(), horizon + 1);
    let mut value = ValueFunctions::zeros(model.state_dim(), horizon + 1);
    for t in (0..=horizon).rev() {
        averaged_emission_term(&mut table, demos, t, &mut groups, &mut r2, &mut r1)?;
        if t == horizon {
            pass.terminal_q(&r2, &r1);
        } else {
            pass.natural_q(&r2, &r1, tm.f.at(t), tm.f_off.at(t));
        }
        pass.policy_and_value(tm.prior.at(t), t, &mut policy, &mut value, false)?;
    }
    Ok(NaturalSolution { policy, value })
}
