"""Tests of bevgrasp_cli.camera: pixel rays, back-projection and projection."""

from __future__ import annotations

import numpy as np
import pytest

from bevgrasp_cli.camera import check_intrinsics, pixel_rays, points_from_depth, project_points
from bevgrasp_cli.errors import PipelineError
from bevgrasp_cli.synth import default_intrinsics
from bevgrasp_cli.types import Intrinsics

W, H = 160, 120


def asymmetric_intrinsics(distortion: np.ndarray | None = None) -> Intrinsics:
    K = np.array([[140.0, 0.0, 77.25], [0.0, 150.0, 61.5], [0.0, 0.0, 1.0]])
    return Intrinsics(W, H, K, distortion)


def all_pixels(intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    v, u = np.mgrid[0 : intr.height, 0 : intr.width]
    return v.ravel(), u.ravel()


def test_pixel_rays_without_distortion_follow_the_pinhole_formula():
    intr = asymmetric_intrinsics()
    rays = pixel_rays(intr)
    assert rays.shape == (H, W, 2) and rays.dtype == np.float32
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    np.testing.assert_allclose(rays[..., 0], (u - 77.25) / 140.0, atol=1e-7)
    np.testing.assert_allclose(rays[..., 1], (v - 61.5) / 150.0, atol=1e-7)


def test_zero_distortion_is_no_distortion():
    plain = pixel_rays(asymmetric_intrinsics())
    zeros = pixel_rays(asymmetric_intrinsics(np.zeros(5)))
    np.testing.assert_array_equal(plain, zeros)


def test_pixel_rays_are_cached_per_camera():
    a = pixel_rays(asymmetric_intrinsics())
    assert pixel_rays(asymmetric_intrinsics()) is a
    other = default_intrinsics(W, H)
    assert pixel_rays(other) is not a
    assert not np.allclose(pixel_rays(other), a)


def test_points_from_depth_back_projects_eq_12():
    intr = asymmetric_intrinsics()
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.2, 3.0, (H, W)).astype(np.float32)
    v = np.array([0, 10, 61, 119])
    u = np.array([0, 150, 77, 159])
    p = points_from_depth(depth, intr, v, u)
    assert p.shape == (4, 3) and p.dtype == np.float32
    z = depth[v, u].astype(np.float64)
    expected = np.column_stack([(u - 77.25) / 140.0 * z, (v - 61.5) / 150.0 * z, z])
    np.testing.assert_allclose(p, expected, rtol=1e-6, atol=1e-7)


def test_project_unproject_round_trip_without_distortion():
    intr = asymmetric_intrinsics()
    rng = np.random.default_rng(1)
    depth = rng.uniform(0.2, 3.0, (H, W)).astype(np.float32)
    v, u = all_pixels(intr)
    uv = project_points(points_from_depth(depth, intr, v, u), intr)
    assert uv.shape == (H * W, 2) and uv.dtype == np.float64
    np.testing.assert_allclose(uv, np.column_stack([u, v]), atol=1e-4)


def test_project_points_of_known_points():
    intr = asymmetric_intrinsics()
    pts = np.array([[0.0, 0.0, 1.0], [0.5, -0.25, 2.0], [-1.0, 1.0, 4.0]])
    uv = project_points(pts, intr)
    np.testing.assert_allclose(
        uv,
        [[77.25, 61.5], [77.25 + 140 * 0.25, 61.5 - 150 * 0.125], [77.25 - 35.0, 61.5 + 37.5]],
        atol=1e-12,
    )


MILD = np.array([0.1, -0.05, 0.001, 0.002, 0.01])
BARREL = np.array([-0.3, 0.1, 0.001, -0.001, 0.0])  # a common wide-angle webcam lens


@pytest.mark.parametrize("dist", [MILD, BARREL], ids=["mild", "barrel"])
def test_project_unproject_round_trip_with_distortion(dist):
    intr = asymmetric_intrinsics(dist)
    rng = np.random.default_rng(2)
    depth = rng.uniform(0.3, 2.0, (H, W)).astype(np.float32)
    v, u = all_pixels(intr)
    pts = points_from_depth(depth, intr, v, u)
    uv = project_points(pts, intr)
    err = np.abs(uv - np.column_stack([u, v])).max()
    assert err < 1e-3, f"round trip off by {err:.4f} px"


def test_distortion_bends_rays_away_from_the_pinhole_ones():
    plain = pixel_rays(asymmetric_intrinsics())
    bent = pixel_rays(asymmetric_intrinsics(BARREL))
    # Near the principal point distortion is negligible; at the corners it is not
    # (barrel distortion pulls pixels inwards, so undoing it pushes the rays outwards).
    np.testing.assert_allclose(bent[61, 77], plain[61, 77], atol=1e-5)
    assert np.linalg.norm(bent[0, 0]) > np.linalg.norm(plain[0, 0]) + 0.01


@pytest.mark.parametrize(
    ("intr", "pattern"),
    [
        (
            Intrinsics(W, H, np.eye(2)),
            r"intrinsic matrix must be 3×3 and finite, got shape \(2, 2\)",
        ),
        (
            Intrinsics(W, H, np.full((3, 3), np.nan)),
            r"intrinsic matrix must be 3×3 and finite",
        ),
        (Intrinsics(0, H, np.eye(3)), r"image size must be positive, got 0×120"),
        (
            Intrinsics(W, H, np.diag([-1.0, 1.0, 1.0])),
            r"focal lengths must be positive, got fx=-1.0, fy=1.0",
        ),
    ],
)
def test_check_intrinsics_rejects(intr, pattern):
    with pytest.raises(PipelineError, match=pattern):
        check_intrinsics(intr)


def test_check_intrinsics_accepts_a_good_camera():
    intr = default_intrinsics(W, H)
    assert check_intrinsics(intr) is intr
