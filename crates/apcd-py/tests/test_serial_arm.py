"""apcd.SerialArm (docs/nonlinear.md §9.9): the Franka Panda from its URDF, its forward
kinematics and Jacobians against Pinocchio (an independent implementation), batched over
leading axes and any memory layout; model files; errors naming the URDF element."""

import json

import numpy as np
import pinocchio as pin
import pytest

import apcd

from conftest import EXAMPLES, run_cli

URDF = EXAMPLES / "panda" / "panda.urdf"
N = 7


def panda(features=("position", "axis_z", "joints"), horizon=4, tip="panda_hand"):
    return apcd.SerialArm(
        urdf=URDF, base_link="panda_link0", tip_link=tip, features=list(features),
        horizon=horizon, dt=0.05, initial_mean=np.zeros(2 * N),
        initial_cov=1e-4 * np.eye(2 * N), process_cov=1e-6 * np.eye(2 * N),
        prior_S=np.eye(N), feature_cov=1e-4 * np.eye(3 * len(features) + (N - 3) * ("joints" in features)))


@pytest.fixture(scope="module")
def reference():
    """Pinocchio's model of the same URDF (it also has the two finger joints, which
    follow the hand and do not move it: set to 0)."""
    model = pin.buildModelFromUrdf(str(URDF))
    return model, model.createData(), model.getFrameId("panda_hand")


def pin_pose_and_jacobian(reference, q):
    model, data, frame = reference
    qq = np.concatenate([q, np.zeros(model.nq - N)])
    pin.framesForwardKinematics(model, data, qq)
    pin.computeJointJacobians(model, data, qq)
    pose = data.oMf[frame]
    jac = pin.getFrameJacobian(model, data, frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:, :N]
    return pose.rotation.copy(), pose.translation.copy(), jac


def random_q(rng, arm, size):
    lo, hi = arm.joint_limits.T
    return rng.uniform(lo, hi, size=size + (N,))


def test_the_panda_chain_is_read_from_its_urdf():
    arm = panda()
    assert arm.kind == "serial_arm"
    assert arm.joint_names == [f"panda_joint{i}" for i in range(1, 8)]
    assert arm.state_dim == 14 and arm.action_dim == 7 and arm.feature_dim == 13
    assert arm.joint_limits[3].tolist() == [-3.1416, 0.0]
    # <limit velocity> of examples/panda/panda.urdf (2.175 rad/s for joints 1-4, 2.61 for 5-7).
    assert arm.velocity_limits.tolist() == [2.175] * 4 + [2.61] * 3
    assert arm.features == ["position", "axis_z", "joints"]


def test_forward_kinematics_and_jacobians_match_pinocchio(reference):
    arm = panda()
    rng = np.random.default_rng(7)
    qs = random_q(rng, arm, (200,))
    h = arm.forward_kinematics(qs)
    jac = arm.jacobian(qs)
    rot, pos = arm.tip_pose(qs)
    assert h.shape == (200, 13) and jac.shape == (200, 13, 7)
    for i, q in enumerate(qs):
        r, p, j6 = pin_pose_and_jacobian(reference, q)
        np.testing.assert_allclose(pos[i], p, rtol=0, atol=1e-12)
        np.testing.assert_allclose(rot[i], r, rtol=0, atol=1e-12)
        np.testing.assert_allclose(h[i, :3], p, rtol=0, atol=1e-12)
        np.testing.assert_allclose(h[i, 3:6], r[:, 2], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(h[i, 6:], q)
        # ∂p/∂q is Pinocchio's linear part; ∂z/∂q = ω_j × z from its angular part.
        np.testing.assert_allclose(jac[i, :3], j6[:3], rtol=0, atol=1e-12)
        dz = np.cross(j6[3:].T, r[:, 2]).T
        np.testing.assert_allclose(jac[i, 3:6], dz, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(jac[i, 6:], np.eye(N))


def test_a_tip_before_the_hand_and_the_model_features(reference):
    # The chain to panda_link7 (the flange without the fixed hand joints): against the
    # joint frame in Pinocchio; and the model's feature() is forward_kinematics.
    arm = panda(features=("position",), tip="panda_link7")
    model, data, _ = reference
    q = random_q(np.random.default_rng(1), arm, ())
    pin.forwardKinematics(model, data, np.concatenate([q, np.zeros(model.nq - N)]))
    np.testing.assert_allclose(
        arm.forward_kinematics(q), data.oMi[model.getJointId("panda_joint7")].translation,
        rtol=0, atol=1e-12)
    np.testing.assert_array_equal(arm.feature(0, np.concatenate([q, np.ones(N)]), np.ones(N)),
                                  arm.forward_kinematics(q))


def test_batches_and_layouts_give_the_same_numbers():
    arm = panda()
    q = random_q(np.random.default_rng(3), arm, (4, 5))
    want = arm.jacobian(np.ascontiguousarray(q))
    assert want.shape == (4, 5, 13, 7)
    for layout in (np.asfortranarray(q), q[::-1][::-1], np.swapaxes(np.swapaxes(q, 0, 1).copy(), 0, 1)):
        np.testing.assert_array_equal(arm.jacobian(layout), want)
    np.testing.assert_array_equal(arm.forward_kinematics(q[1, 2]), arm.forward_kinematics(q)[1, 2])


def test_bad_inputs_are_errors(tmp_path):
    arm = panda()
    with pytest.raises(ValueError, match=r"q: expected shape \(\.\.\., 7\)"):
        arm.forward_kinematics(np.zeros(6))
    with pytest.raises(ValueError, match="not a finite number"):
        arm.jacobian(np.full(7, np.nan))
    with pytest.raises(ValueError, match="unknown feature \"orientation\""):
        panda(features=("orientation",))
    with pytest.raises(apcd.ModelError, match="link hand: the tip_link is not a <link>"):
        panda(tip="hand")
    with pytest.raises(apcd.ModelError, match="joint panda_finger_joint1"):
        text = URDF.read_text().replace('<joint name="panda_finger_joint1" type="prismatic">',
                                        '<joint name="panda_finger_joint1" type="floating">')
        (tmp_path / "p.urdf").write_text(text)
        apcd.SerialArm(urdf=tmp_path / "p.urdf", base_link="panda_link0",
                       tip_link="panda_leftfinger", horizon=2, dt=0.05,
                       initial_mean=np.zeros(16), initial_cov=np.eye(16),
                       process_cov=np.eye(16), prior_S=np.eye(8), feature_cov=np.eye(3))


def test_model_files_round_trip_and_resolve_the_urdf_beside_them(tmp_path, apcd_bin):
    arm = panda(features=("position", "axis_z"))
    (tmp_path / "sub").mkdir()
    text = json.loads(arm.to_json())
    assert text["kind"] == "serial_arm" and text["features"] == ["position", "axis_z"]
    # A model file with the URDF path relative to it, read by Python and by the command.
    (tmp_path / "sub" / "panda.urdf").write_text(URDF.read_text())
    text["urdf"] = "panda.urdf"
    (tmp_path / "sub" / "model.json").write_text(json.dumps(text))
    loaded = apcd.load_model(tmp_path / "sub" / "model.json")
    assert isinstance(loaded, apcd.SerialArm)
    q = np.linspace(-0.5, 0.5, 7)
    np.testing.assert_array_equal(loaded.forward_kinematics(q), arm.forward_kinematics(q))
    loaded.save(tmp_path / "copy.json")  # elsewhere: the URDF path is absolute
    again = apcd.load_model(tmp_path / "copy.json")
    np.testing.assert_array_equal(again.jacobian(q), arm.jacobian(q))
    # apcd learn reads the kind (a few steps of demonstrated hand positions).
    demos = {"sequences": [[arm.forward_kinematics(q * s).tolist() for s in np.linspace(0, 1, 5)]]}
    (tmp_path / "sub" / "demos.json").write_text(json.dumps(demos))
    out = run_cli(apcd_bin, "learn", "--model", tmp_path / "sub" / "model.json",
                  "--demos", tmp_path / "sub" / "demos.json", "--method", "natural",
                  "--out", tmp_path / "p.json")
    assert "natural APCD (nonlinear), horizon 4" in out.stderr, out.stderr


def test_a_learned_policy_runs_the_same_on_pybullets_panda():
    """The N-APCD of a short hand motion, executed on PyBullet's Panda (its own rigid-body
    dynamics, computed torque at 1 kHz, examples/panda/physics.py), moves the hand as the
    policy's closed loop in apcd's model does (the double integrator is what computed
    torque makes of the arm), to a fraction of a millimetre."""
    import sys

    sys.path.insert(0, str(EXAMPLES / "panda"))
    import physics

    start = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
    arm = apcd.SerialArm(
        urdf=URDF, base_link="panda_link0", tip_link="panda_hand", features=["position"],
        horizon=20, dt=0.05, initial_mean=np.concatenate([start, np.zeros(N)]),
        initial_cov=1e-6 * np.eye(2 * N), process_cov=np.diag([1e-8] * N + [1e-6] * N),
        prior_S=np.eye(N), feature_cov=1e-5 * np.eye(3))
    p0 = arm.forward_kinematics(start)
    s = np.linspace(0, 1, 21)[:, None]
    demos = (p0 + s * np.array([0.05, 0.08, -0.04]))[None]  # a 10 cm straight stroke
    policy = apcd.natural(arm, demos)
    x = np.concatenate([start, np.zeros(N)])
    model_hand = [arm.forward_kinematics(start)]
    for t in range(20):
        x = arm.transition(t, x, policy.mean_action(t, x))
        model_hand.append(arm.forward_kinematics(x[:N]))
    states, hands = physics.execute(policy, start, 20, 0.05)
    assert states.shape == (21, 14) and hands.shape == (21, 3)
    assert np.abs(hands - np.array(model_hand)).max() < 5e-4
    # It did move: the stroke's end, within 2 cm.
    assert np.linalg.norm(hands[-1] - demos[0, -1]) < 0.02


TOY_URDF = """<?xml version="1.0"?>
<robot name="toy">
  <link name="base"/><link name="a"/><link name="b"/><link name="c"/><link name="d"/>
  <link name="tip"/><link name="side"/>
  <joint name="slide" type="prismatic">
    <parent link="base"/><child link="a"/>
    <origin xyz="0.1 -0.2 0.3" rpy="0.3 -0.2 0.9"/><axis xyz="0.6 0.0 0.8"/>
    <limit lower="-0.5" upper="0.5" effort="10" velocity="1"/>
  </joint>
  <joint name="turn" type="revolute">
    <parent link="a"/><child link="b"/>
    <origin xyz="0 0.25 0" rpy="-1.1 0.4 0"/><axis xyz="1 1 0"/>
    <limit lower="-2" upper="2" effort="10" velocity="1"/>
  </joint>
  <joint name="bolt" type="fixed">
    <parent link="b"/><child link="c"/><origin xyz="0.3 0 -0.1" rpy="0 1.2 0.5"/>
  </joint>
  <joint name="spin" type="continuous">
    <parent link="c"/><child link="d"/><origin xyz="0 0 0.2" rpy="0.7 0 -0.3"/><axis xyz="0 0 1"/>
  </joint>
  <joint name="extend" type="prismatic">
    <parent link="d"/><child link="tip"/>
    <origin xyz="0.05 0.05 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="0" upper="0.3" effort="10" velocity="1"/>
  </joint>
  <joint name="branch" type="revolute">
    <parent link="b"/><child link="side"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
</robot>
"""


def test_a_chain_with_prismatic_fixed_and_continuous_joints_matches_pinocchio(tmp_path):
    """A second chain (prismatic, revolute about a skew axis, fixed, continuous,
    prismatic, and a branch off the path) against Pinocchio's frame of the tip link."""
    path = tmp_path / "toy.urdf"
    path.write_text(TOY_URDF)
    arm = apcd.SerialArm(
        urdf=path, base_link="base", tip_link="tip", features=["position", "axis_z"],
        horizon=2, dt=0.1, initial_mean=np.zeros(8), initial_cov=np.eye(8),
        process_cov=np.eye(8), prior_S=np.eye(4), feature_cov=np.eye(6))
    assert arm.joint_names == ["slide", "turn", "spin", "extend"]
    assert np.isnan(arm.joint_limits[2]).all()  # continuous
    # <limit velocity="1"> on slide, turn and extend; the continuous spin has none.
    v = arm.velocity_limits
    assert v[[0, 1, 3]].tolist() == [1.0, 1.0, 1.0] and np.isnan(v[2])
    model = pin.buildModelFromUrdf(str(path))
    data = model.createData()
    frame = model.getFrameId("tip")
    names = [model.names[i] for i in range(1, model.njoints)]
    rng = np.random.default_rng(2)
    for _ in range(100):
        q = rng.uniform(-1.5, 1.5, size=4)
        qq = pin.neutral(model)
        for name, v in zip(arm.joint_names, q):
            j = model.getJointId(name)
            if model.joints[j].nq == 2:  # a continuous joint: (cos, sin)
                qq[model.idx_qs[j]:model.idx_qs[j] + 2] = [np.cos(v), np.sin(v)]
            else:
                qq[model.idx_qs[j]] = v
        pin.framesForwardKinematics(model, data, qq)
        pin.computeJointJacobians(model, data, qq)
        pose = data.oMf[frame]
        j6 = pin.getFrameJacobian(model, data, frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        cols = [model.idx_vs[model.getJointId(n)] for n in arm.joint_names]
        j6 = j6[:, cols]
        h, jac = arm.forward_kinematics(q), arm.jacobian(q)
        np.testing.assert_allclose(h[:3], pose.translation, rtol=0, atol=1e-12)
        np.testing.assert_allclose(h[3:], pose.rotation[:, 2], rtol=0, atol=1e-12)
        np.testing.assert_allclose(jac[:3], j6[:3], rtol=0, atol=1e-12)
        np.testing.assert_allclose(jac[3:], np.cross(j6[3:].T, pose.rotation[:, 2]).T, rtol=0, atol=1e-12)
    assert set(names) >= {"slide", "turn", "spin", "extend", "branch"}
