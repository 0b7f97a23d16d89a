//! `apcd.SerialArm`: a robot arm from its URDF (docs/nonlinear.md §9.9), a nonlinear model
//! with batched forward kinematics and Jacobians.

use std::path::PathBuf;

use apcd::nonlinear::{ArmFeature, ModelFunctions, SerialArm};
use apcd_formats::nonlinear::{NonlinearKind, SerialArmFile};
use nalgebra::DMatrix;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyAny;

use crate::arrays::{floats, shape_error, to_numpy};
use crate::errors::{format_error, LibResult};
use crate::nonlinear::{build, PyNonlinearModel};

/// A serial robot arm read from a URDF (`"kind": "serial_arm"`, docs/nonlinear.md §9.9):
/// the chain of joints from `base_link` to `tip_link` (revolute, continuous, prismatic,
/// fixed; `n` movable), state x = (q, q̇) (2n), action u = q̈ (n), per joint
///
///     q_{t+1} = q_t + dt q̇_t + ½ dt² u_t,   q̇_{t+1} = q̇_t + dt u_t
///
/// and features, in the order of `features`: "position" (the tip frame's origin in the
/// base frame, 3), "axis_z" (the tip frame's z axis, 3), "joints" (q, n). `urdf` is a path
/// (kept absolute, so the model file written by `save` works from anywhere). The Gaussian
/// parts as for PlanarArm. Joint limits are reported (`joint_limits`), never enforced.
#[pyclass(module = "apcd", name = "SerialArm", frozen, extends = PyNonlinearModel)]
pub struct PySerialArm {}

/// The arm of a SerialArm.
fn arm<'a>(slf: &'a Bound<'_, PySerialArm>) -> &'a SerialArmFile {
    match slf.as_super().get().nonlinear_kind() {
        NonlinearKind::SerialArm(a) => a,
        _ => unreachable!("a SerialArm is built with a serial arm"),
    }
}

/// `q` of shape `(..., n)` as its leading shape and the rows of `n` numbers.
fn joint_batch(q: &Bound<'_, PyAny>, n: usize) -> PyResult<(Vec<usize>, Vec<f64>)> {
    let f = floats(q, "q")?;
    match f.shape.split_last() {
        Some((&last, lead)) if last == n => {
            if let Some(i) = f.data.iter().position(|v| !v.is_finite()) {
                return Err(PyValueError::new_err(format!(
                    "q: entry {i} (in C order) is not a finite number"
                )));
            }
            Ok((lead.to_vec(), f.data))
        }
        _ => Err(shape_error(
            "q",
            None,
            format!(
                "expected shape (..., {n}) (n = {n} movable joints), found {:?}",
                f.shape
            ),
        )),
    }
}

#[pymethods]
impl PySerialArm {
    #[new]
    #[pyo3(signature = (*, urdf, base_link, tip_link, horizon, dt, initial_mean, initial_cov, process_cov, prior_S, feature_cov, features=vec!["position".to_string()], prior_K=None, prior_k=None))]
    #[allow(non_snake_case, clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        urdf: PathBuf,
        base_link: String,
        tip_link: String,
        horizon: usize,
        dt: f64,
        initial_mean: &Bound<'_, PyAny>,
        initial_cov: &Bound<'_, PyAny>,
        process_cov: &Bound<'_, PyAny>,
        prior_S: &Bound<'_, PyAny>,
        feature_cov: &Bound<'_, PyAny>,
        features: Vec<String>,
        prior_K: Option<&Bound<'_, PyAny>>,
        prior_k: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<PyClassInitializer<Self>> {
        let features = features
            .iter()
            .enumerate()
            .map(|(i, f)| {
                ArmFeature::parse(f).ok_or_else(|| {
                    PyValueError::new_err(format!(
                        "features[{i}]: unknown feature \"{f}\" (expected \"position\", \"axis_z\" or \"joints\")"
                    ))
                })
            })
            .collect::<PyResult<Vec<_>>>()?;
        let urdf = std::path::absolute(&urdf).unwrap_or(urdf);
        let chain = py
            .detach(|| apcd_formats::urdf::read_urdf(&urdf)?.chain(&base_link, &tip_link, &urdf))
            .map_err(format_error)?;
        let arm = SerialArm::new(chain, features, dt).py()?;
        let file = SerialArmFile {
            arm,
            urdf: urdf.to_string_lossy().into_owned(),
            base_link,
            tip_link,
        };
        let model = build(
            py,
            horizon,
            NonlinearKind::SerialArm(file),
            initial_mean,
            initial_cov,
            process_cov,
            prior_K,
            prior_k,
            prior_S,
            feature_cov,
        )?;
        Ok(PyClassInitializer::from(model).add_subclass(Self {}))
    }

    /// forward_kinematics(q): the features h(q) (the blocks of `features`), shape
    /// (..., p) for q of shape (..., n).
    fn forward_kinematics<'py>(
        slf: &Bound<'py, Self>,
        q: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let a = &arm(slf).arm;
        let (n, p) = (a.dof(), a.feature_dim());
        let (lead, data) = joint_batch(q, n)?;
        let mut out = vec![0.0; data.len() / n.max(1) * p];
        for (row, o) in data.chunks_exact(n).zip(out.chunks_exact_mut(p)) {
            a.feature(0, row, &[], o);
        }
        let mut shape = lead;
        shape.push(p);
        Ok(to_numpy(slf.py(), &shape, out))
    }

    /// jacobian(q): ∂h/∂q, shape (..., p, n) for q of shape (..., n) (analytic; the
    /// features do not depend on q̇ or u).
    fn jacobian<'py>(slf: &Bound<'py, Self>, q: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let a = &arm(slf).arm;
        let (n, p) = (a.dof(), a.feature_dim());
        let (lead, data) = joint_batch(q, n)?;
        let mut out = Vec::with_capacity(data.len() / n.max(1) * p * n);
        let mut jac = DMatrix::zeros(p, 3 * n);
        let (mut x, u) = (vec![0.0; 2 * n], vec![0.0; n]);
        for row in data.chunks_exact(n) {
            x[..n].copy_from_slice(row);
            a.feature_jacobian(0, &x, &u, &mut jac);
            for i in 0..p {
                out.extend((0..n).map(|j| jac[(i, j)]));
            }
        }
        let mut shape = lead;
        shape.extend([p, n]);
        Ok(to_numpy(slf.py(), &shape, out))
    }

    /// tip_pose(q): the tip frame's rotation (..., 3, 3) and position (..., 3) in the base
    /// frame.
    fn tip_pose<'py>(
        slf: &Bound<'py, Self>,
        q: &Bound<'py, PyAny>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let a = &arm(slf).arm;
        let n = a.dof();
        let (lead, data) = joint_batch(q, n)?;
        let (mut rs, mut ps) = (Vec::new(), Vec::new());
        for row in data.chunks_exact(n) {
            let (r, p) = a.tip_pose(row);
            for i in 0..3 {
                rs.extend((0..3).map(|j| r[(i, j)]));
            }
            ps.extend(p.iter());
        }
        let mut rshape = lead.clone();
        rshape.extend([3, 3]);
        let mut pshape = lead;
        pshape.push(3);
        Ok((
            to_numpy(slf.py(), &rshape, rs),
            to_numpy(slf.py(), &pshape, ps),
        ))
    }

    /// The URDF file (absolute path).
    #[getter]
    fn urdf(slf: &Bound<'_, Self>) -> String {
        arm(slf).urdf.clone()
    }
    /// The chain's base link.
    #[getter]
    fn base_link(slf: &Bound<'_, Self>) -> String {
        arm(slf).base_link.clone()
    }
    /// The chain's tip link.
    #[getter]
    fn tip_link(slf: &Bound<'_, Self>) -> String {
        arm(slf).tip_link.clone()
    }
    /// The feature blocks, in order.
    #[getter]
    fn features(slf: &Bound<'_, Self>) -> Vec<&'static str> {
        arm(slf).arm.features().iter().map(|f| f.name()).collect()
    }
    /// The names of the movable joints, in the order of q.
    #[getter]
    fn joint_names(slf: &Bound<'_, Self>) -> Vec<String> {
        arm(slf)
            .arm
            .movable_joints()
            .map(|j| j.name.clone())
            .collect()
    }
    /// The limits of the movable joints, shape (n, 2) (lower, upper; NaN for a joint
    /// without limits, e.g. a continuous one).
    #[getter]
    fn joint_limits<'py>(slf: &Bound<'py, Self>) -> Bound<'py, PyAny> {
        let limits: Vec<f64> = arm(slf)
            .arm
            .movable_joints()
            .flat_map(|j| j.limits.unwrap_or([f64::NAN; 2]))
            .collect();
        to_numpy(slf.py(), &[limits.len() / 2, 2], limits)
    }
    /// The velocity limits `max |q̇_j|` of the movable joints, shape (n,) (URDF `<limit
    /// velocity>`; NaN for a joint without one). Reported, never enforced.
    #[getter]
    fn velocity_limits<'py>(slf: &Bound<'py, Self>) -> Bound<'py, PyAny> {
        let limits: Vec<f64> = arm(slf)
            .arm
            .movable_joints()
            .map(|j| j.velocity_limit.unwrap_or(f64::NAN))
            .collect();
        to_numpy(slf.py(), &[limits.len()], limits)
    }
    /// Δt.
    #[getter]
    fn dt(slf: &Bound<'_, Self>) -> f64 {
        arm(slf).arm.dt()
    }
}
