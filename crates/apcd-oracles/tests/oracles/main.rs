//! The library's checks against independent computations: brute force (the joint Gaussian
//! of a short horizon conditioned; enumeration of discrete models), the identities of
//! docs/derivation.md §3.6, long-horizon limits (DARE), optimality, dense MAP and optimal-
//! control solvers for the nonlinear models, and the error cases.
//!
//! One test binary (one link, one monomorphisation of the library's generic code)
//! with one module per group of checks.

mod calibration;
mod common;
mod dare;
mod discrete_brute_force;
mod discrete_identities;
mod discrete_long_horizon;
mod discrete_natural_optimality;
mod discrete_reachability;
mod discrete_support;
mod evaluation;
mod evidence_cache;
mod extreme_scales;
mod identities;
mod long_horizon;
mod lqer;
mod natural_optimality;
mod nonlinear_errors;
mod nonlinear_evaluation;
mod nonlinear_ilqr;
mod nonlinear_linear;
mod nonlinear_map;
mod nonlinear_particle;
mod nonlinear_serial_arm;
mod overflow;
mod path_metrics;
mod policy_objects;
mod properties;
mod simulate;
mod vanilla_brute_force;
