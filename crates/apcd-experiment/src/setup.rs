//! The experiment's set-up (docs/derivation.md §5): a force-controlled planar unit mass.

use apcd::linear::{
    Emission, InitialState, LinearGaussianModel, LinearGaussianParams, Prior, Transition,
};
use apcd::Steps;
use nalgebra::{dmatrix, DMatrix, DVector};

/// Every number of the experiment, with the paper's values as [`Default`].
#[derive(Debug, Clone, PartialEq)]
pub struct PaperSetup {
    /// Sample period `Δt` (s).
    pub dt: f64,
    /// `T`, the number of transitions (`T·Δt` = 2 s).
    pub horizon: usize,
    /// Continuous force-noise intensity `Σ_w = D C D`, `D = diag(1, √10)`,
    /// `C = [[1, .5], [.5, 1]]`.
    pub force_noise: DMatrix<f64>,
    /// Position-measurement noise `R = 0.1·[[1, −0.3], [−0.3, 1]]`.
    pub measurement_noise: DMatrix<f64>,
    /// `x_0 ~ N(0, σ_0² I)`, `σ_0² = 0.1`.
    pub initial_variance: f64,
    /// `Wx = diag(10⁴, 10⁴, 1, 1)`.
    pub state_weight: DMatrix<f64>,
    /// `Wu = I`.
    pub action_weight: DMatrix<f64>,
    /// The LQER risk parameter `λ = 10⁻⁴`.
    pub risk: f64,
    /// `M`, the number of experiments (100).
    pub experiments: usize,
    /// How many of the first experiments provide demonstrations (50).
    pub demo_pool: usize,
}

impl Default for PaperSetup {
    fn default() -> Self {
        let d = DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 10f64.sqrt()]));
        let c = dmatrix![1.0, 0.5; 0.5, 1.0];
        Self {
            dt: 2e-3,
            horizon: 1000,
            force_noise: &d * c * &d,
            measurement_noise: dmatrix![1.0, -0.3; -0.3, 1.0] * 0.1,
            initial_variance: 0.1,
            state_weight: DMatrix::from_diagonal(&DVector::from_vec(vec![1e4, 1e4, 1.0, 1.0])),
            action_weight: DMatrix::identity(2, 2),
            risk: 1e-4,
            experiments: 100,
            demo_pool: 50,
        }
    }
}

impl PaperSetup {
    /// The paper's set-up with `experiments` experiments, the first half (rounded down)
    /// providing the demonstrations. Not checked here: [`crate::sweep::SweepConfig::check`]
    /// refuses fewer than 2 and more than fit in memory, before anything is allocated.
    pub fn with_experiments(experiments: usize) -> Self {
        Self {
            experiments,
            demo_pool: experiments / 2,
            ..Self::default()
        }
    }

    /// `A = [[I, Δt I], [0, I]]` (exact zero-order hold of the double integrator).
    pub fn a(&self) -> DMatrix<f64> {
        let mut a = DMatrix::identity(4, 4);
        a[(0, 2)] = self.dt;
        a[(1, 3)] = self.dt;
        a
    }

    /// `B = [[Δt²/2 I], [Δt I]]`.
    pub fn b(&self) -> DMatrix<f64> {
        let h = self.dt * self.dt / 2.0;
        dmatrix![h, 0.0; 0.0, h; self.dt, 0.0; 0.0, self.dt]
    }

    /// The discrete process noise of Brownian force noise through the zero-order hold:
    /// `W = [[Δt³/3 Σ_w, Δt²/2 Σ_w], [Δt²/2 Σ_w, Δt Σ_w]]`.
    pub fn process_noise(&self) -> DMatrix<f64> {
        let dt = self.dt;
        let s = &self.force_noise;
        let mut w = DMatrix::zeros(4, 4);
        w.view_mut((0, 0), (2, 2))
            .copy_from(&(s * (dt.powi(3) / 3.0)));
        w.view_mut((0, 2), (2, 2)).copy_from(&(s * (dt * dt / 2.0)));
        w.view_mut((2, 0), (2, 2)).copy_from(&(s * (dt * dt / 2.0)));
        w.view_mut((2, 2), (2, 2)).copy_from(&(s * dt));
        w
    }

    /// `r_t = (sin(2π s/2), 0.5 sin(4π s/2), 0, 0)`, `s = tΔt`, `t = 0..=T`: a figure
    /// eight traced once in 2 s.
    pub fn reference(&self) -> Vec<DVector<f64>> {
        use std::f64::consts::PI;
        (0..=self.horizon)
            .map(|t| {
                let s = t as f64 * self.dt;
                DVector::from_vec(vec![
                    (2.0 * PI * s / 2.0).sin(),
                    0.5 * (4.0 * PI * s / 2.0).sin(),
                    0.0,
                    0.0,
                ])
            })
            .collect()
    }

    /// What one experiment takes in memory during the sweep, in bytes, with `threads`
    /// worker threads: its noise (initial state, `T` process, `T + 1` action, measurement
    /// and selection draws), the teacher's rollout (states, actions, features at `T + 1`
    /// steps), the positions and features kept for figures 2 and 3 (four `(T + 1) × 2`
    /// paths), and one working rollout per thread.
    pub fn bytes_per_experiment(&self, threads: usize) -> u64 {
        let (n, m, p) = (4u64, 2u64, 2u64);
        let steps = self.horizon as u64 + 1;
        let noise = n + (steps - 1) * n + steps * (m + p + 1);
        let rollout = steps * (n + m + p);
        let figures = 4 * steps * 2;
        8 * (noise + rollout * (1 + threads.max(1) as u64) + figures)
    }

    /// `G = [I₂ 0 0]`: the features are the positions.
    pub fn feature_matrix(&self) -> DMatrix<f64> {
        let mut g = DMatrix::zeros(2, 6);
        g[(0, 0)] = 1.0;
        g[(1, 1)] = 1.0;
        g
    }

    /// The teacher's tracking problem (docs/derivation.md §4): the true dynamics, `Wx`, `Wu`, the
    /// reference and `λ`.
    pub fn teacher_problem(&self) -> apcd::lqr::TrackingProblem {
        apcd::lqr::TrackingProblem {
            a: Steps::Constant(self.a()),
            b: Steps::Constant(self.b()),
            noise_cov: Steps::Constant(self.process_noise()),
            state_weight: self.state_weight.clone(),
            action_weight: self.action_weight.clone(),
            reference: self.reference(),
            risk: self.risk,
        }
    }

    /// The student's model for prior variance `σ²`: the true `A, B, W, R, x_0`, emission
    /// `G = [I₂ 0 0]`, prior `ρ = N(0, σ² I)` (`K = 0`, `k = 0`).
    pub fn student_model(&self, sigma2: f64) -> apcd::Result<LinearGaussianModel> {
        let mut f = DMatrix::zeros(4, 6);
        f.view_mut((0, 0), (4, 4)).copy_from(&self.a());
        f.view_mut((0, 4), (4, 2)).copy_from(&self.b());
        LinearGaussianModel::new(LinearGaussianParams {
            horizon: self.horizon,
            state_dim: 4,
            action_dim: 2,
            feature_dim: 2,
            initial: InitialState {
                mean: DVector::zeros(4),
                cov: DMatrix::identity(4, 4) * self.initial_variance,
            },
            transition: Transition {
                matrix: Steps::Constant(f),
                offset: Steps::Constant(DVector::zeros(4)),
                cov: Steps::Constant(self.process_noise()),
            },
            prior: Prior {
                gain: Steps::Constant(DMatrix::zeros(2, 4)),
                offset: Steps::Constant(DVector::zeros(2)),
                cov: Steps::Constant(DMatrix::identity(2, 2) * sigma2),
            },
            emission: Emission {
                matrix: Steps::Constant(self.feature_matrix()),
                offset: Steps::Constant(DVector::zeros(2)),
                cov: Steps::Constant(self.measurement_noise.clone()),
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn discretisation_is_the_exact_zero_order_hold() {
        // ẋ = A_c x + B_c (u + noise), A_c = [[0, I], [0, 0]], B_c = [0; I], over one period:
        // B = ∫ e^{A_c τ} B_c dτ, W = ∫ e^{A_c τ} B_c Σ_w B_cᵀ e^{A_cᵀ τ} dτ (midpoint rule).
        let s = PaperSetup::default();
        let k = 10_000;
        let h = s.dt / k as f64;
        let mut b = DMatrix::<f64>::zeros(4, 2);
        let mut ac = DMatrix::zeros(4, 4);
        ac[(0, 2)] = 1.0;
        ac[(1, 3)] = 1.0;
        let mut bc = DMatrix::zeros(4, 2);
        bc[(2, 0)] = 1.0;
        bc[(3, 1)] = 1.0;
        // W = ∫ e^{Aτ} Bc Σ Bcᵀ e^{Aᵀτ} dτ by the midpoint rule.
        let mut w = DMatrix::zeros(4, 4);
        for i in 0..k {
            let tau = (i as f64 + 0.5) * h;
            let e = DMatrix::identity(4, 4) + &ac * tau;
            w += &e * &bc * &s.force_noise * bc.transpose() * e.transpose() * h;
            b += &e * &bc * h;
        }
        // e^{A_c t} = I + A_c t exactly (A_c is nilpotent).
        let a = DMatrix::identity(4, 4) + &ac * s.dt;
        assert!((s.a() - &a).amax() < 1e-15);
        assert!((s.b() - &b).amax() < 1e-9 * s.dt);
        assert!((s.process_noise() - &w).amax() < 1e-9 * s.dt);
    }

    /// The claim of the summary table's legend (report::legend): the population certainty
    /// equivalent is infinite. The teacher's `V_0(x) = xᵀ P_0 x − 2 s_0ᵀ x + q_0` is the
    /// least `(2/λ) log E[exp(λJ/2) | x_0 = x]` of any policy, and
    /// `E[exp(λ/2 · x_0ᵀ P_0 x_0 + …)]` over `x_0 ~ N(0, σ_0² I)` is finite only if
    /// `λ σ_0² λ_max(P_0) < 1` (along `P_0`'s top eigenvector the integrand
    /// `exp((λ λ_max/2 − 1/(2σ_0²)) y²)` does not decay).
    #[test]
    fn population_certainty_equivalent_is_infinite() {
        let s = PaperSetup::default();
        let t = apcd::lqr::lqer(&s.teacher_problem()).unwrap();
        let p0 = &t.value_hessians[0];
        let top = p0.clone().symmetric_eigen().eigenvalues.max();
        let factor = s.risk * s.initial_variance * top;
        // About 8.6 for the paper's numbers.
        assert!(factor > 1.0, "λ σ0² λmax(P0) = {factor}");
    }

    #[test]
    fn student_model_builds_for_every_prior() {
        let s = PaperSetup::default();
        for e in 0..=6 {
            let m = s.student_model(10f64.powi(e)).unwrap();
            assert_eq!(m.horizon(), 1000);
        }
        assert_eq!(s.reference().len(), 1001);
    }
}
