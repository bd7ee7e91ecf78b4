"""Tests of bevgrasp_cli.robot.kinematics and aubo_i5.urdf against the vendor's figures.

The forward kinematics is checked against AUBO-I5.md 'Checks'; the URDF against the same
joint table, through pybullet's own forward kinematics; the inverse kinematics by round trips.
"""

from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from bevgrasp_cli.errors import PipelineError
from bevgrasp_cli.robot import kinematics as kin
from bevgrasp_cli.robot.kinematics import (
    GRIPPER,
    HOME,
    JOINTS,
    LIMITS,
    LIMITS_360,
    LINK_MASSES_KG,
    REACH_M,
    T_FLANGE_TCP,
    ZERO,
    IkMethod,
    IkResult,
    JointLimits,
    T_urdf_controller,
    controller_from_urdf,
    forward_kinematics,
    inverse_kinematics,
    jacobian,
    link_transforms,
    shoulder_distance_m,
    tcp_pose,
    urdf_from_controller,
    within_limits,
)
from bevgrasp_cli.transforms import matrix_from_rpy, transform_from_rotation_translation
from bevgrasp_cli.types import Failure, Gripper

URDF = Path(kin.__file__).with_name("aubo_i5.urdf")
Q_MAX = 3.054


def pose_errors(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """Position (m) and rotation angle (rad) between two poses, computed independently."""
    pos = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    cos = (np.trace(T_a[:3, :3].T @ T_b[:3, :3]) - 1.0) / 2.0
    return pos, float(np.arccos(np.clip(cos, -1.0, 1.0)))


def top_down(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    """A grasp frame at (x, y, z) in base_link, z pointing down, closing axis at ``yaw``."""
    R = matrix_from_rpy(np.array([np.pi, 0.0, yaw]))
    return transform_from_rotation_translation(R, np.array([x, y, z]))


# --- Forward kinematics: the vendor's checks ------------------------------------------------


def test_zero_pose_points_straight_up() -> None:
    T = forward_kinematics(ZERO)
    np.testing.assert_allclose(T[:3, 3], [0.0, -0.2155, 1.0085], atol=1e-6)
    np.testing.assert_allclose(T[:3, 2], [0.0, -1.0, 0.0], atol=1e-6)


def test_all_ones_matches_the_vendor() -> None:
    T = forward_kinematics(np.ones(6))
    np.testing.assert_allclose(T[:3, 3], [-0.06403, -0.41860, 0.84038], atol=1e-5)


def test_controller_base_is_23_5_mm_higher() -> None:
    T_urdf_flange = forward_kinematics(np.ones(6))
    T_controller_flange = controller_from_urdf(T_urdf_flange)
    assert T_controller_flange[2, 3] == pytest.approx(0.81688, abs=1e-5)
    np.testing.assert_allclose(T_controller_flange[:3, :3], T_urdf_flange[:3, :3])
    np.testing.assert_allclose(urdf_from_controller(T_controller_flange), T_urdf_flange)
    np.testing.assert_allclose(T_urdf_controller[:3, 3], [0.0, 0.0, 0.0235])


def test_link_transforms_end_at_the_flange_and_home_points_down() -> None:
    links = link_transforms(HOME)
    assert len(links) == 6
    np.testing.assert_allclose(links[-1], forward_kinematics(HOME))
    np.testing.assert_allclose(links[0][:3, 3], [0.0, 0.0, 0.122])
    assert forward_kinematics(HOME)[2, 2] < -0.99  # flange z down at HOME


def test_tcp_sits_at_the_fingertips_along_the_flange_z() -> None:
    assert GRIPPER.tcp_offset_m == pytest.approx(0.09)
    q = np.ones(6)
    T_base_tcp = tcp_pose(q)
    T_base_flange = forward_kinematics(q)
    np.testing.assert_allclose(T_base_tcp[:3, :3], T_base_flange[:3, :3])
    np.testing.assert_allclose(
        T_base_tcp[:3, 3], T_base_flange[:3, 3] + 0.09 * T_base_flange[:3, 2], atol=1e-12
    )


def test_gripper_model_is_the_planners_gripper() -> None:
    assert GRIPPER.as_gripper() == Gripper()
    assert GRIPPER.max_opening_m >= 0.10
    assert GRIPPER.finger_length_m >= 0.05


def test_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(3)
    q = rng.uniform(-2.5, 2.5, 6)
    J = jacobian(q, T_FLANGE_TCP)
    h = 1e-6
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = h
        T_plus, T_minus = tcp_pose(q + dq), tcp_pose(q - dq)
        np.testing.assert_allclose((T_plus[:3, 3] - T_minus[:3, 3]) / (2 * h), J[:3, i], atol=1e-6)
        dR = (T_plus[:3, :3] - T_minus[:3, :3]) / (2 * h) @ tcp_pose(q)[:3, :3].T
        omega = np.array([dR[2, 1], dR[0, 2], dR[1, 0]])
        np.testing.assert_allclose(omega, J[3:, i], atol=1e-6)


def test_bad_joint_vectors_raise() -> None:
    with pytest.raises(PipelineError, match=r"6 joint angles in radians, got shape \(5,\)"):
        forward_kinematics(np.zeros(5))
    with pytest.raises(PipelineError, match="non-finite"):
        forward_kinematics(np.array([0.0, 0.0, np.nan, 0.0, 0.0, 0.0]))
    with pytest.raises(PipelineError, match="must be 4×4"):
        inverse_kinematics(np.eye(3))


# --- The URDF -------------------------------------------------------------------------------


def urdf_root() -> ET.Element:
    return ET.parse(URDF).getroot()


def floats(text: str | None) -> np.ndarray:
    assert text is not None
    return np.array([float(v) for v in text.split()])


def test_urdf_arm_joints_follow_the_table() -> None:
    root = urdf_root()
    joints = {j.get("name"): j for j in root.iter("joint")}
    for i, spec in enumerate(JOINTS):
        joint = joints[spec.name]
        assert joint.get("type") == "revolute"
        assert joint.find("parent").get("link") == spec.parent  # type: ignore[union-attr]
        assert joint.find("child").get("link") == spec.child  # type: ignore[union-attr]
        origin = joint.find("origin")
        assert origin is not None
        np.testing.assert_allclose(floats(origin.get("xyz")), spec.xyz_m, atol=1e-12)
        np.testing.assert_allclose(floats(origin.get("rpy")), spec.rpy_rad, atol=1e-10)
        np.testing.assert_array_equal(floats(joint.find("axis").get("xyz")), [0, 0, 1])  # type: ignore[union-attr]
        limit = joint.find("limit")
        assert limit is not None
        assert float(limit.get("lower", "nan")) == LIMITS.lower_rad[i]
        assert float(limit.get("upper", "nan")) == LIMITS.upper_rad[i]
        assert float(limit.get("velocity", "nan")) == LIMITS.velocity_rad_s[i]
        assert float(limit.get("effort", "nan")) == LIMITS.effort_nm[i]
    masses = {
        link.get("name"): float(link.find("inertial/mass").get("value", "nan"))  # type: ignore[union-attr]
        for link in root.iter("link")
    }
    for name, mass in LINK_MASSES_KG.items():
        assert masses[name] == mass


def test_urdf_gripper_opens_10_cm_with_5_cm_fingers_and_grippy_pads() -> None:
    root = urdf_root()
    joints = {j.get("name"): j for j in root.iter("joint")}
    links = {link.get("name"): link for link in root.iter("link")}
    fingers = [joints["finger_left_joint"], joints["finger_right_joint"]]
    assert all(j.get("type") == "prismatic" for j in fingers)
    axes = [floats(j.find("axis").get("xyz")) for j in fingers]  # type: ignore[union-attr]
    np.testing.assert_array_equal(axes[0], -axes[1])  # they close towards each other along x
    np.testing.assert_array_equal(np.abs(axes[0]), [1, 0, 0])
    travel = [float(j.find("limit").get("upper", "nan")) for j in fingers]  # type: ignore[union-attr]
    assert sum(travel) >= 0.10
    assert sum(travel) == pytest.approx(GRIPPER.max_opening_m)
    for side in ("left", "right"):
        link = links[f"finger_{side}"]
        size = floats(link.find("collision/geometry/box").get("size"))  # type: ignore[union-attr]
        assert size[2] >= 0.05
        np.testing.assert_allclose(
            size, [GRIPPER.finger_thickness_m, GRIPPER.finger_width_m, GRIPPER.finger_length_m]
        )
        mu = float(link.find("contact/lateral_friction").get("value", "nan"))  # type: ignore[union-attr]
        assert mu == GRIPPER.pad_lateral_friction >= 1.0
    palm = floats(links["gripper_palm"].find("collision/geometry/box").get("size"))  # type: ignore[union-attr]
    np.testing.assert_allclose(palm, GRIPPER.palm_size_m)
    tcp = joints["tool0_tcp"].find("origin")
    assert tcp is not None
    np.testing.assert_allclose(floats(tcp.get("xyz")), T_FLANGE_TCP[:3, 3])
    np.testing.assert_allclose(floats(tcp.get("rpy")), [0, 0, 0])


def test_pybullet_forward_kinematics_matches_ours() -> None:
    p = pytest.importorskip("pybullet")
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(URDF), useFixedBase=True, physicsClientId=cid)
        index = {
            p.getJointInfo(body, i, physicsClientId=cid)[12].decode(): i
            for i in range(p.getNumJoints(body, physicsClientId=cid))
        }
        arm = [index[j.child] for j in JOINTS]
        rng = np.random.default_rng(7)
        for _ in range(20):
            q = rng.uniform(-Q_MAX, Q_MAX, 6)
            for joint, angle in zip(arm, q, strict=True):
                p.resetJointState(body, joint, angle, physicsClientId=cid)
            T_flange = forward_kinematics(q)
            ours = [*link_transforms(q), T_flange, T_flange @ T_FLANGE_TCP]
            for link, T in zip([*arm, index["tool0"], index["tcp"]], ours, strict=True):
                state = p.getLinkState(
                    body, link, computeForwardKinematics=True, physicsClientId=cid
                )
                R = np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
                np.testing.assert_allclose(state[4], T[:3, 3], atol=1e-6)
                np.testing.assert_allclose(R, T[:3, :3], atol=1e-6)
    finally:
        p.disconnect(physicsClientId=cid)


def box_slip_m(squeeze_n: float) -> float:
    """How far a 300 g, 5 cm box (friction 0.5) slides down in 2 s between squeezing fingers."""
    p = pytest.importorskip("pybullet")
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(URDF), useFixedBase=True, physicsClientId=cid)
        index = {
            p.getJointInfo(body, i, physicsClientId=cid)[1].decode(): i
            for i in range(p.getNumJoints(body, physicsClientId=cid))
        }
        arm = [index[j.name] for j in JOINTS]
        fingers = [index["finger_left_joint"], index["finger_right_joint"]]
        result = inverse_kinematics(top_down(0.5, 0.0, 0.3, 0.0))
        assert isinstance(result, IkResult)
        for joint, angle in zip(arm, result.q, strict=True):
            p.resetJointState(body, joint, angle, physicsClientId=cid)
        for joint in fingers:
            p.resetJointState(body, joint, GRIPPER.finger_travel_m, physicsClientId=cid)
        p.setJointMotorControlArray(
            body,
            arm,
            p.POSITION_CONTROL,
            targetPositions=list(result.q),
            forces=[500.0] * 6,
            physicsClientId=cid,
        )
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.025] * 3, physicsClientId=cid)
        box = p.createMultiBody(0.3, shape, basePosition=[0.5, 0.0, 0.325], physicsClientId=cid)
        p.changeDynamics(box, -1, lateralFriction=0.5, physicsClientId=cid)
        p.setJointMotorControlArray(
            body,
            fingers,
            p.POSITION_CONTROL,
            targetPositions=[0.0, 0.0],
            forces=[squeeze_n] * 2,
            physicsClientId=cid,
        )
        for _ in range(240):  # close on the box without gravity
            p.stepSimulation(physicsClientId=cid)
        p.setGravity(0.0, 0.0, -9.81, physicsClientId=cid)
        z_start = p.getBasePositionAndOrientation(box, physicsClientId=cid)[0][2]
        for _ in range(480):
            p.stepSimulation(physicsClientId=cid)
        return float(z_start - p.getBasePositionAndOrientation(box, physicsClientId=cid)[0][2])
    finally:
        p.disconnect(physicsClientId=cid)


def test_pads_hold_a_300_g_box() -> None:
    # Bullet multiplies frictions: 2.0 × 0.5 = 1.0, so the box (2.94 N) needs 1.47 N a finger.
    assert box_slip_m(15.0) < 0.002
    assert box_slip_m(2.0) < 0.002
    assert box_slip_m(1.0) > 0.05


# --- Inverse kinematics ---------------------------------------------------------------------


def assert_solves(result: IkResult | Failure, T_target: np.ndarray, limits: JointLimits) -> None:
    assert isinstance(result, IkResult), result
    pos, rot = pose_errors(tcp_pose(result.q), T_target)
    assert pos <= 1e-4
    assert rot <= 1e-3
    assert result.position_error_m <= 1e-4
    assert result.rotation_error_rad <= 1e-3
    assert within_limits(result.q, limits)


def test_ik_round_trip_on_random_reachable_poses() -> None:
    rng = np.random.default_rng(11)
    for _ in range(50):
        q = rng.uniform(-Q_MAX, Q_MAX, 6)
        T_base_tcp = tcp_pose(q)
        # Random joints often put the elbow below the base: no floor here.
        assert_solves(inverse_kinematics(T_base_tcp, floor_z_m=None), T_base_tcp, LIMITS)
        # Seeded with the joints that made it, the nearest solution is those joints.
        seeded = inverse_kinematics(T_base_tcp, q_seed=q, floor_z_m=None)
        assert isinstance(seeded, IkResult)
        np.testing.assert_allclose(seeded.q, q, atol=1e-8)


def test_ik_of_the_flange_and_by_damped_least_squares() -> None:
    rng = np.random.default_rng(12)
    for _ in range(20):
        q = rng.uniform(-3.0, 3.0, 6)
        T_base_flange = forward_kinematics(q)
        result = inverse_kinematics(T_base_flange, tcp=False, floor_z_m=None)
        assert isinstance(result, IkResult)
        pos, rot = pose_errors(forward_kinematics(result.q), T_base_flange)
        assert pos <= 1e-4 and rot <= 1e-3
        seed = q + rng.uniform(-0.3, 0.3, 6)
        T_base_tcp = tcp_pose(q)
        dls = inverse_kinematics(T_base_tcp, q_seed=seed, floor_z_m=None, method=IkMethod.DLS)
        assert_solves(dls, T_base_tcp, LIMITS)
        assert isinstance(dls, IkResult) and dls.seed_name == "q_seed"
        np.testing.assert_array_equal(dls.seed, seed)


@pytest.mark.parametrize("method", list(IkMethod))
def test_top_down_grasps_over_the_table_are_reachable(method: IkMethod) -> None:
    for x in (0.35, 0.5, 0.65):
        for y in (-0.25, 0.0, 0.25):
            for z in (0.02, 0.2):
                for yaw in (-np.pi / 2, 0.0, np.pi / 4, np.pi / 2):
                    T_base_tcp = top_down(x, y, z, yaw)
                    result = inverse_kinematics(T_base_tcp, method=method)
                    assert_solves(result, T_base_tcp, LIMITS)
                    assert isinstance(result, IkResult)
                    links = np.stack(link_transforms(result.q))
                    assert links[:, 2, 3].min() >= 0.0  # the elbow stays above the table


@pytest.mark.parametrize("method", list(IkMethod))
def test_far_pose_fails_naming_the_reach(method: IkMethod) -> None:
    T_base_tcp = top_down(1.2, 0.0, 0.1, 0.0)
    assert shoulder_distance_m(T_base_tcp) > REACH_M
    assert shoulder_distance_m(forward_kinematics(ZERO), tcp=False) == pytest.approx(REACH_M)
    result = inverse_kinematics(T_base_tcp, method=method)
    assert isinstance(result, Failure)
    assert not result
    assert "out of reach" in result.reason
    assert "reach 0.8865 m" in result.reason


def test_pose_on_the_base_axis_fails() -> None:
    result = inverse_kinematics(top_down(0.0, 0.02, 0.5, 0.0))
    assert isinstance(result, Failure)
    assert "from the base axis, inside the 0.1215 m shoulder offset" in result.reason


@pytest.mark.parametrize("method", list(IkMethod))
def test_poses_below_the_floor_fail(method: IkMethod) -> None:
    T_base_tcp = top_down(0.5, 0.0, -0.3, 0.0)
    result = inverse_kinematics(T_base_tcp, method=method)
    assert isinstance(result, Failure)
    assert result.reason.startswith("no solution keeps the arm above the floor")
    assert_solves(inverse_kinematics(T_base_tcp, floor_z_m=None), T_base_tcp, LIMITS)


def test_joint_limits_are_respected() -> None:
    assert within_limits(HOME)
    assert not within_limits(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 3.1]))
    assert within_limits(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 3.1]), LIMITS_360)
    # A target on the robot's left while joint 1 may only move ±0.1 rad: no solution.
    narrow = JointLimits(
        "narrow",
        np.array([-0.1, -3.0, -3.0, -3.0, -3.0, -3.0]),
        np.array([0.1, 3.0, 3.0, 3.0, 3.0, 3.0]),
        LIMITS.velocity_rad_s,
        LIMITS.effort_nm,
    )
    result = inverse_kinematics(top_down(0.0, 0.5, 0.1, 0.0), limits=narrow)
    assert isinstance(result, Failure)
    assert result.reason.startswith("no solution within joint limits (narrow)")
    assert "shoulder_joint" in result.reason
    dls = inverse_kinematics(top_down(0.0, 0.5, 0.1, 0.0), limits=narrow, method=IkMethod.DLS)
    assert isinstance(dls, Failure)
    assert dls.reason.startswith("did not converge")
    # With the same target on the right, every answer keeps joint 1 within ±0.1 rad.
    T_right = top_down(0.5, -0.12, 0.1, 0.3)
    for method in IkMethod:
        assert_solves(inverse_kinematics(T_right, limits=narrow, method=method), T_right, narrow)


def test_360_limits_use_the_turn_nearest_the_seed() -> None:
    q = np.array([0.5, -0.4, 1.2, 0.3, -1.0, 0.7])
    seed = q + np.array([-2 * np.pi, 0.0, 0.0, -2 * np.pi, 2 * np.pi, 0.0])
    T_base_tcp = tcp_pose(q)
    result = inverse_kinematics(T_base_tcp, q_seed=seed, limits=LIMITS_360)
    assert isinstance(result, IkResult)
    np.testing.assert_allclose(result.q, seed, atol=1e-8)
    assert_solves(inverse_kinematics(T_base_tcp, q_seed=seed), T_base_tcp, LIMITS)
    assert not within_limits(seed) and within_limits(seed, LIMITS_360)


def test_kinematics_imports_neither_pybullet_nor_scipy() -> None:
    probe = (
        "import json, sys\n"
        "import bevgrasp_cli.robot.kinematics\n"
        "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules} & "
        "{'pybullet', 'scipy', 'torch', 'open3d', 'cv2'})))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, check=False
    )
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout.splitlines()[-1]) == []
