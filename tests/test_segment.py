"""Tests of bevgrasp_cli.segment: the RANSAC table plane and the table/object split."""

from __future__ import annotations

import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from bevgrasp_cli.crop import Crop, frustum_crop
from bevgrasp_cli.errors import PipelineError
from bevgrasp_cli.segment import (
    segment_table,
    segment_table_open3d,
    split_points,
    table_normal_camera,
)
from bevgrasp_cli.synth import (
    NoiseModel,
    ObjectKind,
    Scene,
    SceneObject,
    default_intrinsics,
    look_at_camera,
    render,
    synth_frame,
    truth_objects,
)
from bevgrasp_cli.types import Failure, Plane


def plane_points(
    rng: np.random.Generator, normal: np.ndarray, d: float, n: int, half: float = 0.2
) -> np.ndarray:
    """n points on ``normal · p + d = 0`` scattered around its foot ``-d·normal``."""
    normal = normal / np.linalg.norm(normal)
    a = np.cross(normal, [1.0, 0.0, 0.0])
    if np.linalg.norm(a) < 1e-6:
        a = np.cross(normal, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    st = rng.uniform(-half, half, (n, 2))
    return -d * normal + st[:, :1] * a + st[:, 1:] * b


def plane_ok(out: Plane | Failure) -> Plane:
    assert isinstance(out, Plane), out
    return out


TABLE_NORMAL = np.array([0.0, -0.5, -0.8660254037844386])  # a camera tilted 30°


def test_plane_with_outliers_is_exact():
    rng = np.random.default_rng(0)
    table = plane_points(rng, TABLE_NORMAL, 0.6, 3000)
    # object-like outliers: 1–20 cm above the table (none within τ, which would bias the fit)
    outliers = plane_points(rng, TABLE_NORMAL, 0.6, 1500, half=0.1)
    outliers += rng.uniform(0.01, 0.2, (1500, 1)) * TABLE_NORMAL
    pts = np.concatenate([table, outliers])[rng.permutation(4500)]
    plane = plane_ok(segment_table(pts))
    np.testing.assert_allclose(plane.normal, TABLE_NORMAL, atol=1e-9)
    assert plane.d == pytest.approx(0.6, abs=1e-9)
    assert np.linalg.norm(plane.normal) == pytest.approx(1.0, abs=1e-12)
    assert plane.inlier_count == 3000
    assert plane.rms_m < 1e-9
    assert np.all(plane.signed_distance_m(outliers) >= 0.01 - 1e-9)


def test_plane_among_uniform_clutter_is_found():
    rng = np.random.default_rng(10)
    table = plane_points(rng, TABLE_NORMAL, 0.6, 3000)
    clutter = rng.uniform([-0.3, -0.3, 0.2], [0.3, 0.3, 0.9], (1500, 3))
    plane = plane_ok(segment_table(np.concatenate([table, clutter])))
    # clutter points inside the τ slab pull the least-squares refinement a little
    assert np.degrees(np.arccos(plane.normal @ TABLE_NORMAL)) < 0.05
    assert plane.d == pytest.approx(0.6, abs=2e-4)
    assert 3000 <= plane.inlier_count <= 3000 + 0.05 * 1500


def test_noisy_plane_is_found_within_the_noise():
    rng = np.random.default_rng(1)
    table = plane_points(rng, TABLE_NORMAL, 0.6, 4000)
    table += rng.normal(0.0, 0.001, (4000, 1)) * TABLE_NORMAL
    outliers = rng.uniform([-0.3, -0.3, 0.2], [0.3, 0.3, 0.9], (1000, 3))
    plane = plane_ok(segment_table(np.concatenate([table, outliers]).astype(np.float32)))
    assert np.degrees(np.arccos(plane.normal @ TABLE_NORMAL)) < 0.2
    assert plane.d == pytest.approx(0.6, abs=3e-4)
    assert plane.rms_m == pytest.approx(0.001, rel=0.15)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_normal_is_oriented_towards_the_camera(sign):
    rng = np.random.default_rng(2)
    # the plane z = 0.7 in the camera frame, written either way round
    pts = plane_points(rng, sign * np.array([0.0, 0.0, 1.0]), sign * -0.7, 500)
    plane = plane_ok(segment_table(pts))
    np.testing.assert_allclose(plane.normal, [0.0, 0.0, -1.0], atol=1e-9)
    assert plane.d == pytest.approx(0.7, abs=1e-9)
    # the camera origin is d above the plane, points nearer the camera have positive height
    assert plane.signed_distance_m(np.zeros((1, 3)))[0] == pytest.approx(0.7)
    assert plane.signed_distance_m(np.array([[0.0, 0.0, 0.6]]))[0] == pytest.approx(0.1)


def test_same_seed_same_plane():
    rng = np.random.default_rng(3)
    pts = np.concatenate(
        [
            plane_points(rng, TABLE_NORMAL, 0.6, 800) + rng.normal(0, 0.002, (800, 3)),
            rng.uniform(-0.3, 0.9, (800, 3)),
        ]
    )
    a, b = segment_table(pts, seed=7), segment_table(pts, seed=7)
    assert isinstance(a, Plane) and isinstance(b, Plane)
    np.testing.assert_array_equal(a.normal, b.normal)
    assert a.d == b.d and a.inlier_count == b.inlier_count


def test_too_few_points_is_no_table():
    pts = np.random.default_rng(4).normal(size=(29, 3))
    out = segment_table(pts)
    assert isinstance(out, Failure)
    assert out.reason == "no table in view: only 29 points in the crop"
    out = segment_table_open3d(pts)
    assert isinstance(out, Failure) and out.reason.startswith("no table in view")


def test_a_cloud_without_a_plane_is_no_table():
    pts = np.random.default_rng(5).uniform(-1.0, 1.0, (3000, 3))
    out = segment_table(pts)
    assert isinstance(out, Failure)
    assert out.reason.startswith("no table in view: the best plane holds")
    assert re.fullmatch(r"no table in view: the best plane holds \d+ of \d+ points", out.reason)


def test_bad_arguments_raise():
    with pytest.raises(PipelineError, match=r"points_camera must be \(N, 3\), got \(10, 2\)"):
        segment_table(np.zeros((10, 2)))
    with pytest.raises(PipelineError, match="threshold_m must be positive, got 0"):
        segment_table(np.zeros((100, 3)), threshold_m=0)


def two_planes(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A big wall-like plane tilted 40° from the table, with 60 % of the points; the table."""
    R = Rotation.from_euler("x", 40.0, degrees=True).as_matrix()
    tilted = R @ TABLE_NORMAL
    pts = np.concatenate(
        [plane_points(rng, tilted, 0.5, 1800), plane_points(rng, TABLE_NORMAL, 0.6, 1200)]
    )
    return pts, tilted


def test_normal_prior_rejects_tilted_hypotheses():
    rng = np.random.default_rng(6)
    pts, tilted = two_planes(rng)
    free = plane_ok(segment_table(pts))
    # Without a prior the largest plane wins (the planes cross: points near the line where
    # they meet bias the refinement by a hair).
    assert np.degrees(np.arccos(abs(free.normal @ tilted))) < 0.05
    guided = plane_ok(segment_table(pts, normal_prior=TABLE_NORMAL))
    assert np.degrees(np.arccos(guided.normal @ TABLE_NORMAL)) < 0.05
    assert guided.d == pytest.approx(0.6, abs=1e-4)
    # the prior need not be exact or unit
    R = Rotation.from_euler("y", 10.0, degrees=True).as_matrix()
    nudged = plane_ok(segment_table(pts, normal_prior=3.0 * R @ TABLE_NORMAL))
    np.testing.assert_allclose(nudged.normal, guided.normal, atol=1e-6)


def test_only_a_tilted_plane_under_a_prior_is_no_table():
    rng = np.random.default_rng(7)
    R = Rotation.from_euler("x", 40.0, degrees=True).as_matrix()
    pts = plane_points(rng, R @ TABLE_NORMAL, 0.5, 1000)
    out = segment_table(pts, normal_prior=TABLE_NORMAL)
    assert isinstance(out, Failure)
    assert out.reason == ("no table in view: no plane candidate matches the expected table normal")
    # within the allowed tilt it is accepted
    plane_ok(segment_table(pts, normal_prior=TABLE_NORMAL, max_tilt_deg=45.0))


def test_table_normal_camera_is_base_z_in_the_camera_frame():
    T = look_at_camera(np.array([0.5, 0.0, 0.0]), 0.7, 30.0)
    n = table_normal_camera(T)
    np.testing.assert_allclose(n, T[:3, :3].T @ [0.0, 0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(n, TABLE_NORMAL, atol=1e-12)  # x horizontal, 30° tilt


# ---------------------------------------------------------------- a big face in a tight crop

SMALL = default_intrinsics(320, 240)
BIG_BOX = SceneObject(
    ObjectKind.BOX,
    np.array([0.16, 0.12, 0.08]),
    np.array([[1.0, 0, 0, 0.5], [0, 1, 0, 0.0], [0, 0, 1, 0], [0, 0, 0, 1]]),
    (200, 50, 50),
)


def big_box_crop(tilt_deg: float, margin: float) -> tuple[Crop, np.ndarray]:
    T = look_at_camera(np.array([0.5, 0.0, 0.0]), 0.7, tilt_deg)
    scene = Scene(objects=(BIG_BOX,))
    r = render(scene, SMALL, T, noise=NoiseModel.none())
    (truth,) = truth_objects(scene, SMALL, T, r.instance)
    crop = frustum_crop(r.depth_m, SMALL, tuple(truth["bbox_xyxy"]), margin=margin, min_margin_px=3)
    assert isinstance(crop, Crop)
    return crop, T


def test_ring_keeps_a_tight_crop_on_the_table_not_the_top_face():
    crop, T = big_box_crop(0.0, margin=0.1)
    assert crop.in_box.mean() > 0.6  # the top face holds most of the crop
    ring = plane_ok(segment_table(crop.points_camera, in_box=crop.in_box))
    np.testing.assert_allclose(ring.normal, [0.0, 0.0, -1.0], atol=1e-6)
    assert ring.d == pytest.approx(0.7, abs=1e-5)
    # Without the ring, the largest plane is the box top, 8 cm nearer: the naive fits lock on it.
    for naive in (segment_table(crop.points_camera), segment_table_open3d(crop.points_camera)):
        naive = plane_ok(naive)
        np.testing.assert_allclose(naive.normal, [0.0, 0.0, -1.0], atol=1e-6)
        assert naive.d == pytest.approx(0.7 - 0.08, abs=1e-5)
    # A normal prior cannot tell parallel planes apart: it does not help here.
    prior = plane_ok(segment_table(crop.points_camera, normal_prior=table_normal_camera(T)))
    assert prior.d == pytest.approx(0.62, abs=1e-5)


def test_default_margin_keeps_even_a_naive_fit_on_the_table():
    crop, _ = big_box_crop(0.0, margin=0.3)
    assert plane_ok(segment_table_open3d(crop.points_camera)).d == pytest.approx(0.7, abs=1e-5)
    assert plane_ok(segment_table(crop.points_camera)).d == pytest.approx(0.7, abs=1e-5)


def test_ring_on_a_tilted_view_finds_the_table():
    crop, T = big_box_crop(30.0, margin=0.1)
    plane = plane_ok(
        segment_table(crop.points_camera, in_box=crop.in_box, normal_prior=table_normal_camera(T))
    )
    assert np.degrees(np.arccos(plane.normal @ table_normal_camera(T))) < 0.1
    assert plane.d == pytest.approx(T[2, 3], abs=1e-3)


def test_split_points_heights_and_masks():
    plane = Plane(normal=np.array([0.0, 0.0, -1.0]), d=0.7)
    pts = np.array(
        [[0.0, 0.0, 0.7], [0.1, 0.0, 0.696], [0.0, 0.1, 0.705], [0.0, 0.0, 0.6], [0, 0, 0.71]]
    )
    height, table, above = split_points(pts, plane, threshold_m=0.005)
    np.testing.assert_allclose(height, [0.0, 0.004, -0.005, 0.1, -0.01], atol=1e-12)
    np.testing.assert_array_equal(table, [True, True, False, False, False])
    np.testing.assert_array_equal(above, [False, False, False, True, False])


def test_plane_of_a_noiseless_oblique_scene_is_exact():
    """An exact scene has an exact table. At 40° the camera sees the object's sides down to
    the table; their lowest τ (5 mm) lies within the inlier slab, so a refinement over all
    crop points (ring and box) is pulled up towards them. The ring alone gives the exact plane."""
    frame, truth = synth_frame(
        np.random.default_rng(0), kinds=[ObjectKind.BLOCK], noise=NoiseModel.none()
    )
    (obj,) = truth["objects"]
    crop = frustum_crop(frame.depth_m, frame.intrinsics, tuple(obj["bbox_xyxy"]))
    assert isinstance(crop, Crop)
    T = frame.T_base_camera
    plane = plane_ok(
        segment_table(crop.points_camera, in_box=crop.in_box, normal_prior=table_normal_camera(T))
    )
    assert np.degrees(np.arccos(min(plane.normal @ T[2, :3], 1.0))) < 0.01
    assert plane.d == pytest.approx(T[2, 3], abs=1e-4)
