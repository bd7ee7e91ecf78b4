"""Tests of bevgrasp_cli.pose: footprint moments (eq. 18–20), closing axis, height, grasp."""

from __future__ import annotations

import numpy as np
import pytest

from bevgrasp_cli.bev import BevGrid
from bevgrasp_cli.pose import (
    FootprintShape,
    ShapeKind,
    T_plane_grasp_from,
    closing_axis_xy,
    footprint_shape,
    grasp_height_m,
    quantile,
)
from bevgrasp_cli.transforms import check_transform
from bevgrasp_cli.types import Failure, Gripper

DELTA = 0.001  # fine cells, so that rasterised shapes are close to their outlines
N = 200
ORIGIN = np.array([-0.1, 0.05])


def grid() -> BevGrid:
    empty = np.zeros((N, N), np.uint8)
    return BevGrid(empty, empty, ORIGIN, DELTA, np.eye(4))


def cell_centres() -> np.ndarray:
    rr, cc = np.mgrid[0:N, 0:N]
    return np.stack([ORIGIN[0] + (cc + 0.5) * DELTA, ORIGIN[1] + (rr + 0.5) * DELTA], axis=-1)


def rectangle(centre, length, width, yaw) -> np.ndarray:
    """(N, N) bool: the cells whose centre lies in the rotated rectangle."""
    rel = cell_centres() - centre
    c, s = np.cos(yaw), np.sin(yaw)
    along = rel[..., 0] * c + rel[..., 1] * s
    across = -rel[..., 0] * s + rel[..., 1] * c
    return (np.abs(along) < length / 2) & (np.abs(across) < width / 2)


def disc(centre, radius) -> np.ndarray:
    rel = cell_centres() - centre
    return np.hypot(rel[..., 0], rel[..., 1]) < radius


def points_of(mask: np.ndarray) -> np.ndarray:
    """Plane points on a 4 × 4 sub-lattice of every cell of mask (a dense, even sampling)."""
    rr, cc = np.nonzero(mask)
    sub = (np.arange(4) + 0.5) / 4
    du, dv = (a.ravel() for a in np.meshgrid(sub, sub))
    cols = (cc[:, None] + du).ravel()
    rows = (rr[:, None] + dv).ravel()
    return ORIGIN + np.column_stack([cols, rows]) * DELTA


def shape_ok(out) -> FootprintShape:
    assert isinstance(out, FootprintShape), out
    return out


def angle_mod(a: np.ndarray, b: np.ndarray, period_deg: float) -> float:
    """Smallest angle between the directions of two 2-vectors, modulo ``period_deg``."""
    d = np.degrees(np.arctan2(a[1], a[0]) - np.arctan2(b[1], b[0])) % period_deg
    return float(min(d, period_deg - d))


def test_axis_aligned_rectangle_is_exact():
    mask = np.zeros((N, N), bool)
    mask[40:80, 30:130] = True  # 100 × 40 cells: x 0.1 m, y 0.04 m
    shape = shape_ok(footprint_shape(mask, grid()))
    np.testing.assert_allclose(
        shape.centre_xy_m, ORIGIN + np.array([80.0, 60.0]) * DELTA, atol=1e-12
    )
    assert shape.kind is ShapeKind.ELONGATED
    assert abs(shape.major_axis_xy[0]) == pytest.approx(1.0, abs=1e-12)
    assert shape.extent_major_m == pytest.approx(0.1, abs=1e-12)
    assert shape.extent_minor_m == pytest.approx(0.04, abs=1e-12)
    assert shape.area_m2 == pytest.approx(0.004, abs=1e-12)
    assert np.linalg.norm(shape.major_axis_xy) == pytest.approx(1.0)


@pytest.mark.parametrize("yaw_deg", [0.0, 17.0, 45.0, 90.0, 123.0, -60.0])
def test_rotated_rectangle_centre_and_axis(yaw_deg):
    centre = np.array([0.0, 0.15])  # no cell centre on the outline at 0° and 90°
    yaw = np.radians(yaw_deg)
    mask = rectangle(centre, 0.1, 0.04, yaw)
    shape = shape_ok(footprint_shape(mask, grid()))
    np.testing.assert_allclose(shape.centre_xy_m, centre, atol=1e-4)
    axis = np.array([np.cos(yaw), np.sin(yaw)])
    assert angle_mod(shape.major_axis_xy, axis, 180.0) < 1.0
    assert shape.kind is ShapeKind.ELONGATED
    assert shape.area_m2 == pytest.approx(0.004, rel=0.02)
    # with the object's own points the extents are measured on them
    pts = points_of(mask)
    shape = shape_ok(footprint_shape(mask, grid(), points_xy_m=pts, top_xy_m=pts))
    assert angle_mod(shape.major_axis_xy, axis, 180.0) < 1.0
    assert shape.extent_major_m == pytest.approx(0.1, abs=0.002)
    assert shape.extent_minor_m == pytest.approx(0.04, abs=0.002)


@pytest.mark.parametrize("yaw_deg", [0.0, 20.0, 37.0, 65.0, -10.0])
def test_square_is_square_with_its_yaw(yaw_deg):
    centre = np.array([0.0, 0.15])
    yaw = np.radians(yaw_deg)
    mask = rectangle(centre, 0.05, 0.05, yaw)
    pts = points_of(mask)
    shape = shape_ok(footprint_shape(mask, grid(), points_xy_m=pts, top_xy_m=pts))
    assert shape.kind is ShapeKind.SQUARE
    assert angle_mod(shape.major_axis_xy, np.array([np.cos(yaw), np.sin(yaw)]), 90.0) < 1.0
    np.testing.assert_allclose(shape.centre_xy_m, centre, atol=1e-4)
    assert shape.extent_major_m == pytest.approx(0.05, abs=0.002)
    assert shape.extent_minor_m == pytest.approx(0.05, abs=0.002)


def test_square_cells_alone_have_no_reliable_yaw():
    """Eq. 20 on a square's cells: isotropic moments, so it cannot say square from round."""
    mask = rectangle(np.array([0.0, 0.15]), 0.05, 0.05, np.radians(30.0))
    shape = shape_ok(footprint_shape(mask, grid()))
    assert shape.kind is ShapeKind.ELONGATED  # the paper's method has no other kind


def test_disc_is_round():
    centre = np.array([-0.01, 0.16])
    mask = disc(centre, 0.03)
    pts = points_of(mask)
    shape = shape_ok(footprint_shape(mask, grid(), points_xy_m=pts, top_xy_m=pts))
    assert shape.kind is ShapeKind.ROUND
    np.testing.assert_allclose(shape.centre_xy_m, centre, atol=1e-4)
    # The extents trim 0.5 % of the points on each side: on a disc that is a 1.2 mm cap
    # each side, so the diameter reads ~4 % short (a rectangle's sides lose only 0.5 %).
    assert shape.extent_major_m == pytest.approx(0.06, abs=0.003)
    assert shape.extent_minor_m == pytest.approx(0.06, abs=0.003)
    assert shape.area_m2 == pytest.approx(np.pi * 0.03**2, rel=0.02)


def test_coverage_weights_the_moments():
    mask = np.zeros((N, N), bool)
    mask[50:60, 50:70] = True
    coverage = mask.astype(np.float32)
    coverage[50:60, 50] = 0.5  # a half-covered rim column on the left
    shape = shape_ok(footprint_shape(mask, grid(), coverage=coverage))
    cols = np.arange(50, 70, dtype=float)
    weights = np.where(cols == 50, 0.5, 1.0)
    col_c = (cols * weights).sum() / weights.sum()
    np.testing.assert_allclose(
        shape.centre_xy_m, ORIGIN + (np.array([col_c, 54.5]) + 0.5) * DELTA, atol=1e-12
    )
    assert shape.area_m2 == pytest.approx(195 * DELTA**2, abs=1e-12)


def test_tiny_footprint_is_a_failure():
    mask = np.zeros((N, N), bool)
    mask[10, 10:12] = True
    out = footprint_shape(mask, grid())
    assert isinstance(out, Failure) and out.reason == "footprint too small: 2 cells"


# ------------------------------------------------------------------------------ closing axis


def shape_of(kind: ShapeKind, major_deg: float) -> FootprintShape:
    a = np.radians(major_deg)
    return FootprintShape(np.zeros(2), np.array([np.cos(a), np.sin(a)]), 0.1, 0.04, 0.004, kind)


@pytest.mark.parametrize("pref", [np.array([1.0, 0.0]), np.array([-0.2, -1.0])])
def test_closing_axis_elongated_is_across_the_major_axis(pref):
    axis = closing_axis_xy(shape_of(ShapeKind.ELONGATED, 30.0), pref)
    a = np.radians(120.0)
    assert abs(axis @ [np.cos(a), np.sin(a)]) == pytest.approx(1.0, abs=1e-12)
    assert axis @ pref >= 0.0 and np.linalg.norm(axis) == pytest.approx(1.0)


def test_closing_axis_square_takes_the_side_nearer_the_preferred():
    sq = shape_of(ShapeKind.SQUARE, 30.0)
    near_major = closing_axis_xy(sq, np.array([np.cos(0.6), np.sin(0.6)]))  # 34° from 30°
    np.testing.assert_allclose(near_major, sq.major_axis_xy, atol=1e-12)
    near_minor = closing_axis_xy(sq, np.array([-1.0, 1.0]))  # 135°: nearer 120° than 30°
    a = np.radians(120.0)
    np.testing.assert_allclose(near_minor, [np.cos(a), np.sin(a)], atol=1e-12)
    flipped = closing_axis_xy(sq, np.array([-np.cos(0.6), -np.sin(0.6)]))
    np.testing.assert_allclose(flipped, -sq.major_axis_xy, atol=1e-12)


def test_closing_axis_round_is_the_preferred_direction():
    axis = closing_axis_xy(shape_of(ShapeKind.ROUND, 30.0), np.array([0.0, -3.0]))
    np.testing.assert_allclose(axis, [0.0, -1.0], atol=1e-12)


# ------------------------------------------------------------------------------ height


def test_grasp_height_is_half_the_object():
    assert grasp_height_m(0.04, Gripper()) == pytest.approx(0.02)
    assert grasp_height_m(0.1, Gripper()) == pytest.approx(0.05)


def test_grasp_height_of_tall_objects_keeps_the_palm_clear():
    g = Gripper(finger_depth_m=0.06, clearance_m=0.01)
    z = grasp_height_m(0.19, g)
    assert isinstance(z, float)
    assert z == pytest.approx(0.19 + 0.01 - 0.06)
    assert z + g.finger_depth_m == pytest.approx(0.19 + g.clearance_m)  # palm just clears
    assert z > 0.19 / 2


def test_grasp_height_with_short_fingers_is_a_failure():
    g = Gripper(finger_depth_m=0.015, clearance_m=0.01)
    out = grasp_height_m(0.05, g)
    assert isinstance(out, Failure)
    assert out.reason.startswith("the palm would hit the object's top: fingers of 0.015 m")
    assert "0.050 m tall object with 0.01 m clearance" in out.reason
    # the tips reach only 5 mm below the top: too little overlap for a 2 cm object too,
    # which longer fingers hold at half height
    assert isinstance(grasp_height_m(0.02, g), Failure)
    assert grasp_height_m(0.02, Gripper(finger_depth_m=0.03)) == pytest.approx(0.01)


def test_grasp_height_never_below_the_fingertip_minimum():
    assert grasp_height_m(0.01, Gripper()) == pytest.approx(0.005)


def test_grasp_height_failure_for_a_flat_object_does_not_blame_the_palm():
    """An 8 mm tall object: tips cannot go below 5 mm, so the overlap is too small. The palm
    (at 5 mm + 6 cm) is nowhere near the top; the reason must not say it would hit it."""
    out = grasp_height_m(0.008, Gripper())
    assert isinstance(out, Failure)
    assert "palm" not in out.reason, out.reason


# ------------------------------------------------------------------------------ grasp frame


@pytest.mark.parametrize("yaw_deg", [0.0, 33.0, -150.0])
def test_plane_grasp_is_rigid_with_z_down(yaw_deg):
    a = np.radians(yaw_deg)
    closing = np.array([np.cos(a), np.sin(a)])
    T = T_plane_grasp_from(np.array([0.1, -0.2]), closing, 0.03)
    check_transform(T, tol=1e-12)
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, -1.0], atol=1e-15)
    np.testing.assert_allclose(T[:3, 0], [*closing, 0.0], atol=1e-15)
    np.testing.assert_allclose(T[:3, 1], np.cross(T[:3, 2], T[:3, 0]), atol=1e-15)
    np.testing.assert_allclose(T[:3, 3], [0.1, -0.2, 0.03], atol=1e-15)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)


def test_quantile_is_nearest_rank():
    values = np.arange(101, dtype=float)[::-1]
    assert quantile(values, 0.95) == 95.0
    assert quantile(values, 0.0) == 0.0 and quantile(values, 1.0) == 100.0
    assert quantile(np.array([3.0]), 0.5) == 3.0


def test_jaws_blocked_by_a_neighbour_on_a_finger_patch():
    from bevgrasp_cli.pose import jaws_blocked
    from bevgrasp_cli.types import Gripper

    centre, axis, width = np.zeros(2), np.array([1.0, 0.0]), 0.06
    # A neighbour's points where the +x finger comes down (x = 0.03 … 0.045 m).
    near = np.column_stack([np.full(5, 0.035), np.linspace(-0.005, 0.005, 5)])
    assert jaws_blocked(centre, axis, width, near, Gripper())
    # The same points seen along the other axis are clear of both fingers.
    assert not jaws_blocked(centre, np.array([0.0, 1.0]), width, near, Gripper())
    # Far beyond the finger, or nothing at all, blocks nothing.
    assert not jaws_blocked(centre, axis, width, near + np.array([0.05, 0.0]), Gripper())
    assert not jaws_blocked(centre, axis, width, np.zeros((0, 2)), Gripper())


def test_alternative_closing_axes_follow_the_shape():
    from bevgrasp_cli.pose import FootprintShape, ShapeKind, alternative_closing_axes

    def shape(kind):
        return FootprintShape(np.zeros(2), np.array([1.0, 0.0]), 0.05, 0.05, 0.0025, kind)

    x = np.array([0.0, 1.0])
    assert len(alternative_closing_axes(shape(ShapeKind.ELONGATED), x)) == 1
    square = alternative_closing_axes(shape(ShapeKind.SQUARE), x)
    assert len(square) == 2 and abs(square[0] @ square[1]) < 1e-12
    round_ = alternative_closing_axes(shape(ShapeKind.ROUND), x)
    assert len(round_) == 4 and all(abs(np.linalg.norm(a) - 1) < 1e-12 for a in round_)


def test_a_tall_neighbour_under_the_palm_blocks_a_short_one_does_not():
    from bevgrasp_cli.pose import jaws_blocked
    from bevgrasp_cli.types import Gripper

    centre, axis, width = np.zeros(2), np.array([1.0, 0.0]), 0.05
    # Points 6 cm out along the closing axis: beyond the finger patch, under the 16 cm palm.
    pts = np.column_stack([np.full(5, 0.06), np.linspace(-0.01, 0.01, 5)])
    tall, short = np.full(5, 0.12), np.full(5, 0.03)
    g = Gripper()
    assert jaws_blocked(centre, axis, width, pts, g, neighbours_height_m=tall, palm_height_m=0.09)
    assert not jaws_blocked(
        centre, axis, width, pts, g, neighbours_height_m=short, palm_height_m=0.09
    )
    assert not jaws_blocked(centre, axis, width, pts, g)  # no heights: fingers only
