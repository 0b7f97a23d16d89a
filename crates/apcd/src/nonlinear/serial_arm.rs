//! A serial chain of revolute, prismatic and fixed joints — a robot arm as its URDF
//! describes it — as a nonlinear model's functions (docs/nonlinear.md §9.9).

use nalgebra::{DMatrix, Matrix3, Vector3};

use super::model::ModelFunctions;
use crate::error::{Error, Result};

/// How a joint moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointMotion {
    /// A rotation by `q` about the joint's axis (URDF `revolute` and `continuous`).
    Revolute,
    /// A translation by `q` along the joint's axis (URDF `prismatic`).
    Prismatic,
    /// No motion (URDF `fixed`): the joint is only its origin transform and has no `q`.
    Fixed,
}

/// One joint of a chain, in the frame of its parent link: the fixed transform
/// `(R_o, p_o)` from the parent link's frame to the joint's frame (URDF `<origin>`), then
/// the joint's motion along or about `axis` (a unit vector in the joint's frame).
#[derive(Debug, Clone, PartialEq)]
pub struct ChainJoint {
    /// The joint's name (for messages and reports).
    pub name: String,
    /// How it moves.
    pub motion: JointMotion,
    /// `R_o`, a rotation matrix.
    pub origin_rotation: Matrix3<f64>,
    /// `p_o`.
    pub origin_translation: Vector3<f64>,
    /// The axis (normalised by [`SerialArm::new`]; unused for a fixed joint).
    pub axis: Vector3<f64>,
    /// `[lower, upper]` of `q`, if the joint has limits (reported, never enforced).
    pub limits: Option<[f64; 2]>,
    /// The largest `|q̇|`, if the joint has a velocity limit (URDF `<limit velocity>`;
    /// reported, never enforced).
    pub velocity_limit: Option<f64>,
}

/// A feature block of a serial arm's `h(x)`, in the base frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmFeature {
    /// The tip frame's origin (3 numbers).
    Position,
    /// The tip frame's z axis, the third column of its rotation (3 numbers): e.g. keep a
    /// pen pointing down.
    AxisZ,
    /// The joint positions `q` themselves (`n` numbers): for priors on posture.
    Joints,
}

impl ArmFeature {
    /// The name in a model file's `"features"` list.
    pub fn name(self) -> &'static str {
        match self {
            ArmFeature::Position => "position",
            ArmFeature::AxisZ => "axis_z",
            ArmFeature::Joints => "joints",
        }
    }

    /// The feature of a model file's name.
    pub fn parse(name: &str) -> Option<Self> {
        [ArmFeature::Position, ArmFeature::AxisZ, ArmFeature::Joints]
            .into_iter()
            .find(|f| f.name() == name)
    }
}

/// `R = R_z(yaw) R_y(pitch) R_x(roll)`, the rotation of URDF's `rpy` (fixed axes x, y, z).
pub fn rotation_from_rpy(roll: f64, pitch: f64, yaw: f64) -> Matrix3<f64> {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    Matrix3::new(
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    )
}

/// `exp(θ [a]×) = I + sin θ [a]× + (1 − cos θ) [a]×²` for a unit axis `a` (Rodrigues).
fn axis_angle(a: &Vector3<f64>, theta: f64) -> Matrix3<f64> {
    let k = a.cross_matrix();
    let (s, c) = theta.sin_cos();
    Matrix3::identity() + k * s + k * k * (1.0 - c)
}

/// A serial arm: the chain of joints from the base link to the tip link, `n` of them
/// movable; state `x = (q, q̇)` (`2n`), action `u = q̈` (`n`), the double integrator of
/// [`super::PlanarArm`] per joint,
///
/// `q_{t+1} = q_t + Δt q̇_t + ½Δt² u_t`,  `q̇_{t+1} = q̇_t + Δt u_t`,
///
/// and features the blocks of `features` in order: the tip's position, its z axis, `q`
/// (docs/nonlinear.md §9.9).
#[derive(Debug, Clone, PartialEq)]
pub struct SerialArm {
    joints: Vec<ChainJoint>,
    features: Vec<ArmFeature>,
    dt: f64,
    dof: usize,
}

/// The pose of the tip and, per movable joint, its axis and origin in the base frame.
struct Pose {
    rotation: Matrix3<f64>,
    position: Vector3<f64>,
    /// `(motion, a_j, o_j)` per movable joint, in chain order.
    axes: Vec<(JointMotion, Vector3<f64>, Vector3<f64>)>,
}

impl SerialArm {
    /// The arm of `joints` (base to tip), with feature blocks `features` and time step
    /// `dt`. Each axis is normalised.
    ///
    /// # Errors
    /// [`Error::Invalid`] naming the joint (`"joint <name>"`), `"features"` or `"dt"`: no
    /// movable joint, a non-finite origin, an origin rotation that is not a rotation
    /// (`RᵀR ≠ I` or `det R ≠ 1` beyond 10⁻⁶), a zero or non-finite axis of a movable
    /// joint, limits that are not finite with `lower ≤ upper`, a velocity limit that is
    /// not finite and non-negative; no features or one listed
    /// twice; `dt` not positive and finite.
    pub fn new(joints: Vec<ChainJoint>, features: Vec<ArmFeature>, dt: f64) -> Result<Self> {
        let bad = |what: String, message: String| Error::Invalid {
            what,
            step: None,
            message,
        };
        if !(dt.is_finite() && dt > 0.0) {
            return Err(bad("dt".into(), "must be positive and finite".into()));
        }
        if features.is_empty() {
            return Err(bad(
                "features".into(),
                "at least one feature is needed".into(),
            ));
        }
        for (i, f) in features.iter().enumerate() {
            if features[..i].contains(f) {
                return Err(bad(
                    "features".into(),
                    format!("\"{}\" is listed twice", f.name()),
                ));
            }
        }
        let mut joints = joints;
        for j in &mut joints {
            let what = || format!("joint {}", j.name);
            let r = &j.origin_rotation;
            if r.iter()
                .chain(j.origin_translation.iter())
                .any(|v| !v.is_finite())
            {
                return Err(bad(what(), "its origin is not finite".into()));
            }
            let orthogonality = (r.transpose() * r - Matrix3::identity()).amax();
            if orthogonality > 1e-6 || (r.determinant() - 1.0).abs() > 1e-6 {
                return Err(bad(
                    what(),
                    "its origin's rotation is not a rotation".into(),
                ));
            }
            if j.motion != JointMotion::Fixed {
                let norm = j.axis.norm();
                if !(norm.is_finite() && norm > 0.0) {
                    return Err(bad(what(), "its axis is zero or not finite".into()));
                }
                j.axis /= norm;
            }
            if let Some(v) = j.velocity_limit {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(bad(
                        what(),
                        format!("its velocity limit {v} is not finite and non-negative"),
                    ));
                }
            }
            if let Some([lo, hi]) = j.limits {
                if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                    return Err(bad(
                        what(),
                        format!("its limits [{lo}, {hi}] are not finite with lower ≤ upper"),
                    ));
                }
            }
        }
        let dof = joints
            .iter()
            .filter(|j| j.motion != JointMotion::Fixed)
            .count();
        if dof == 0 {
            return Err(bad(
                "joints".into(),
                "the chain has no revolute, continuous or prismatic joint".into(),
            ));
        }
        Ok(Self {
            joints,
            features,
            dt,
            dof,
        })
    }

    /// The chain's joints, base to tip (fixed ones included).
    pub fn joints(&self) -> &[ChainJoint] {
        &self.joints
    }

    /// The movable joints, in the order of `q`.
    pub fn movable_joints(&self) -> impl Iterator<Item = &ChainJoint> {
        self.joints
            .iter()
            .filter(|j| j.motion != JointMotion::Fixed)
    }

    /// The feature blocks.
    pub fn features(&self) -> &[ArmFeature] {
        &self.features
    }

    /// `n`, the number of movable joints.
    pub fn dof(&self) -> usize {
        self.dof
    }

    /// `Δt`.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// The tip's pose for joint positions `q` (length `n`): `(R, p)` with
    /// `T_tip = Π_j [R_{o,j}, p_{o,j}] M_j(q_j)` over the chain, `M_j` the rotation
    /// `exp(q_j [a_j]×)` of a revolute joint, the translation `q_j a_j` of a prismatic one,
    /// the identity for a fixed one.
    pub fn tip_pose(&self, q: &[f64]) -> (Matrix3<f64>, Vector3<f64>) {
        let pose = self.pose(q);
        (pose.rotation, pose.position)
    }

    /// The pose of every frame along the chain, accumulated base to tip.
    fn pose(&self, q: &[f64]) -> Pose {
        let mut rotation = Matrix3::identity();
        let mut position = Vector3::zeros();
        let mut axes = Vec::with_capacity(self.dof);
        let mut i = 0;
        for j in &self.joints {
            position += rotation * j.origin_translation;
            rotation *= j.origin_rotation;
            match j.motion {
                JointMotion::Fixed => {}
                JointMotion::Revolute => {
                    axes.push((j.motion, rotation * j.axis, position));
                    rotation *= axis_angle(&j.axis, q[i]);
                    i += 1;
                }
                JointMotion::Prismatic => {
                    let a = rotation * j.axis;
                    axes.push((j.motion, a, position));
                    position += a * q[i];
                    i += 1;
                }
            }
        }
        Pose {
            rotation,
            position,
            axes,
        }
    }

    /// The number of numbers of one feature block.
    fn block_len(&self, f: ArmFeature) -> usize {
        match f {
            ArmFeature::Position | ArmFeature::AxisZ => 3,
            ArmFeature::Joints => self.dof,
        }
    }
}

impl ModelFunctions for SerialArm {
    fn state_dim(&self) -> usize {
        2 * self.dof
    }

    fn action_dim(&self) -> usize {
        self.dof
    }

    fn feature_dim(&self) -> usize {
        self.features.iter().map(|&f| self.block_len(f)).sum()
    }

    fn transition(&self, _t: usize, x: &[f64], u: &[f64], out: &mut [f64]) {
        let (n, dt) = (self.dof, self.dt);
        for j in 0..n {
            out[j] = x[j] + dt * x[n + j] + 0.5 * dt * dt * u[j];
            out[n + j] = x[n + j] + dt * u[j];
        }
    }

    fn feature(&self, _t: usize, x: &[f64], _u: &[f64], out: &mut [f64]) {
        let q = &x[..self.dof];
        let pose = self.pose(q);
        let mut k = 0;
        for &f in &self.features {
            match f {
                ArmFeature::Position => out[k..k + 3].copy_from_slice(pose.position.as_slice()),
                ArmFeature::AxisZ => {
                    out[k..k + 3].copy_from_slice(pose.rotation.column(2).as_slice())
                }
                ArmFeature::Joints => out[k..k + self.dof].copy_from_slice(q),
            }
            k += self.block_len(f);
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
        let (n, dt) = (self.dof, self.dt);
        jac.fill(0.0);
        for j in 0..n {
            jac[(j, j)] = 1.0;
            jac[(j, n + j)] = dt;
            jac[(j, 2 * n + j)] = 0.5 * dt * dt;
            jac[(n + j, n + j)] = 1.0;
            jac[(n + j, 2 * n + j)] = dt;
        }
        true
    }

    /// The geometric Jacobian: for movable joint `j` with axis `a_j` and origin `o_j` in
    /// the base frame, `∂p/∂q_j = a_j × (p − o_j)` and `∂z/∂q_j = a_j × z` for a revolute
    /// joint, `∂p/∂q_j = a_j` and `∂z/∂q_j = 0` for a prismatic one; `∂q/∂q = I`; zero for
    /// `q̇` and `u` (docs/nonlinear.md §9.9).
    fn feature_jacobian(&self, _t: usize, x: &[f64], _u: &[f64], jac: &mut DMatrix<f64>) -> bool {
        let pose = self.pose(&x[..self.dof]);
        let z = pose.rotation.column(2).into_owned();
        jac.fill(0.0);
        let mut k = 0;
        for &f in &self.features {
            for (j, (motion, a, o)) in pose.axes.iter().enumerate() {
                let col = match (f, motion) {
                    (ArmFeature::Position, JointMotion::Revolute) => a.cross(&(pose.position - o)),
                    (ArmFeature::Position, _) => *a,
                    (ArmFeature::AxisZ, JointMotion::Revolute) => a.cross(&z),
                    (ArmFeature::AxisZ, _) => Vector3::zeros(),
                    (ArmFeature::Joints, _) => {
                        jac[(k + j, j)] = 1.0;
                        continue;
                    }
                };
                for r in 0..3 {
                    jac[(k + r, j)] = col[r];
                }
            }
            k += self.block_len(f);
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nonlinear::{jacobian_error, PlanarArm};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn joint(motion: JointMotion, r: Matrix3<f64>, p: [f64; 3], axis: [f64; 3]) -> ChainJoint {
        ChainJoint {
            name: "j".into(),
            motion,
            origin_rotation: r,
            origin_translation: Vector3::from(p),
            axis: Vector3::from(axis),
            limits: None,
            velocity_limit: None,
        }
    }

    /// A random chain of revolute, prismatic and fixed joints with random origins.
    fn random_arm(rng: &mut ChaCha8Rng, features: Vec<ArmFeature>) -> SerialArm {
        let mut joints = Vec::new();
        for i in 0..7 {
            let motion = match i % 4 {
                0 | 1 => JointMotion::Revolute,
                2 => JointMotion::Prismatic,
                _ => JointMotion::Fixed,
            };
            let mut u = || rng.random_range(-1.0..1.0);
            let r = rotation_from_rpy(3.0 * u(), 1.5 * u(), 3.0 * u());
            joints.push(joint(motion, r, [u(), u(), u()], [u(), u(), u()]));
        }
        SerialArm::new(joints, features, 0.01).unwrap()
    }

    #[test]
    fn a_planar_chain_is_the_planar_arm() {
        // Two revolute joints about z, the second 1.0 along x from the first, the tip 0.8
        // further: the hand of PlanarArm with links (1.0, 0.8) — an independent formula.
        let id = Matrix3::identity();
        let joints = vec![
            joint(JointMotion::Revolute, id, [0.3, -0.2, 0.0], [0.0, 0.0, 2.0]),
            joint(JointMotion::Revolute, id, [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
            joint(JointMotion::Fixed, id, [0.8, 0.0, 0.0], [0.0, 0.0, 0.0]),
        ];
        let arm = SerialArm::new(joints, vec![ArmFeature::Position], 0.01).unwrap();
        let planar = PlanarArm::new(vec![1.0, 0.8], [0.3, -0.2], 0.01).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..100 {
            let q = [rng.random_range(-4.0..4.0), rng.random_range(-4.0..4.0)];
            let (_, p) = arm.tip_pose(&q);
            let h = planar.hand(&q);
            assert!((p[0] - h[0]).abs() < 1e-12 && (p[1] - h[1]).abs() < 1e-12);
            assert!(p[2].abs() < 1e-15);
        }
    }

    #[test]
    fn rpy_is_yaw_pitch_roll_about_fixed_axes() {
        // R_z(y) R_y(p) R_x(r) from the three elementary rotations (Rodrigues).
        let (r, p, y) = (0.3, -1.1, 2.5);
        let want = axis_angle(&Vector3::z(), y)
            * axis_angle(&Vector3::y(), p)
            * axis_angle(&Vector3::x(), r);
        assert!((rotation_from_rpy(r, p, y) - want).amax() < 1e-15);
    }

    #[test]
    fn analytic_jacobians_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let features = vec![ArmFeature::Position, ArmFeature::AxisZ, ArmFeature::Joints];
        for _ in 0..20 {
            let arm = random_arm(&mut rng, features.clone());
            let n = arm.dof();
            let x: Vec<f64> = (0..2 * n).map(|_| rng.random_range(-2.0..2.0)).collect();
            let u: Vec<f64> = (0..n).map(|_| rng.random_range(-2.0..2.0)).collect();
            let (ef, eh) = jacobian_error(&arm, 0, &x, &u).unwrap();
            let (ef, eh) = (ef.unwrap(), eh.unwrap());
            assert!(ef < 1e-8 && eh < 1e-7, "{ef} {eh}");
        }
    }

    #[test]
    fn the_tip_axis_is_a_unit_vector_and_joints_are_q() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let arm = random_arm(&mut rng, vec![ArmFeature::Joints, ArmFeature::AxisZ]);
        let n = arm.dof();
        let x: Vec<f64> = (0..2 * n).map(|_| rng.random_range(-2.0..2.0)).collect();
        let mut out = vec![0.0; arm.feature_dim()];
        arm.feature(0, &x, &[], &mut out);
        assert_eq!(&out[..n], &x[..n]);
        let z = Vector3::new(out[n], out[n + 1], out[n + 2]);
        assert!((z.norm() - 1.0).abs() < 1e-14);
    }

    #[test]
    fn invalid_chains_name_the_joint() {
        let id = Matrix3::identity();
        let e = SerialArm::new(
            vec![joint(JointMotion::Revolute, id, [0.0; 3], [0.0; 3])],
            vec![ArmFeature::Position],
            0.01,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("joint j") && e.contains("axis"), "{e}");
        let e = SerialArm::new(
            vec![joint(JointMotion::Fixed, id, [0.0; 3], [0.0; 3])],
            vec![ArmFeature::Position],
            0.01,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("no revolute"), "{e}");
        let e = SerialArm::new(
            vec![joint(
                JointMotion::Revolute,
                2.0 * id,
                [0.0; 3],
                [1.0, 0.0, 0.0],
            )],
            vec![ArmFeature::Position],
            0.01,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("not a rotation"), "{e}");
        let e = SerialArm::new(
            vec![joint(JointMotion::Revolute, id, [0.0; 3], [1.0, 0.0, 0.0])],
            vec![ArmFeature::Position, ArmFeature::Position],
            0.01,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("twice"), "{e}");
    }
}
