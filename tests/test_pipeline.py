"""Tests of bevgrasp_cli.pipeline: the crop → segment → bev → pose backend against exact truth.

The scenes are 640 × 480 at 0.7 m, the geometry the defaults are tuned for.
"""

from __future__ import annotations

import functools
import re
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from bevgrasp_cli import pose
from bevgrasp_cli.crop import Crop
from bevgrasp_cli.errors import PipelineError
from bevgrasp_cli.pipeline import ObjectResult, PipelineConfig, Stage, grasp_frame, grasp_object
from bevgrasp_cli.synth import NoiseModel, ObjectKind, synth_frame
from bevgrasp_cli.transforms import check_transform
from bevgrasp_cli.types import Detection, Failure, Frame, Grasp, Gripper, Method, Plane

KINDS = list(ObjectKind)
CLEARANCE = Gripper().clearance_m


@functools.cache
def scene(kind: ObjectKind, tilt_deg: float, noisy: bool, seed: int) -> tuple[Frame, dict]:
    noise = NoiseModel() if noisy else NoiseModel.none()
    frame, truth = synth_frame(
        np.random.default_rng(seed), kinds=[kind], tilt_deg=tilt_deg, noise=noise
    )
    (obj,) = truth["objects"]
    return frame, obj


def detection_of(obj: dict[str, Any], frame: str = "000000", index: int = 0) -> Detection:
    return Detection(frame, index, obj["class"], 0.9, tuple(obj["bbox_xyxy"]))


def grasp_ok(result: ObjectResult) -> Grasp:
    assert isinstance(result.outcome, Grasp), result.outcome
    return result.outcome


def yaw_error_deg(direction_xy: np.ndarray, truth_yaw: float, period_deg: float) -> float:
    d = (np.degrees(np.arctan2(direction_xy[1], direction_xy[0])) - truth_yaw) % period_deg
    return float(min(d, period_deg - d))


def check_against_truth(grasp: Grasp, obj: dict[str, Any], *, centre_m: float, yaw_deg: float):
    """The grasp of a synthetic object: centre, yaw, width, height and frame."""
    T = grasp.T_ref_grasp
    check_transform(T, tol=1e-9)
    T_obj = np.array(obj["T_base_object"])
    size = np.array(obj["size"])
    kind = ObjectKind(obj["class"])
    assert grasp.frame_id == "base"
    # centre in the table plane
    assert np.linalg.norm(T[:2, 3] - T_obj[:2, 3]) < centre_m
    # approach straight down
    assert np.degrees(np.arccos(np.clip(-T[2, 2], -1.0, 1.0))) < 1.0
    closing = T[:3, 0]
    assert abs(closing[2]) < np.sin(np.radians(1.0))
    obj_yaw = np.degrees(np.arctan2(T_obj[1, 0], T_obj[0, 0]))
    if kind is ObjectKind.BOX:  # close across the short side (object y), modulo 180°
        assert grasp.yaw_defined
        assert yaw_error_deg(closing, obj_yaw + 90.0, 180.0) < yaw_deg
        across = size[1]
    elif kind is ObjectKind.BLOCK:  # close along either side, modulo 90°
        assert grasp.yaw_defined
        assert yaw_error_deg(closing, obj_yaw, 90.0) < yaw_deg
        across = size[0]
    else:  # round: yaw is free; the fingers close across the line from the robot base
        assert not grasp.yaw_defined
        radial = T[:2, 3] / np.linalg.norm(T[:2, 3])
        assert abs(closing[:2] @ radial) < np.sin(np.radians(1.0))
        across = size[0]
    assert grasp.width_m == pytest.approx(across + 2 * CLEARANCE, abs=0.005)
    assert grasp.object_height_m == pytest.approx(size[2], abs=0.002)
    expected_z = pose.grasp_height_m(float(size[2]), Gripper())
    assert isinstance(expected_z, float)
    assert T[2, 3] == pytest.approx(expected_z, abs=0.002)
    # the table plane, in the camera frame, is the base z = 0 plane
    n_base = grasp_plane_normal_base(grasp, obj)
    assert np.degrees(np.arccos(np.clip(n_base[2], -1.0, 1.0))) < 0.5


def grasp_plane_normal_base(grasp: Grasp, obj: dict[str, Any]) -> np.ndarray:
    T_base_camera = np.array(obj["T_base_object"]) @ np.linalg.inv(np.array(obj["T_camera_object"]))
    return T_base_camera[:3, :3] @ grasp.plane.normal


# ------------------------------------------------------------------------------ accuracy


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("noisy", [False, True], ids=["exact", "noisy"])
@pytest.mark.parametrize("tilt_deg", [0.0, 40.0])
@pytest.mark.parametrize("kind", KINDS, ids=[k.value for k in KINDS])
def test_fused_grasp_matches_the_truth(kind, tilt_deg, noisy, seed):
    frame, obj = scene(kind, tilt_deg, noisy, seed)
    result = grasp_object(frame, detection_of(obj), PipelineConfig())
    grasp = grasp_ok(result)
    assert grasp.method is Method.FUSED
    check_against_truth(grasp, obj, centre_m=0.003, yaw_deg=2.0)
    assert grasp.frame == "000000" and grasp.object == 0 and grasp.score == 0.9
    assert grasp.class_name == obj["class"]
    assert set(grasp.timing_ms) == {"crop", "segment", "bev", "pose"}
    assert all(t >= 0 for t in grasp.timing_ms.values())
    # the footprint is the object's, not its shadow
    size = obj["size"]
    area = size[0] * size[1] if kind is not ObjectKind.BOTTLE else np.pi * size[0] ** 2 / 4
    assert grasp.footprint_area_m2 == pytest.approx(area, rel=0.15)


@pytest.mark.parametrize("noisy", [False, True], ids=["exact", "noisy"])
@pytest.mark.parametrize("tilt_deg", [0.0, 40.0])
@pytest.mark.parametrize("kind", KINDS, ids=[k.value for k in KINDS])
def test_positive_grasp_matches_the_truth(kind, tilt_deg, noisy):
    frame, obj = scene(kind, tilt_deg, noisy, 0)
    grasp = grasp_ok(grasp_object(frame, detection_of(obj), PipelineConfig(Method.POSITIVE)))
    assert grasp.method is Method.POSITIVE
    check_against_truth(grasp, obj, centre_m=0.003, yaw_deg=2.0)


@pytest.mark.parametrize("noisy", [False, True], ids=["exact", "noisy"])
def test_negative_grasp_of_a_box_seen_from_above(noisy):
    frame, obj = scene(ObjectKind.BOX, 0.0, noisy, 0)
    grasp = grasp_ok(grasp_object(frame, detection_of(obj), PipelineConfig(Method.NEGATIVE)))
    assert grasp.method is Method.NEGATIVE
    # the paper's method: eq. 20 on the staircase of hole cells is coarser in yaw
    check_against_truth(grasp, obj, centre_m=0.003, yaw_deg=5.0)


@pytest.mark.parametrize("noisy", [False, True], ids=["exact", "noisy"])
@pytest.mark.parametrize("kind", KINDS, ids=[k.value for k in KINDS])
def test_negative_centre_seen_from_above(kind, noisy):
    """Straight down there is no shadow: the paper's hole is the footprint. (Its yaw comes
    from eq. 20 alone, undefined for squares and discs, so only the centre is checked.)"""
    frame, obj = scene(kind, 0.0, noisy, 0)
    grasp = grasp_ok(grasp_object(frame, detection_of(obj), PipelineConfig(Method.NEGATIVE)))
    centre = np.array(obj["T_base_object"])[:2, 3]
    assert np.linalg.norm(grasp.T_ref_grasp[:2, 3] - centre) < 0.003
    assert np.degrees(np.arccos(np.clip(-grasp.T_ref_grasp[2, 2], -1.0, 1.0))) < 1.0


@pytest.mark.parametrize("kind", KINDS, ids=[k.value for k in KINDS])
def test_negative_centre_is_pushed_away_from_an_oblique_camera(kind):
    """The paper's known weakness: the hole holds the occlusion shadow, so its centre moves
    away from the camera, along the viewing direction; the fused method removes it."""
    frame, obj = scene(kind, 40.0, False, 0)
    centre = np.array(obj["T_base_object"])[:2, 3]
    view = centre - frame.T_base_camera[:2, 3]
    view /= np.linalg.norm(view)
    negative = grasp_ok(grasp_object(frame, detection_of(obj), PipelineConfig(Method.NEGATIVE)))
    shift = negative.T_ref_grasp[:2, 3] - centre
    assert shift @ view > 0.005
    assert abs(shift[0] * view[1] - shift[1] * view[0]) < 0.002
    fused = grasp_ok(grasp_object(frame, detection_of(obj), PipelineConfig(Method.FUSED)))
    assert np.linalg.norm(fused.T_ref_grasp[:2, 3] - centre) < 0.003
    assert fused.footprint_area_m2 < negative.footprint_area_m2


def test_without_extrinsics_the_grasp_is_in_the_camera_frame():
    frame, obj = scene(ObjectKind.BOX, 40.0, False, 0)
    with_base = grasp_ok(grasp_object(frame, detection_of(obj), PipelineConfig()))
    bare = replace(frame, T_base_camera=None)
    grasp = grasp_ok(grasp_object(bare, detection_of(obj), PipelineConfig()))
    assert grasp.frame_id == "camera"
    T = grasp.T_ref_grasp
    check_transform(T, tol=1e-9)
    # approach along the table normal, into the table
    np.testing.assert_allclose(T[:3, 2], -grasp.plane.normal, atol=1e-9)
    # in the base frame, the same grasp (up to the grid's orientation and the symmetric sign)
    T_base = frame.T_base_camera @ T
    assert np.linalg.norm(T_base[:3, 3] - with_base.T_ref_grasp[:3, 3]) < 0.002
    assert abs(T_base[:3, 0] @ with_base.T_ref_grasp[:3, 0]) > np.cos(np.radians(1.0))


# ------------------------------------------------------------------------------ equivariance


def rz(angle: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", angle).as_matrix()
    return T


@pytest.mark.parametrize("kind", [ObjectKind.BOX, ObjectKind.BLOCK], ids=["box", "block"])
def test_moving_the_base_moves_the_grasp_exactly(kind):
    """Same image, T_base_camera' = M @ T_base_camera for a base translation M: the grasp is
    M @ T, or the same grasp turned about its approach by a symmetry of the footprint (180°
    for a box, any multiple of 90° for a block), which the base position picks."""
    frame, obj = scene(kind, 40.0, True, 1)
    det = detection_of(obj)
    T = grasp_ok(grasp_object(frame, det, PipelineConfig())).T_ref_grasp
    rng = np.random.default_rng(42)
    for _ in range(8):
        M = np.eye(4)
        M[:3, 3] = rng.uniform(-1.5, 1.5, 3)
        moved = replace(frame, T_base_camera=M @ frame.T_base_camera)
        T_moved = grasp_ok(grasp_object(moved, det, PipelineConfig())).T_ref_grasp
        turns = [0.0, np.pi] if kind is ObjectKind.BOX else [0.0, np.pi / 2, np.pi, -np.pi / 2]
        candidates = [M @ T @ rz(a) for a in turns]
        expected = min(candidates, key=lambda E: np.abs(E - T_moved).max())
        np.testing.assert_allclose(T_moved, expected, atol=1e-6)


def test_moving_the_base_moves_a_bottle_grasp_centre_exactly():
    frame, obj = scene(ObjectKind.BOTTLE, 40.0, True, 1)
    det = detection_of(obj)
    T = grasp_ok(grasp_object(frame, det, PipelineConfig())).T_ref_grasp
    rng = np.random.default_rng(43)
    for _ in range(4):
        M = np.eye(4)
        M[:3, 3] = rng.uniform(-1.5, 1.5, 3)
        moved = replace(frame, T_base_camera=M @ frame.T_base_camera)
        grasp = grasp_ok(grasp_object(moved, det, PipelineConfig()))
        np.testing.assert_allclose(grasp.T_ref_grasp[:3, 3], (M @ T)[:3, 3], atol=1e-6)
        np.testing.assert_allclose(grasp.T_ref_grasp[:3, 2], T[:3, 2], atol=1e-6)
        # yaw is free: the fingers close across the line from the (moved) base
        radial = grasp.T_ref_grasp[:2, 3] / np.linalg.norm(grasp.T_ref_grasp[:2, 3])
        assert abs(grasp.T_ref_grasp[:2, 0] @ radial) < np.sin(np.radians(0.1))


@pytest.mark.parametrize("kind", [ObjectKind.BOX, ObjectKind.BLOCK], ids=["box", "block"])
def test_rotating_the_base_rotates_the_grasp(kind):
    """A rigid base motion with a rotation (about z, tilted up to 8°): the BEV grid follows
    the base x axis, so the cells are cut differently; the grasp moves by M within the
    grid's discretisation."""
    frame, obj = scene(kind, 40.0, True, 1)
    det = detection_of(obj)
    T = grasp_ok(grasp_object(frame, det, PipelineConfig())).T_ref_grasp
    rng = np.random.default_rng(44)
    period = 180.0 if kind is ObjectKind.BOX else 90.0
    for _ in range(6):
        tilt = Rotation.from_rotvec(np.radians(8.0) * np.array([*rng.uniform(-0.7, 0.7, 2), 0]))
        M = np.eye(4)
        M[:3, :3] = (Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)) * tilt).as_matrix()
        M[:3, 3] = rng.uniform(-1.0, 1.0, 3)
        moved = replace(frame, T_base_camera=M @ frame.T_base_camera)
        T_moved = grasp_ok(grasp_object(moved, det, PipelineConfig())).T_ref_grasp
        expected = M @ T
        assert np.linalg.norm(T_moved[:3, 3] - expected[:3, 3]) < 0.0025
        np.testing.assert_allclose(T_moved[:3, 2], expected[:3, 2], atol=1e-6)
        c = abs(T_moved[:3, 0] @ expected[:3, 0])
        s = np.linalg.norm(np.cross(T_moved[:3, 0], expected[:3, 0]))
        d = np.degrees(np.arctan2(s, c)) % period
        assert min(d, period - d) < 1.0


# ------------------------------------------------------------------------------ gripper limits


def test_too_wide_for_the_gripper_is_a_failure():
    frame, obj = scene(ObjectKind.BOX, 40.0, False, 0)
    config = PipelineConfig(gripper=Gripper(max_opening_m=0.04))
    result = grasp_object(frame, detection_of(obj), config)
    assert isinstance(result.outcome, Failure)
    m = re.fullmatch(
        r"needs a (0\.\d{3}) m opening, more than the gripper's 0\.04 m", result.outcome.reason
    )
    assert m, result.outcome.reason
    assert float(m.group(1)) == pytest.approx(obj["size"][1] + 2 * CLEARANCE, abs=0.005)
    # what was found on the way is kept for diagnostics
    assert result.shape is not None and result.footprint is not None


def test_palm_hitting_the_top_is_a_failure():
    frame, obj = scene(ObjectKind.BOTTLE, 40.0, False, 0)
    config = PipelineConfig(gripper=Gripper(finger_depth_m=0.012))
    result = grasp_object(frame, detection_of(obj), config)
    assert isinstance(result.outcome, Failure)
    assert result.outcome.reason.startswith("the palm would hit the object's top")


# ------------------------------------------------------------------------------ stages


def test_until_crop_stops_after_the_crop():
    frame, obj = scene(ObjectKind.BOX, 40.0, False, 0)
    result = grasp_object(frame, detection_of(obj), PipelineConfig(), until=Stage.CROP)
    assert result.outcome is None
    assert isinstance(result.crop, Crop)
    assert result.plane is None and result.grid is None and result.shape is None


def test_until_segment_stops_after_the_plane():
    frame, obj = scene(ObjectKind.BOX, 40.0, False, 0)
    result = grasp_object(frame, detection_of(obj), PipelineConfig(), until=Stage.SEGMENT)
    assert result.outcome is None
    assert isinstance(result.plane, Plane) and isinstance(result.crop, Crop)
    assert result.object_points is not None
    assert result.object_points.shape == (len(result.crop.points_camera),)
    assert not (result.object_points & ~result.crop.in_box).any()
    assert result.grid is None and result.footprint is None
    # the plane is the table: base z = 0
    np.testing.assert_allclose(result.plane.normal, frame.T_base_camera[2, :3], atol=1e-3)
    assert result.plane.d == pytest.approx(frame.T_base_camera[2, 3], abs=1e-3)


def test_until_bev_stops_before_the_pose():
    frame, obj = scene(ObjectKind.BOX, 40.0, False, 0)
    result = grasp_object(frame, detection_of(obj), PipelineConfig(), until=Stage.BEV)
    assert result.outcome is None
    assert result.grid is not None and result.footprint is not None
    assert result.footprint.shape == result.grid.table.shape
    assert isinstance(result.shape, pose.FootprintShape)
    assert result.object_height_m == pytest.approx(obj["size"][2], abs=0.002)


def test_a_box_outside_the_image_fails_at_the_crop():
    frame, _ = scene(ObjectKind.BOX, 40.0, False, 0)
    det = Detection(frame.name, 0, "box", 0.5, (700, 10, 720, 30))
    result = grasp_object(frame, det, PipelineConfig())
    assert isinstance(result.outcome, Failure)
    assert result.outcome.reason == "box [700, 10, 720, 30] lies outside the 640×480 image"
    assert result.crop is None


def test_a_box_on_bare_table_has_no_object():
    frame, obj = scene(ObjectKind.BOX, 40.0, False, 0)
    x0, y0, x1, y1 = obj["bbox_xyxy"]
    # a box of the same size beside the object, on empty table (below it in the image)
    det = Detection(frame.name, 0, "box", 0.5, (x0, y1 + 60, x1, y1 + 60 + (y1 - y0) // 2))
    result = grasp_object(frame, det, PipelineConfig())
    assert isinstance(result.outcome, Failure)
    assert result.outcome.reason == "no object points above the table inside the box"
    assert isinstance(result.plane, Plane)


def test_no_table_in_view_is_a_failure():
    frame, obj = scene(ObjectKind.BOX, 40.0, False, 0)
    tilted = np.eye(4)
    tilted[:3, :3] = Rotation.from_euler("x", 60.0, degrees=True).as_matrix()
    wrong = replace(frame, T_base_camera=tilted @ frame.T_base_camera)
    result = grasp_object(wrong, detection_of(obj), PipelineConfig())
    assert isinstance(result.outcome, Failure)
    assert result.outcome.reason.startswith("no table in view")


def test_grasp_frame_runs_every_detection_in_order():
    frame, truth = synth_frame(np.random.default_rng(5), n_objects=2, noise=NoiseModel.none())
    dets = [detection_of(o, index=i) for i, o in enumerate(truth["objects"])]
    results = grasp_frame(frame, dets, PipelineConfig())
    assert [r.detection for r in results] == dets
    for r, o in zip(results, truth["objects"], strict=True):
        grasp = grasp_ok(r)
        centre = np.array(o["T_base_object"])[:2, 3]
        assert np.linalg.norm(grasp.T_ref_grasp[:2, 3] - centre) < 0.003


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"resolution_m": 0.0}, "resolution_m must be positive, got 0.0"),
        ({"plane_threshold_m": -1.0}, "plane_threshold_m must be positive"),
        ({"near_m": 1.0, "far_m": 0.5}, r"far_m \(0.5\) must exceed near_m \(1.0\)"),
        ({"margin": 3.5}, "margin must be between 0 and 3, got 3.5"),
    ],
)
def test_config_rejects_nonsense(kwargs, pattern):
    with pytest.raises(PipelineError, match=pattern):
        PipelineConfig(**kwargs)
