//! Joint-limit violations of a serial arm's states (docs/nonlinear.md §9.11): counted and
//! reported, never clipped.

use super::serial_arm::SerialArm;

/// The largest violation of one kind of limit.
#[derive(Debug, Clone, PartialEq)]
pub struct WorstViolation {
    /// The movable joint's index in `q` (0-based).
    pub joint: usize,
    /// Its name in the URDF.
    pub name: String,
    /// The step `t` (0-based).
    pub step: usize,
    /// How far beyond the limit: `lower − q` or `q − upper` (rad or m), `|q̇| − v_max`
    /// (rad/s or m/s).
    pub excess: f64,
}

/// The joint-limit violations of one path `x_0..x_T` of a serial arm, or of several
/// ([`LimitViolations::add`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LimitViolations {
    /// The steps with at least one joint outside a limit (summed over paths).
    pub steps: usize,
    /// The `(step, joint)` pairs with `q` outside `[lower, upper]`.
    pub position: usize,
    /// The `(step, joint)` pairs with `|q̇|` above the velocity limit.
    pub velocity: usize,
    /// The largest position excess, if any.
    pub worst_position: Option<WorstViolation>,
    /// The largest velocity excess, if any.
    pub worst_velocity: Option<WorstViolation>,
}

fn keep_worst(slot: &mut Option<WorstViolation>, candidate: Option<WorstViolation>) {
    if let Some(c) = candidate {
        if slot.as_ref().is_none_or(|w| c.excess > w.excess) {
            *slot = Some(c);
        }
    }
}

impl LimitViolations {
    /// Whether nothing was outside a limit.
    pub fn is_empty(&self) -> bool {
        self.position == 0 && self.velocity == 0
    }

    /// The counts of `self` and `other` summed, the worst of both kept (the first of
    /// equals).
    pub fn add(&mut self, other: &LimitViolations) {
        self.steps += other.steps;
        self.position += other.position;
        self.velocity += other.velocity;
        keep_worst(&mut self.worst_position, other.worst_position.clone());
        keep_worst(&mut self.worst_velocity, other.worst_velocity.clone());
    }
}

impl SerialArm {
    /// Whether any movable joint has a position or velocity limit.
    pub fn has_limits(&self) -> bool {
        self.movable_joints()
            .any(|j| j.limits.is_some() || j.velocity_limit.is_some())
    }

    /// The joint-limit violations of the states `x_t = (q_t, q̇_t)` (each of length `2n`)
    /// of one path (docs/nonlinear.md §9.11): for every step and movable joint `j` with
    /// limits, `q_j < lower_j` or `q_j > upper_j` is a position violation of excess
    /// `lower_j − q_j` or `q_j − upper_j`, and `|q̇_j| > v_j` a velocity violation of excess
    /// `|q̇_j| − v_j`; a step counts once however many joints it violates. Nothing is
    /// clipped. A non-finite entry counts as a violation of infinite excess.
    ///
    /// # Panics
    /// If a state is shorter than `2n`.
    pub fn limit_violations<'a>(
        &self,
        states: impl IntoIterator<Item = &'a [f64]>,
    ) -> LimitViolations {
        let n = self.dof();
        let mut out = LimitViolations::default();
        for (t, x) in states.into_iter().enumerate() {
            let (q, qd) = (&x[..n], &x[n..2 * n]);
            let mut any = false;
            for (j, joint) in self.movable_joints().enumerate() {
                let worst = |excess: f64| WorstViolation {
                    joint: j,
                    name: joint.name.clone(),
                    step: t,
                    excess,
                };
                if let Some([lo, hi]) = joint.limits {
                    let excess = if q[j].is_nan() {
                        f64::INFINITY
                    } else {
                        (lo - q[j]).max(q[j] - hi)
                    };
                    if excess > 0.0 {
                        out.position += 1;
                        any = true;
                        keep_worst(&mut out.worst_position, Some(worst(excess)));
                    }
                }
                if let Some(v) = joint.velocity_limit {
                    let excess = if qd[j].is_nan() {
                        f64::INFINITY
                    } else {
                        qd[j].abs() - v
                    };
                    if excess > 0.0 {
                        out.velocity += 1;
                        any = true;
                        keep_worst(&mut out.worst_velocity, Some(worst(excess)));
                    }
                }
            }
            out.steps += usize::from(any);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::super::serial_arm::{ArmFeature, ChainJoint, JointMotion, SerialArm};
    use nalgebra::{Matrix3, Vector3};

    fn joint(name: &str, limits: Option<[f64; 2]>, velocity: Option<f64>) -> ChainJoint {
        ChainJoint {
            name: name.into(),
            motion: JointMotion::Revolute,
            origin_rotation: Matrix3::identity(),
            origin_translation: Vector3::new(0.0, 0.0, 0.1),
            axis: Vector3::z(),
            limits,
            velocity_limit: velocity,
        }
    }

    #[test]
    fn a_posture_driven_past_a_limit_is_counted_with_its_joint_and_excess() {
        let arm = SerialArm::new(
            vec![
                joint("a", Some([-1.0, 1.0]), Some(2.0)),
                joint("free", None, None),
                joint("c", Some([0.0, 0.5]), None),
            ],
            vec![ArmFeature::Position],
            0.1,
        )
        .unwrap();
        assert!(arm.has_limits());
        // (q_a, q_free, q_c, q̇_a, q̇_free, q̇_c) per step.
        let states: Vec<Vec<f64>> = vec![
            vec![0.0, 9.0, 0.2, 1.0, 50.0, 9.0], // inside (free and c have no velocity limit)
            vec![1.25, 0.0, 0.2, -2.5, 0.0, 0.0], // a past upper by 0.25, |q̇_a| past by 0.5
            vec![0.0, 0.0, -0.1, 0.0, 0.0, 0.0], // c below lower by 0.1
            vec![-1.5, 0.0, 0.7, 0.0, 0.0, 0.0], // a by 0.5, c by 0.2
        ];
        let v = arm.limit_violations(states.iter().map(|x| x.as_slice()));
        assert_eq!((v.steps, v.position, v.velocity), (3, 4, 1));
        let w = v.worst_position.clone().unwrap();
        assert_eq!((w.joint, w.name.as_str(), w.step), (0, "a", 3));
        assert!((w.excess - 0.5).abs() < 1e-15);
        let w = v.worst_velocity.clone().unwrap();
        assert_eq!((w.joint, w.step), (0, 1));
        assert!((w.excess - 0.5).abs() < 1e-15);
        // Exactly at a limit is inside.
        let at = [vec![1.0, 0.0, 0.5, 2.0, 0.0, 0.0]];
        assert!(arm
            .limit_violations(at.iter().map(|x| x.as_slice()))
            .is_empty());
        // Summing two paths adds the counts and keeps the worst.
        let mut total = v.clone();
        total.add(&v);
        assert_eq!((total.steps, total.position, total.velocity), (6, 8, 2));
        assert_eq!(total.worst_position, v.worst_position);
    }
}
