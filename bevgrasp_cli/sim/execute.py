"""Grasps executed by the simulated AUBO-i5 in the pybullet world: plan, check, run, judge.

:class:`GraspSimulator` loads ``robot/aubo_i5.urdf`` into a :class:`~bevgrasp_cli.sim.world.World`
(base at the origin, parked out of the camera's view) and runs one top grasp at a time:

1. **Checks, before anything moves.** The grasp, pre-grasp (10 cm back along the approach, i.e.
   up for a top grasp) and lift (15 cm straight up) poses must lie in the :class:`Workspace`;
   every waypoint of the straight approach and of the lift (every 1 cm) must have an inverse
   kinematics solution within the joint limits (:func:`~bevgrasp_cli.robot.kinematics.
   inverse_kinematics`, seeded by the previous waypoint, no joint jumping by more than
   :data:`MAX_JOINT_STEP_RAD` between waypoints); the gripper must not overlap anything at the
   pre-grasp pose. The two-finger gripper is symmetric, so the grasp turned by π about its
   approach axis is tried too when the first fails (the reason given is the first's). A
   refused grasp returns at once, ``refused=True``, the world untouched.
2. **The move.** The free-space move from the park pose to the pre-grasp pose is a teleport
   (``resetJointState``), fingers open to ``min(width + 1 cm, max opening)``. Everything after
   it is physics at 240 Hz with the arm's joints under ``POSITION_CONTROL`` (the vendor's joint
   torques as force limits): the straight approach, closing the fingers under a force limit
   (:data:`SQUEEZE_FORCE_N` each) until they stop, the 15 cm lift, a 1 s hold. The finger
   links get friction anchors (``changeDynamics(frictionAnchor=1)``): without them a light
   object squeezed hard tends to creep and twist out of the grip (1 in 60 noisy grasps at
   20 N, 11 in 60 at 40 N; none with them).
3. **The verdict.** Success when the object the fingers closed on is ≥ :data:`SUCCESS_LIFT_M`
   above where it started and touches both fingers after the hold (``getContactPoints``).
   Then the fingers open and the arm returns to the park pose (a teleport), and the world
   settles until every object on the table rests. After a success the arm first carries the
   object to the park pose (a teleport, the fingers still closed) and lets it go there, behind
   the base, where it falls to the floor out of the cameras' view: dropped from the lift height
   onto the table it would knock its neighbours about (in trials it moved one by up to
   0.6 m). After a failure the fingers open where they are. :meth:`GraspSimulator.remove_object`
   then takes a picked object out of the world for good (clutter removal).

An approach that is blocked (a finger lands on an object, the TCP lags its target by more
than :data:`BLOCKED_LAG_M`) stops there and fails. Everything is deterministic: the same world
and the same calls give the same results. Frames and units follow ``docs/conventions.md``:
metres, seconds, radians, base frame = URDF ``base_link`` (the table top is z = 0), grasp frame
z = approach, x = closing direction. pybullet is imported inside the functions that use it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType

import numpy as np

from bevgrasp_cli.errors import PipelineError
from bevgrasp_cli.robot import kinematics as kin
from bevgrasp_cli.sim.world import TIME_STEP_S, World
from bevgrasp_cli.transforms import check_transform, invert_transform, quaternion_xyzw_from_matrix
from bevgrasp_cli.types import Failure

__all__ = [
    "APPROACH_DISTANCE_M",
    "LIFT_M",
    "PARK_Q",
    "SUCCESS_LIFT_M",
    "GraspSimulator",
    "SimGraspResult",
    "Workspace",
]

URDF_PATH = Path(kin.__file__).with_name("aubo_i5.urdf")
"""The arm with its gripper (``bevgrasp_cli/robot/aubo_i5.urdf``)."""
PARK_Q = np.array([-2.9, -0.5, 1.8, 0.73, 1.571, 0.0])
"""(6,) default park joints, radians: the arm turned to the back (−x) of its base, upper arm
leaning back, forearm folded down, flange pointing down; the elbow, forearm, wrist and gripper
lie behind x = −0.2 m, below z = 0.5 m, out of the view of the table of the cameras of
``bevgrasp simulate`` (tested for azimuths 180° and 135°)."""
APPROACH_DISTANCE_M = 0.10
"""The pre-grasp pose lies this far back along the grasp's approach axis (−z), metres."""
LIFT_M = 0.15
"""The lift goes this far straight up (base +z), metres."""
SUCCESS_LIFT_M = 0.10
"""An object must rise at least this far, and touch both fingers, for a success, metres."""
OPENING_MARGIN_M = 0.01
"""The fingers open this much wider than the grasp's width, metres (up to the maximum)."""
SQUEEZE_FORCE_N = 20.0
"""Force limit of each finger while closing and holding, newtons."""
WAYPOINT_STEP_M = 0.01
"""Spacing of the Cartesian waypoints of the approach and the lift, metres."""
MAX_JOINT_STEP_RAD = 0.25
"""Largest change of any joint between two waypoints; more means a singularity or a branch
switch on the way, and the grasp is refused."""
APPROACH_SPEED_M_S = 0.15
"""Mean TCP speed of the approach, m/s (a smooth start and stop)."""
LIFT_SPEED_M_S = 0.2
"""Mean TCP speed of the lift, m/s."""
HOLD_S = 1.0
"""How long the lifted object is held before the verdict, seconds."""
BLOCKED_LAG_M = 0.01
"""The approach stops as blocked when the TCP is this far from where it is commanded, metres."""
FINGER_SPEED_M_S = 0.1
"""Speed of each finger while closing or opening, m/s (the URDF's velocity limit)."""
_STALL_SPEED_M_S = 2e-3
_MAX_CLOSE_S = 1.0
_SQUEEZE_S = 0.1
_RELEASE_S = 0.3
_MAX_SETTLE_S = 1.0
_REST_SPEED_M_S, _REST_SPIN_RAD_S = 5e-3, 5e-2
_ON_TABLE_M = 0.02
_REMOVED_Z_M = -50.0
_READY_Q = np.array([0.25, -0.2, 2.0, 0.6, 1.571, 0.0])
"""IK seed of the pre-grasp pose: shoulder right, elbow up, wrist over the table in front."""
_ARM_JOINTS = tuple(j.name for j in kin.JOINTS)
_FINGER_JOINTS = ("finger_left_joint", "finger_right_joint")


def _pybullet() -> ModuleType:
    import pybullet

    return pybullet


def _check_range(name: str, value: tuple[float, float]) -> None:
    lo, hi = value
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise PipelineError(f"Workspace.{name} must be (low, high) with low < high, got {value!r}")


@dataclass(frozen=True)
class Workspace:
    """The box the grasp centre (TCP) may visit, in the base frame, metres.

    The defaults cover the table in front of the arm: x 0.2–0.8 m, y ±0.45 m, z 0–0.6 m, and
    the grasp centre at least 3 mm above the table top (z = 0).

    Attributes:
        x_m: (low, high) base x of the TCP, metres.
        y_m: (low, high) base y of the TCP, metres.
        z_m: (low, high) base z of the TCP, metres.
        min_tcp_height_m: Least height of the TCP above the table top, metres.
    """

    x_m: tuple[float, float] = (0.2, 0.8)
    y_m: tuple[float, float] = (-0.45, 0.45)
    z_m: tuple[float, float] = (0.0, 0.6)
    min_tcp_height_m: float = 0.003

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "z_m"):
            _check_range(name, getattr(self, name))
        if not math.isfinite(self.min_tcp_height_m):
            raise PipelineError(
                f"Workspace.min_tcp_height_m must be finite, got {self.min_tcp_height_m!r}"
            )

    def check(self, T_base_tcp: np.ndarray) -> str | None:
        """Whether a TCP pose lies in the workspace.

        Args:
            T_base_tcp: (4, 4) float64 TCP (grasp frame) pose in the base frame.

        Returns:
            None when inside, else the reason, e.g. ``"outside the workspace: x = 0.930 m >
            0.800 m"``.
        """
        p = check_transform(T_base_tcp, name="T_base_tcp")[:3, 3]
        for axis, value, (lo, hi) in (("x", p[0], self.x_m), ("y", p[1], self.y_m)):
            if value < lo:
                return f"outside the workspace: {axis} = {value:.3f} m < {lo:.3f} m"
            if value > hi:
                return f"outside the workspace: {axis} = {value:.3f} m > {hi:.3f} m"
        floor = max(self.min_tcp_height_m, self.z_m[0])
        if p[2] < floor:
            where = "below" if p[2] < 0 else "above"
            return (
                f"outside the workspace: the grasp centre would be {abs(p[2]):.3f} m {where} "
                f"the table top, it must stay {floor:.3f} m above it"
            )
        if p[2] > self.z_m[1]:
            return f"outside the workspace: z = {p[2]:.3f} m > {self.z_m[1]:.3f} m"
        return None


@dataclass(frozen=True)
class SimGraspResult:
    """The outcome of one simulated grasp.

    Attributes:
        success: An object rose ≥ :data:`SUCCESS_LIFT_M` and touched both fingers after the hold.
        reason: ``"lifted and held"``, or why not: ``"refused: outside the workspace: ..."``,
            ``"refused: out of reach: ..."``, ``"blocked during the approach: ..."``,
            ``"nothing between the fingers"`` (with what each finger touches, if anything),
            ``"slipped during the lift: ..."``.
        refused: True when the checks refused the grasp and nothing moved.
        object_index: The object the fingers closed on (index in ``world.scene.objects``), or
            None.
        lift_m: How far that object rose by the end of the hold, metres (0 without one).
        sim_seconds: Simulated time used, seconds (0 when refused).
    """

    success: bool
    reason: str
    refused: bool
    object_index: int | None
    lift_m: float
    sim_seconds: float


@dataclass(frozen=True, eq=False)
class _Plan:
    """Joint waypoints of one grasp, from the pre-grasp pose down and then up."""

    q_approach: np.ndarray  # (N, 6), pre-grasp first, grasp last
    q_lift: np.ndarray  # (M, 6), grasp first, lifted last
    T_grasp: np.ndarray
    opening_m: float


def _refusal(reason: str) -> SimGraspResult:
    return SimGraspResult(False, f"refused: {reason}", True, None, 0.0, 0.0)


def _straight_line(T_start: np.ndarray, T_end: np.ndarray) -> list[np.ndarray]:
    """Poses from ``T_start`` to ``T_end`` (same orientation) every :data:`WAYPOINT_STEP_M`."""
    n = max(1, math.ceil(float(np.linalg.norm(T_end[:3, 3] - T_start[:3, 3])) / WAYPOINT_STEP_M))
    poses = []
    for s in np.linspace(0.0, 1.0, n + 1):
        T = T_start.copy()
        T[:3, 3] = (1.0 - s) * T_start[:3, 3] + s * T_end[:3, 3]
        poses.append(T)
    return poses


def _ik_reason(reason: str, pose: str) -> str:
    if reason.startswith("out of reach"):
        return f"{reason} (at the {pose} pose)"
    return f"out of reach at the {pose} pose: {reason}"


def _smooth(n_steps: int) -> np.ndarray:
    """(n_steps,) path parameter in (0, 1], a smoothstep: zero speed at both ends."""
    s = np.arange(1, n_steps + 1) / n_steps
    return s * s * (3.0 - 2.0 * s)


@dataclass
class _Run:
    """Book-keeping of one execution."""

    steps: int = 0
    z_start: list[float] = field(default_factory=list)


class GraspSimulator:
    """The AUBO-i5 with its gripper in a :class:`~bevgrasp_cli.sim.world.World`, executing grasps.

    Example:
        >>> with World.create(scene) as world:  # doctest: +SKIP
        ...     sim = GraspSimulator(world)
        ...     result = sim.execute(T_base_grasp, width_m=0.07)
        ...     if result.success:
        ...         sim.remove_object(result.object_index)
    """

    def __init__(
        self,
        world: World,
        *,
        workspace: Workspace = Workspace(),
        park_q: np.ndarray | None = None,
    ) -> None:
        """Load the arm into ``world``'s pybullet client at the origin, parked.

        Args:
            world: The world; the arm is added to its client (its body id follows the objects').
            workspace: Where the grasp centre may go.
            park_q: (6,) joints of the park pose, radians; None for :data:`PARK_Q`.

        Raises:
            PipelineError: ``park_q`` is not 6 finite angles within the joint limits.
        """
        park = kin.check_joints(PARK_Q if park_q is None else park_q, name="park_q").copy()
        if not kin.within_limits(park):
            raise PipelineError(f"park_q {park.tolist()} lies outside the joint limits")
        park.setflags(write=False)
        self.world = world
        self.workspace = workspace
        self._park_q = park
        self._p = _pybullet()
        self._kw = {"physicsClientId": world.client_id}
        p = self._p
        self.robot_id = int(
            p.loadURDF(
                str(URDF_PATH),
                basePosition=[0.0, 0.0, 0.0],
                baseOrientation=[0.0, 0.0, 0.0, 1.0],
                useFixedBase=True,
                flags=p.URDF_USE_INERTIA_FROM_FILE,
                **self._kw,
            )
        )
        joints: dict[str, int] = {}
        links: dict[str, int] = {}
        for j in range(p.getNumJoints(self.robot_id, **self._kw)):
            info = p.getJointInfo(self.robot_id, j, **self._kw)
            joints[info[1].decode()] = j
            links[info[12].decode()] = j
        self._arm = [joints[name] for name in _ARM_JOINTS]
        self._fingers = [joints[name] for name in _FINGER_JOINTS]
        self._finger_links = (links["finger_left"], links["finger_right"])
        self._tcp_link = links["tcp"]
        info = [p.getJointInfo(self.robot_id, j, **self._kw) for j in self._arm]
        self._arm_force = [float(i[10]) for i in info]
        self._finger_max = float(p.getJointInfo(self.robot_id, self._fingers[0], **self._kw)[9])
        for link in self._finger_links:  # friction anchors: no creep of a squeezed object
            p.changeDynamics(self.robot_id, link, frictionAnchor=1, **self._kw)
        self._removed: set[int] = set()
        self._park(0.0)

    # ---------------------------------------------------------------- public

    @property
    def park_q(self) -> np.ndarray:
        """(6,) float64 joints of the park pose, radians (read-only)."""
        return self._park_q

    def execute(self, T_base_grasp: np.ndarray, width_m: float) -> SimGraspResult:
        """Check a top grasp, then run it with the physics and judge it.

        Args:
            T_base_grasp: (4, 4) float64 grasp pose in the base frame (grasp frame of
                ``docs/conventions.md``: origin midway between the fingertips, z = approach,
                x = closing direction).
            width_m: Jaw opening the grasp needs, metres; the fingers open 1 cm wider, at most
                to the gripper's maximum opening.

        Returns:
            The result. A refused grasp (outside the workspace, out of reach, beyond the joint
            limits, in collision at the pre-grasp pose) has ``refused=True`` and moved nothing;
            every other grasp ends with the arm parked and the world at rest.

        Raises:
            PipelineError: ``T_base_grasp`` is not a rigid transform or ``width_m`` is not a
                finite non-negative number.
        """
        T = check_transform(T_base_grasp, name="T_base_grasp")
        try:
            width = float(width_m)
        except (TypeError, ValueError) as err:
            raise PipelineError(f"width_m must be a number of metres, got {width_m!r}") from err
        if not (math.isfinite(width) and width >= 0.0):
            raise PipelineError(f"width_m must be a finite number ≥ 0 metres, got {width_m!r}")
        opening = min(width + OPENING_MARGIN_M, 2.0 * self._finger_max)
        plan = self._plan(T, opening)
        if isinstance(plan, Failure):
            return _refusal(plan.reason)
        return self._run(plan)

    def remove_object(self, index: int) -> None:
        """Take object ``index`` out of the world (after a pick, for clutter removal).

        The body stays in the client so indices and ``world.scene`` keep their meaning: it is
        made static, collision-free and moved 50 m below the floor, out of every view.
        Removing an object twice is harmless.

        Raises:
            PipelineError: ``index`` is not an object of the world.
        """
        n = len(self.world.body_ids)
        if isinstance(index, bool) or not isinstance(index, int | np.integer) or not 0 <= index < n:
            raise PipelineError(f"object index must be in 0..{n - 1}, got {index!r}")
        i = int(index)
        if i in self._removed:
            return
        p, uid = self._p, self.world.body_ids[i]
        p.setCollisionFilterGroupMask(uid, -1, 0, 0, **self._kw)
        p.changeDynamics(uid, -1, mass=0.0, **self._kw)
        p.resetBasePositionAndOrientation(
            uid, [float(i), 0.0, _REMOVED_Z_M], [0.0, 0.0, 0.0, 1.0], **self._kw
        )
        p.resetBaseVelocity(uid, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], **self._kw)
        self._removed.add(i)

    def objects_on_table(self) -> list[int]:
        """Indices of the objects still resting on the table, in scene order.

        Resting means not removed and the object's origin (the centre of its bottom face)
        within 2 cm of the table top.
        """
        return [
            i
            for i, T in enumerate(self.world.object_poses())
            if i not in self._removed and abs(float(T[2, 3])) <= _ON_TABLE_M
        ]

    # ---------------------------------------------------------------- planning

    def _plan(self, T_grasp: np.ndarray, opening_m: float) -> _Plan | Failure:
        """Workspace and IK checks for the grasp and its π-turned twin; the first's reason."""
        T_pre = T_grasp.copy()
        T_pre[:3, 3] -= APPROACH_DISTANCE_M * T_grasp[:3, 2]
        T_lift = T_grasp.copy()
        T_lift[2, 3] += LIFT_M
        for name, T in (("grasp", T_grasp), ("pre-grasp", T_pre), ("lift", T_lift)):
            reason = self.workspace.check(T)
            if reason is not None:
                return Failure(reason if name == "grasp" else f"the {name} pose is {reason}")
        flip = np.diag([-1.0, -1.0, 1.0, 1.0])  # π about the approach axis
        first: Failure | None = None
        for turn in (np.eye(4), flip):
            plan = self._plan_one(T_grasp @ turn, T_pre @ turn, T_lift @ turn, opening_m)
            if not isinstance(plan, Failure):
                return plan
            first = plan if first is None else first
        assert first is not None
        return first

    def _plan_one(
        self, T_grasp: np.ndarray, T_pre: np.ndarray, T_lift: np.ndarray, opening_m: float
    ) -> _Plan | Failure:
        at_grasp = kin.inverse_kinematics(T_grasp, q_seed=_READY_Q)
        if isinstance(at_grasp, Failure):
            return Failure(_ik_reason(at_grasp.reason, "grasp"))
        q_pre = kin.inverse_kinematics(T_pre, q_seed=_READY_Q)
        if isinstance(q_pre, Failure):
            return Failure(_ik_reason(q_pre.reason, "pre-grasp"))
        approach = self._chain(q_pre.q, _straight_line(T_pre, T_grasp)[1:], "approach")
        if isinstance(approach, Failure):
            return approach
        lift = self._chain(approach[-1], _straight_line(T_grasp, T_lift)[1:], "lift")
        if isinstance(lift, Failure):
            return lift
        plan = _Plan(np.vstack(approach), np.vstack(lift), T_grasp, opening_m)
        hit = self._overlap_at(plan.q_approach[0], opening_m)
        if hit is not None:
            return Failure(f"at the pre-grasp pose the gripper would overlap {hit}")
        return plan

    def _chain(
        self, q_start: np.ndarray, poses: list[np.ndarray], name: str
    ) -> list[np.ndarray] | Failure:
        qs = [np.asarray(q_start)]
        for k, T in enumerate(poses, start=1):
            res = kin.inverse_kinematics(T, q_seed=qs[-1])
            if isinstance(res, Failure):
                return Failure(_ik_reason(res.reason, f"{name} waypoint {k}"))
            jump = np.abs(res.q - qs[-1])
            if float(jump.max()) > MAX_JOINT_STEP_RAD:
                j = int(np.argmax(jump))
                return Failure(
                    f"the straight {name} cannot be followed: {kin.JOINTS[j].name} would turn "
                    f"{jump[j]:.2f} rad between two waypoints {WAYPOINT_STEP_M * 100:.0f} cm "
                    "apart (a singularity on the way)"
                )
            qs.append(res.q)
        return qs

    def _overlap_at(self, q: np.ndarray, opening_m: float) -> str | None:
        """What the arm would overlap at joints ``q`` with the fingers open, or None.

        The arm is put back where it was; no physics step is taken.
        """
        p = self._p
        saved = self._joint_state()
        self._teleport(q, opening_m)  # the motors keep their targets
        p.performCollisionDetection(**self._kw)
        hit: str | None = None
        for c in p.getContactPoints(bodyA=self.robot_id, **self._kw):
            if c[8] < -1e-4 and c[2] != self.robot_id and c[3] != -1:  # not the fixed base
                hit = self._name(int(c[2]))
                break
        self._restore(saved)
        return hit

    def _name(self, uid: int) -> str:
        if uid in self.world.body_ids:
            return f"object {self.world.body_ids.index(uid)}"
        return "the table" if uid == self.world.table_id else f"body {uid}"

    # ---------------------------------------------------------------- joints

    def _joint_state(self) -> list[float]:
        states = self._p.getJointStates(self.robot_id, self._arm + self._fingers, **self._kw)
        return [float(s[0]) for s in states]

    def _restore(self, saved: list[float]) -> None:
        for j, value in zip(self._arm + self._fingers, saved, strict=True):
            self._p.resetJointState(self.robot_id, j, value, 0.0, **self._kw)

    def _teleport(self, q: np.ndarray, opening_m: float) -> None:
        """Put the arm at ``q`` and the fingers at ``opening_m`` (joint states only)."""
        p = self._p
        for j, value in zip(self._arm, q, strict=True):
            p.resetJointState(self.robot_id, j, float(value), 0.0, **self._kw)
        for j in self._fingers:
            p.resetJointState(self.robot_id, j, 0.5 * opening_m, 0.0, **self._kw)

    def _set_joints(self, q: np.ndarray, opening_m: float) -> None:
        """Teleport the arm to ``q`` and the fingers to ``opening_m``, motors holding there."""
        self._teleport(q, opening_m)
        self._command_arm(q)
        self._command_fingers_to(0.5 * opening_m)

    def _command_arm(self, q: np.ndarray, qd: np.ndarray | None = None) -> None:
        self._p.setJointMotorControlArray(
            self.robot_id,
            self._arm,
            self._p.POSITION_CONTROL,
            targetPositions=[float(v) for v in q],
            targetVelocities=[0.0] * 6 if qd is None else [float(v) for v in qd],
            forces=self._arm_force,
            **self._kw,
        )

    def _command_fingers_to(self, position_m: float) -> None:
        self._p.setJointMotorControlArray(
            self.robot_id,
            self._fingers,
            self._p.POSITION_CONTROL,
            targetPositions=[position_m, position_m],
            forces=[SQUEEZE_FORCE_N, SQUEEZE_FORCE_N],
            **self._kw,
        )

    def _command_fingers_speed(self, speed_m_s: float) -> None:
        """Drive both fingers at ``speed_m_s`` (negative closes) under the squeeze force limit."""
        self._p.setJointMotorControlArray(
            self.robot_id,
            self._fingers,
            self._p.VELOCITY_CONTROL,
            targetVelocities=[speed_m_s, speed_m_s],
            forces=[SQUEEZE_FORCE_N, SQUEEZE_FORCE_N],
            **self._kw,
        )

    def _park(self, opening_m: float) -> None:
        self._set_joints(self._park_q, opening_m)

    # ---------------------------------------------------------------- running

    def _step(self, run: _Run, n: int = 1) -> None:
        for _ in range(n):
            self._p.stepSimulation(**self._kw)
        run.steps += n

    def _tcp_pose(self) -> np.ndarray:
        state = self._p.getLinkState(
            self.robot_id, self._tcp_link, computeForwardKinematics=True, **self._kw
        )
        T = np.eye(4)
        T[:3, :3] = np.reshape(self._p.getMatrixFromQuaternion(state[5]), (3, 3))
        T[:3, 3] = state[4]
        return T

    def _tcp_position(self) -> np.ndarray:
        return self._tcp_pose()[:3, 3]

    def _follow(self, run: _Run, qs: np.ndarray, seconds: float, *, watch: bool) -> float:
        """Track joint waypoints ``qs`` (piecewise linear, smoothstep in time) for ``seconds``.

        With ``watch``, stop early when the TCP lags its commanded position by more than
        :data:`BLOCKED_LAG_M`; returns the largest lag seen, metres.
        """
        n_steps = max(1, round(seconds / TIME_STEP_S))
        segments = len(qs) - 1
        s_all = _smooth(n_steps)
        ds = np.diff(np.concatenate([[0.0], s_all])) / TIME_STEP_S
        worst = 0.0
        for s, rate in zip(s_all, ds, strict=True):
            x = s * segments
            k = min(int(x), segments - 1)
            f = x - k
            q = (1.0 - f) * qs[k] + f * qs[k + 1]
            qd = (qs[k + 1] - qs[k]) * segments * rate
            self._command_arm(q, qd)
            self._step(run)
            if watch:
                lag = float(np.linalg.norm(self._tcp_position() - kin.tcp_pose(q)[:3, 3]))
                worst = max(worst, lag)
                if lag > BLOCKED_LAG_M:
                    held = np.array(self._joint_state()[:6])
                    self._command_arm(held)
                    return worst
        return worst

    def _touching(self, uid: int) -> tuple[bool, bool]:
        """Whether body ``uid`` touches the left and the right finger."""
        left, right = (
            bool(
                self._p.getContactPoints(
                    bodyA=self.robot_id, bodyB=uid, linkIndexA=link, **self._kw
                )
            )
            for link in self._finger_links
        )
        return left, right

    def _held(self) -> int | None:
        """The object in contact with both fingers (the one nearer the TCP if several)."""
        tcp = self._tcp_position()
        held = [
            (float(np.linalg.norm(T[:3, 3] - tcp)), i)
            for i, (uid, T) in enumerate(
                zip(self.world.body_ids, self.world.object_poses(), strict=True)
            )
            if i not in self._removed and all(self._touching(uid))
        ]
        return min(held)[1] if held else None

    def _what_fingers_touch(self) -> str:
        """``": the left finger touches object 0, the right one object 2"``, or ``""``."""
        touched = []
        for side, link in zip(("left", "right"), self._finger_links, strict=True):
            contacts = self._p.getContactPoints(bodyA=self.robot_id, linkIndexA=link, **self._kw)
            names = sorted({self._name(int(c[2])) for c in contacts if c[2] != self.robot_id})
            touched.append(f"the {side} finger touches {' and '.join(names) or 'nothing'}")
        return "" if all(t.endswith("nothing") for t in touched) else ": " + ", ".join(touched)

    def _close(self, run: _Run) -> None:
        """Close both fingers under the force limit until they stop, then squeeze a moment."""
        p = self._p
        self._command_fingers_speed(-FINGER_SPEED_M_S)
        still = 0
        for _ in range(round(_MAX_CLOSE_S / TIME_STEP_S)):
            self._step(run)
            states = p.getJointStates(self.robot_id, self._fingers, **self._kw)
            if all(abs(s[1]) < _STALL_SPEED_M_S for s in states):
                still += 1
                if still >= 5:
                    break
            else:
                still = 0
        self._step(run, round(_SQUEEZE_S / TIME_STEP_S))

    def _carry_to_park(self, uid: int) -> None:
        """Take the arm and the object it holds to the park pose (a teleport).

        The fingers stay as they are, so the object is let go there, behind the base, instead
        of being dropped onto the table and its neighbours.
        """
        p = self._p
        T_base_tcp = self._tcp_pose()
        T_base_body = self._body_pose(uid)
        fingers = self._joint_state()[6:]
        for j, value in zip(self._arm, self._park_q, strict=True):
            p.resetJointState(self.robot_id, j, float(value), 0.0, **self._kw)
        for j, value in zip(self._fingers, fingers, strict=True):
            p.resetJointState(self.robot_id, j, value, 0.0, **self._kw)
        self._command_arm(self._park_q)
        T = self._tcp_pose() @ invert_transform(T_base_tcp) @ T_base_body
        p.resetBasePositionAndOrientation(
            uid, T[:3, 3].tolist(), quaternion_xyzw_from_matrix(T[:3, :3]).tolist(), **self._kw
        )
        p.resetBaseVelocity(uid, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], **self._kw)

    def _body_pose(self, uid: int) -> np.ndarray:
        position, quaternion = self._p.getBasePositionAndOrientation(uid, **self._kw)
        T = np.eye(4)
        T[:3, :3] = np.reshape(self._p.getMatrixFromQuaternion(quaternion), (3, 3))
        T[:3, 3] = position
        return T

    def _settle(self, run: _Run) -> None:
        """Step until every object above the floor rests (at most :data:`_MAX_SETTLE_S`)."""
        p = self._p
        uids = [u for i, u in enumerate(self.world.body_ids) if i not in self._removed]
        floor_z = self.world.scene.floor_z_m + _ON_TABLE_M
        for _ in range(round(_MAX_SETTLE_S / TIME_STEP_S)):
            self._step(run)
            moving = False
            for u in uids:
                if p.getBasePositionAndOrientation(u, **self._kw)[0][2] < floor_z:
                    continue  # fallen or dropped off the table: out of the way
                v, w = p.getBaseVelocity(u, **self._kw)
                if np.linalg.norm(v) >= _REST_SPEED_M_S or np.linalg.norm(w) >= _REST_SPIN_RAD_S:
                    moving = True
                    break
            if not moving:
                break

    def _run(self, plan: _Plan) -> SimGraspResult:
        run = _Run(z_start=[float(T[2, 3]) for T in self.world.object_poses()])
        self._set_joints(plan.q_approach[0], plan.opening_m)
        approach_s = APPROACH_DISTANCE_M / APPROACH_SPEED_M_S
        self._follow(run, plan.q_approach, approach_s, watch=True)
        self._step(run, round(0.05 / TIME_STEP_S))
        short = float(np.linalg.norm(self._tcp_position() - plan.T_grasp[:3, 3]))
        index: int | None = None
        if short > BLOCKED_LAG_M:
            reason = (
                f"blocked during the approach: the gripper stopped {short * 100:.1f} cm short "
                "of the grasp pose (a finger landed on something)"
            )
        else:
            self._close(run)
            index = self._held()
            if index is None:
                reason = "nothing between the fingers" + self._what_fingers_touch()
            else:
                self._follow(run, plan.q_lift, LIFT_M / LIFT_SPEED_M_S, watch=False)
                self._step(run, round(HOLD_S / TIME_STEP_S))
                reason = ""
        lift = 0.0
        success = False
        if index is not None:
            lift = float(self.world.object_poses()[index][2, 3]) - run.z_start[index]
            both = all(self._touching(self.world.body_ids[index]))
            success = lift >= SUCCESS_LIFT_M and both
            if success:
                reason = "lifted and held"
            elif not both:
                reason = f"slipped during the lift: it rose {lift:.3f} m and left the fingers"
            else:
                reason = (
                    f"slipped during the lift: it rose only {lift:.3f} m "
                    f"(< {SUCCESS_LIFT_M:.2f} m) between the fingers"
                )
        if success and index is not None:
            self._carry_to_park(self.world.body_ids[index])
        self._command_fingers_speed(FINGER_SPEED_M_S)
        self._step(run, round(_RELEASE_S / TIME_STEP_S))
        self._park(plan.opening_m)
        self._settle(run)
        return SimGraspResult(
            success=success,
            reason=reason,
            refused=False,
            object_index=index,
            lift_m=lift,
            sim_seconds=run.steps * TIME_STEP_S,
        )
