"""Rigid transforms as plain (4, 4) float64 arrays named ``T_target_source``.

``p_target = T_target_source @ p_source`` for homogeneous points; quaternions are
``[x, y, z, w]``; ``rpy`` means ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``
(see ``docs/conventions.md``).
"""

from __future__ import annotations

import numpy as np

from bevgrasp_cli.errors import PipelineError


def check_transform(T: object, *, name: str = "transform", tol: float = 1e-3) -> np.ndarray:
    """Return ``T`` as a (4, 4) float64 rigid transform, or raise :class:`PipelineError`.

    Args:
        T: Anything array-like holding a 4×4 homogeneous transform.
        name: What to call it in the error message.
        tol: Allowed deviation of ``R.T @ R`` from identity and of ``det R`` from 1.

    Returns:
        (4, 4) float64 array.
    """
    try:
        arr = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise PipelineError(f"{name} must be a 4×4 array of numbers") from err
    if arr.shape != (4, 4):
        raise PipelineError(f"{name} must be 4×4, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise PipelineError(f"{name} holds non-finite numbers")
    if not np.allclose(arr[3], [0.0, 0.0, 0.0, 1.0], rtol=0.0, atol=1e-6):
        raise PipelineError(
            f"{name} is not a rigid transform: its last row must be [0, 0, 0, 1], "
            f"got {arr[3].tolist()}"
        )
    R = arr[:3, :3]
    error = float(np.abs(R @ R.T - np.eye(3)).max())
    if error > tol:
        raise PipelineError(
            f"{name} is not a rigid transform: its rotation part is not orthonormal "
            f"(max |R·Rᵀ − I| = {error:.3g}, tolerance {tol:g})"
        )
    det = float(np.linalg.det(R))
    if det <= 0.0:
        raise PipelineError(
            f"{name} is not a rigid transform: det(R) = {det:.3g}, must be +1 (not a mirror)"
        )
    return arr


def invert_transform(T_a_b: np.ndarray) -> np.ndarray:
    """Return ``T_b_a`` for a rigid (4, 4) transform ``T_a_b``, exactly, without ``inv``."""
    R = T_a_b[:3, :3]
    T_b_a = np.eye(4)
    T_b_a[:3, :3] = R.T
    T_b_a[:3, 3] = -R.T @ T_a_b[:3, 3]
    return T_b_a


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Map (N, 3) points from frame b to frame a: returns (N, 3) ``points_a``."""
    return points_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def transform_from_rotation_translation(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Build a (4, 4) transform from a (3, 3) rotation and a (3,) translation in metres."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def quaternion_xyzw_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``[x, y, z, w]`` (w ≥ 0) of a (3, 3) rotation matrix.

    Shepperd's method, branching on the largest of w², x², y², z² for stability. Written here
    rather than taken from scipy because importing ``scipy.spatial`` costs ~0.3 s per run of
    the command line; the tests check it against scipy.
    """
    m = np.asarray(R, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    diag = (m[0, 0], m[1, 1], m[2, 2])
    k = int(np.argmax([trace, *diag]))
    if k == 0:
        s = 2.0 * np.sqrt(max(1.0 + trace, 0.0))
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    else:
        i = k - 1
        j, k2 = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(max(1.0 + m[i, i] - m[j, j] - m[k2, k2], 0.0))
        q = [0.0, 0.0, 0.0, (m[k2, j] - m[j, k2]) / s]
        q[i] = 0.25 * s
        q[j] = (m[j, i] + m[i, j]) / s
        q[k2] = (m[k2, i] + m[i, k2]) / s
    quat = np.array(q) / np.linalg.norm(q)
    return -quat if quat[3] < 0 else quat


def rpy_from_matrix(R: np.ndarray) -> np.ndarray:
    """``[roll, pitch, yaw]`` in radians with ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.

    At gimbal lock (pitch = ±90°) roll is set to 0 and yaw takes the whole rotation about z.
    """
    m = np.asarray(R, dtype=np.float64)
    pitch = float(np.arcsin(np.clip(-m[2, 0], -1.0, 1.0)))
    if abs(m[2, 0]) < 1.0 - 1e-9:
        roll = float(np.arctan2(m[2, 1], m[2, 2]))
        yaw = float(np.arctan2(m[1, 0], m[0, 0]))
    else:
        roll = 0.0
        yaw = float(np.arctan2(-m[0, 1], m[1, 1]))
    return np.array([roll, pitch, yaw])


def matrix_from_rpy(rpy: np.ndarray) -> np.ndarray:
    """(3, 3) rotation ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` from ``[roll, pitch, yaw]`` radians."""
    roll, pitch, yaw = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = (
        np.cos(roll),
        np.sin(roll),
        np.cos(pitch),
        np.sin(pitch),
        np.cos(yaw),
        np.sin(yaw),
    )
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    return Rz @ Ry @ Rx
