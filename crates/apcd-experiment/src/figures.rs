//! Figures 2–4 of the paper (SPEC §5), as PNG and SVG.
//!
//! The inputs are plain data, so the figures can be drawn from a sweep or from saved
//! results.

use nalgebra::{DMatrix, DVector};

use crate::report::Row;

/// Figure 2: the teacher.
#[derive(Debug, Clone)]
pub struct TeacherFigure {
    /// `Δt` (s), for the time axis.
    pub dt: f64,
    /// The teacher's gains `L_t` (`2 × 4`), `t = 0..=T`.
    pub gains: Vec<DMatrix<f64>>,
    /// The teacher's feed-forward terms `l_t` (2), `t = 0..=T`.
    pub offsets: Vec<DVector<f64>>,
    /// The reference `r_t` (positions are entries 0 and 1).
    pub reference: Vec<DVector<f64>>,
    /// Per experiment, the tracked positions `(p_x, p_y)` over `t = 0..=T`.
    pub paths: Vec<Vec<[f64; 2]>>,
    /// Per experiment, the recorded features (noisy positions) over `t = 0..=T`.
    pub features: Vec<Vec<[f64; 2]>>,
}

/// Figure 3: one learned policy (one method, `σ² = 10⁴`, `N = 3` in the paper).
#[derive(Debug, Clone)]
pub struct StudentFigure {
    /// `"natural"` or `"vanilla"`.
    pub method: String,
    /// The prior variance.
    pub sigma2: f64,
    /// The demonstrations it learned from (experiment indices).
    pub demos: Vec<usize>,
    /// The reference `r_t`.
    pub reference: Vec<DVector<f64>>,
    /// Per experiment, the student's positions over `t = 0..=T`.
    pub paths: Vec<Vec<[f64; 2]>>,
    /// Per experiment, the student's cost `J`.
    pub student_costs: Vec<f64>,
    /// Per experiment, the teacher's cost `J` under the same noise.
    pub teacher_costs: Vec<f64>,
}

/// Figure 4: the sweep.
#[derive(Debug, Clone)]
pub struct SweepFigure {
    /// The rows of the sweep (both methods).
    pub rows: Vec<Row>,
}
