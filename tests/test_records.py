"""Tests of bevgrasp_cli.io.records: the JSON Lines records of DESIGN §3."""

from __future__ import annotations

import functools
import json
from dataclasses import replace

import numpy as np
import pytest

from bevgrasp_cli.errors import ReaderError
from bevgrasp_cli.io.records import (
    RecordWriter,
    detection_record,
    error_record,
    grasp_record,
    read_detections,
    read_detections_path,
)
from bevgrasp_cli.pipeline import PipelineConfig, grasp_object
from bevgrasp_cli.synth import NoiseModel, ObjectKind, synth_frame
from bevgrasp_cli.transforms import matrix_from_rpy
from bevgrasp_cli.types import Detection, Grasp, Method

DET = Detection("000003", 1, "box", 0.87654321, (10, 20, 110, 90))


@functools.cache
def synth_grasp() -> tuple[Grasp, Detection, np.ndarray]:
    frame, truth = synth_frame(
        np.random.default_rng(0), kinds=[ObjectKind.BOX], noise=NoiseModel.none()
    )
    (obj,) = truth["objects"]
    det = Detection(frame.name, 0, obj["class"], 0.9, tuple(obj["bbox_xyxy"]))
    grasp = grasp_object(frame, det, PipelineConfig()).outcome
    assert isinstance(grasp, Grasp), grasp
    return grasp, det, frame.T_base_camera


def test_detection_record_layout():
    rec = detection_record(DET)
    assert rec == {
        "frame": "000003",
        "object": 1,
        "class": "box",
        "score": 0.876543,
        "bbox_xyxy": [10, 20, 110, 90],
    }
    assert list(rec) == ["frame", "object", "class", "score", "bbox_xyxy"]
    assert all(type(v) is int for v in rec["bbox_xyxy"])


def test_error_records():
    assert error_record("000001", "no table in view") == {
        "frame": "000001",
        "error": "no table in view",
    }
    assert error_record("000001", "no hole", 2) == {
        "frame": "000001",
        "object": 2,
        "error": "no hole",
    }


def test_grasp_record_keys_and_values():
    grasp, det, T_base_camera = synth_grasp()
    rec = grasp_record(grasp, det, T_base_camera)
    json.loads(json.dumps(rec))  # plain JSON
    for key in (
        "frame", "object", "class", "score", "bbox_xyxy", "frame_id", "position",
        "quaternion_xyzw", "rpy", "width", "object_height", "table", "method", "timing_ms",
    ):  # fmt: skip
        assert key in rec, key
    assert rec["frame"] == "000000" and rec["object"] == 0 and rec["class"] == "box"
    assert rec["bbox_xyxy"] == list(det.bbox_xyxy)
    assert rec["frame_id"] == "base"
    assert rec["method"] == Method.FUSED.value == "fused"
    T = grasp.T_ref_grasp
    np.testing.assert_allclose(rec["position"], T[:3, 3], atol=1e-6)
    q = np.array(rec["quaternion_xyzw"])
    assert q.shape == (4,) and np.linalg.norm(q) == pytest.approx(1.0, abs=1e-5)
    x, y, z, w = q
    R_q = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    np.testing.assert_allclose(R_q, T[:3, :3], atol=1e-5)
    np.testing.assert_allclose(matrix_from_rpy(np.array(rec["rpy"])), T[:3, :3], atol=1e-5)
    # a top grasp: roll ±π (z down), pitch ≈ 0
    assert abs(abs(rec["rpy"][0]) - np.pi) < np.radians(1.0)
    assert abs(rec["rpy"][1]) < np.radians(1.0)
    assert rec["width"] == pytest.approx(grasp.width_m, abs=1e-6)
    assert rec["object_height"] == pytest.approx(grasp.object_height_m, abs=1e-6)
    assert rec["yaw_defined"] is True
    assert rec["footprint_area_m2"] == pytest.approx(grasp.footprint_area_m2, abs=1e-6)
    assert set(rec["timing_ms"]) == {"crop", "segment", "bev", "pose"}
    # the table is the base plane z = 0 (to within the ~0.05° / 0.5 mm that the bottom
    # few millimetres of the box's sides, within τ of the table, pull the refined plane)
    np.testing.assert_allclose(rec["table"]["normal"], [0.0, 0.0, 1.0], atol=2e-3)
    assert np.linalg.norm(rec["table"]["normal"]) == pytest.approx(1.0, abs=1e-5)
    assert rec["table"]["d"] == pytest.approx(0.0, abs=1e-3)


def test_grasp_record_table_plane_in_any_reference_frame():
    grasp, det, _ = synth_grasp()
    camera = grasp_record(grasp, det, np.eye(4))
    np.testing.assert_allclose(camera["table"]["normal"], grasp.plane.normal, atol=1e-6)
    assert camera["table"]["d"] == pytest.approx(grasp.plane.d, abs=1e-6)
    # for any frame: points of the table satisfy n·p + d = 0 there
    rng = np.random.default_rng(0)
    foot_camera = -grasp.plane.d * grasp.plane.normal
    for _ in range(5):
        R = matrix_from_rpy(rng.uniform(-np.pi, np.pi, 3))
        T_ref_camera = np.eye(4)
        T_ref_camera[:3, :3], T_ref_camera[:3, 3] = R, rng.uniform(-1, 1, 3)
        rec = grasp_record(grasp, det, T_ref_camera)
        n, d = np.array(rec["table"]["normal"]), rec["table"]["d"]
        foot_ref = T_ref_camera[:3, :3] @ foot_camera + T_ref_camera[:3, 3]
        assert n @ foot_ref + d == pytest.approx(0.0, abs=1e-5)
        camera_ref = T_ref_camera[:3, 3]
        assert n @ camera_ref + d == pytest.approx(grasp.plane.d, abs=1e-5)


def test_grasp_record_of_a_camera_frame_grasp():
    grasp, det, _ = synth_grasp()
    cam = replace(grasp, frame_id="camera")
    assert grasp_record(cam, det, np.eye(4))["frame_id"] == "camera"


# ------------------------------------------------------------------------------ reading


GOOD = [
    '{"frame": "000000", "object": 0, "class": "box", "score": 0.93, "bbox_xyxy": [1, 2, 30, 40]}',
    "",
    '{"frame": "000000", "object": 1, "class": "bottle", "score": 0.5, "bbox_xyxy": [50, 60, 70, 80]}',  # noqa: E501
    '{"frame": "000001", "bbox_xyxy": [5.4, 6.6, 30, 40]}',
    '{"frame": "000002", "error": "no table in view: the depth image has no readings"}',
    '{"frame": "000003", "object": 0, "error": "no negative space"}',
]


def test_read_detections_parses_good_lines():
    dets, _ = read_detections(GOOD)
    assert set(dets) == {"000000", "000001"}
    assert dets["000000"] == [
        Detection("000000", 0, "box", 0.93, (1, 2, 30, 40)),
        Detection("000000", 1, "bottle", 0.5, (50, 60, 70, 80)),
    ]
    # defaults for what a bare detection leaves out; coordinates rounded to pixels
    assert dets["000001"] == [Detection("000001", 0, "object", 1.0, (5, 7, 30, 40))]
    assert all(type(v) is int for v in dets["000001"][0].bbox_xyxy)


def test_read_detections_propagates_upstream_frame_errors():
    _, errors = read_detections(GOOD)
    assert errors == {"000002": "no table in view: the depth image has no readings"}


def test_detection_records_round_trip():
    recs = [detection_record(DET), detection_record(replace(DET, object=2, score=0.25))]
    dets, errors = read_detections(json.dumps(r) for r in recs)
    assert errors == {}
    assert dets == {"000003": [replace(DET, score=0.876543), replace(DET, object=2, score=0.25)]}


def test_grasp_records_read_back_as_detections():
    grasp, det, T_base_camera = synth_grasp()
    dets, _ = read_detections([json.dumps(grasp_record(grasp, det, T_base_camera))])
    assert dets == {det.frame: [det]}


@pytest.mark.parametrize(
    ("bad", "pattern"),
    [
        ("{not json", r"^detections line 2 is not JSON: "),
        ("[1, 2, 3]", r"^detections line 2: a record must be a JSON object, got list$"),
        ('{"bbox_xyxy": [1, 2, 3, 4]}', r"^detections line 2: detection record has no 'frame'$"),
        ('{"frame": "a"}', r"detection record has no 'bbox_xyxy'"),
        ('{"frame": "a", "bbox_xyxy": [1, 2, 3]}', r"'bbox_xyxy' must be 4 finite numbers"),
        ('{"frame": "a", "bbox_xyxy": "1 2 3 4"}', r"'bbox_xyxy' must be 4 finite numbers"),
        ('{"frame": "a", "bbox_xyxy": [1, 2, NaN, 4]}', r"'bbox_xyxy' must be 4 finite numbers"),
        ('{"frame": "a", "bbox_xyxy": [1, 2, "3", 4]}', r"'bbox_xyxy' must be 4 finite numbers"),
        ('{"frame": "a", "bbox_xyxy": [true, 2, 3, 4]}', r"'bbox_xyxy' must be 4 finite numbers"),
        ('{"frame": "a", "bbox_xyxy": [1, 2, 3, 4], "score": "high"}', r"'score' must be a"),
        ('{"frame": "a", "bbox_xyxy": [1, 2, 3, 4], "score": Infinity}', r"'score' must be a"),
        ('{"frame": "a", "bbox_xyxy": [1, 2, 3, 4], "object": -1}', r"'object' must be a non-n"),
        ('{"frame": "a", "bbox_xyxy": [1, 2, 3, 4], "object": 1.5}', r"'object' must be a non-n"),
    ],
)
def test_read_detections_rejects_bad_lines_with_their_number(bad, pattern):
    with pytest.raises(ReaderError, match=pattern):
        read_detections([GOOD[0], bad, GOOD[2]])


def test_read_detections_names_its_source():
    with pytest.raises(ReaderError, match=r"^dets\.jsonl line 1 is not JSON"):
        read_detections(["}"], source="dets.jsonl")


def test_read_detections_path(tmp_path):
    path = tmp_path / "dets.jsonl"
    path.write_text("\n".join(GOOD) + "\n", encoding="utf-8")
    dets, errors = read_detections_path(str(path))
    assert len(dets["000000"]) == 2 and "000002" in errors
    path.write_text(GOOD[0] + "\n{oops\n", encoding="utf-8")
    with pytest.raises(ReaderError, match=r"dets\.jsonl line 2 is not JSON"):
        read_detections_path(str(path))
    with pytest.raises(ReaderError, match="cannot read detections"):
        read_detections_path(str(tmp_path / "missing.jsonl"))
    binary = tmp_path / "binary.jsonl"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ReaderError, match="is not a text file of JSON lines"):
        read_detections_path(str(binary))


# ------------------------------------------------------------------------------ writing


def test_record_writer_writes_whole_files(tmp_path):
    out = tmp_path / "grasps.jsonl"
    with RecordWriter(out) as writer:
        writer.write({"frame": "a", "object": 0})
        writer.write({"frame": "b", "error": "why"})
        assert not out.exists()  # published only at the end
    assert writer.count == 2
    lines = out.read_text(encoding="utf-8").splitlines()
    assert [json.loads(x) for x in lines] == [
        {"frame": "a", "object": 0},
        {"frame": "b", "error": "why"},
    ]
    assert list(tmp_path.iterdir()) == [out]


def test_record_writer_leaves_the_destination_on_failure(tmp_path):
    out = tmp_path / "grasps.jsonl"
    out.write_text("old\n", encoding="utf-8")
    with pytest.raises(RuntimeError), RecordWriter(out) as writer:
        writer.write({"frame": "a"})
        raise RuntimeError("boom")
    assert out.read_text(encoding="utf-8") == "old\n"
    assert list(tmp_path.iterdir()) == [out]


def test_record_writer_rejects_a_missing_folder(tmp_path):
    with pytest.raises(ReaderError, match="does not exist"):
        RecordWriter(tmp_path / "nope" / "out.jsonl")


def test_record_writer_to_stdout(capsys):
    with RecordWriter(None) as writer:
        writer.write({"frame": "a", "score": 0.5})
        writer.flush()
    assert json.loads(capsys.readouterr().out) == {"frame": "a", "score": 0.5}
