//! Closed-loop simulation of a linear-Gaussian model under a policy, with common random
//! numbers: [`simulate`] (equations and example there), [`Simulator`], [`Noise`],
//! [`BatchPolicy`], [`Rollout`], [`tracking_costs`].

mod batch;
mod noise;
mod rollout;
mod shape;

pub use batch::{ActionDraws, ActionMode, BatchPolicy, PerColumn};
pub use noise::Noise;
pub use rollout::{tracking_costs, Rollout};
pub use shape::RunShape;

use rollout::add_step_costs;
pub(crate) use rollout::TrackingWeights;

use nalgebra::{Cholesky, DMatrix, DVector};

use super::kernels::{affine_noise, all_finite, avx2_or_portable, block, matvec_acc};
use super::model::LinearGaussianModel;
use crate::error::{Error, Result};
use crate::linalg::{check_shape as shape, symmetrized};
use crate::steps::Steps;

/// A lower factor `L` (`n × n`, column-major) with `A = L Lᵀ`: the Cholesky factor if `A`
/// is numerically positive definite, else the thin eigenvector factor padded with zero
/// columns; `None` if `A = 0`.
fn square_factor(a: &DMatrix<f64>, thin: &DMatrix<f64>) -> Option<Vec<f64>> {
    if thin.ncols() == 0 {
        return None;
    }
    if let Some(c) = Cholesky::new(symmetrized(a)) {
        return Some(c.unpack().as_slice().to_vec());
    }
    let n = a.nrows();
    let mut l = vec![0.0; n * n];
    l[..thin.len()].copy_from_slice(thin.as_slice());
    Some(l)
}

/// The model's parameters, flattened for the block step.
#[derive(Debug, Clone)]
struct Transition {
    /// `F_t` (`n × d`, column-major).
    f: Vec<f64>,
    f_off: Vec<f64>,
    /// The square factor of `Q_t`; `None` for `Q_t = 0`.
    noise: Option<Vec<f64>>,
}

#[derive(Debug, Clone)]
struct Emission {
    /// `G_t` (`p × d`).
    g: Vec<f64>,
    g_off: Vec<f64>,
    /// `chol(R_t)` (`p × p`).
    noise: Vec<f64>,
}

/// A linear-Gaussian model prepared for simulation: the factors of docs/derivation.md §3's noise
/// covariances computed once, to simulate many policies on the same [`Noise`].
///
/// A `Simulator` is `Send + Sync`: evaluate policies in parallel by sharing one simulator
/// and one noise and giving every thread its own [`Rollout`] for [`Simulator::run_into`].
#[derive(Debug, Clone)]
pub struct Simulator {
    horizon: usize,
    n: usize,
    m: usize,
    p: usize,
    m0: Vec<f64>,
    l0: Option<Vec<f64>>,
    transition: Steps<Transition>,
    emission: Steps<Emission>,
}

/// Steps of a compound parameter: constant only if every part is constant.
fn combine<T>(count: usize, constant: bool, mut make: impl FnMut(usize) -> T) -> Steps<T> {
    if constant {
        Steps::Constant(make(0))
    } else {
        Steps::PerStep((0..count).map(make).collect())
    }
}

/// What [`Simulator`]'s closed loop hands on at every step: `(t, X_t, U_t, Z_t)` (the
/// features only when they are computed).
type StepVisitor<'a> = dyn FnMut(usize, &[f64], &[f64], Option<&[f64]>) + 'a;

impl Simulator {
    /// Prepares the model: `L_0`, the factors `L_t` of `Q_t` and `chol(R_t)` (see the
    /// [`simulate`]).
    pub fn new(model: &LinearGaussianModel) -> Self {
        let pr = model.params();
        let (tr, em) = (&pr.transition, &pr.emission);
        let horizon = model.horizon();
        let transition = combine(
            horizon,
            tr.matrix.is_constant() && tr.offset.is_constant() && tr.cov.is_constant(),
            |t| Transition {
                f: tr.matrix.at(t).as_slice().to_vec(),
                f_off: tr.offset.at(t).as_slice().to_vec(),
                noise: square_factor(tr.cov.at(t), model.noise_factor(t)),
            },
        );
        let emission = combine(
            horizon + 1,
            em.matrix.is_constant() && em.offset.is_constant() && em.cov.is_constant(),
            |t| Emission {
                g: em.matrix.at(t).as_slice().to_vec(),
                g_off: em.offset.at(t).as_slice().to_vec(),
                noise: Cholesky::new(symmetrized(em.cov.at(t)))
                    .expect("a validated model has positive definite R_t")
                    .unpack()
                    .as_slice()
                    .to_vec(),
            },
        );
        Self {
            horizon,
            n: model.state_dim(),
            m: model.action_dim(),
            p: model.feature_dim(),
            m0: pr.initial.mean.as_slice().to_vec(),
            l0: square_factor(&pr.initial.cov, model.initial_factor()),
            transition,
            emission,
        }
    }

    /// `T`.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// `m_0`.
    pub(crate) fn initial_mean(&self) -> &[f64] {
        &self.m0
    }

    /// `L_0` (`n × n`, column-major); `None` for `P_0 = 0`.
    pub(crate) fn initial_noise_factor(&self) -> Option<&[f64]> {
        self.l0.as_deref()
    }

    /// `L_t` with `Q_t = L_t L_tᵀ` (`n × n`); `None` for `Q_t = 0`.
    pub(crate) fn process_noise_factor(&self, t: usize) -> Option<&[f64]> {
        self.transition.at(t).noise.as_deref()
    }

    /// `chol(R_t)` (`p × p`).
    pub(crate) fn feature_noise_factor(&self, t: usize) -> &[f64] {
        &self.emission.at(t).noise
    }

    /// Simulates `noise.shape().runs` runs of the policy (see [`Simulator::run_into`]).
    ///
    /// # Errors
    /// As [`Simulator::run_into`].
    pub fn run<P: BatchPolicy + ?Sized>(
        &self,
        policy: &P,
        noise: &Noise,
        mode: ActionMode,
    ) -> Result<Rollout> {
        let mut out = Rollout::new();
        self.run_into(policy, noise, mode, &mut out)?;
        Ok(out)
    }

    /// Simulates `R = noise.shape().runs` runs of the closed loop of the module docs into `out`
    /// (reusing its storage): states, actions and features of every run at every step
    /// `t = 0..T`.
    ///
    /// # Errors
    /// [`Error::StepCount`] if the policy's or the noise's horizon is not the model's;
    /// [`Error::Shape`] if the policy's dimensions ([`BatchPolicy::dims`]) or the noise's
    /// do not match the model's, or the policy returns actions of the wrong shape;
    /// [`Error::SimulationNotFinite`] naming the run (`noise.first_run() + r`) and the step
    /// where a state, an action or a feature first stops being finite (the closed loop
    /// diverged, e.g. an unstable `F_t` over a long horizon or an enormous gain).
    pub fn run_into<P: BatchPolicy + ?Sized>(
        &self,
        policy: &P,
        noise: &Noise,
        mode: ActionMode,
        out: &mut Rollout,
    ) -> Result<()> {
        self.run_into_impl(policy, noise, mode, out, false)
    }

    /// [`Simulator::run_into`]; with `force_dyn` the step kernels run with run-time
    /// dimensions whatever the size (for the tests comparing the two paths).
    pub(crate) fn run_into_impl<P: BatchPolicy + ?Sized>(
        &self,
        policy: &P,
        noise: &Noise,
        mode: ActionMode,
        out: &mut Rollout,
        force_dyn: bool,
    ) -> Result<()> {
        let (n, m, p) = (self.n, self.m, self.p);
        let runs = noise.shape().runs;
        self.check_inputs(policy, noise)?;
        // The checked noise has the model's horizon and dimensions.
        out.reshape(noise.shape());
        let (bn, bm, bp) = (n * runs, m * runs, p * runs);
        let mut z = vec![0.0; bp];
        let mut store = |t: usize, x: &[f64], u: &[f64], z: Option<&[f64]>| {
            out.states[t * bn..(t + 1) * bn].copy_from_slice(x);
            out.actions[t * bm..(t + 1) * bm].copy_from_slice(u);
            if let Some(z) = z {
                out.features[t * bp..(t + 1) * bp].copy_from_slice(z);
            }
        };
        self.closed_loop(policy, noise, mode, force_dyn, Some(&mut z), &mut store)
    }

    /// The per-run tracking costs `J_r` of [`tracking_costs`] of the rollout
    /// [`Simulator::run_into`] would produce, without keeping the rollout and without
    /// computing the features (which the costs do not read): the same states and actions,
    /// and the same costs, bit for bit (each step's term is added to `J_r` as soon as
    /// `x_t` and `u_t` are known, in the order `t = 0, 1, …` as [`tracking_costs`] adds
    /// them). For scoring many policies, e.g. a sweep, where only the costs are used.
    ///
    /// `wx`, `wu` and `reference` are `Wx`, `Wu` and `r_t` of [`tracking_costs`].
    ///
    /// # Errors
    /// As [`tracking_costs`] for the weights and the reference; as
    /// [`Simulator::run_into`] otherwise, except that no feature is computed, so none is
    /// reported as not finite.
    pub fn tracking_costs<P: BatchPolicy + ?Sized>(
        &self,
        policy: &P,
        noise: &Noise,
        mode: ActionMode,
        wx: &DMatrix<f64>,
        wu: &DMatrix<f64>,
        reference: &Steps<DVector<f64>>,
    ) -> Result<Vec<f64>> {
        let weights = TrackingWeights {
            state: wx,
            action: wu,
            reference,
        };
        self.tracking_costs_impl(policy, noise, mode, &weights, false)
    }

    /// [`Simulator::tracking_costs`], optionally with run-time dimensions (`force_dyn`).
    pub(crate) fn tracking_costs_impl<P: BatchPolicy + ?Sized>(
        &self,
        policy: &P,
        noise: &Noise,
        mode: ActionMode,
        weights: &TrackingWeights<'_>,
        force_dyn: bool,
    ) -> Result<Vec<f64>> {
        weights.check(self.n, self.m, self.horizon)?;
        self.check_inputs(policy, noise)?;
        let mut costs = vec![0.0; noise.shape().runs];
        let mut add = |t: usize, x: &[f64], u: &[f64], _: Option<&[f64]>| {
            add_step_costs(self.n, self.m, weights, t, x, u, &mut costs);
        };
        self.closed_loop(policy, noise, mode, force_dyn, None, &mut add)?;
        Ok(costs)
    }

    /// The horizons and dimensions of the policy and the noise against the model's.
    fn check_inputs<P: BatchPolicy + ?Sized>(&self, policy: &P, noise: &Noise) -> Result<()> {
        check_inputs(policy, noise, self.horizon, self.n, self.m, self.p)
    }

    /// The closed loop of [`simulate`] on checked inputs: for `t = 0..T`, the actions
    /// `U_t` of the states `X_t`, the features `Z_t` into `features` if given (skipped
    /// otherwise), then `visit(t, X_t, U_t, Z_t)`, then `X_{t+1}`. Every block is checked
    /// finite ([`check_finite`]) before it is visited or used.
    fn closed_loop<P: BatchPolicy + ?Sized>(
        &self,
        policy: &P,
        noise: &Noise,
        mode: ActionMode,
        force_dyn: bool,
        mut features: Option<&mut [f64]>,
        visit: &mut StepVisitor<'_>,
    ) -> Result<()> {
        let (n, m, p, horizon) = (self.n, self.m, self.p, self.horizon);
        let runs = noise.shape().runs;
        let (bn, bp) = (n * runs, p * runs);
        let mut x = DMatrix::zeros(n, runs);
        let mut u = DMatrix::zeros(m, runs);
        let mut next = vec![0.0; bn];
        initial_block(
            n,
            &self.m0,
            self.l0.as_deref(),
            &noise.initial,
            x.as_mut_slice(),
        );
        let first = noise.first_run();
        check_finite("state", x.as_slice(), n, first, 0)?;
        for t in 0..=horizon {
            match mode {
                ActionMode::Mean => policy.mean_actions(t, &x, &mut u),
                ActionMode::Sampled => policy.sample_actions(t, &x, noise.action_draws(t), &mut u),
            }
            shape("policy action", Some(t), u.nrows(), u.ncols(), m, runs)?;
            check_finite("action", u.as_slice(), m, first, t)?;
            let step_emission = features.as_deref_mut().map(|out| {
                let em = self.emission.at(t);
                StepEmission {
                    g: &em.g,
                    g_off: &em.g_off,
                    noise: &em.noise,
                    draws: block(&noise.measurement, t, bp),
                    out,
                }
            });
            let tr = (t < horizon).then(|| {
                let tr = self.transition.at(t);
                StepTransition {
                    f: &tr.f,
                    f_off: &tr.f_off,
                    noise: tr.noise.as_deref(),
                    draws: block(&noise.process, t, bn),
                    next: &mut next,
                }
            });
            dispatch_step(
                force_dyn,
                n,
                m,
                p,
                x.as_slice(),
                u.as_slice(),
                step_emission,
                tr,
            );
            if let Some(z) = features.as_deref() {
                check_finite("feature", z, p, first, t)?;
            }
            visit(t, x.as_slice(), u.as_slice(), features.as_deref());
            if t < horizon {
                check_finite("state", &next, n, first, t + 1)?;
                x.as_mut_slice().copy_from_slice(&next);
            }
        }
        Ok(())
    }
}

/// The horizon and dimensions of a policy and of the noise against a model's (`T`, `n`,
/// `m`, `p`), for the linear and the nonlinear simulations alike.
///
/// # Errors
/// [`Error::StepCount`] for a policy or noise of another horizon, [`Error::Shape`] for a
/// gain or a noise block of other dimensions.
pub(crate) fn check_inputs<P: BatchPolicy + ?Sized>(
    policy: &P,
    noise: &Noise,
    horizon: usize,
    n: usize,
    m: usize,
    p: usize,
) -> Result<()> {
    let s = noise.shape();
    let runs = s.runs;
    if policy.horizon() != horizon {
        return Err(Error::StepCount {
            what: "policy".into(),
            expected: horizon + 1,
            found: policy.horizon() + 1,
        });
    }
    if let Some((pn, pm)) = policy.dims() {
        shape("policy gain", None, pm, pn, m, n)?;
    }
    if s.horizon != horizon {
        return Err(Error::StepCount {
            what: "noise".into(),
            expected: horizon + 1,
            found: s.horizon + 1,
        });
    }
    shape("noise.initial", None, s.state_dim, runs, n, runs)?;
    shape("noise.action", None, s.action_dim, runs, m, runs)?;
    shape("noise.measurement", None, s.feature_dim, runs, p, runs)
}

/// Checks the `dim × R` block of step `step` (states, actions or features of every run):
/// `Ok` if every entry is finite, else [`Error::SimulationNotFinite`] naming `what`, the
/// step and the first run with a NaN or an infinity (`first_run + r`, the run's index in
/// the whole experiment, see [`Noise::first_run`]). A diverging closed loop is stopped at
/// the first step it leaves the floats, so no NaN reaches a rollout (where it would read
/// as a missing feature when fed back to learning).
fn check_finite(
    what: &str,
    block: &[f64],
    dim: usize,
    first_run: usize,
    step: usize,
) -> Result<()> {
    if all_finite(block) {
        return Ok(());
    }
    let r = block
        .chunks_exact(dim.max(1))
        .position(|c| c.iter().any(|v| !v.is_finite()))
        .unwrap_or(0);
    Err(Error::SimulationNotFinite {
        what: what.into(),
        run: first_run + r,
        step,
    })
}

/// Closed-loop simulation of a linear-Gaussian model under a policy, with **common random
/// numbers** (docs/derivation.md §5: "initial states, force noise and measurement noise are drawn once
/// and reused for every policy evaluated").
///
/// For runs `r = 0..R−1` the model of docs/derivation.md §3 is driven by standard normal draws `e` that
/// are fixed once in a [`Noise`] and enter through fixed factors of the covariances:
///
/// ```text
/// x_0     = m_0 + L_0 e⁰                                  P_0 = L_0 L_0ᵀ
/// u_t     = μ_t(x_t)                      (ActionMode::Mean: the policy's mean action)
///         = μ_t(x_t) + chol(Σ_t) eᵘ_t     (ActionMode::Sampled, linear-Gaussian policy)
/// z_t     = G_t ξ_t + g_t + chol(R_t) eᵛ_t,   t = 0..T     ξ_t = (x_t, u_t)
/// x_{t+1} = F_t ξ_t + f_t + L_t eʷ_t,         t = 0..T−1   Q_t = L_t L_tᵀ
/// ```
///
/// `chol(·)` is the lower Cholesky factor. `L_0` and `L_t` are the lower Cholesky factors of
/// `P_0` and `Q_t` when those are numerically positive definite, otherwise the model's
/// eigenvector factors ([`LinearGaussianModel::initial_factor`],
/// [`LinearGaussianModel::noise_factor`]) padded with zero columns to `n × n`, so every
/// draw is `n`-dimensional whatever the rank. A V-APCD mixture samples a component with a
/// uniform draw `s_t ∈ [0, 1)` (the first `i` with `Σ_{k≤i} w_k(x_t) > s_t`) and then
/// acts as that component does.
///
/// All `R` runs advance together: the states at step `t` are one `n × R` block `X_t`
/// (column `r` is run `r`), the policy is evaluated on the whole block at once
/// ([`BatchPolicy`]: `U_t = K_t X_t + k_t 1ᵀ` for a linear-Gaussian policy), and the
/// dynamics and emission are one pass over the block.
///
/// ```
/// use apcd::linear::{
///     simulate, tracking_costs, ActionMode, Emission, InitialState, LinearGaussianModel,
///     LinearGaussianParams, LinearGaussianPolicy, LinearGaussianStep, Noise, Prior, Transition,
/// };
/// use apcd::Steps;
/// use nalgebra::{dmatrix, dvector, DVector};
///
/// // x' = x + u + w, z = x + v, T = 20.
/// let model = LinearGaussianModel::new(LinearGaussianParams {
///     horizon: 20, state_dim: 1, action_dim: 1, feature_dim: 1,
///     initial: InitialState { mean: dvector![1.0], cov: dmatrix![0.1] },
///     transition: Transition {
///         matrix: Steps::Constant(dmatrix![1.0, 1.0]),
///         offset: Steps::Constant(dvector![0.0]),
///         cov: Steps::Constant(dmatrix![0.01]),
///     },
///     prior: Prior {
///         gain: Steps::Constant(dmatrix![0.0]),
///         offset: Steps::Constant(dvector![0.0]),
///         cov: Steps::Constant(dmatrix![1.0]),
///     },
///     emission: Emission {
///         matrix: Steps::Constant(dmatrix![1.0, 0.0]),
///         offset: Steps::Constant(dvector![0.0]),
///         cov: Steps::Constant(dmatrix![0.01]),
///     },
/// })?;
/// // Two feedback policies u = −k x, compared on the same 50 noise realisations.
/// let policy = |k: f64| {
///     let step = LinearGaussianStep::new(dmatrix![-k], dvector![0.0], dmatrix![0.01]).unwrap();
///     LinearGaussianPolicy::new(vec![step; 21])
/// };
/// let noise = Noise::for_model(&model, 50, 7);
/// let slow = simulate(&model, &policy(0.2), &noise, ActionMode::Mean)?;
/// let fast = simulate(&model, &policy(0.8), &noise, ActionMode::Mean)?;
/// assert_eq!(slow.state(3, 0), fast.state(3, 0)); // the same initial states
/// // J = Σ_t x_tᵀ Wx x_t + u_tᵀ Wu u_t per run (reference r_t = 0).
/// let zero = Steps::Constant(DVector::zeros(1));
/// let j_slow = tracking_costs(&slow, &dmatrix![1.0], &dmatrix![0.1], &zero)?;
/// let j_fast = tracking_costs(&fast, &dmatrix![1.0], &dmatrix![0.1], &zero)?;
/// let mean = |j: &[f64]| j.iter().sum::<f64>() / j.len() as f64;
/// assert!(mean(&j_fast) < mean(&j_slow));
/// # Ok::<(), apcd::Error>(())
/// ```
///
/// To simulate many policies on one model, build a [`Simulator`] once; [`Noise`] documents
/// the draws and their order.
///
/// # Errors
/// As [`Simulator::run_into`].
pub fn simulate<P: BatchPolicy + ?Sized>(
    model: &LinearGaussianModel,
    policy: &P,
    noise: &Noise,
    mode: ActionMode,
) -> Result<Rollout> {
    Simulator::new(model).run(policy, noise, mode)
}

/// `X_0 = m_0 1ᵀ + L_0 E⁰`.
fn initial_block(n: usize, m0: &[f64], l0: Option<&[f64]>, draws: &[f64], x: &mut [f64]) {
    for (col, e) in x.chunks_exact_mut(n).zip(draws.chunks_exact(n)) {
        col.copy_from_slice(m0);
        if let Some(l) = l0 {
            matvec_acc(l, n, n, e, col);
        }
    }
}

struct StepTransition<'a> {
    f: &'a [f64],
    f_off: &'a [f64],
    noise: Option<&'a [f64]>,
    draws: &'a [f64],
    /// `X_{t+1}` (`n × R`).
    next: &'a mut [f64],
}

struct StepEmission<'a> {
    g: &'a [f64],
    g_off: &'a [f64],
    noise: &'a [f64],
    draws: &'a [f64],
    /// `Z_t` (`p × R`).
    out: &'a mut [f64],
}

avx2_or_portable! {
    /// One step of every run ([`step_runs`]) with literal dimensions for the sizes of the
    /// table of fixed sizes (`dims::size_table`), so that the inlined kernels unroll; other
    /// sizes (and every size with `force_dyn`) run the same code with run-time dimensions.
    /// Each size has a case for the features and the transition, for the transition only
    /// and for neither, so that the tests of which parts are wanted are made once per step.
    /// Runs the AVX2 build where [`avx2`](super::kernels::avx2) says so (the same numbers).
    #[allow(clippy::too_many_arguments)]
    fn dispatch_step[](
        force_dyn: bool,
        n: usize,
        m: usize,
        p: usize,
        x: &[f64],
        u: &[f64],
        em: Option<StepEmission<'_>>,
        tr: Option<StepTransition<'_>>,
    ) {
        macro_rules! step_block {
            ($nv:expr, $mv:expr, $pv:expr) => {
                match (em, tr) {
                    (Some(em), tr) => step_runs($nv, $mv, $pv, x, u, Some(em), tr),
                    (None, Some(tr)) => step_runs($nv, $mv, $pv, x, u, None, Some(tr)),
                    (None, None) => {}
                }
            };
        }
        if force_dyn {
            return step_block!(n, m, p);
        }
        super::dims::size_table!((n, m, p) step_block step_block)
    }
}

/// One step of every run: `Z_t = G Ξ_t + g 1ᵀ + chol(R) Eᵛ_t` (if the features are
/// wanted) and, before the horizon, `X_{t+1} = F Ξ_t + f 1ᵀ + L Eʷ_t`, with
/// `Ξ_t = [X_t; U_t]`: the loop over the runs, inlined into each case of
/// [`dispatch_step`].
#[inline(always)]
fn step_runs(
    n: usize,
    m: usize,
    p: usize,
    x: &[f64],
    u: &[f64],
    mut em: Option<StepEmission<'_>>,
    mut tr: Option<StepTransition<'_>>,
) {
    let d = n + m;
    let runs = x.len() / n;
    let mut xi = [0.0f64; 16];
    let mut xi_heap = Vec::new();
    let xi: &mut [f64] = if d <= xi.len() {
        &mut xi[..d]
    } else {
        xi_heap.resize(d, 0.0);
        &mut xi_heap
    };
    for r in 0..runs {
        xi[..n].copy_from_slice(&x[r * n..(r + 1) * n]);
        xi[n..d].copy_from_slice(&u[r * m..(r + 1) * m]);
        if let Some(em) = em.as_mut() {
            affine_noise(
                em.g,
                p,
                d,
                xi,
                em.g_off,
                Some((em.noise, &em.draws[r * p..(r + 1) * p])),
                &mut em.out[r * p..(r + 1) * p],
            );
        }
        if let Some(tr) = tr.as_mut() {
            affine_noise(
                tr.f,
                n,
                d,
                xi,
                tr.f_off,
                tr.noise.map(|l| (l, &tr.draws[r * n..(r + 1) * n])),
                &mut tr.next[r * n..(r + 1) * n],
            );
        }
    }
}
