//! The tests of the `apcd` command, as one test binary (one link instead of four): each
//! module runs the real binary on the shipped examples and on broken inputs.

mod common;
mod discrete;
mod evaluation;
#[cfg(unix)]
mod hardening;
mod helloworld;
mod learn;
mod learn_io;
mod nonlinear;
mod reproduce;
mod rollout;
mod rollout_io;
