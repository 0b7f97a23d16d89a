//! The planar arm of 2 or 3 links (docs/nonlinear.md §9.5).

use nalgebra::DMatrix;

use super::model::ModelFunctions;
use crate::error::{Error, Result};

/// A planar arm with `L ∈ {2, 3}` revolute joints; state `x = (q, q̇)` (`n = 2L`), action
/// `u = q̈` (`m = L`), features the hand position (`p = 2`):
///
/// `q_{t+1} = q_t + Δt q̇_t + ½Δt² u_t`,  `q̇_{t+1} = q̇_t + Δt u_t`,
/// `h(x) = base + (Σ_i l_i cos φ_i, Σ_i l_i sin φ_i)`,  `φ_i = q_1 + … + q_i`.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanarArm {
    links: Vec<f64>,
    base: [f64; 2],
    dt: f64,
}

impl PlanarArm {
    /// An arm with link lengths `links` (2 or 3, each positive), base position `base` and
    /// time step `dt > 0`.
    ///
    /// # Errors
    /// A wrong number of links, a non-positive or non-finite length, step or base
    /// ([`Error::Invalid`] naming `"links"`, `"dt"` or `"base"`).
    pub fn new(links: Vec<f64>, base: [f64; 2], dt: f64) -> Result<Self> {
        let bad = |what: &str, message: &str| Error::Invalid {
            what: what.into(),
            step: None,
            message: message.into(),
        };
        if !(2..=3).contains(&links.len()) {
            return Err(bad("links", "an arm has 2 or 3 links"));
        }
        if links.iter().any(|l| !(l.is_finite() && *l > 0.0)) {
            return Err(bad(
                "links",
                "every link length must be positive and finite",
            ));
        }
        if !(dt.is_finite() && dt > 0.0) {
            return Err(bad("dt", "must be positive and finite"));
        }
        if base.iter().any(|b| !b.is_finite()) {
            return Err(bad("base", "must be finite"));
        }
        Ok(Self { links, base, dt })
    }

    /// The link lengths.
    pub fn links(&self) -> &[f64] {
        &self.links
    }

    /// The base position.
    pub fn base(&self) -> [f64; 2] {
        self.base
    }

    /// `Δt`.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// The hand position for joint angles `q`.
    pub fn hand(&self, q: &[f64]) -> [f64; 2] {
        let mut out = [0.0; 2];
        self.feature(0, q, &[], &mut out);
        out
    }
}

impl ModelFunctions for PlanarArm {
    fn state_dim(&self) -> usize {
        2 * self.links.len()
    }

    fn action_dim(&self) -> usize {
        self.links.len()
    }

    fn feature_dim(&self) -> usize {
        2
    }

    fn transition(&self, _t: usize, x: &[f64], u: &[f64], out: &mut [f64]) {
        let l = self.links.len();
        let dt = self.dt;
        for j in 0..l {
            out[j] = x[j] + dt * x[l + j] + 0.5 * dt * dt * u[j];
            out[l + j] = x[l + j] + dt * u[j];
        }
    }

    fn feature(&self, _t: usize, x: &[f64], _u: &[f64], out: &mut [f64]) {
        let mut phi = 0.0;
        out[0] = self.base[0];
        out[1] = self.base[1];
        for (i, l) in self.links.iter().enumerate() {
            phi += x[i];
            out[0] += l * phi.cos();
            out[1] += l * phi.sin();
        }
    }

    /// `F = [[I, Δt I, ½Δt² I], [0, I, Δt I]]`.
    fn transition_jacobian(
        &self,
        _t: usize,
        _x: &[f64],
        _u: &[f64],
        jac: &mut DMatrix<f64>,
    ) -> bool {
        let l = self.links.len();
        let dt = self.dt;
        jac.fill(0.0);
        for j in 0..l {
            jac[(j, j)] = 1.0;
            jac[(j, l + j)] = dt;
            jac[(j, 2 * l + j)] = 0.5 * dt * dt;
            jac[(l + j, l + j)] = 1.0;
            jac[(l + j, 2 * l + j)] = dt;
        }
        true
    }

    /// `∂h/∂q_j = Σ_{i ≥ j} l_i (−sin φ_i, cos φ_i)`; zero for `q̇` and `u`.
    fn feature_jacobian(&self, _t: usize, x: &[f64], _u: &[f64], jac: &mut DMatrix<f64>) -> bool {
        let l = self.links.len();
        jac.fill(0.0);
        let mut phi = 0.0;
        let mut terms = [[0.0; 2]; 3];
        for i in 0..l {
            phi += x[i];
            terms[i] = [-self.links[i] * phi.sin(), self.links[i] * phi.cos()];
        }
        let mut acc = [0.0; 2];
        for j in (0..l).rev() {
            acc[0] += terms[j][0];
            acc[1] += terms[j][1];
            jac[(0, j)] = acc[0];
            jac[(1, j)] = acc[1];
        }
        true
    }
}
