//! # The paper's experiment
//!
//! A force-controlled planar unit mass with Brownian force noise tracks a reference path
//! under a risk-sensitive LQER teacher; the teacher's noisy position measurements are the
//! demonstrations; the V-APCD and the N-APCD learn the controller back from them, and the
//! learned policies are scored on the teacher's own cost (docs/derivation.md §4–5). This crate sits above
//! the `apcd` library: it builds the set-up, runs the sweep in parallel and reports.
#![warn(missing_docs)]

pub mod arm;
pub mod arm_figure;
mod canvas;
pub mod figures;
pub mod report;
pub mod setup;
pub mod subsets;
pub mod sweep;
