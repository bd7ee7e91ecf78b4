"""Forward and inverse kinematics of the AUBO-i5 with its stand-in gripper, in plain numpy.

Frames (``docs/conventions.md``): every pose here is in the **URDF ``base_link`` frame** (z up,
on the base's mounting face). The classic controller's base frame sits 23.5 mm higher; convert
with :func:`controller_from_urdf` / :func:`urdf_from_controller` at the interface to a real
controller, nowhere else. The flange frame is ``wrist3_Link`` (= URDF ``tool0``), +z out of the
flange. The TCP (URDF link ``tcp``) is the grasp frame of ``docs/conventions.md``: origin midway
between the fingertips, z = approach (along the flange z), x = the direction the fingers close
along; ``T_flange_tcp`` comes from :class:`GripperModel`.

The joint table is the vendor's URDF (``/work/shared/AUBO-I5.md``): joint *i* moves its child
link by ``T_parent_child = T_parent_joint @ Rz(q_i)``. Inverse kinematics is closed form (the
arm has a UR-type wrist: joints 2–4 parallel), up to eight branches, each checked by forward
kinematics and polished by damped least squares; damped least squares from seeds alone is
available as :attr:`IkMethod.DLS`. Unreachable poses give a :class:`~bevgrasp_cli.types.Failure`,
never an exception.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import ArrayLike

from bevgrasp_cli.errors import PipelineError
from bevgrasp_cli.transforms import (
    check_transform,
    invert_transform,
    matrix_from_rpy,
    transform_from_rotation_translation,
)
from bevgrasp_cli.types import Failure, Gripper

_PI = math.pi


def _frozen(a: ArrayLike) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class Joint:
    """One revolute joint of the vendor URDF; it turns its child about the child's +z.

    Attributes:
        name: URDF joint name.
        parent: Parent link name.
        child: Child link name.
        xyz_m: Origin translation in the parent link frame, metres.
        rpy_rad: Origin rotation ``[roll, pitch, yaw]``, radians (URDF convention).
    """

    name: str
    parent: str
    child: str
    xyz_m: tuple[float, float, float]
    rpy_rad: tuple[float, float, float]

    @property
    def T_parent_joint(self) -> np.ndarray:
        """(4, 4) float64 pose of the joint frame (the child at q = 0) in the parent frame."""
        return transform_from_rotation_translation(
            matrix_from_rpy(np.array(self.rpy_rad)), np.array(self.xyz_m)
        )


JOINTS: tuple[Joint, ...] = (
    Joint("shoulder_joint", "base_link", "shoulder_Link", (0.0, 0.0, 0.122), (0.0, 0.0, _PI)),
    Joint(
        "upperArm_joint",
        "shoulder_Link",
        "upperArm_Link",
        (0.0, 0.1215, 0.0),
        (-_PI / 2, -_PI / 2, 0.0),
    ),
    Joint("foreArm_joint", "upperArm_Link", "foreArm_Link", (0.408, 0.0, 0.0), (-_PI, 0.0, 0.0)),
    Joint("wrist1_joint", "foreArm_Link", "wrist1_Link", (0.376, 0.0, 0.0), (_PI, 0.0, _PI / 2)),
    Joint("wrist2_joint", "wrist1_Link", "wrist2_Link", (0.0, 0.1025, 0.0), (-_PI / 2, 0.0, 0.0)),
    Joint("wrist3_joint", "wrist2_Link", "wrist3_Link", (0.0, -0.094, 0.0), (_PI / 2, 0.0, 0.0)),
)
"""The vendor's six joints, base to flange (AUBO-I5.md 'Kinematics')."""

LINK_NAMES: tuple[str, ...] = ("base_link", *(j.child for j in JOINTS))
LINK_MASSES_KG: dict[str, float] = {
    "base_link": 1.539,
    "shoulder_Link": 4.849,
    "upperArm_Link": 10.836,
    "foreArm_Link": 2.849,
    "wrist1_Link": 1.628,
    "wrist2_Link": 1.628,
    "wrist3_Link": 0.198,
}
"""The vendor's link masses, kg (the URDF's inertials use them)."""

D1_M = 0.122
"""Height of the shoulder (joint 2 axis) above URDF base_link; the classic controller's 0.0985
plus :data:`CONTROLLER_BASE_OFFSET_M`."""
D2_M = 0.1215
"""Offset of the arm plane (joints 2–4) from the base axis, along the joint 2 axis."""
A2_M = 0.408
"""Upper arm: joint 2 to joint 3."""
A3_M = 0.376
"""Forearm: joint 3 to joint 4."""
D5_M = 0.1025
"""Joint 4 to the wrist centre (joint 5 origin), in the arm plane."""
D6_M = 0.094
"""Wrist centre to the flange, along the flange z."""
REACH_M = A2_M + A3_M + D5_M
"""The vendor's reach, 0.8865 m: the farthest the wrist centre gets from the shoulder (joint 2)
in the arm plane; see :func:`shoulder_distance_m`."""

CONTROLLER_BASE_OFFSET_M = 0.0235
"""The classic controller's base frame lies this far above URDF base_link (its d1 = 0.0985)."""
T_urdf_controller = _frozen(
    transform_from_rotation_translation(np.eye(3), np.array([0.0, 0.0, CONTROLLER_BASE_OFFSET_M]))
)
"""(4, 4) pose of the classic controller's base frame in URDF base_link: a pure z shift."""


@dataclass(frozen=True, eq=False)
class JointLimits:
    """Limits of the six arm joints, base to flange.

    Attributes:
        name: Which robot version they belong to.
        lower_rad: (6,) float64 lower position limits, radians.
        upper_rad: (6,) float64 upper position limits, radians.
        velocity_rad_s: (6,) float64 speed limits, rad/s.
        effort_nm: (6,) float64 torque limits, N·m.
    """

    name: str
    lower_rad: np.ndarray
    upper_rad: np.ndarray
    velocity_rad_s: np.ndarray
    effort_nm: np.ndarray


_VELOCITY_RAD_S = _frozen([2.5964] * 3 + [3.1105] * 3)
_EFFORT_NM = _frozen([133.0] * 3 + [13.5] * 3)
LIMITS_175 = JointLimits(
    "±175°",
    _frozen([-3.054] * 6),
    _frozen([3.054] * 6),
    _VELOCITY_RAD_S,
    _EFFORT_NM,
)
"""The older versions' limits, ±175° = ±3.054 rad on every joint (as in ``aubo_i5.urdf``)."""
LIMITS_360 = JointLimits(
    "±360°",
    _frozen([-2.0 * _PI] * 6),
    _frozen([2.0 * _PI] * 6),
    _VELOCITY_RAD_S,
    _EFFORT_NM,
)
"""The current "360" versions' limits, ±2π rad on every joint."""
LIMITS = LIMITS_175
"""The default limits: ±3.054 rad, as in ``aubo_i5.urdf``."""

ZERO = _frozen(np.zeros(6))
"""All joints at 0: the arm points straight up."""
HOME = _frozen([0.0, 0.0, -1.5418, 0.0, -1.5209, 0.0])
"""The vendor's home: elbow bent, flange pointing down."""


@dataclass(frozen=True)
class GripperModel:
    """The two-finger stand-in for the paper's pneumatic soft gripper, as in ``aubo_i5.urdf``.

    A palm box on the flange and two fingers that slide along the flange x axis on two
    independent prismatic joints (pybullet has no mimic joints), each from 0 (its inner face on
    the grasp centre line: closed) to ``finger_travel_m`` (open). The TCP lies on the flange
    axis at the fingertips' height.

    Attributes:
        palm_size_m: Palm box ``(x, y, z)`` in the flange frame; it spans flange z
            ``0 … palm_size_m[2]``.
        finger_travel_m: Stroke of each finger joint, metres; opening = sum of both joints.
        finger_length_m: Finger length below the palm (palm face to fingertip), metres.
        finger_thickness_m: Finger size along the closing direction (x), metres.
        finger_width_m: Finger size across it (y), metres.
        pad_lateral_friction: Coulomb friction coefficient of the finger links in the URDF.
        finger_effort_n: Force limit of each finger joint, newtons.
        palm_mass_kg: Mass of the palm link.
        finger_mass_kg: Mass of each finger link.
    """

    palm_size_m: tuple[float, float, float] = (0.16, 0.05, 0.03)
    finger_travel_m: float = 0.06
    finger_length_m: float = 0.06
    finger_thickness_m: float = 0.012
    finger_width_m: float = 0.02
    pad_lateral_friction: float = 2.0
    finger_effort_n: float = 40.0
    palm_mass_kg: float = 0.35
    finger_mass_kg: float = 0.05

    @property
    def max_opening_m(self) -> float:
        """Largest distance between the fingers' inner faces, metres."""
        return 2.0 * self.finger_travel_m

    @property
    def tcp_offset_m(self) -> float:
        """Distance from the flange to the TCP (fingertip level) along flange z, metres."""
        return self.palm_size_m[2] + self.finger_length_m

    @property
    def T_flange_tcp(self) -> np.ndarray:
        """(4, 4) float64 TCP pose in the flange frame: a shift along z, no rotation."""
        return transform_from_rotation_translation(
            np.eye(3), np.array([0.0, 0.0, self.tcp_offset_m])
        )

    def as_gripper(self) -> Gripper:
        """The :class:`~bevgrasp_cli.types.Gripper` record that the grasp planner takes."""
        return Gripper(
            max_opening_m=self.max_opening_m,
            finger_depth_m=self.finger_length_m,
            finger_width_m=self.finger_width_m,
        )


GRIPPER = GripperModel()
"""The gripper that ``aubo_i5.urdf`` carries."""
T_FLANGE_TCP = _frozen(GRIPPER.T_flange_tcp)
"""(4, 4) TCP pose in the flange frame for :data:`GRIPPER` (0.09 m along flange z)."""

_T_PARENT_JOINT = _frozen(np.stack([j.T_parent_joint for j in JOINTS]))
_SHOULDER_M = _frozen([0.0, 0.0, D1_M])


def check_joints(q: object, *, name: str = "q") -> np.ndarray:
    """Return ``q`` as a (6,) float64 array of finite joint angles, or raise PipelineError."""
    try:
        arr = np.asarray(q, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise PipelineError(f"{name} must be 6 joint angles in radians") from err
    if arr.shape != (6,):
        raise PipelineError(f"{name} must be 6 joint angles in radians, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise PipelineError(f"{name} holds non-finite joint angles: {arr.tolist()}")
    return arr


def _link_stack(q: np.ndarray) -> np.ndarray:
    """(6, 4, 4) ``T_base_link`` of the six moving links for (6,) joint angles ``q``."""
    c, s = np.cos(q), np.sin(q)
    rot_z = np.zeros((6, 4, 4))
    rot_z[:, 0, 0], rot_z[:, 0, 1], rot_z[:, 1, 0], rot_z[:, 1, 1] = c, -s, s, c
    rot_z[:, 2, 2] = rot_z[:, 3, 3] = 1.0
    local = _T_PARENT_JOINT @ rot_z
    out = np.empty((6, 4, 4))
    T = np.eye(4)
    for i in range(6):
        T = T @ local[i]
        out[i] = T
    return out


def link_transforms(q: np.ndarray) -> list[np.ndarray]:
    """Poses of the six moving links for joint angles ``q``.

    Args:
        q: (6,) joint angles, radians.

    Returns:
        Six (4, 4) float64 ``T_base_link`` in URDF base_link, for ``shoulder_Link``,
        ``upperArm_Link``, ``foreArm_Link``, ``wrist1_Link``, ``wrist2_Link``, ``wrist3_Link``
        (``LINK_NAMES[1:]``); ``base_link`` itself is the identity.
    """
    return list(_link_stack(check_joints(q)))


def forward_kinematics(q: np.ndarray) -> np.ndarray:
    """Flange pose for joint angles ``q``.

    Args:
        q: (6,) joint angles, radians.

    Returns:
        (4, 4) float64 ``T_base_flange`` in URDF base_link (the flange is ``wrist3_Link`` =
        ``tool0``). For q = 0 the flange is at (0, −0.2155, 1.0085) m with its z along −y.
    """
    return _link_stack(check_joints(q))[-1]


def tcp_pose(q: np.ndarray, T_flange_tcp: np.ndarray = T_FLANGE_TCP) -> np.ndarray:
    """TCP (grasp frame) pose for joint angles ``q``: (4, 4) float64 ``T_base_tcp``.

    Args:
        q: (6,) joint angles, radians.
        T_flange_tcp: (4, 4) TCP pose in the flange frame.
    """
    return forward_kinematics(q) @ check_transform(T_flange_tcp, name="T_flange_tcp")


def _jacobian_from_stack(links: np.ndarray, p_end: np.ndarray) -> np.ndarray:
    z = links[:, :3, 2]
    p = links[:, :3, 3]
    return np.vstack([np.cross(z, p_end - p).T, z.T])


def jacobian(q: np.ndarray, T_flange_end: np.ndarray | None = None) -> np.ndarray:
    """Geometric Jacobian of the flange, or of a frame fixed to it, in URDF base_link axes.

    Args:
        q: (6,) joint angles, radians.
        T_flange_end: (4, 4) pose of the end frame in the flange frame (e.g.
            :data:`T_FLANGE_TCP`); None for the flange itself.

    Returns:
        (6, 6) float64: rows 0–2 map joint rates (rad/s) to the end point's linear velocity
        (m/s), rows 3–5 to the angular velocity (rad/s), both in base_link axes.
    """
    links = _link_stack(check_joints(q))
    T_end = links[-1] if T_flange_end is None else links[-1] @ T_flange_end
    return _jacobian_from_stack(links, T_end[:3, 3])


def within_limits(q: np.ndarray, limits: JointLimits = LIMITS, *, tol: float = 1e-9) -> bool:
    """Whether (6,) joint angles ``q`` (radians) lie within the position ``limits`` (± ``tol``)."""
    arr = check_joints(q)
    return bool(np.all(arr >= limits.lower_rad - tol) and np.all(arr <= limits.upper_rad + tol))


def controller_from_urdf(T_urdf_x: np.ndarray) -> np.ndarray:
    """Express a (4, 4) pose given in URDF base_link in the classic controller's base frame."""
    return invert_transform(T_urdf_controller) @ check_transform(T_urdf_x, name="pose")


def urdf_from_controller(T_controller_x: np.ndarray) -> np.ndarray:
    """Express a (4, 4) pose given in the classic controller's base frame in URDF base_link."""
    return T_urdf_controller @ check_transform(T_controller_x, name="pose")


def _wrist_centre(T_base_flange: np.ndarray) -> np.ndarray:
    return T_base_flange[:3, 3] - D6_M * T_base_flange[:3, 2]


def shoulder_distance_m(
    T_base_target: np.ndarray, *, tcp: bool = True, T_flange_tcp: np.ndarray = T_FLANGE_TCP
) -> float:
    """How far the wrist centre must be from the shoulder to reach a target pose, metres.

    Measured in the arm plane, from joint 2 (the shoulder) to the wrist centre (joint 5's
    origin, :data:`D6_M` behind the flange); the pose is out of reach when it exceeds
    :data:`REACH_M`, whatever the joint limits.

    Args:
        T_base_target: (4, 4) target pose in URDF base_link: the TCP's when ``tcp``, else the
            flange's.
        tcp: Whether the target is the TCP's pose (True) or the flange's (False).
        T_flange_tcp: (4, 4) TCP pose in the flange frame.
    """
    T_base_flange = check_transform(T_base_target, name="T_base_target")
    if tcp:
        T_base_flange = T_base_flange @ invert_transform(
            check_transform(T_flange_tcp, name="T_flange_tcp")
        )
    d = _wrist_centre(T_base_flange) - _SHOULDER_M
    return math.sqrt(max(float(d @ d) - D2_M**2, 0.0))


class IkMethod(StrEnum):
    """How :func:`inverse_kinematics` searches."""

    ANALYTIC = "analytic"
    """Closed form: all eight branches, checked by FK, polished by damped least squares."""
    DLS = "dls"
    """Damped least squares from seeds: the given seed, HOME and a few fixed ones."""


@dataclass(frozen=True, eq=False)
class IkResult:
    """A solution of the inverse kinematics.

    Attributes:
        q: (6,) float64 joint angles within the limits asked for, radians.
        position_error_m: Distance between the reached and the target origin, metres.
        rotation_error_rad: Angle between the reached and the target orientation, radians.
        seed: (6,) float64 joint angles the final damped-least-squares run started from (the
            closed-form branch for :attr:`IkMethod.ANALYTIC`), radians.
        seed_name: Where ``seed`` came from: ``"analytic <branch>"``, ``"q_seed"``, ``"HOME"``
            or ``"fixed <k>"``.
    """

    q: np.ndarray
    position_error_m: float
    rotation_error_rad: float
    seed: np.ndarray
    seed_name: str


_FIXED_SEEDS: tuple[np.ndarray, ...] = tuple(
    _frozen(s)
    for s in (
        [_PI / 2, 0.0, -1.5418, 0.0, -1.5209, 0.0],
        [-_PI / 2, 0.0, -1.5418, 0.0, -1.5209, 0.0],
        [0.0, -0.6, -1.9, -0.6, -1.5209, 0.0],
        [0.0, 0.6, 1.9, 0.6, 1.5209, 0.0],
        [_PI / 2, 0.3, 1.5418, 0.0, 1.5209, 0.0],
        [-_PI / 2, -0.3, -1.5418, 0.0, 1.5209, 0.0],
    )
)


def _rotation_vector(R: np.ndarray) -> np.ndarray:
    """Axis × angle (3,) of a (3, 3) rotation, angle in [0, π], stable near 0 and π."""
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    sin2 = float(np.linalg.norm(w))  # 2 sin(angle)
    cos = 0.5 * (float(np.trace(R)) - 1.0)
    angle = math.atan2(0.5 * sin2, cos)
    if angle < 1e-9:
        return 0.5 * w
    if angle < _PI / 2:
        return angle * w / sin2
    outer = (0.5 * (R + R.T) - cos * np.eye(3)) / (1.0 - cos)  # = axis axisᵀ
    k = int(np.argmax(np.diag(outer)))
    axis = outer[:, k] / math.sqrt(outer[k, k])
    if axis @ w < 0.0:
        axis = -axis
    return angle * axis


def _pose_error(T_target: np.ndarray, T_reached: np.ndarray) -> np.ndarray:
    """(6,) [position error m; rotation vector rad] taking T_reached to T_target, base axes."""
    return np.concatenate(
        [
            T_target[:3, 3] - T_reached[:3, 3],
            _rotation_vector(T_target[:3, :3] @ T_reached[:3, :3].T),
        ]
    )


def _nearest_copy(q: np.ndarray, ref: np.ndarray, limits: JointLimits) -> np.ndarray:
    """Each angle moved by 2π k: into the limits, nearest ``ref``; nearest the limits if none."""
    lo, hi = limits.lower_rad, limits.upper_rad
    k_lo = np.ceil((lo - q) / (2 * _PI))
    k_hi = np.floor((hi - q) / (2 * _PI))
    k_near = np.round((ref - q) / (2 * _PI))
    k_mid = np.round((0.5 * (lo + hi) - q) / (2 * _PI))
    k = np.where(k_lo <= k_hi, np.clip(k_near, k_lo, k_hi), k_mid)
    return q + 2 * _PI * k


def _into_limits(q: np.ndarray, ref: np.ndarray, limits: JointLimits) -> np.ndarray:
    """:func:`_nearest_copy`, clipped to the limits."""
    return np.clip(_nearest_copy(q, ref, limits), limits.lower_rad, limits.upper_rad)


def _dls(
    T_target: np.ndarray,
    q0: np.ndarray,
    T_flange_end: np.ndarray,
    limits: JointLimits,
    max_iterations: int,
) -> tuple[np.ndarray, float, float]:
    """Levenberg–Marquardt damped least squares on the full pose, clamped to the limits.

    Returns the joints and their (position m, rotation rad) residuals.
    """
    q = _into_limits(q0, q0, limits)
    links = _link_stack(q)
    err = _pose_error(T_target, links[-1] @ T_flange_end)
    cost = float(err @ err)
    damping = 1e-4
    for _ in range(max_iterations):
        if cost < 1e-24:
            break
        J = _jacobian_from_stack(links, (links[-1] @ T_flange_end)[:3, 3])
        dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), err)
        step = float(np.abs(dq).max())
        if step > 0.5:
            dq *= 0.5 / step
        q_new = _into_limits(q + dq, q, limits)
        links_new = _link_stack(q_new)
        err_new = _pose_error(T_target, links_new[-1] @ T_flange_end)
        cost_new = float(err_new @ err_new)
        if cost_new < cost:
            q, links, err, cost = q_new, links_new, err_new, cost_new
            damping = max(damping * 0.1, 1e-12)
        else:
            damping *= 10.0
            if damping > 1e6:
                break
    return q, float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))


@dataclass(frozen=True)
class _Branch:
    name: str
    q: np.ndarray | None
    elbow_span_m: float
    singular: bool


def _analytic_branches(T_base_flange: np.ndarray, ref: np.ndarray) -> list[_Branch]:
    """The closed-form branches (shoulder × wrist × elbow); ``q`` None where one fails.

    At the wrist singularity (flange z along the joint 2 axis, joint 5 at 0 or π) joints 4 and
    6 turn about one axis and the joint 5 axis is free: ``ref``'s (6,) radians is tried first,
    then six more directions.
    """
    p6 = T_base_flange[:3, 3]
    z6 = T_base_flange[:3, 2]
    x6 = T_base_flange[:3, 0]
    p5 = _wrist_centre(T_base_flange)
    d = p5 - _SHOULDER_M
    r = math.hypot(d[0], d[1])
    alpha = math.atan2(d[1], d[0])
    beta = math.asin(min(D2_M / max(r, D2_M), 1.0))
    z5_ref = _link_stack(ref)[4][:3, 2]
    branches: list[_Branch] = []
    for shoulder, q1 in (("right", alpha + beta), ("left", alpha + _PI - beta)):
        a = np.array([math.sin(q1), -math.cos(q1), 0.0])  # joint 2 axis
        p2 = _SHOULDER_M + D2_M * a
        n = np.cross(a, z6)
        norm = float(np.linalg.norm(n))
        singular = norm < 1e-9
        if singular:  # wrist singularity: any joint 5 axis ⟂ a will do; take ref's
            n = z5_ref - (z5_ref @ a) * a
            norm = float(np.linalg.norm(n))
            if norm < 1e-9:
                n, norm = np.array([0.0, 0.0, 1.0]), 1.0
        n = n / norm
        wrists = [("up", n), ("down", -n)]
        if singular:  # sample the free joint 5 axis too, beyond ref's
            m = np.cross(a, n)
            wrists += [
                (f"singular {k}", math.cos(k * _PI / 4) * n + math.sin(k * _PI / 4) * m)
                for k in (1, 2, 3, 5, 6, 7)
            ]
        for wrist, z5 in wrists:
            p4 = p5 - D5_M * z5
            v = p4 - p2
            span = float(np.linalg.norm(v))
            cos_phi = (A2_M**2 + span**2 - A3_M**2) / (2.0 * A2_M * max(span, 1e-12))
            for elbow, sign in (("up", 1.0), ("down", -1.0)):
                name = f"shoulder {shoulder}, wrist {wrist}, elbow {elbow}"
                if abs(cos_phi) > 1.0 + 1e-9 or span < 1e-9:
                    branches.append(_Branch(name, None, span, singular))
                    continue
                e1 = v / span
                e2 = np.cross(a, e1)
                phi = math.acos(min(max(cos_phi, -1.0), 1.0))
                p3 = p2 + A2_M * (math.cos(phi) * e1 + sign * math.sin(phi) * e2)
                q = _joints_from_points(q1, p3, p4, p5, p6, x6)
                branches.append(_Branch(name, q, span, singular))
    return branches


def _joints_from_points(
    q1: float, p3: np.ndarray, p4: np.ndarray, p5: np.ndarray, p6: np.ndarray, x6: np.ndarray
) -> np.ndarray:
    """Joints 2–6 from the joint origins p3…p6 and the flange x axis, all in base_link.

    Each joint's angle is read in its joint frame (the child at q_i = 0): the next origin lies
    along the child's +x for joints 2 and 3 (a2, a3), +y for joint 4 (d5), −y for joint 5
    (d6); joint 6 turns the flange x axis.
    """
    q = np.zeros(6)
    q[0] = q1
    T = _link_stack(q)[0]
    for i, target, along in ((1, p3, "x"), (2, p4, "x"), (3, p5, "y"), (4, p6, "-y"), (5, x6, "")):
        T0 = T @ _T_PARENT_JOINT[i]
        vec = target - T0[:3, 3] if along else target
        vx, vy = float(vec @ T0[:3, 0]), float(vec @ T0[:3, 1])
        if along == "y":
            q[i] = math.atan2(-vx, vy)
        elif along == "-y":
            q[i] = math.atan2(vx, -vy)
        else:
            q[i] = math.atan2(vy, vx)
        c, s = math.cos(q[i]), math.sin(q[i])
        T = T0 @ np.array([[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0, 0, 0, 1]])
    return q


def _failure_reason(branches: list[_Branch]) -> str:
    """Why no branch closes its elbow triangle, told for the branch that comes nearest."""
    longest, shortest = A2_M + A3_M, abs(A2_M - A3_M)

    def shortfall(b: _Branch) -> float:
        return max(b.elbow_span_m - longest, shortest - b.elbow_span_m)

    span = min(branches, key=shortfall).elbow_span_m
    if span > longest:
        return (
            f"out of reach in this orientation: the elbow would have to span {span:.3f} m, "
            f"the upper arm and forearm reach {longest:.3f} m"
        )
    return (
        f"out of reach in this orientation: the wrist would come {span:.3f} m from the "
        f"shoulder joint, the arm folds no shorter than {shortest:.3f} m"
    )


def inverse_kinematics(
    T_base_target: np.ndarray,
    *,
    q_seed: np.ndarray | None = None,
    tcp: bool = True,
    T_flange_tcp: np.ndarray = T_FLANGE_TCP,
    limits: JointLimits = LIMITS,
    floor_z_m: float | None = 0.0,
    method: IkMethod = IkMethod.ANALYTIC,
    position_tol_m: float = 1e-4,
    rotation_tol_rad: float = 1e-3,
    max_iterations: int = 200,
) -> IkResult | Failure:
    """Joint angles that put the TCP (or the flange) at a target pose.

    Of the solutions within ``limits`` that keep the arm above ``floor_z_m``, the one nearest
    ``q_seed`` (HOME when None) in joint space is returned. This is not a collision check: only
    the joint origins are tested against the floor plane, and links may still hit each other or
    the scene. Malformed arguments raise :class:`PipelineError`; unreachable targets
    return a :class:`Failure` that says why ("out of reach: the wrist centre is 1.130 m from the
    shoulder, reach 0.8865 m", "no solution within joint limits ...", "did not converge ...").

    Args:
        T_base_target: (4, 4) target pose in URDF base_link: the TCP's (grasp frame) when
            ``tcp``, else the flange's.
        q_seed: (6,) joint angles, radians, to stay near (the current joints), or None.
        tcp: Whether the target is the TCP's pose (True) or the flange's (False).
        T_flange_tcp: (4, 4) TCP pose in the flange frame (default: :data:`GRIPPER`'s).
        limits: Joint position limits to respect.
        floor_z_m: Height in base_link below which no joint origin (joints 2–6, the flange)
            may go: 0 is the surface the robot stands on; None for no such rule.
        method: Closed form (default) or damped least squares from seeds.
        position_tol_m: Largest accepted position error, metres.
        rotation_tol_rad: Largest accepted rotation error, radians.
        max_iterations: Iterations per damped-least-squares run.

    Returns:
        :class:`IkResult`, or :class:`Failure` with the reason.
    """
    T_flange_end = check_transform(T_flange_tcp, name="T_flange_tcp") if tcp else np.eye(4)
    T_target = check_transform(T_base_target, name="T_base_target")
    T_base_flange = T_target @ invert_transform(T_flange_end)
    ref = HOME if q_seed is None else check_joints(q_seed, name="q_seed")

    d = _wrist_centre(T_base_flange) - _SHOULDER_M
    r_xy = math.hypot(d[0], d[1])
    if r_xy < D2_M - 1e-9:
        return Failure(
            f"out of reach: the wrist centre is {r_xy:.3f} m from the base axis, inside the "
            f"{D2_M} m shoulder offset"
        )
    distance = shoulder_distance_m(T_base_flange, tcp=False)
    if distance > REACH_M + 1e-9:
        return Failure(
            f"out of reach: the wrist centre is {distance:.3f} m from the shoulder, "
            f"reach {REACH_M:.4f} m"
        )

    def lowest_z_m(q: np.ndarray) -> float:
        return float(_link_stack(q)[1:, 2, 3].min())

    def accept(q: np.ndarray, pos: float, rot: float) -> bool:
        if pos > position_tol_m or rot > rotation_tol_rad or not within_limits(q, limits):
            return False
        if floor_z_m is not None and lowest_z_m(q) < floor_z_m:
            low.append(lowest_z_m(q))
            return False
        return True

    branches: list[_Branch] = []
    outside: list[np.ndarray] = []
    low: list[float] = []
    if method is IkMethod.ANALYTIC:
        branches = _analytic_branches(T_base_flange, ref)
        results: list[IkResult] = []
        for b in branches:
            if b.q is None:
                continue
            q = _nearest_copy(b.q, ref, limits)
            if not within_limits(q, limits):
                outside.append(q)
                continue
            err = _pose_error(T_target, _link_stack(q)[-1] @ T_flange_end)
            pos, rot = float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
            if pos > 1e-9 or rot > 1e-9:
                q, pos, rot = _dls(T_target, q, T_flange_end, limits, max_iterations)
            if accept(q, pos, rot):
                results.append(IkResult(q, pos, rot, _frozen(b.q), f"analytic {b.name}"))
        if results:
            return min(results, key=lambda res: float(np.sum((res.q - ref) ** 2)))
        if not any(b.singular for b in branches):
            return _no_solution(branches, low, outside, floor_z_m, limits)

    # The method itself, or the closed form's fallback at a wrist singularity, where the
    # sampled branches may miss a solution.
    seeds: list[tuple[str, np.ndarray]] = [] if q_seed is None else [("q_seed", ref)]
    seeds += [("HOME", HOME)] + [(f"fixed {k}", s) for k, s in enumerate(_FIXED_SEEDS)]
    best: tuple[float, float] = (math.inf, math.inf)
    for name, seed in seeds:
        q, pos, rot = _dls(T_target, seed, T_flange_end, limits, max_iterations)
        if accept(q, pos, rot):
            return IkResult(q, pos, rot, _frozen(seed), name)
        best = min(best, (pos, rot))
    return _no_solution(
        branches,
        low,
        outside,
        floor_z_m,
        limits,
        f"did not converge from {len(seeds)} seeds within the joint limits ({limits.name}): "
        f"best residual {best[0]:.2g} m, {best[1]:.2g} rad",
    )


def _no_solution(
    branches: list[_Branch],
    low: list[float],
    outside: list[np.ndarray],
    floor_z_m: float | None,
    limits: JointLimits,
    otherwise: str = "did not converge: no closed-form branch met the tolerances",
) -> Failure:
    """Why no solution was taken: below the floor, beyond the limits, or none at all."""
    if low:
        return Failure(
            f"no solution keeps the arm above the floor: the best one within the joint limits "
            f"puts a joint at z = {max(low):.3f} m, below the floor at {floor_z_m:.3f} m"
        )
    if outside:
        return Failure(_limits_reason(outside, limits))
    if branches and all(b.q is None for b in branches):
        return Failure(_failure_reason(branches))
    return Failure(otherwise)


def _limits_reason(outside: list[np.ndarray], limits: JointLimits) -> str:
    def excess(q: np.ndarray) -> np.ndarray:
        return np.maximum(limits.lower_rad - q, 0.0) + np.maximum(q - limits.upper_rad, 0.0)

    q = min(outside, key=lambda q: float(excess(q).sum()))
    j = int(np.argmax(excess(q)))
    return (
        f"no solution within joint limits ({limits.name}): the nearest needs {JOINTS[j].name} "
        f"at {q[j]:.3f} rad, limits [{limits.lower_rad[j]:.3f}, {limits.upper_rad[j]:.3f}]"
    )
