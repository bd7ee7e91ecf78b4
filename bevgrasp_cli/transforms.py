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
    R = arr[:3, :3]
    if not np.allclose(arr[3], [0.0, 0.0, 0.0, 1.0], atol=tol):
        raise PipelineError(f"{name} must end with the row 0 0 0 1, got {arr[3].tolist()}")
    if not np.allclose(R.T @ R, np.eye(3), atol=tol) or abs(np.linalg.det(R) - 1.0) > tol:
        raise PipelineError(f"{name} is not a rigid transform: its rotation is not orthonormal")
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
    """Unit quaternion ``[x, y, z, w]`` (w ≥ 0) of a (3, 3) rotation matrix."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R).as_quat()
    return -q if q[3] < 0 else q


def rpy_from_matrix(R: np.ndarray) -> np.ndarray:
    """``[roll, pitch, yaw]`` in radians with ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    from scipy.spatial.transform import Rotation

    yaw, pitch, roll = Rotation.from_matrix(R).as_euler("ZYX")
    return np.array([roll, pitch, yaw])


def matrix_from_rpy(rpy: np.ndarray) -> np.ndarray:
    """(3, 3) rotation ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` from ``[roll, pitch, yaw]`` radians."""
    from scipy.spatial.transform import Rotation

    roll, pitch, yaw = rpy
    return Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
