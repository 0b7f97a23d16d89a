//! The tests of the `apcd` command, as one test binary (one link instead of four): each
//! module runs the real binary on the shipped examples and on broken inputs.

mod arm_experiment;
mod calibration;
mod common;
mod demo_messages;
mod discrete;
mod evaluate_paths;
mod evaluation;
#[cfg(unix)]
mod formats_hardening;
#[cfg(unix)]
mod hardening;
mod helloworld;
mod learn;
mod learn_io;
mod nonlinear;
mod nonlinear_evaluation;
mod npy;
mod reproduce;
#[cfg(unix)]
mod reproduce_hardening;
mod rollout;
mod rollout_io;
mod second_hardening;
mod tune_search;
