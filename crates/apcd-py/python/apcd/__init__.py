"""apcd — imitation learning from feature-only demonstrations.

A student that knows its own model (linear-Gaussian, discrete, or nonlinear) learns a time-varying
stochastic policy pi_t(u|x), t = 0..T, from demonstrations that contain features only
(no states, no actions), with the a posteriori control distributions (APCD) of
T. Lefebvre (2022):

- ``natural(model, demos)``: the N-APCD (I-projection), the entropy-regularised control
  problem whose cost is the features' negative log-likelihood,
  ``pi_t = rho_t exp(V_t - Q_t)``, ``Q_t = (1/N) sum_n l(z^n_t|xi) + E[V_{t+1}]``;
- ``vanilla(model, demos)``: the V-APCD (M-projection), Bayesian conditioning
  ``pi*_t(u|x) = p(u_t | x_t, Z)``, for N demonstrations the mixture
  ``sum_n w_{n,t}(x) pi*^n_t(u|x)`` with ``w_{n,t}(x) ∝ p(x_t = x | Z^n)``.

Models come from arrays (``LinearGaussianModel``, ``DiscreteModel``; ``per_step`` marks
a parameter that changes with the step) or from the JSON files of the ``apcd`` command
(``load_model``). Results are NumPy arrays (``gain``, ``offset``, ``cov``,
``value_hessian``, ``value_gradient``; for vanilla components also ``state_mean``,
``state_cov``, ``log_likelihood``). Policies act on batches of states (``mean_action``,
``log_prob``, ``sample``), are saved in the command line's format (``save``,
``load_policy``) and are simulated with the common random numbers of ``apcd rollout``
(``simulate``).

Nonlinear models (``PlanarArm``, ``Pendulum``, ``SerialArm`` — any robot arm from its
URDF, with batched ``forward_kinematics``, ``jacobian`` and ``tip_pose`` —, all
``NonlinearModel``; or ``load_model`` of a ``planar_arm`` / ``pendulum`` / ``serial_arm``
file) get both APCDs by iterated
linearisation, exactly as ``apcd learn``: ``natural`` (iLQR-like) and ``vanilla``
(Gauss-Newton/Levenberg-Marquardt smoother per demonstration) take ``tolerance``,
``max_iterations`` and ``require_convergence`` and return ``NonlinearNaturalPolicy`` /
``NonlinearVanillaPolicy``, the linear-Gaussian policies about the final linearisation
with ``nominal_state``, ``nominal_action``, ``iterations`` and ``converged``; a run
that does not converge warns with ``ConvergenceWarning``. ``apcd.experiment`` reproduces the paper's experiment and runs its sweep
on any ``concurrent.futures`` executor.

Models and policies pickle and deep-copy through the bytes of their files (``_pickle``),
so they can be sent to process pools and Dask workers.

Bad input raises ``ModelError`` (a ``ValueError`` with ``field`` and ``step``) with the
command line's one-line message, or ``TypeError`` for arrays that are not real numbers.
``dtw``, ``frechet`` and ``swept_area`` are the path metrics of ``apcd evaluate``
(docs/path_metrics.md) on arrays of shape (T, p).

The Rust code runs without the GIL, so Python threads learn in parallel.
"""

from ._apcd import (
    ConvergenceWarning,
    DiscreteComponent,
    DiscreteModel,
    DiscretePolicy,
    LinearGaussianModel,
    ModelError,
    NaturalPolicy,
    NonlinearModel,
    NonlinearNaturalPolicy,
    NonlinearVanillaComponent,
    NonlinearVanillaPolicy,
    Pendulum,
    PerStep,
    PlanarArm,
    SerialArm,
    TrackingController,
    VanillaComponent,
    VanillaPolicy,
    dtw,
    frechet,
    load_model,
    load_policy,
    log_evidence,
    lqer,
    lqr,
    natural,
    per_step,
    simulate,
    swept_area,
    vanilla,
)
from . import _pickle, experiment

_pickle.register()

__all__ = [
    "ConvergenceWarning",
    "DiscreteComponent",
    "DiscreteModel",
    "DiscretePolicy",
    "LinearGaussianModel",
    "ModelError",
    "NaturalPolicy",
    "NonlinearModel",
    "NonlinearNaturalPolicy",
    "NonlinearVanillaComponent",
    "NonlinearVanillaPolicy",
    "Pendulum",
    "SerialArm",
    "PerStep",
    "PlanarArm",
    "TrackingController",
    "VanillaComponent",
    "VanillaPolicy",
    "dtw",
    "experiment",
    "frechet",
    "load_model",
    "load_policy",
    "log_evidence",
    "lqer",
    "lqr",
    "natural",
    "per_step",
    "simulate",
    "swept_area",
    "vanilla",
]
