"""Tests of bevgrasp_cli.bev: plane frame, BEV grid (eq. 16–17), holes and footprints."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from bevgrasp_cli import bev
from bevgrasp_cli.crop import Crop, frustum_crop
from bevgrasp_cli.errors import PipelineError
from bevgrasp_cli.segment import segment_table, split_points, table_normal_camera
from bevgrasp_cli.synth import (
    NoiseModel,
    ObjectKind,
    Scene,
    SceneObject,
    default_intrinsics,
    look_at_camera,
    render,
    truth_objects,
)
from bevgrasp_cli.transforms import check_transform, invert_transform, transform_points
from bevgrasp_cli.types import Failure, Plane


def unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def manual_grid(table: np.ndarray, objects: np.ndarray | None = None, delta=0.005) -> bev.BevGrid:
    table = np.asarray(table, dtype=np.uint8)
    objects = np.zeros_like(table) if objects is None else np.asarray(objects, dtype=np.uint8)
    return bev.BevGrid(table, objects, np.array([0.0, 0.0]), delta, np.eye(4))


# ------------------------------------------------------------------------------ plane frame


@pytest.mark.parametrize("seed", range(5))
def test_plane_frame_is_rigid_z_normal_origin_at_the_camera_foot(seed):
    rng = np.random.default_rng(seed)
    n = unit(rng.normal(size=3))
    plane = Plane(normal=n, d=rng.uniform(0.3, 1.5))
    hint = rng.normal(size=3)
    T = bev.plane_frame(plane, hint)
    check_transform(T, tol=1e-9)
    np.testing.assert_allclose(T[:3, 2], n, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], -plane.d * n, atol=1e-12)
    assert plane.signed_distance_m(T[:3, 3][None])[0] == pytest.approx(0.0, abs=1e-12)
    # x is the hint projected onto the plane
    np.testing.assert_allclose(T[:3, 0], unit(hint - (hint @ n) * n), atol=1e-12)
    # the camera (origin of the camera frame) is straight above the plane origin, d up
    np.testing.assert_allclose(
        transform_points(invert_transform(T), np.zeros((1, 3)))[0], [0.0, 0.0, plane.d], atol=1e-12
    )


def test_plane_frame_with_a_hint_along_the_normal_uses_camera_x():
    plane = Plane(normal=np.array([0.0, 0.0, -1.0]), d=0.7)
    T = bev.plane_frame(plane, np.array([0.0, 0.0, 2.0]))
    check_transform(T, tol=1e-9)
    np.testing.assert_allclose(T[:3, 0], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(T[:3, 1], [0.0, -1.0, 0.0], atol=1e-12)  # y = z × x


def test_plane_frame_follows_base_x_for_a_looking_down_camera():
    T_base_camera = look_at_camera(np.array([0.5, 0.0, 0.0]), 0.7, 40.0)
    n = table_normal_camera(T_base_camera)
    T_camera_plane = bev.plane_frame(Plane(n, float(T_base_camera[2, 3])), T_base_camera[0, :3])
    T_base_plane = T_base_camera @ T_camera_plane
    # the plane frame is the base frame shifted to the camera's foot on the table
    np.testing.assert_allclose(T_base_plane[:3, :3], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(T_base_plane[:3, 3], [*T_base_camera[:2, 3], 0.0], atol=1e-12)


# ------------------------------------------------------------------------------ the grid


def test_cells_of_is_eq_16_floor_with_half_open_cells():
    delta = 0.125  # exact in binary, so the cell edges are exact
    grid = bev.BevGrid(
        np.zeros((4, 4), np.uint8),
        np.zeros((4, 4), np.uint8),
        np.array([-1.0, -0.5]),
        delta,
        np.eye(4),
    )
    xy = np.array(
        [
            [-1.0, -0.5],  # the corner: cell (0, 0)
            [-1.0 + 3 * delta, -0.5 + 2 * delta],  # on an edge: the cell to its right/up
            [-1.0 + 3 * delta - 1e-12, -0.5 + 2 * delta - 1e-12],  # just before it
            [-1.0 - 0.1 * delta, -0.5 - 1.5 * delta],  # before the origin: floor, not trunc
            [-1.0 + 9.99 * delta, -0.5 + 0.5 * delta],  # beyond the grid: out of range
        ]
    )
    row, col = grid.cells_of(xy)
    np.testing.assert_array_equal(col, [0, 3, 2, -1, 9])
    np.testing.assert_array_equal(row, [0, 2, 1, -2, 0])
    assert row.dtype == np.int64 and col.dtype == np.int64


def test_bev_grid_bounds_cells_and_rasterisation():
    rng = np.random.default_rng(0)
    delta = 0.005
    table = rng.uniform([-0.1, 0.2], [0.1, 0.35], (4000, 2))
    objects = rng.uniform([-0.02, 0.25], [0.03, 0.3], (300, 2))
    T = np.eye(4)
    grid = bev.bev_grid(table, objects, T, resolution_m=delta)
    lo = np.minimum(table.min(0), objects.min(0)) - 2 * delta
    np.testing.assert_allclose(grid.origin_xy_m, lo, atol=1e-15)
    assert grid.resolution_m == delta and grid.T_camera_plane is T
    rows, cols = grid.table.shape
    assert grid.objects.shape == (rows, cols)
    span = np.maximum(table.max(0), objects.max(0)) + 2 * delta - lo
    assert (cols, rows) == tuple(int(np.ceil(s / delta)) + 1 for s in span)
    assert grid.table.dtype == np.uint8 and grid.objects.dtype == np.uint8
    # every table point's cell is table (closing only adds cells)
    r, c = grid.cells_of(table)
    assert grid.table[r, c].all()
    # the object grid is the object points' cells, exactly (no closing)
    expected = np.zeros((rows, cols), np.uint8)
    r, c = grid.cells_of(objects)
    expected[r, c] = 1
    np.testing.assert_array_equal(grid.objects, expected)
    # the pad keeps every point's cell inside the grid
    for pts in (table, objects):
        r, c = grid.cells_of(pts)
        assert r.min() >= 1 and c.min() >= 1 and r.max() <= rows - 2 and c.max() <= cols - 2


def lattice(n: int, delta: float, missing: set[tuple[int, int]]) -> np.ndarray:
    """Table points at the centres of an n × n block of cells, some cells left out."""
    pts = [
        ((i + 0.5) * delta, (j + 0.5) * delta)
        for j in range(n)
        for i in range(n)
        if (j, i) not in missing
    ]
    return np.array(pts)


def test_closing_fills_small_gaps_and_keeps_holes():
    delta = 0.005
    gap = {(4, 4), (4, 5), (5, 4), (5, 5)}  # a 2 × 2 gap: filled by the 3 × 3 closing
    hole = {(r, c) for r in range(10, 13) for c in range(10, 13)}  # 3 × 3: kept
    grid = bev.bev_grid(
        lattice(20, delta, gap | hole), np.zeros((0, 2)), np.eye(4), resolution_m=delta
    )
    # lattice cells i ↦ grid cells i + 2 (the pad)
    assert grid.table[2 + 4 : 2 + 6, 2 + 4 : 2 + 6].all()
    assert not grid.table[2 + 10 : 2 + 13, 2 + 10 : 2 + 13].any()
    assert grid.table[2:22, 2:22].sum() == 400 - 9
    labels, count = bev.holes(grid)
    assert count == 1
    np.testing.assert_array_equal(np.argwhere(labels == 1), np.argwhere(labels > 0))
    assert (labels == 1).sum() == 9


def test_bev_grid_rejects_bad_resolution_and_huge_grids():
    pts = np.array([[0.0, 0.0], [1.0, 1.0]])
    with pytest.raises(PipelineError, match="resolution_m must be positive, got 0"):
        bev.bev_grid(pts, np.zeros((0, 2)), np.eye(4), resolution_m=0.0)
    with pytest.raises(PipelineError, match=r"BEV grid of \d+×\d+ cells is too large"):
        bev.bev_grid(pts * 20.0, np.zeros((0, 2)), np.eye(4), resolution_m=0.005)


# ------------------------------------------------------------------------------ holes


def ring_table() -> np.ndarray:
    """A 12 × 12 table: an enclosed 3 × 3 hole, a notch open to the border, a diagonal pocket."""
    t = np.ones((12, 12), np.uint8)
    t[4:7, 4:7] = 0  # enclosed hole
    t[0:3, 9:12] = 0  # touches the border
    t[10, 1] = 0  # meets the border cell (11, 0) only at a corner: enclosed (4-connectivity)
    t[11, 0] = 0  # a border cell
    return t


def test_holes_drop_components_touching_the_border():
    labels, count = bev.holes(manual_grid(ring_table()))
    assert labels.dtype == np.int32
    assert count == 2  # the 3 × 3 hole and the pocket that meets the border only at a corner
    hole_cells = {tuple(p) for p in np.argwhere(labels > 0)}
    assert {(r, c) for r in range(4, 7) for c in range(4, 7)} <= hole_cells
    assert (10, 1) in hole_cells  # 4-connectivity: a diagonal neighbour does not connect
    assert (11, 0) not in hole_cells and (0, 11) not in hole_cells
    assert len(hole_cells) == 10
    assert len({labels[5, 5], labels[10, 1]}) == 2


def test_holes_keep_open_components_when_asked():
    labels, count = bev.holes(manual_grid(ring_table()), enclosed_only=False)
    assert count == 4
    assert labels[0, 11] > 0 and labels[11, 0] > 0
    assert not labels[ring_table() == 1].any()


def two_holes() -> np.ndarray:
    t = np.ones((14, 20), np.uint8)
    t[3:10, 2:9] = 0  # 7 × 7
    t[4:7, 13:16] = 0  # 3 × 3
    return t


def test_negative_footprint_picks_the_hole_with_the_object_not_the_biggest():
    objects = np.zeros((14, 20), np.uint8)
    objects[5, 14] = 1  # the object's points fell in the small hole
    objects[0, 0] = 1  # a stray cell on no hole
    hole = bev.negative_footprint(manual_grid(two_holes(), objects))
    assert isinstance(hole, np.ndarray) and hole.dtype == bool
    expected = np.zeros((14, 20), bool)
    expected[4:7, 13:16] = True
    np.testing.assert_array_equal(hole, expected)


def test_negative_footprint_votes_with_the_blob_when_given():
    objects = np.zeros((14, 20), np.uint8)
    objects[5, 5] = objects[6, 6] = 1  # a neighbour's cells in the big hole
    blob = np.zeros((14, 20), bool)
    blob[7, 14] = True  # the object's own blob, on the small hole's rim (dilated: touches)
    hole = bev.negative_footprint(manual_grid(two_holes(), objects), blob)
    assert isinstance(hole, np.ndarray)
    assert hole[4:7, 13:16].all() and hole.sum() == 9


def test_negative_footprint_without_object_cells_takes_the_largest_hole():
    hole = bev.negative_footprint(manual_grid(two_holes()))
    assert isinstance(hole, np.ndarray)
    assert hole[3:10, 2:9].all() and hole.sum() == 49


def test_negative_footprint_without_a_hole_is_a_failure():
    t = np.ones((10, 10), np.uint8)
    t[0:4, 0:4] = 0  # open to the border: not a hole
    out = bev.negative_footprint(manual_grid(t))
    assert isinstance(out, Failure)
    assert out.reason == "no negative space: the object's hole is not enclosed by table points"
    opened = bev.negative_footprint(manual_grid(t), enclosed_only=False)
    assert isinstance(opened, np.ndarray) and opened.sum() == 16


def test_positive_footprint_is_the_largest_closed_blob():
    objects = np.zeros((20, 20), np.uint8)
    objects[2:10:2, 2:10:2] = 1  # sparse 4 × 4 lattice: closes into one 7 × 7 blob
    objects[15:17, 15:17] = 1  # a small one
    mask = bev.positive_footprint(manual_grid(np.zeros((20, 20)), objects))
    assert isinstance(mask, np.ndarray)
    expected = np.zeros((20, 20), bool)
    expected[2:9, 2:9] = True
    np.testing.assert_array_equal(mask, expected)
    out = bev.positive_footprint(manual_grid(np.zeros((20, 20))))
    assert isinstance(out, Failure) and "no object points" in out.reason


def test_object_blob_is_the_blob_that_fills_the_box():
    objects = np.zeros((30, 30), np.uint8)
    objects[2:20, 2:20] = 1  # a big neighbour reaching into the box
    objects[24:28, 24:28] = 1  # the object's own, smaller blob
    grid = manual_grid(np.zeros((30, 30)), objects)
    rows, cols = np.nonzero(objects)
    # pixels: the small blob's points fill the box (100..140, 50..90); the big neighbour's
    # spread over a wider area that reaches well into the box
    own = rows >= 24
    uv = np.zeros((len(rows), 2))
    uv[own] = np.column_stack([100 + (cols[own] - 24) * 13, 50 + (rows[own] - 24) * 13])
    uv[~own] = np.column_stack([cols[~own] * 6 + 20, rows[~own] * 4 + 40])  # IoU ≈ 0.19
    blob = bev.object_blob(grid, rows, cols, uv, (100, 50, 140, 90))
    assert isinstance(blob, np.ndarray)
    expected = np.zeros((30, 30), bool)
    expected[24:28, 24:28] = True
    np.testing.assert_array_equal(blob, expected)
    # with no object cells at all: a failure
    empty = bev.object_blob(manual_grid(np.zeros((5, 5))), rows[:0], cols[:0], uv[:0], (0, 0, 5, 5))
    assert isinstance(empty, Failure)


# ------------------------------------------------------------------------------ fused


CAMERA = default_intrinsics()  # the defaults are tuned for 640 × 480 at about 0.7 m
TALL_BOX = SceneObject(
    ObjectKind.BOX,
    np.array([0.08, 0.05, 0.06]),
    np.array(
        [
            [np.cos(0.3), -np.sin(0.3), 0.0, 0.5],
            [np.sin(0.3), np.cos(0.3), 0.0, 0.02],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ]
    ),
    (40, 90, 200),
)


@functools.cache
def tilted_scene(noisy: bool):
    """The BEV stage's inputs for a 6 cm tall box seen from 40° off vertical."""
    T_base_camera = look_at_camera(np.array([0.5, 0.02, 0.0]), 0.7, 40.0)
    scene = Scene(objects=(TALL_BOX,))
    noise = NoiseModel() if noisy else NoiseModel.none()
    r = render(scene, CAMERA, T_base_camera, noise=noise, rng=np.random.default_rng(1))
    (truth,) = truth_objects(scene, CAMERA, T_base_camera, r.instance)
    crop = frustum_crop(r.depth_m, CAMERA, tuple(truth["bbox_xyxy"]))
    assert isinstance(crop, Crop)
    plane = segment_table(
        crop.points_camera, in_box=crop.in_box, normal_prior=table_normal_camera(T_base_camera)
    )
    assert isinstance(plane, Plane)
    height, table, above = split_points(crop.points_camera, plane)
    above &= crop.in_box
    T_camera_plane = bev.plane_frame(plane, T_base_camera[0, :3])
    pts = transform_points(invert_transform(T_camera_plane), crop.points_camera.astype(float))
    grid = bev.bev_grid(pts[table, :2], pts[above, :2], T_camera_plane)
    rows, cols = grid.cells_of(pts[above, :2])
    blob = bev.object_blob(grid, rows, cols, crop.uv[above], crop.tight_xyxy)
    assert isinstance(blob, np.ndarray)
    hole = bev.negative_footprint(grid, blob)
    assert isinstance(hole, np.ndarray)
    top = float(np.percentile(height[above], 95))
    return T_base_camera, r.depth_m, crop, plane, grid, blob, hole, top


def centre_base(grid: bev.BevGrid, mask: np.ndarray, T_base_camera: np.ndarray) -> np.ndarray:
    rr, cc = np.nonzero(mask)
    xy = bev.cells_xy_m(grid, rr, cc).mean(axis=0)
    return transform_points(T_base_camera @ grid.T_camera_plane, np.array([[*xy, 0.0]]))[0]


@pytest.mark.parametrize("noisy", [False, True], ids=["exact", "noisy"])
def test_fused_footprint_removes_the_occlusion_shadow(noisy):
    T_base_camera, depth, crop, plane, grid, blob, hole, top = tilted_scene(noisy)
    assert top == pytest.approx(0.06, abs=0.003)
    coverage = bev.fused_footprint(
        grid,
        hole,
        blob,
        tight_xyxy=crop.tight_xyxy,
        depth_m=depth,
        intrinsics=CAMERA,
        camera_height_m=plane.d,
        object_height_m=top,
    )
    assert isinstance(coverage, np.ndarray)
    assert coverage.dtype == np.float32 and coverage.shape == grid.table.shape
    assert set(np.unique(coverage)) <= {0.0, 0.5, 1.0}
    cell = grid.resolution_m**2
    true_area = 0.08 * 0.05
    assert coverage.sum() * cell == pytest.approx(true_area, rel=0.15)
    assert (coverage > 0).sum() * cell == pytest.approx(true_area, rel=0.2)
    # the paper's hole holds the shadow too: far larger, and its centre pushed away from
    # the camera (the camera is on the −x side, looking along +x)
    assert hole.sum() * cell > 1.6 * true_area
    true_centre = TALL_BOX.T_base_object[:3, 3]
    fused_c = centre_base(grid, coverage > 0, T_base_camera)
    hole_c = centre_base(grid, hole, T_base_camera)
    assert np.linalg.norm(fused_c[:2] - true_centre[:2]) < 0.003
    assert hole_c[0] - true_centre[0] > 0.015
    # every footprint cell is a hole cell or one of the object's own cells on its rim
    assert not ((coverage > 0) & ~hole & ~blob).any()


def test_fused_footprint_needs_the_camera_above_the_object():
    _, depth, crop, plane, grid, blob, hole, _ = tilted_scene(False)
    out = bev.fused_footprint(
        grid,
        hole,
        blob,
        tight_xyxy=crop.tight_xyxy,
        depth_m=depth,
        intrinsics=CAMERA,
        camera_height_m=plane.d,
        object_height_m=plane.d + 0.01,
    )
    assert isinstance(out, Failure) and "level with or above the camera" in out.reason


def test_seen_through_box_projects_plane_points():
    T_base_camera, _, crop, plane, grid, *_ = tilted_scene(False)
    T_plane_base = invert_transform(T_base_camera @ grid.T_camera_plane)
    box_centre = transform_points(T_plane_base, TALL_BOX.T_base_object[:3, 3][None])
    far_away = transform_points(T_plane_base, np.array([[0.9, 0.4, 0.0]]))
    behind = np.array([[0.0, 0.0, plane.d + 0.5]])  # above the camera: behind it
    inside, uv = bev.seen_through_box(
        grid, np.concatenate([box_centre, far_away, behind]), CAMERA, crop.tight_xyxy
    )
    np.testing.assert_array_equal(inside, [True, False, False])
    np.testing.assert_array_equal(uv[2], [-1.0, -1.0])
    x0, y0, x1, y1 = crop.tight_xyxy
    assert x0 <= uv[0, 0] < x1 and y0 <= uv[0, 1] < y1
