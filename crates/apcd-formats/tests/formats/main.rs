//! The file formats' integration checks: the generated point-mass example files, and mutation fuzzing of every parser.
//!
//! One test binary (one link, one monomorphisation of the library's generic code)
//! with one module per group of checks.

mod cov_scale;
mod fuzz;
mod point_mass_example;
