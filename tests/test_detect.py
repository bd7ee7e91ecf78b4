"""Tests of bevgrasp_cli.detect: the geometric detector and the frame's table plane."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from bevgrasp_cli.detect import GEOMETRIC_CLASS, detect_geometric, frame_table_plane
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
from bevgrasp_cli.types import Detection, Failure, Frame, Plane

SMALL = default_intrinsics(320, 240)


def iou(a, b) -> float:
    iw = max(0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def pose(x: float, y: float, yaw: float) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = x, y
    return T


def detections_ok(out) -> list[Detection]:
    assert isinstance(out, list), out
    return out


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("noisy", [False, True], ids=["exact", "noisy"])
def test_three_separated_objects_are_found(seed, noisy):
    noise = NoiseModel() if noisy else NoiseModel.none()
    frame, truth = synth_frame(
        np.random.default_rng(seed), n_objects=3, intrinsics=SMALL, noise=noise, name="000042"
    )
    dets = detections_ok(detect_geometric(frame))
    assert len(dets) == 3
    boxes = [o["bbox_xyxy"] for o in truth["objects"]]
    for box in boxes:
        assert max(iou(d.bbox_xyxy, box) for d in dets) > 0.7
    # one detection per object: each truth box is matched by a different detection
    best = {int(np.argmax([iou(d.bbox_xyxy, b) for d in dets])) for b in boxes}
    assert best == {0, 1, 2}
    for k, d in enumerate(dets):
        assert d.frame == "000042" and d.object == k and d.class_name == GEOMETRIC_CLASS
        assert 0.0 <= d.score <= 1.0
        assert all(isinstance(v, int) for v in d.bbox_xyxy)
    # image order: top to bottom, then left to right
    assert [d.bbox_xyxy[1] for d in dets] == sorted(d.bbox_xyxy[1] for d in dets)


def test_bare_table_has_no_detections():
    frame, _ = synth_frame(np.random.default_rng(0), n_objects=0, intrinsics=SMALL)
    assert detections_ok(detect_geometric(frame)) == []


def test_empty_depth_is_no_table():
    frame, _ = synth_frame(np.random.default_rng(0), n_objects=1, intrinsics=SMALL)
    empty = replace(frame, depth_m=np.zeros_like(frame.depth_m))
    out = detect_geometric(empty)
    assert isinstance(out, Failure)
    assert out.reason == "no table in view: the depth image has no readings"
    nan = replace(frame, depth_m=np.full_like(frame.depth_m, np.nan))
    assert isinstance(detect_geometric(nan), Failure)


def test_a_wall_is_not_a_table():
    """A camera looking almost horizontally at a flat wall 2 m away: the only plane in view
    is vertical in the base frame, so with T_base_camera there is no table."""
    T = look_at_camera(np.array([0.5, 0.0, 0.0]), 0.7, 80.0)
    depth = np.full((SMALL.height, SMALL.width), 2.0, np.float32)
    frame = Frame("wall", np.zeros((*depth.shape, 3), np.uint8), depth, SMALL, T)
    out = detect_geometric(frame)
    assert isinstance(out, Failure) and out.reason.startswith("no table in view")
    assert isinstance(frame_table_plane(frame), Failure)


def test_frame_table_plane_is_the_table_not_the_bigger_floor():
    box = SceneObject(ObjectKind.BOX, np.array([0.1, 0.06, 0.05]), pose(0.5, 0.0, 0.4), (9, 9, 9))
    scene = Scene(objects=(box,), table_half_extent_m=(0.3, 0.3))
    T = look_at_camera(np.array([0.5, 0.0, 0.0]), 1.6, 30.0)
    r = render(scene, SMALL, T, noise=NoiseModel.none())
    frame = Frame("far", r.color, r.depth_m, SMALL, T)
    plane = frame_table_plane(frame)
    assert isinstance(plane, Plane)
    # the floor holds several times the table's pixels, yet the table wins
    assert plane.d == pytest.approx(T[2, 3], abs=1e-3)
    assert np.degrees(np.arccos(plane.normal @ T[2, :3])) < 0.2
    (truth,) = truth_objects(scene, SMALL, T, r.instance)
    (det,) = detections_ok(detect_geometric(frame))
    assert iou(det.bbox_xyxy, truth["bbox_xyxy"]) > 0.7


def test_frame_table_plane_without_extrinsics():
    frame, _ = synth_frame(np.random.default_rng(1), n_objects=2, intrinsics=SMALL)
    plane = frame_table_plane(replace(frame, T_base_camera=None))
    assert isinstance(plane, Plane)
    assert np.degrees(np.arccos(plane.normal @ frame.T_base_camera[2, :3])) < 0.5
    assert plane.d == pytest.approx(frame.T_base_camera[2, 3], abs=2e-3)


def test_objects_overlapping_in_the_image_are_told_apart():
    """A tall bottle in front of a box: their pixels touch, but they stand apart on the table."""
    bottle = SceneObject(
        ObjectKind.BOTTLE, np.array([0.06, 0.06, 0.2]), pose(0.42, 0.0, 0.0), (40, 200, 40)
    )
    box = SceneObject(
        ObjectKind.BOX, np.array([0.1, 0.06, 0.05]), pose(0.58, 0.07, 0.0), (200, 40, 40)
    )
    scene = Scene(objects=(bottle, box))
    camera = default_intrinsics()
    T = look_at_camera(np.array([0.5, 0.0, 0.0]), 0.7, 60.0)
    r = render(scene, camera, T, noise=NoiseModel.none())
    truth = truth_objects(scene, camera, T, r.instance)
    assert iou(*(t["bbox_xyxy"] for t in truth)) > 0.0  # they do overlap in the image
    dets = detections_ok(detect_geometric(Frame("o", r.color, r.depth_m, camera, T)))
    assert len(dets) == 2
    for t in truth:
        assert max(iou(d.bbox_xyxy, t["bbox_xyxy"]) for d in dets) > 0.7


def test_a_lone_box_seen_steeply_at_low_resolution_is_one_detection():
    """At 320 × 240 and 70° from vertical, neighbouring pixels on the box top lie ~6.7 mm apart
    on the table, more than the 5 mm clustering cell: the box must still be one object."""
    box = SceneObject(ObjectKind.BOX, np.array([0.1, 0.06, 0.05]), pose(0.5, 0.0, 0.3), (9, 9, 9))
    scene = Scene(objects=(box,))
    T = look_at_camera(np.array([0.5, 0.0, 0.0]), 0.7, 70.0)
    r = render(scene, SMALL, T, noise=NoiseModel.none())
    dets = detections_ok(detect_geometric(Frame("steep", r.color, r.depth_m, SMALL, T)))
    assert len(dets) == 1, [d.bbox_xyxy for d in dets]


def test_same_seed_same_detections():
    frame, _ = synth_frame(np.random.default_rng(7), n_objects=2, intrinsics=SMALL)
    assert detect_geometric(frame, seed=3) == detect_geometric(frame, seed=3)
