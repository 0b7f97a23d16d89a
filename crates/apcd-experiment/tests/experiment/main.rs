//! The experiment crate's checks: the sweep (against independent computations) and the figures.
//!
//! One test binary (one link, one monomorphisation of the library's generic code)
//! with one module per group of checks.

mod figures;
mod sweep;
