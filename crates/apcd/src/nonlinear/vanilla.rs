//! The V-APCD for nonlinear models: iterated posterior linearisation
//! (docs/nonlinear.md §9.3).

use nalgebra::{DMatrix, DVector};

use super::init;
use super::model::NonlinearModel;
use super::objective::Objective;
use super::{stop_outcome, Iteration, IterationOptions, Outcome};
use crate::demos::Demonstrations;
use crate::error::Result;
use crate::linear::{self, LinearGaussianModel, MixturePolicy, VanillaComponent};

/// One V-APCD component of a nonlinear model: the exact linear-Gaussian component about
/// the final linearisation, and how the iteration went.
#[derive(Debug, Clone)]
pub struct NonlinearVanillaComponent {
    /// Policy `π*^n_t`, value quadratics, smoothing marginals `N(μ_t, C_t)` and the
    /// Laplace `log p(Z^n)`, all of the linearised model.
    pub component: VanillaComponent,
    /// The smoothed mean trajectory (the MAP trajectory at convergence): `x̄_t = μ_t`,
    /// `ū_t = K*_t μ_t + k*_t`; and how the iteration went: `iterations` counts the
    /// linearised V-APCD passes run (rejected steps and the final pass included),
    /// `converged` says whether the relative change of the objective fell below the
    /// tolerance, `objective` is the negative log-posterior `J` (up to its constant) at
    /// the smoothed mean and `objective_trace` `J` at the initial trajectory and after
    /// every accepted step.
    pub iteration: Iteration,
}

/// The V-APCD of a nonlinear model for `N` demonstrations: the components and their
/// mixture.
#[derive(Debug, Clone)]
pub struct NonlinearVanillaSolution {
    /// The components, one per demonstration ([`NonlinearVanillaSolution::components`]).
    components: Vec<NonlinearVanillaComponent>,
    /// `π*_t(u|x) = Σ_n w_{n,t}(x) π*^n_t(u|x)` over the linearised components.
    pub policy: MixturePolicy,
}

impl NonlinearVanillaSolution {
    /// The solution of `components`: they and their mixture (as [`vanilla`] builds it).
    pub fn new(components: Vec<NonlinearVanillaComponent>) -> Self {
        let policy = MixturePolicy::new(components.iter().map(|c| c.component.clone()).collect());
        Self { components, policy }
    }

    /// The components, one per demonstration, in the order of the demonstrations (as
    /// [`crate::linear::VanillaSolution::components`] for a linear model).
    pub fn components(&self) -> &[NonlinearVanillaComponent] {
        &self.components
    }

    /// The components and the mixture, by value (for callers that keep them).
    pub fn into_parts(self) -> (Vec<NonlinearVanillaComponent>, MixturePolicy) {
        (self.components, self.policy)
    }

    /// Whether every component converged.
    pub fn converged(&self) -> bool {
        self.components.iter().all(|c| c.iteration.converged)
    }
}

/// The V-APCD of a nonlinear model (docs/nonlinear.md §9.3): per demonstration
/// [`vanilla_component`], then the mixture exactly as in the linear case.
///
/// # Errors
/// As [`vanilla_component`].
pub fn vanilla(
    model: &NonlinearModel,
    demos: &Demonstrations,
    options: &IterationOptions,
) -> Result<NonlinearVanillaSolution> {
    demos.check_fits(model.feature_dim(), model.horizon())?;
    let components = (0..demos.len())
        .map(|n| vanilla_component(model, demos, n, options))
        .collect::<Result<Vec<_>>>()?;
    Ok(NonlinearVanillaSolution::new(components))
}

/// The smoothed mean trajectory of a linear V-APCD component:
/// `x̂_t = μ_t`, `û_t = E[u_t | x_t = μ_t, z_t..z_T] = K*_t μ_t + k*_t` (docs/nonlinear.md §9.3;
/// `u_t` given `x_t` does not depend on `z_0..z_{t−1}`).
fn smoothed_trajectory(c: &VanillaComponent) -> Vec<DVector<f64>> {
    (0..c.marginals.len())
        .map(|t| {
            let mu = c.marginals.mean(t).into_owned();
            let u = c.policy.gain(t) * &mu + c.policy.offset(t);
            DVector::from_iterator(mu.len() + u.len(), mu.iter().chain(u.iter()).copied())
        })
        .collect()
}

/// The Levenberg–Marquardt step (docs/nonlinear.md §9.3): the linear V-APCD of the
/// linearised model with the pseudo-observations `ξ̄_t = ξ_t + e_t`, `e_t ~ N(0, λ⁻¹ I)`
/// added to every step's features, so that its smoothed mean minimises the Gauss–Newton
/// quadratic plus `½ λ Σ_t ‖ξ_t − ξ̄_t‖²`.
fn damped_component(
    lm: &LinearGaussianModel,
    demos: &Demonstrations,
    seq: usize,
    xi: &[DVector<f64>],
    lambda: f64,
) -> Result<VanillaComponent> {
    let p = lm.feature_dim();
    let d = lm.state_dim() + lm.action_dim();
    let mut params = lm.params().clone();
    let em = &mut params.emission;
    let stack = |g: &DMatrix<f64>| {
        let mut a = DMatrix::zeros(p + d, d);
        a.rows_mut(0, p).copy_from(g);
        a.rows_mut(p, d).fill_with_identity();
        a
    };
    em.matrix = em.matrix.map(stack);
    em.offset = em.offset.map(|g| g.clone().resize_vertically(p + d, 0.0));
    em.cov = em.cov.map(|r| {
        let mut a = DMatrix::zeros(p + d, p + d);
        a.view_mut((0, 0), (p, p)).copy_from(r);
        for i in p..p + d {
            a[(i, i)] = 1.0 / lambda;
        }
        a
    });
    params.feature_dim = p + d;
    let aug = LinearGaussianModel::new(params)?;
    let rows = xi
        .iter()
        .enumerate()
        .map(|(t, x)| {
            (0..p)
                .map(|i| demos.get(seq, t, i))
                .chain(x.iter().map(|&v| Some(v)))
                .collect()
        })
        .collect();
    let aug_demos = Demonstrations::new(p + d, vec![rows])?;
    linear::vanilla_component(&aug, &aug_demos, 0)
}

/// The starting trajectory of a V-APCD component and its negative log-posterior `J`
/// (docs/nonlinear.md §9.3, "Starting point"): of the prior's mean rollout
/// (`x_0 = m_0`, `u_t = K_t x_t + k_t`, `x_{t+1} = f_t(ξ_t)`), the extended Kalman filter's
/// means ([`init::ekf_means`]) and the nominal of the N-APCD of demonstration `seq` alone
/// ([`init::natural_nominal`]), the one with the lowest `J` (the first of equals).
///
/// # Errors
/// A non-finite model evaluation on the prior's rollout. (The filter and the N-APCD are
/// only candidates: one that fails, or whose `J` is not finite, is left out.)
fn starting_trajectory(
    model: &NonlinearModel,
    objective: &Objective<'_>,
    demos: &Demonstrations,
    seq: usize,
    options: &IterationOptions,
) -> Result<(Vec<DVector<f64>>, f64)> {
    let mut xi = model.prior_rollout()?;
    let mut j = objective.posterior(&xi, demos, seq)?;
    let candidates = [
        init::ekf_means(model, demos, seq),
        init::natural_nominal(model, demos, seq, options),
    ];
    for cand in candidates.into_iter().flatten() {
        if let Ok(j_cand) = objective.posterior(&cand, demos, seq) {
            if j_cand < j {
                xi = cand;
                j = j_cand;
            }
        }
    }
    Ok((xi, j))
}

/// One V-APCD component of a nonlinear model by iterated posterior linearisation
/// (docs/nonlinear.md §9.3).
///
/// From the best of three starting trajectories ([`starting_trajectory`]), repeat: linearise `f_t`, `h_t` about the current
/// trajectory `ξ̄`, run the exact linear-Gaussian V-APCD (backward pass and forward filter)
/// — with Levenberg–Marquardt pseudo-observations of `ξ̄` when `λ > 0` — and take its
/// smoothed mean as the candidate; accept it if it lowers the exact negative log-posterior
/// `J`, else raise `λ`. Stop when `J` changes by less than `tolerance` relative
/// (converged), by less than its rounding ([`super::ROUNDING_FLOOR`], stalled), or after
/// `max_iterations` passes, the final one included. The result is the undamped linear V-APCD about the final
/// trajectory: at convergence its smoothed mean is the MAP of `p(x, u | Z^n)` and its
/// `log p(Z^n)` the Laplace approximation.
///
/// # Errors
/// Invalid options; demonstrations that do not fit; a non-finite model evaluation; a
/// linearised recursion that fails (naming the step).
pub fn vanilla_component(
    model: &NonlinearModel,
    demos: &Demonstrations,
    seq: usize,
    options: &IterationOptions,
) -> Result<NonlinearVanillaComponent> {
    options.validate()?;
    demos.check_fits(model.feature_dim(), model.horizon())?;
    assert!(seq < demos.len(), "sequence {seq} out of range");
    let objective = Objective::new(model);
    let (mut xi, mut j) = starting_trajectory(model, &objective, demos, seq, options)?;
    let mut trace = vec![j];
    let mut lambda = options.initial_damping;
    let mut iterations = 0;
    let mut converged = false;
    // The undamped pass whose smoothed mean is the current `xi`, if there is one.
    let mut current: Option<VanillaComponent> = None;
    // Every pass counts against `max_iterations`, the final undamped one about the result
    // included: one pass is kept for it unless the current component already is that
    // pass and the next one is undamped (accepted, it is the new current one; rejected,
    // the current one stays), so that a run stopped by the limit has run exactly
    // `max_iterations` passes.
    let reserve = |current: &Option<VanillaComponent>, lambda: f64| {
        usize::from(current.is_none() || lambda != 0.0)
    };
    let mut stopped = false;
    while iterations + reserve(&current, lambda) < options.max_iterations {
        let lm = model.linear_model(model.linearise(&xi)?)?;
        iterations += 1;
        let comp = if lambda == 0.0 {
            linear::vanilla_component(&lm, demos, seq)?
        } else {
            damped_component(&lm, demos, seq, &xi, lambda)?
        };
        let cand = smoothed_trajectory(&comp);
        // A candidate where `f` or `h` is not finite is rejected like a worse one.
        let j_new = objective
            .posterior(&cand, demos, seq)
            .unwrap_or(f64::INFINITY);
        let undamped = lambda == 0.0;
        // A small change counts as convergence (or, within the rounding of `J` but not
        // the finer tolerance, as a stall) for an undamped step, or for a damped one that
        // no longer lowers `J` (a heavily damped step that still does may just be short).
        let stop = stop_outcome(j, j_new, options.tolerance).filter(|_| undamped || j_new >= j);
        if let Some(outcome) = stop {
            converged = outcome == Outcome::Converged;
            stopped = true;
            if j_new <= j {
                xi = cand;
                j = j_new;
                trace.push(j);
                current = undamped.then_some(comp);
            }
            break;
        }
        if j_new < j {
            xi = cand;
            j = j_new;
            trace.push(j);
            current = undamped.then_some(comp);
            lambda /= options.damping_factor;
            if lambda < options.damping_restart / options.damping_factor {
                lambda = 0.0;
            }
        } else {
            lambda = if lambda == 0.0 {
                options.damping_restart
            } else {
                lambda * options.damping_factor
            };
        }
    }
    // Stopped by the limit one pass short of it (the last pass was damped or rejected
    // after a damped one): the final pass about the result is that last one.
    if !stopped && iterations < options.max_iterations {
        current = None;
    }
    let component = match current {
        Some(c) => c,
        None => {
            iterations += 1;
            let lm = model.linear_model(model.linearise(&xi)?)?;
            let c = linear::vanilla_component(&lm, demos, seq)?;
            xi = smoothed_trajectory(&c);
            j = objective.posterior(&xi, demos, seq)?;
            c
        }
    };
    let n = model.state_dim();
    Ok(NonlinearVanillaComponent {
        component,
        iteration: Iteration::new(&xi, n, iterations, converged, j, trace),
    })
}

#[cfg(test)]
mod tests {
    //! The Levenberg–Marquardt step against the undamped one it must reduce to.
    use super::*;
    use crate::linear::{Emission, InitialState, LinearGaussianParams, Prior, Transition};
    use crate::steps::Steps;
    use nalgebra::{dmatrix, dvector};

    /// A small linear-Gaussian model (`n = 2`, `m = 1`, `p = 1`), one demonstration with a
    /// missing step, and a trajectory `ξ̄` to damp towards.
    fn case() -> (LinearGaussianModel, Demonstrations, Vec<DVector<f64>>) {
        let horizon = 5;
        let model = LinearGaussianModel::new(LinearGaussianParams {
            horizon,
            state_dim: 2,
            action_dim: 1,
            feature_dim: 1,
            initial: InitialState {
                mean: dvector![0.3, -0.2],
                cov: dmatrix![0.2, 0.05; 0.05, 0.1],
            },
            transition: Transition {
                matrix: Steps::Constant(dmatrix![1.0, 0.1, 0.0; -0.1, 0.95, 0.1]),
                offset: Steps::Constant(dvector![0.01, 0.0]),
                cov: Steps::Constant(dmatrix![0.01, 0.0; 0.0, 0.02]),
            },
            prior: Prior {
                gain: Steps::Constant(dmatrix![-0.3, -0.1]),
                offset: Steps::Constant(dvector![0.05]),
                cov: Steps::Constant(dmatrix![0.5]),
            },
            emission: Emission {
                matrix: Steps::Constant(dmatrix![1.0, 0.0, 0.2]),
                offset: Steps::Constant(dvector![0.0]),
                cov: Steps::Constant(dmatrix![0.05]),
            },
        })
        .unwrap();
        let rows = (0..=horizon)
            .map(|t| vec![(t != 2).then_some(0.4 - 0.1 * t as f64)])
            .collect();
        let demos = Demonstrations::new(1, vec![rows]).unwrap();
        let xi = (0..=horizon)
            .map(|t| dvector![0.1 * t as f64, -0.05, 0.2])
            .collect();
        (model, demos, xi)
    }

    /// The largest difference of the smoothed state means and the policies' gains and
    /// offsets.
    fn distance(a: &VanillaComponent, b: &VanillaComponent) -> f64 {
        let mut d: f64 = 0.0;
        for t in 0..=a.policy.horizon() {
            d = d
                .max((a.marginals.mean(t) - b.marginals.mean(t)).amax())
                .max((a.policy.gain(t) - b.policy.gain(t)).amax())
                .max((a.policy.offset(t) - b.policy.offset(t)).amax());
        }
        d
    }

    #[test]
    fn vanishing_damping_is_the_undamped_step() {
        let (model, demos, xi) = case();
        let undamped = linear::vanilla_component(&model, &demos, 0).unwrap();
        let gaps: Vec<f64> = [1e-4, 1e-6, 1e-8]
            .iter()
            .map(|&l| {
                distance(
                    &damped_component(&model, &demos, 0, &xi, l).unwrap(),
                    &undamped,
                )
            })
            .collect();
        // The damped step differs from the undamped one by O(λ): it shrinks with λ, by
        // about the factor λ does, and is at rounding level at λ = 1e-8.
        assert!(gaps[0] > 0.0, "{gaps:?}");
        for w in gaps.windows(2) {
            let ratio = w[0] / w[1];
            assert!((30.0..=300.0).contains(&ratio), "{gaps:?}");
        }
        assert!(gaps[2] < 1e-7, "{gaps:?}");
    }

    #[test]
    fn heavy_damping_holds_the_step_at_the_trajectory() {
        // As λ → ∞ the pseudo-observations pin the smoothed mean of x_t to ξ̄_t's state part.
        let (model, demos, xi) = case();
        let c = damped_component(&model, &demos, 0, &xi, 1e10).unwrap();
        for (t, x) in xi.iter().enumerate() {
            let mean = c.marginals.mean(t);
            for i in 0..2 {
                assert!((mean[i] - x[i]).abs() < 1e-6, "step {t}: {mean} vs {x}");
            }
        }
    }
}
