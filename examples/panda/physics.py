"""Executing a learned joint-space policy on the Franka Panda in a physics engine
(PyBullet's rigid-body dynamics, docs/nonlinear.md §9.9): computed torque at 1 kHz.

At each policy step t (every Δt = 0.05 s) the policy's mean joint acceleration
u_t = π_t(x_t) is computed from the *measured* state x_t = (q, q̇) of the simulated arm,
then held for the Δt / 1 ms = 50 simulation steps, at each of which the joint torques are
the inverse dynamics τ = M(q) u_t + C(q, q̇) q̇ + g(q) of the current state
(`calculateInverseDynamics`; the fingers held at 0). PyBullet's own joint motors are
switched off (velocity control with zero force) so that only these torques act.
"""

import numpy as np

#: PyBullet's default physics step, 1 kHz.
SIM_DT = 1.0 / 1000.0


class PandaSim:
    """The Panda of `pybullet_data/franka_panda/panda.urdf` on a fixed base, in a
    direct (headless) physics client of its own."""

    def __init__(self):
        import pybullet as p
        import pybullet_data

        self.p = p
        self.client = p.connect(p.DIRECT)
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        p.setGravity(0, 0, -9.81, physicsClientId=self.client)
        p.setTimeStep(SIM_DT, physicsClientId=self.client)
        self.robot = p.loadURDF("franka_panda/panda.urdf", useFixedBase=True,
                                flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=self.client)
        names = [p.getJointInfo(self.robot, j, physicsClientId=self.client)[1].decode()
                 for j in range(p.getNumJoints(self.robot, physicsClientId=self.client))]
        self.arm = [names.index(f"panda_joint{i}") for i in range(1, 8)]
        self.fingers = [names.index("panda_finger_joint1"), names.index("panda_finger_joint2")]
        self.movable = self.arm + self.fingers  # the order of calculateInverseDynamics
        self.hand = names.index("panda_hand_joint")  # the link of panda_hand
        p.setJointMotorControlArray(self.robot, self.movable, p.VELOCITY_CONTROL,
                                    forces=[0.0] * len(self.movable), physicsClientId=self.client)

    def close(self):
        self.p.disconnect(self.client)

    def reset(self, q):
        for j, v in zip(self.arm, q):
            self.p.resetJointState(self.robot, j, v, 0.0, physicsClientId=self.client)
        for j in self.fingers:
            self.p.resetJointState(self.robot, j, 0.0, 0.0, physicsClientId=self.client)

    def state(self):
        s = self.p.getJointStates(self.robot, self.arm, physicsClientId=self.client)
        return np.array([x[0] for x in s]), np.array([x[1] for x in s])

    def hand_position(self):
        return np.array(self.p.getLinkState(self.robot, self.hand, computeForwardKinematics=True,
                                            physicsClientId=self.client)[4])

    def step(self, acceleration):
        """One 1 ms step under the computed torque of `acceleration` (7 joints)."""
        q, qd = self.state()
        fq, fqd = [0.0, 0.0], [0.0, 0.0]
        tau = self.p.calculateInverseDynamics(
            self.robot, list(q) + fq, list(qd) + fqd, list(acceleration) + [0.0, 0.0],
            physicsClientId=self.client)
        self.p.setJointMotorControlArray(self.robot, self.movable, self.p.TORQUE_CONTROL,
                                         forces=list(tau), physicsClientId=self.client)
        self.p.stepSimulation(physicsClientId=self.client)


def execute(policy, start_q, horizon, dt, sim=None):
    """Runs `policy` (its `mean_action(t, x)`) on the simulated Panda from (start_q, 0):
    returns the states (horizon + 1, 14) and hand positions (horizon + 1, 3) measured at
    the policy steps."""
    own = sim is None
    sim = sim or PandaSim()
    try:
        sim.reset(start_q)
        substeps = int(round(dt / SIM_DT))
        states, hands = [], []
        for t in range(horizon + 1):
            q, qd = sim.state()
            x = np.concatenate([q, qd])
            states.append(x)
            hands.append(sim.hand_position())
            if t == horizon:
                break
            u = policy.mean_action(t, x)
            for _ in range(substeps):
                sim.step(u)
        return np.array(states), np.array(hands)
    finally:
        if own:
            sim.close()
