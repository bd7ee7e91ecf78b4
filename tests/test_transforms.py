"""Tests of bevgrasp_cli.transforms: rigid transforms, quaternions and rpy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from bevgrasp_cli.errors import PipelineError
from bevgrasp_cli.transforms import (
    check_transform,
    invert_transform,
    matrix_from_rpy,
    quaternion_xyzw_from_matrix,
    rpy_from_matrix,
    transform_from_rotation_translation,
    transform_points,
)


def random_rigid(rng: np.random.Generator) -> np.ndarray:
    R = Rotation.random(random_state=rng).as_matrix()
    return transform_from_rotation_translation(R, rng.uniform(-2.0, 2.0, 3))


def Rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def Ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def Rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_invert_transform_is_the_inverse():
    rng = np.random.default_rng(0)
    for _ in range(50):
        T = random_rigid(rng)
        T_inv = invert_transform(T)
        np.testing.assert_allclose(T_inv @ T, np.eye(4), atol=1e-12)
        np.testing.assert_allclose(T @ T_inv, np.eye(4), atol=1e-12)
        np.testing.assert_allclose(T_inv, np.linalg.inv(T), atol=1e-12)
        np.testing.assert_array_equal(T_inv[3], [0.0, 0.0, 0.0, 1.0])


def test_transform_points_matches_homogeneous_product():
    rng = np.random.default_rng(1)
    T = random_rigid(rng)
    pts = rng.normal(size=(100, 3))
    homogeneous = (T @ np.column_stack([pts, np.ones(100)]).T).T[:, :3]
    np.testing.assert_allclose(transform_points(T, pts), homogeneous, atol=1e-12)
    back = transform_points(invert_transform(T), transform_points(T, pts))
    np.testing.assert_allclose(back, pts, atol=1e-12)


def test_transforms_compose_so_neighbours_cancel():
    rng = np.random.default_rng(2)
    T_a_b, T_b_c = random_rigid(rng), random_rigid(rng)
    p_c = rng.normal(size=(10, 3))
    np.testing.assert_allclose(
        transform_points(T_a_b @ T_b_c, p_c),
        transform_points(T_a_b, transform_points(T_b_c, p_c)),
        atol=1e-12,
    )


def test_transform_from_rotation_translation_layout():
    R = Rz(0.3)
    T = transform_from_rotation_translation(R, np.array([1.0, 2.0, 3.0]))
    np.testing.assert_array_equal(T[:3, :3], R)
    np.testing.assert_array_equal(T[:3, 3], [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(T[3], [0.0, 0.0, 0.0, 1.0])


def test_quaternion_matches_scipy_and_has_non_negative_w():
    rng = np.random.default_rng(3)
    for _ in range(100):
        rot = Rotation.random(random_state=rng)
        q = quaternion_xyzw_from_matrix(rot.as_matrix())
        assert q.shape == (4,)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
        assert q[3] >= 0.0
        expected = rot.as_quat()  # scipy: [x, y, z, w]
        expected = -expected if expected[3] < 0 else expected
        np.testing.assert_allclose(q, expected, atol=1e-12)
        np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), rot.as_matrix(), atol=1e-12)


def test_quaternion_of_known_rotations():
    np.testing.assert_allclose(quaternion_xyzw_from_matrix(np.eye(3)), [0, 0, 0, 1], atol=1e-15)
    half = np.sqrt(0.5)
    np.testing.assert_allclose(
        quaternion_xyzw_from_matrix(Rz(np.pi / 2)), [0, 0, half, half], atol=1e-12
    )
    # A top grasp: 180° about x (z down) → q = [1, 0, 0, 0].
    np.testing.assert_allclose(quaternion_xyzw_from_matrix(Rx(np.pi)), [1, 0, 0, 0], atol=1e-12)


def test_rpy_convention_is_rz_ry_rx():
    roll, pitch, yaw = 0.3, -0.4, 1.2
    by_hand = Rz(yaw) @ Ry(pitch) @ Rx(roll)
    np.testing.assert_allclose(matrix_from_rpy(np.array([roll, pitch, yaw])), by_hand, atol=1e-12)
    np.testing.assert_allclose(rpy_from_matrix(by_hand), [roll, pitch, yaw], atol=1e-12)
    # The one-axis cases: each angle is about its own axis.
    np.testing.assert_allclose(matrix_from_rpy(np.array([0.5, 0.0, 0.0])), Rx(0.5), atol=1e-12)
    np.testing.assert_allclose(matrix_from_rpy(np.array([0.0, 0.5, 0.0])), Ry(0.5), atol=1e-12)
    np.testing.assert_allclose(matrix_from_rpy(np.array([0.0, 0.0, 0.5])), Rz(0.5), atol=1e-12)


def test_rpy_round_trips_against_scipy():
    rng = np.random.default_rng(4)
    for _ in range(100):
        R = Rotation.random(random_state=rng).as_matrix()
        rpy = rpy_from_matrix(R)
        assert abs(rpy[1]) <= np.pi / 2 + 1e-12
        np.testing.assert_allclose(matrix_from_rpy(rpy), R, atol=1e-10)
        yaw, pitch, roll = Rotation.from_matrix(R).as_euler("ZYX")
        np.testing.assert_allclose(rpy, [roll, pitch, yaw], atol=1e-12)
    for _ in range(50):
        rpy = rng.uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi])
        np.testing.assert_allclose(rpy_from_matrix(matrix_from_rpy(rpy)), rpy, atol=1e-10)


def test_check_transform_accepts_and_normalises():
    rng = np.random.default_rng(5)
    T = random_rigid(rng)
    out = check_transform(T.tolist(), name="T_base_camera")
    assert out.dtype == np.float64 and out.shape == (4, 4)
    np.testing.assert_array_equal(out, T)
    np.testing.assert_array_equal(check_transform(np.eye(4, dtype=np.float32)), np.eye(4))


@pytest.mark.parametrize(
    ("value", "pattern"),
    [
        (np.eye(3), r"T_x must be 4×4, got shape \(3, 3\)"),
        (np.eye(4).ravel(), r"T_x must be 4×4, got shape \(16,\)"),
        ([[1, 2], [3]], r"T_x must be a 4×4 array of numbers"),
        ([["a"] * 4] * 4, r"T_x must be a 4×4 array of numbers"),
        (np.full((4, 4), np.nan), r"T_x holds non-finite numbers"),
        (np.diag([2.0, 2.0, 2.0, 1.0]), r"T_x is not a rigid transform"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), r"T_x is not a rigid transform"),
        (
            np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1.0]]),
            r"last row must be \[0, 0, 0, 1\]",
        ),
    ],
)
def test_check_transform_rejects(value, pattern):
    with pytest.raises(PipelineError, match=pattern):
        check_transform(value, name="T_x")


def test_check_transform_tolerance():
    R = Rz(0.2)
    R_off = R * (1.0 + 1e-4)  # slightly non-orthonormal, within the default 1e-3
    check_transform(transform_from_rotation_translation(R_off, np.zeros(3)))
    with pytest.raises(PipelineError, match="not a rigid transform"):
        check_transform(transform_from_rotation_translation(R_off, np.zeros(3)), tol=1e-6)


def same_rotation_quaternion(q: np.ndarray, R: np.ndarray) -> None:
    """q is a unit [x, y, z, w] quaternion of R (up to the sign when w = 0)."""
    expected = Rotation.from_matrix(R).as_quat()
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
    assert q[3] >= 0.0
    assert min(np.abs(q - expected).max(), np.abs(q + expected).max()) < 1e-9


@pytest.mark.parametrize(
    "rotvec",
    [
        [np.pi, 0.0, 0.0],
        [0.0, np.pi, 0.0],
        [0.0, 0.0, np.pi],
        list(np.pi * np.array([1.0, 1.0, 0.0]) / np.sqrt(2)),
        list(np.pi * np.array([1.0, -2.0, 3.0]) / np.sqrt(14)),
        list((np.pi - 1e-7) * np.array([0.0, 0.6, -0.8])),
        [1e-9, 0.0, 0.0],
    ],
)
def test_quaternion_at_half_turns_and_near_identity(rotvec):
    """Each branch of a trace-based conversion: w largest, or x, y or z largest."""
    R = Rotation.from_rotvec(rotvec).as_matrix()
    q = quaternion_xyzw_from_matrix(R)
    same_rotation_quaternion(q, R)
    np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), R, atol=1e-12)


@pytest.mark.parametrize("pitch", [np.pi / 2, -np.pi / 2])
def test_rpy_at_gimbal_lock_still_rebuilds_the_matrix(pitch):
    R = matrix_from_rpy(np.array([0.4, pitch, -0.9]))
    rpy = rpy_from_matrix(R)
    assert rpy[1] == pytest.approx(pitch, abs=1e-6)
    np.testing.assert_allclose(matrix_from_rpy(rpy), R, atol=1e-6)
