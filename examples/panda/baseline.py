"""The baseline of the Panda example: ProMP on the hand positions, conditioned on the
held-out start, turned into joint commands by PyBullet's inverse kinematics and tracked
by the same computed-torque loop (`physics.py`) as the APCD policies.

ProMP: `movement-primitives`' ProMP (15 weights per dimension) fitted to the training
demonstrations' (x, y), conditioned on the held-out first point (observation variance
(1 mm)²), its mean path the plan. Inverse kinematics: `calculateInverseKinematics` of
PyBullet's Panda for each planned point at z = 0.25 m with the pen pointing down, seeded
with the previous solution. Tracking: the joint acceleration command
`u_t = q̈*_t + K_p (q*_t − q_t) + K_d (q̇*_t − q̇_t)` at the policy's Δt (finite differences
of the IK solutions; K_p = 100 s⁻², K_d = 20 s⁻¹, critically damped at 10 rad/s), held for
the Δt and turned into torques at 1 kHz as for the APCDs.
"""

import numpy as np

#: The pen pointing down: the hand's z axis along −z, a half turn about x (x, y, z, w).
PEN_DOWN = (1.0, 0.0, 0.0, 0.0)
KP, KD = 100.0, 20.0


def promp_plan(train_xy, start_xy, n_weights=15, noise=1e-3**2):
    from movement_primitives.promp import ProMP

    t = np.linspace(0.0, 1.0, train_xy.shape[1])
    pm = ProMP(n_dims=2, n_weights_per_dim=n_weights)
    pm.imitate(np.tile(t, (len(train_xy), 1)), train_xy)
    pm = pm.condition_position(start_xy, y_cov=noise * np.eye(2), t=0.0, t_max=1.0)
    return pm.mean_trajectory(t)


def joint_plan(sim, hand_path, plane_z, start_q):
    """PyBullet's inverse kinematics of each point of `hand_path` (pen down), each seeded
    with the previous solution (the first with `start_q`)."""
    p = sim.p
    q = np.array(start_q, dtype=float)
    out = []
    for xy in hand_path:
        sim.reset(q)
        sol = p.calculateInverseKinematics(
            sim.robot, sim.hand, [xy[0], xy[1], plane_z], PEN_DOWN,
            maxNumIterations=200, residualThreshold=1e-8, physicsClientId=sim.client)
        q = np.array(sol[:7])
        out.append(q)
    return np.array(out)


class Tracker:
    """The computed-torque tracking law of a joint plan, with `mean_action(t, x)` like a
    policy."""

    def __init__(self, q_ref, dt):
        self.q = q_ref
        self.qd = np.gradient(q_ref, dt, axis=0)
        self.qdd = np.gradient(self.qd, dt, axis=0)

    def mean_action(self, t, x):
        n = self.q.shape[1]
        return self.qdd[t] + KP * (self.q[t] - x[:n]) + KD * (self.qd[t] - x[n:])
