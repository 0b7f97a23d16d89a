//! The converged APCDs of `serial_arm` models against the independent dense solvers of
//! `nonlinear_map` (docs/nonlinear.md §9.6, §9.9): the V-APCD's smoothed mean is the MAP
//! of `p(x, u | Z)` (the dense Levenberg–Marquardt minimiser; no random perturbation lowers
//! the exact negative log-posterior; the Laplace evidence, whose Cholesky factor needs a
//! positive definite Gauss–Newton Hessian), and the N-APCD's nominal is the optimum of the
//! deterministic problem, for a small URDF chain (revolute, prismatic, fixed and
//! continuous joints, features position and z axis) and for the shipped Franka Panda at a
//! short horizon; and the iLQR teacher (docs/nonlinear.md §9.7) of the Panda's hand along
//! a path is a stationary point of its objective and the dense minimiser
//! (`nonlinear_ilqr`). The test's own forward kinematics is a product of nalgebra isometries
//! (quaternions from the URDF's `rpy` and from axis–angle), not the library's.

use crate::common;
use crate::nonlinear_ilqr;
use crate::nonlinear_map::{
    check_natural, check_vanilla, gaussian_parts, simulate, Case, Equations,
};

use std::path::{Path, PathBuf};
use std::sync::Arc;

use apcd::nonlinear::{ChainJoint, JointMotion, NonlinearModel, NonlinearParams};
use common::*;
use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};

/// One joint as the test describes it: motion, origin (`xyz`, and its rotation), axis.
#[derive(Clone)]
struct Joint {
    motion: JointMotion,
    xyz: [f64; 3],
    rotation: UnitQuaternion<f64>,
    axis: [f64; 3],
}

/// The test's forward kinematics: `T = Π_j Iso(R_o,j, p_o,j) · M_j(q_j)` with nalgebra's
/// isometries; features the tip's position and its z axis.
fn kinematics(joints: Vec<Joint>, dt: f64) -> Equations {
    let dof = joints
        .iter()
        .filter(|j| j.motion != JointMotion::Fixed)
        .count();
    Equations {
        n: 2 * dof,
        m: dof,
        p: 6,
        f: Box::new(move |x, u| {
            let mut out = vec![0.0; 2 * dof];
            for j in 0..dof {
                out[j] = x[j] + dt * x[dof + j] + dt * dt / 2.0 * u[j];
                out[dof + j] = x[dof + j] + dt * u[j];
            }
            out
        }),
        h: Box::new(move |x, _| {
            let mut pose = Isometry3::identity();
            let mut i = 0;
            for j in &joints {
                pose *= Isometry3::from_parts(Translation3::from(Vector3::from(j.xyz)), j.rotation);
                let axis = Unit::new_normalize(Vector3::from(j.axis));
                match j.motion {
                    JointMotion::Fixed => {}
                    JointMotion::Revolute => {
                        pose *= UnitQuaternion::from_axis_angle(&axis, x[i]);
                        i += 1;
                    }
                    JointMotion::Prismatic => {
                        pose *= Translation3::from(axis.into_inner() * x[i]);
                        i += 1;
                    }
                }
            }
            let z = pose.rotation * Vector3::z();
            let p = pose.translation.vector;
            vec![p[0], p[1], p[2], z[0], z[1], z[2]]
        }),
    }
}

fn joints_of(chain: &[ChainJoint]) -> Vec<Joint> {
    chain
        .iter()
        .map(|j| Joint {
            motion: j.motion,
            xyz: [
                j.origin_translation[0],
                j.origin_translation[1],
                j.origin_translation[2],
            ],
            rotation: UnitQuaternion::from_matrix(&j.origin_rotation),
            axis: [j.axis[0], j.axis[1], j.axis[2]],
        })
        .collect()
}

/// A `serial_arm` case: the library's arm read from `urdf` (chain `base` → `tip`), the
/// test's equations from `joints`, demonstrations of the test's own system driven by
/// `drive` with noise.
#[allow(clippy::too_many_arguments)]
fn case(
    name: &'static str,
    urdf: &Path,
    base: &str,
    tip: &str,
    joints: Vec<Joint>,
    q0: &[f64],
    horizon: usize,
    feature_noise: f64,
    drive: impl Fn(usize) -> Vec<f64>,
) -> Case {
    let dt = 0.05;
    let chain = apcd_formats::urdf::read_urdf(urdf)
        .unwrap()
        .chain(base, tip, urdf)
        .unwrap();
    let arm = apcd::nonlinear::SerialArm::new(
        chain,
        vec![
            apcd::nonlinear::ArmFeature::Position,
            apcd::nonlinear::ArmFeature::AxisZ,
        ],
        dt,
    )
    .unwrap();
    let dof = q0.len();
    let mut mean = q0.to_vec();
    mean.extend(vec![0.0; dof]);
    let mut q = vec![1e-4; dof];
    q.extend(vec![1e-3; dof]);
    let (initial, process_cov, prior, feature_cov) =
        gaussian_parts(2 * dof, dof, 6, mean, q, 4.0, feature_noise);
    let model = NonlinearModel::new(NonlinearParams {
        horizon,
        functions: Arc::new(arm),
        initial,
        process_cov,
        prior,
        feature_cov,
    })
    .unwrap();
    let eq = kinematics(joints, dt);
    let demos = simulate(&model, &eq, 2, 17, drive);
    Case {
        name,
        model,
        eq,
        demos,
    }
}

/// Three movable joints — revolute, prismatic (off-axis), continuous — and two fixed
/// ones, with tilted origins.
const SMALL_URDF: &str = r#"<?xml version="1.0"?>
<robot name="small">
  <link name="base"/><link name="a"/><link name="b"/><link name="c"/><link name="d"/><link name="tool"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="a"/><origin xyz="0 0 0.2" rpy="0 0 0.3"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" velocity="2"/>
  </joint>
  <joint name="j2" type="prismatic">
    <parent link="a"/><child link="b"/><origin xyz="0.1 0 0.05" rpy="0.2 -0.4 0.1"/>
    <axis xyz="1 0.2 0"/><limit lower="-0.5" upper="0.5"/>
  </joint>
  <joint name="j3" type="fixed">
    <parent link="b"/><child link="c"/><origin xyz="0.3 0 0" rpy="0 1.0 0"/>
  </joint>
  <joint name="j4" type="continuous">
    <parent link="c"/><child link="d"/><origin xyz="0 0.1 0.25" rpy="-0.3 0 0.5"/>
    <axis xyz="0 1 0"/>
  </joint>
  <joint name="j5" type="fixed">
    <parent link="d"/><child link="tool"/><origin xyz="0.15 0 0.05" rpy="0 0 0"/>
  </joint>
</robot>"#;

fn small_case() -> (tempfile::TempDir, Case) {
    let dir = tempfile::tempdir().unwrap();
    let urdf = dir.path().join("small.urdf");
    std::fs::write(&urdf, SMALL_URDF).unwrap();
    let j = |motion, xyz, rpy: [f64; 3], axis| Joint {
        motion,
        xyz,
        rotation: UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
        axis,
    };
    let joints = vec![
        j(
            JointMotion::Revolute,
            [0.0, 0.0, 0.2],
            [0.0, 0.0, 0.3],
            [0.0, 0.0, 1.0],
        ),
        j(
            JointMotion::Prismatic,
            [0.1, 0.0, 0.05],
            [0.2, -0.4, 0.1],
            [1.0, 0.2, 0.0],
        ),
        j(
            JointMotion::Fixed,
            [0.3, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [1.0, 0.0, 0.0],
        ),
        j(
            JointMotion::Revolute,
            [0.0, 0.1, 0.25],
            [-0.3, 0.0, 0.5],
            [0.0, 1.0, 0.0],
        ),
        j(
            JointMotion::Fixed,
            [0.15, 0.0, 0.05],
            [0.0; 3],
            [1.0, 0.0, 0.0],
        ),
    ];
    let c = case(
        "small URDF",
        &urdf,
        "base",
        "tool",
        joints,
        &[0.3, 0.1, 0.3],
        10,
        1e-3,
        |t| {
            let s = t as f64 * 0.05;
            (0..3).map(|j| 3.0 * (2.0 * s + j as f64).sin()).collect()
        },
    );
    (dir, c)
}

fn panda_urdf() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples/panda/panda.urdf")
}

fn panda_case() -> Case {
    let urdf = panda_urdf();
    let chain = apcd_formats::urdf::read_urdf(&urdf)
        .unwrap()
        .chain("panda_link0", "panda_hand", &urdf)
        .unwrap();
    // The Panda's ready posture (franka_ros).
    let pi = std::f64::consts::PI;
    let ready = [
        0.0,
        -pi / 4.0,
        0.0,
        -3.0 * pi / 4.0,
        0.0,
        pi / 2.0,
        pi / 4.0,
    ];
    case(
        "Panda",
        &urdf,
        "panda_link0",
        "panda_hand",
        joints_of(&chain),
        &ready,
        6,
        1e-4,
        |t| {
            let s = t as f64 * 0.05;
            (0..7).map(|j| 2.0 * (3.0 * s + j as f64).sin()).collect()
        },
    )
}

#[test]
fn the_test_kinematics_is_the_library_kinematics() {
    // Else the checks below would compare two different problems.
    let (_dir, small) = small_case();
    let mut r = rng(12);
    for c in [small, panda_case()] {
        for _ in 0..20 {
            let x = randv(&mut r, c.eq.n, 1.0);
            let u = randv(&mut r, c.eq.m, 1.0);
            let xi: Vec<f64> = x.iter().chain(u.iter()).copied().collect();
            let mut h = vec![0.0; 6];
            c.model.feature(0, &xi, &mut h).unwrap();
            let want = (c.eq.h)(x.as_slice(), u.as_slice());
            for (a, b) in h.iter().zip(&want) {
                assert!((a - b).abs() < 1e-12, "{}: {a} vs {b}", c.name);
            }
        }
    }
}

#[test]
fn vanilla_small_urdf_chain_is_the_map() {
    check_vanilla(small_case().1);
}

#[test]
fn natural_small_urdf_chain_solves_the_deterministic_problem() {
    check_natural(small_case().1);
}

#[test]
fn vanilla_panda_is_the_map() {
    check_vanilla(panda_case());
}

#[test]
fn natural_panda_solves_the_deterministic_problem() {
    check_natural(panda_case());
}

#[test]
fn ilqr_panda_hand_tracking_is_a_stationary_point_and_the_dense_minimiser() {
    let urdf = panda_urdf();
    let chain = apcd_formats::urdf::read_urdf(&urdf)
        .unwrap()
        .chain("panda_link0", "panda_hand", &urdf)
        .unwrap();
    let dt = 0.05;
    let horizon = 8;
    let arm = apcd::nonlinear::SerialArm::new(
        chain.clone(),
        vec![apcd::nonlinear::ArmFeature::Position],
        dt,
    )
    .unwrap();
    let pi = std::f64::consts::PI;
    let mut x0 = vec![
        0.0,
        -pi / 4.0,
        0.0,
        -3.0 * pi / 4.0,
        0.0,
        pi / 2.0,
        pi / 4.0,
    ];
    x0.extend([0.0; 7]);
    let model = nonlinear_ilqr::model_of(Arc::new(arm), horizon, &x0);
    let own = kinematics(joints_of(&chain), dt);
    let start = (own.h)(&x0, &[]);
    // The hand along a seeded wiggly arc of a few centimetres from where it starts.
    let mut r = rng(31);
    let (a, w) = (randv(&mut r, 3, 0.3), randv(&mut r, 3, 0.05));
    let reference = (0..=horizon)
        .map(|t| {
            let s = t as f64 * dt;
            nalgebra::DVector::from_fn(3, |i, _| {
                start[i] + a[i] * s + w[i] * (6.0 * s + i as f64).sin() - w[i] * (i as f64).sin()
            })
        })
        .collect();
    let cost = apcd::nonlinear::TrackingCost::new(
        reference,
        nalgebra::DMatrix::identity(3, 3) * 400.0,
        nalgebra::DMatrix::identity(7, 7) * 0.05,
    )
    .unwrap();
    let (f, h) = (own.f, own.h);
    let eq = nonlinear_ilqr::Equations {
        n: 14,
        m: 7,
        x0,
        f,
        h: Box::new(move |x, u| h(x, u)[..3].to_vec()),
    };
    nonlinear_ilqr::check_stationary("Panda", (model, eq, cost));
}
