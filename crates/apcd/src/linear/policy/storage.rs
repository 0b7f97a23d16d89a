//! Per-step quadratics and Gaussians stored contiguously: [`ValueFunctions`],
//! [`Marginals`], and their owned steps [`Quadratic`], [`Gaussian`].

use nalgebra::{DMatrix, DMatrixView, DVector, DVectorView};

/// A quadratic `½ xᵀ H x + gᵀ x (+ const)`: a value function `V_t` or a Q-function `Q_t`.
#[derive(Debug, Clone, PartialEq)]
pub struct Quadratic {
    /// `H` (`V2` or `Q2` in docs/derivation.md §3).
    pub hessian: DMatrix<f64>,
    /// `g` (`V1` or `Q1`).
    pub gradient: DVector<f64>,
}

impl Quadratic {
    /// `½ xᵀ H x + gᵀ x`.
    pub fn eval(&self, x: &DVector<f64>) -> f64 {
        0.5 * x.dot(&(&self.hessian * x)) + self.gradient.dot(x)
    }
}

/// Quadratics `½ xᵀ H_t x + g_tᵀ x` for `t = 0..=T`, stored contiguously: the value
/// functions `V_t` of a backward pass.
#[derive(Debug, Clone, PartialEq)]
pub struct ValueFunctions {
    n: usize,
    hessians: Vec<f64>,
    gradients: Vec<f64>,
}

impl ValueFunctions {
    /// The value functions `V_t(x) = ½ xᵀ H_t x + g_tᵀ x`, `t = 0..steps.len()−1`.
    ///
    /// # Panics
    /// If `steps` is empty or the quadratics' dimensions differ.
    pub fn from_quadratics(steps: &[Quadratic]) -> Self {
        assert!(!steps.is_empty(), "value functions have at least one step");
        let n = steps[0].gradient.len();
        let mut v = Self::zeros(n, steps.len());
        for (t, q) in steps.iter().enumerate() {
            assert!(
                q.hessian.shape() == (n, n) && q.gradient.len() == n,
                "all steps must share the dimension"
            );
            v.set(t, q.hessian.as_slice(), q.gradient.as_slice());
        }
        v
    }

    /// The value functions of contiguous column-major arrays: `hessians` holds `H_t` at
    /// `t·n²` (column-major), `gradients` `g_t` at `t·n`; the arrays become the storage
    /// (no copy).
    ///
    /// # Panics
    /// If `n` is 0, the arrays are empty or their lengths are not `steps·n²` and `steps·n`
    /// for one `steps`.
    pub fn from_column_major(n: usize, hessians: Vec<f64>, gradients: Vec<f64>) -> Self {
        assert!(
            n > 0 && !gradients.is_empty(),
            "value functions have at least one step"
        );
        assert!(
            gradients.len() % n == 0 && hessians.len() == gradients.len() * n,
            "arrays of steps·n² and steps·n entries"
        );
        Self {
            n,
            hessians,
            gradients,
        }
    }

    pub(crate) fn zeros(n: usize, steps: usize) -> Self {
        Self {
            n,
            hessians: vec![0.0; steps * n * n],
            gradients: vec![0.0; steps * n],
        }
    }

    pub(crate) fn set(&mut self, t: usize, hessian: &[f64], gradient: &[f64]) {
        let nn = self.n * self.n;
        self.hessians[t * nn..(t + 1) * nn].copy_from_slice(hessian);
        self.gradients[t * self.n..(t + 1) * self.n].copy_from_slice(gradient);
    }

    /// The number of steps, `T + 1`.
    pub fn len(&self) -> usize {
        self.gradients.len() / self.n
    }

    /// Always `false`: a pass has at least one step.
    pub fn is_empty(&self) -> bool {
        self.gradients.is_empty()
    }

    /// `H_t` (`V2` at step `t`).
    pub fn hessian(&self, t: usize) -> DMatrixView<'_, f64> {
        DMatrixView::from_slice(self.hessian_slice(t), self.n, self.n)
    }

    /// `g_t` (`V1` at step `t`).
    pub fn gradient(&self, t: usize) -> DVectorView<'_, f64> {
        DVectorView::from_slice(self.gradient_slice(t), self.n)
    }

    /// `H_t`, column-major.
    pub(crate) fn hessian_slice(&self, t: usize) -> &[f64] {
        let nn = self.n * self.n;
        &self.hessians[t * nn..(t + 1) * nn]
    }

    /// `g_t`.
    pub(crate) fn gradient_slice(&self, t: usize) -> &[f64] {
        &self.gradients[t * self.n..(t + 1) * self.n]
    }

    /// Step `t` as an owned [`Quadratic`].
    pub fn at(&self, t: usize) -> Quadratic {
        Quadratic {
            hessian: self.hessian(t).into_owned(),
            gradient: self.gradient(t).into_owned(),
        }
    }
}

/// Gaussians `N(μ_t, C_t)` for `t = 0..=T`, stored contiguously: the smoothing marginals
/// of a V-APCD component.
#[derive(Debug, Clone, PartialEq)]
pub struct Marginals {
    n: usize,
    means: Vec<f64>,
    covs: Vec<f64>,
}

impl Marginals {
    /// The Gaussians `N(μ_t, C_t)`, `t = 0..steps.len()−1`.
    ///
    /// # Panics
    /// If `steps` is empty or the Gaussians' dimensions differ.
    pub fn from_gaussians(steps: &[Gaussian]) -> Self {
        assert!(!steps.is_empty(), "marginals have at least one step");
        let n = steps[0].mean.len();
        let mut g = Self::zeros(n, steps.len());
        for (t, s) in steps.iter().enumerate() {
            assert!(
                s.cov.shape() == (n, n) && s.mean.len() == n,
                "all steps must share the dimension"
            );
            g.set(t, s.mean.as_slice(), s.cov.as_slice());
        }
        g
    }

    /// The Gaussians of contiguous column-major arrays: `means` holds `μ_t` at `t·n`,
    /// `covs` `C_t` at `t·n²` (column-major); the arrays become the storage (no copy).
    ///
    /// # Panics
    /// If `n` is 0, the arrays are empty or their lengths are not `steps·n` and `steps·n²`
    /// for one `steps`.
    pub fn from_column_major(n: usize, means: Vec<f64>, covs: Vec<f64>) -> Self {
        assert!(
            n > 0 && !means.is_empty(),
            "marginals have at least one step"
        );
        assert!(
            means.len() % n == 0 && covs.len() == means.len() * n,
            "arrays of steps·n and steps·n² entries"
        );
        Self { n, means, covs }
    }

    pub(crate) fn zeros(n: usize, steps: usize) -> Self {
        Self {
            n,
            means: vec![0.0; steps * n],
            covs: vec![0.0; steps * n * n],
        }
    }

    /// `μ_t` as a slice.
    pub(crate) fn mean_slice(&self, t: usize) -> &[f64] {
        &self.means[t * self.n..(t + 1) * self.n]
    }

    pub(crate) fn set(&mut self, t: usize, mean: &[f64], cov: &[f64]) {
        let nn = self.n * self.n;
        self.means[t * self.n..(t + 1) * self.n].copy_from_slice(mean);
        self.covs[t * nn..(t + 1) * nn].copy_from_slice(cov);
    }

    /// The number of steps, `T + 1`.
    pub fn len(&self) -> usize {
        self.means.len() / self.n
    }

    /// Always `false`.
    pub fn is_empty(&self) -> bool {
        self.means.is_empty()
    }

    /// `μ_t`.
    pub fn mean(&self, t: usize) -> DVectorView<'_, f64> {
        DVectorView::from_slice(&self.means[t * self.n..(t + 1) * self.n], self.n)
    }

    /// `C_t`.
    pub fn cov(&self, t: usize) -> DMatrixView<'_, f64> {
        let nn = self.n * self.n;
        DMatrixView::from_slice(&self.covs[t * nn..(t + 1) * nn], self.n, self.n)
    }

    /// Step `t` as an owned [`Gaussian`].
    pub fn at(&self, t: usize) -> Gaussian {
        Gaussian {
            mean: self.mean(t).into_owned(),
            cov: self.cov(t).into_owned(),
        }
    }
}

/// A Gaussian `N(μ, C)`, e.g. a smoothing marginal `p(x_t | Z)` (docs/derivation.md §3.5).
#[derive(Debug, Clone, PartialEq)]
pub struct Gaussian {
    /// `μ`.
    pub mean: DVector<f64>,
    /// `C` (symmetric positive semidefinite).
    pub cov: DMatrix<f64>,
}
