//! The damped pendulum (docs/nonlinear.md §9.5).

use nalgebra::DMatrix;

use super::model::ModelFunctions;
use crate::error::{Error, Result};

/// A torque-driven damped pendulum, state `x = (θ, θ̇)`, action the torque `u`, features
/// the tip position `(l sin θ, −l cos θ)`, semi-implicit Euler:
///
/// `θ̇_{t+1} = θ̇_t + Δt (−(g/l) sin θ_t − b θ̇_t/(m l²) + u_t/(m l²))`,
/// `θ_{t+1} = θ_t + Δt θ̇_{t+1}`.
#[derive(Debug, Clone, PartialEq)]
pub struct Pendulum {
    /// `Δt`.
    pub dt: f64,
    /// `l`.
    pub length: f64,
    /// `m`.
    pub mass: f64,
    /// `g`.
    pub gravity: f64,
    /// `b`.
    pub damping: f64,
}

impl Pendulum {
    /// A pendulum; `dt`, `length`, `mass` positive, `gravity`, `damping` finite.
    ///
    /// # Errors
    /// A parameter out of range ([`Error::Invalid`] naming it).
    pub fn new(dt: f64, length: f64, mass: f64, gravity: f64, damping: f64) -> Result<Self> {
        for (what, v, positive) in [
            ("dt", dt, true),
            ("length", length, true),
            ("mass", mass, true),
            ("gravity", gravity, false),
            ("damping", damping, false),
        ] {
            if !v.is_finite() || (positive && v <= 0.0) {
                return Err(Error::Invalid {
                    what: what.into(),
                    step: None,
                    message: if positive {
                        "must be positive and finite".into()
                    } else {
                        "must be finite".into()
                    },
                });
            }
        }
        Ok(Self {
            dt,
            length,
            mass,
            gravity,
            damping,
        })
    }

    /// `1/(m l²)`.
    fn inertia_inv(&self) -> f64 {
        1.0 / (self.mass * self.length * self.length)
    }
}

impl ModelFunctions for Pendulum {
    fn state_dim(&self) -> usize {
        2
    }

    fn action_dim(&self) -> usize {
        1
    }

    fn feature_dim(&self) -> usize {
        2
    }

    fn transition(&self, _t: usize, x: &[f64], u: &[f64], out: &mut [f64]) {
        let c = self.inertia_inv();
        let acc = -(self.gravity / self.length) * x[0].sin() - self.damping * c * x[1] + c * u[0];
        let w = x[1] + self.dt * acc;
        out[1] = w;
        out[0] = x[0] + self.dt * w;
    }

    fn feature(&self, _t: usize, x: &[f64], _u: &[f64], out: &mut [f64]) {
        out[0] = self.length * x[0].sin();
        out[1] = -self.length * x[0].cos();
    }

    /// Row `θ̇'`: `(−Δt (g/l) cos θ, 1 − Δt b/(m l²), Δt/(m l²))`; row `θ'`:
    /// `(1, Δt, 0) + Δt ·` row `θ̇'`.
    fn transition_jacobian(
        &self,
        _t: usize,
        x: &[f64],
        _u: &[f64],
        jac: &mut DMatrix<f64>,
    ) -> bool {
        let c = self.inertia_inv();
        let dt = self.dt;
        let row = [
            -dt * (self.gravity / self.length) * x[0].cos(),
            1.0 - dt * self.damping * c,
            dt * c,
        ];
        let base = [1.0, 0.0, 0.0];
        for j in 0..3 {
            jac[(1, j)] = row[j];
            jac[(0, j)] = base[j] + dt * row[j];
        }
        true
    }

    /// `∂h/∂θ = (l cos θ, l sin θ)`; zero for `θ̇` and `u`.
    fn feature_jacobian(&self, _t: usize, x: &[f64], _u: &[f64], jac: &mut DMatrix<f64>) -> bool {
        jac.fill(0.0);
        jac[(0, 0)] = self.length * x[0].cos();
        jac[(1, 0)] = self.length * x[0].sin();
        true
    }
}
