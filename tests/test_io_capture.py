"""Tests of bevgrasp_cli.io.capture: capture folders read, written and rejected."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from bevgrasp_cli.errors import ReaderError
from bevgrasp_cli.io import capture_write as capture_write_module
from bevgrasp_cli.io.capture import (
    Capture,
    TruthObject,
    open_capture,
    read_extrinsics_json,
    read_intrinsics_json,
    write_capture,
)
from bevgrasp_cli.types import Frame, Intrinsics

REAL = Path(__file__).resolve().parents[2] / "shared" / "real"
W, H = 64, 48


# --------------------------------------------------------------------------- builders


def make_intrinsics(width: int = W, height: int = H, fx: float = 60.0) -> Intrinsics:
    K = np.array([[fx, 0.0, 31.5], [0.0, 61.25, 23.75], [0.0, 0.0, 1.0]])
    return Intrinsics(width, height, K, np.array([0.1, -0.05, 0.001, 0.002, 0.01]))


def make_rigid(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    T = np.eye(4)
    T[:3, :3] = q
    T[:3, 3] = rng.uniform(-1.0, 1.0, 3)
    return T


def make_frame(
    name: str,
    rng: np.random.Generator,
    intrinsics: Intrinsics | None = None,
    T_base_camera: np.ndarray | None = None,
) -> Frame:
    intrinsics = intrinsics or make_intrinsics()
    shape = (intrinsics.height, intrinsics.width)
    color = rng.integers(0, 256, (*shape, 3), dtype=np.uint8)
    depth_m = rng.uniform(0.3, 3.0, shape).astype(np.float32)
    depth_m[rng.random(shape) < 0.1] = 0.0
    return Frame(name, color, depth_m, intrinsics, T_base_camera)


def quantised(depth_m: np.ndarray, depth_scale: float) -> np.ndarray:
    units = np.rint(depth_m.astype(np.float64) / depth_scale)
    return (units * depth_scale).astype(np.float32)


def write_camera_json(folder: Path, **overrides: object) -> None:
    data: dict[str, object] = {
        "width": W,
        "height": H,
        "intrinsic_matrix": [60.0, 0.0, 0.0, 0.0, 61.25, 0.0, 31.5, 23.75, 1.0],
        "depth_scale": 0.001,
    }
    data.update(overrides)
    (folder / "camera.json").write_text(json.dumps(data))


def write_raw_capture(folder: Path, names: tuple[str, ...] = ("a",)) -> Path:
    """A capture folder written with cv2 directly, not with write_capture."""
    rng = np.random.default_rng(7)
    folder.mkdir(exist_ok=True)
    write_camera_json(folder)
    (folder / "color").mkdir()
    (folder / "depth").mkdir()
    for name in names:
        cv2.imwrite(
            str(folder / "color" / f"{name}.png"), rng.integers(0, 256, (H, W, 3), np.uint8)
        )
        depth = rng.integers(300, 3000, (H, W)).astype(np.uint16)
        cv2.imwrite(str(folder / "depth" / f"{name}.png"), depth)
    return folder


@pytest.fixture
def raw(tmp_path: Path) -> Path:
    return write_raw_capture(tmp_path / "cap")


# --------------------------------------------------------------------------- round trips


def test_round_trip_is_exact(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    T_base_camera = make_rigid(rng)
    intrinsics = make_intrinsics()
    frames = [make_frame(n, rng, intrinsics, T_base_camera) for n in ("f1", "f0", "f2")]
    T_base_object = make_rigid(rng)
    T_camera_other = make_rigid(rng)
    truth: dict[str, list[dict[str, Any]]] = {
        "f0": [
            {
                "class": "box",
                "bbox_xyxy": np.array([3, 4, 20, 30]),
                "T_base_object": T_base_object,
                "size": np.array([0.1, 0.2, 0.05]),
                "note": "kept",
            },
            {"class": "mug", "T_camera_object": T_camera_other, "score": np.float32(0.5)},
        ]
    }
    folder = tmp_path / "cap"
    write_capture(folder, frames, truth)

    capture = open_capture(folder)
    assert isinstance(capture, Capture)
    assert capture.path == folder
    assert capture.names == ("f0", "f1", "f2")
    assert capture.unpaired == ()
    assert len(capture) == 3
    assert capture.depth_scale == 0.001
    np.testing.assert_array_equal(capture.intrinsics.K, intrinsics.K)
    assert capture.intrinsics.distortion is not None
    np.testing.assert_array_equal(capture.intrinsics.distortion, intrinsics.distortion)
    assert capture.T_base_camera is not None
    np.testing.assert_array_equal(capture.T_base_camera, T_base_camera)

    for original in frames:
        frame = capture.read(original.name)
        assert frame.name == original.name
        assert frame.color.dtype == np.uint8
        assert frame.color.shape == (H, W, 3)
        np.testing.assert_array_equal(frame.color, original.color)
        assert frame.depth_m.dtype == np.float32
        np.testing.assert_array_equal(frame.depth_m, quantised(original.depth_m, 0.001))
        assert np.abs(frame.depth_m - original.depth_m).max() <= 0.0005 + 1e-6
        assert ((frame.depth_m == 0) == (original.depth_m == 0)).all()
        assert frame.T_base_camera is not None
        np.testing.assert_array_equal(frame.T_base_camera, T_base_camera)
        assert frame.T_base_camera is not capture.T_base_camera
        assert frame.intrinsics is capture.intrinsics

    objects = capture.truth("f0")
    assert objects is not None
    box, mug = objects
    assert isinstance(box, TruthObject)
    assert box.class_name == "box"
    assert box.bbox_xyxy == (3, 4, 20, 30)
    assert box.T_base_object is not None
    assert box.T_camera_object is not None
    np.testing.assert_array_equal(box.T_base_object, T_base_object)
    np.testing.assert_allclose(
        box.T_camera_object, np.linalg.inv(T_base_camera) @ T_base_object, atol=1e-12
    )
    np.testing.assert_allclose(T_base_camera @ box.T_camera_object, T_base_object, atol=1e-12)
    assert box.size_m is not None
    np.testing.assert_array_equal(box.size_m, [0.1, 0.2, 0.05])
    assert box.extra == {"note": "kept"}
    assert mug.bbox_xyxy is None
    assert mug.size_m is None
    assert mug.T_camera_object is not None
    assert mug.T_base_object is not None
    np.testing.assert_array_equal(mug.T_camera_object, T_camera_other)
    np.testing.assert_allclose(mug.T_base_object, T_base_camera @ T_camera_other, atol=1e-12)
    assert mug.extra == {"score": 0.5}
    assert capture.truth("f1") is None


def test_camera_json_is_column_major_open3d(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    write_capture(tmp_path / "cap", [make_frame("a", rng)], depth_scale=0.0001)
    data = json.loads((tmp_path / "cap" / "camera.json").read_text())
    assert data["width"] == W
    assert data["height"] == H
    assert data["intrinsic_matrix"] == [60.0, 0.0, 0.0, 0.0, 61.25, 0.0, 31.5, 23.75, 1.0]
    assert data["depth_scale"] == 0.0001
    assert not (tmp_path / "cap" / "extrinsics.json").exists()
    assert not (tmp_path / "cap" / "truth").exists()
    intrinsics, depth_scale = read_intrinsics_json(tmp_path / "cap" / "camera.json")
    assert depth_scale == 0.0001
    assert (intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy) == (60, 61.25, 31.5, 23.75)


def test_depth_scale_and_invalid_depth_are_written_as_zero(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    frame = make_frame("a", rng)
    depth_m = frame.depth_m.copy()
    depth_m[0, :6] = [np.nan, np.inf, -0.5, 7.0, 0.00004, 6.5535]
    frame = Frame("a", frame.color, depth_m, frame.intrinsics)
    write_capture(tmp_path / "cap", [frame], depth_scale=0.0001)
    capture = open_capture(tmp_path / "cap")
    assert capture.depth_scale == 0.0001
    assert capture.T_base_camera is None
    read = capture.read("a")
    assert read.T_base_camera is None
    np.testing.assert_array_equal(
        read.depth_m[0, :6], np.array([0, 0, 0, 0, 0, 6.5535], np.float32)
    )
    np.testing.assert_array_equal(read.depth_m[1:], quantised(depth_m[1:], 0.0001))
    raw = cv2.imread(str(tmp_path / "cap" / "depth" / "a.png"), cv2.IMREAD_UNCHANGED)
    assert raw is not None
    assert raw.dtype == np.uint16
    assert raw[0, 5] == 65535


def test_frames_come_in_sorted_name_order(tmp_path: Path) -> None:
    names = ("000010", "000002", "b", "000001", "a")
    capture = open_capture(write_raw_capture(tmp_path / "cap", names))
    assert capture.names == tuple(sorted(names))


def test_unpaired_names_are_reported(raw: Path) -> None:
    cv2.imwrite(str(raw / "color" / "only_color.jpg"), np.zeros((H, W, 3), np.uint8))
    cv2.imwrite(str(raw / "depth" / "only_depth.png"), np.ones((H, W), np.uint16))
    (raw / "color" / "notes.txt").write_text("not an image")
    (raw / "color" / ".hidden.png").write_bytes(b"")
    capture = open_capture(raw)
    assert capture.names == ("a",)
    assert capture.unpaired == ("only_color", "only_depth")
    with pytest.raises(ReaderError, match=r"'only_color' has a colour image but no depth/"):
        capture.read("only_color")
    with pytest.raises(ReaderError, match=r"'only_depth' has a depth image but no color/"):
        capture.read("only_depth")
    with pytest.raises(ReaderError, match=r"has no frame named 'nope'"):
        capture.read("nope")


def test_npy_depth_is_accepted_and_invalid_values_become_zero(raw: Path) -> None:
    (raw / "depth" / "a.png").unlink()
    depth_m = np.random.default_rng(3).uniform(0.3, 2.0, (H, W)).astype(np.float32)
    depth_m[0, :4] = [np.nan, np.inf, -np.inf, -1.0]
    np.save(raw / "depth" / "a.npy", depth_m)
    frame = open_capture(raw).read("a")
    assert frame.depth_m.dtype == np.float32
    np.testing.assert_array_equal(frame.depth_m[0, :4], 0.0)
    np.testing.assert_array_equal(frame.depth_m[1:], depth_m[1:])


def test_grey_bgra_and_jpeg_colour_are_converted_to_rgb(raw: Path) -> None:
    rng = np.random.default_rng(4)
    grey = rng.integers(0, 256, (H, W), dtype=np.uint8)
    cv2.imwrite(str(raw / "color" / "a.png"), grey)
    capture = open_capture(raw)
    np.testing.assert_array_equal(capture.read("a").color, np.stack([grey] * 3, axis=-1))

    bgra = rng.integers(0, 256, (H, W, 4), dtype=np.uint8)
    cv2.imwrite(str(raw / "color" / "a.png"), bgra)
    np.testing.assert_array_equal(capture.read("a").color, bgra[:, :, 2::-1])

    (raw / "color" / "a.png").unlink()
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[..., 0] = 200  # pure red
    cv2.imwrite(str(raw / "color" / "a.jpg"), rgb[:, :, ::-1])
    color = open_capture(raw).read("a").color
    assert color.shape == (H, W, 3)
    assert np.abs(color.astype(int) - rgb).max() <= 3


# --------------------------------------------------------------------------- bad frames


def test_truncated_png_is_rejected_quietly(raw: Path, capfd: pytest.CaptureFixture[str]) -> None:
    capture = open_capture(raw)
    for sub in ("color", "depth"):
        path = raw / sub / "a.png"
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
        with pytest.raises(ReaderError, match=rf"{sub}/a\.png is not a readable image"):
            capture.read("a")
        path.write_bytes(data)
    assert capfd.readouterr().err == ""
    capture.read("a")


def test_garbage_and_empty_images_are_rejected(raw: Path) -> None:
    capture = open_capture(raw)
    (raw / "color" / "a.png").write_bytes(b"this is not a png")
    with pytest.raises(ReaderError, match=r"color/a\.png is not a readable image"):
        capture.read("a")
    (raw / "color" / "a.png").write_bytes(b"")
    with pytest.raises(ReaderError, match=r"color/a\.png is empty"):
        capture.read("a")


def test_depth_of_wrong_size_is_rejected(raw: Path) -> None:
    cv2.imwrite(str(raw / "depth" / "a.png"), np.ones((H - 1, W), np.uint16))
    with pytest.raises(ReaderError, match=r"depth/a\.png is 64×47, camera\.json says 64×48"):
        open_capture(raw).read("a")


def test_colour_of_wrong_size_is_rejected(raw: Path) -> None:
    cv2.imwrite(str(raw / "color" / "a.png"), np.zeros((H, W + 1, 3), np.uint8))
    with pytest.raises(ReaderError, match=r"color/a\.png is 65×48, camera\.json says 64×48"):
        open_capture(raw).read("a")


def test_depth_not_16_bit_single_channel_is_rejected(raw: Path) -> None:
    cv2.imwrite(str(raw / "depth" / "a.png"), np.ones((H, W), np.uint8))
    with pytest.raises(ReaderError, match=r"depth/a\.png must be a 16-bit single-channel .*8-bit"):
        open_capture(raw).read("a")
    cv2.imwrite(str(raw / "depth" / "a.png"), np.ones((H, W, 3), np.uint16))
    with pytest.raises(ReaderError, match=r"16-bit single-channel depth image, got 16-bit 3-ch"):
        open_capture(raw).read("a")


def test_colour_not_8_bit_is_rejected(raw: Path) -> None:
    cv2.imwrite(str(raw / "color" / "a.png"), np.ones((H, W, 3), np.uint16))
    with pytest.raises(ReaderError, match=r"color/a\.png must be an 8-bit .* got 16-bit 3-ch"):
        open_capture(raw).read("a")


def test_all_zero_depth_is_rejected(raw: Path) -> None:
    cv2.imwrite(str(raw / "depth" / "a.png"), np.zeros((H, W), np.uint16))
    with pytest.raises(ReaderError, match=r"depth/a\.png has no valid depth readings"):
        open_capture(raw).read("a")


@pytest.mark.parametrize("fill", [np.nan, 0.0, -1.0, np.inf])
def test_npy_depth_without_valid_values_is_rejected(raw: Path, fill: float) -> None:
    (raw / "depth" / "a.png").unlink()
    np.save(raw / "depth" / "a.npy", np.full((H, W), fill, np.float32))
    with pytest.raises(ReaderError, match=r"depth/a\.npy has no valid depth readings"):
        open_capture(raw).read("a")


def test_bad_npy_depth_is_rejected(raw: Path) -> None:
    (raw / "depth" / "a.png").unlink()
    path = raw / "depth" / "a.npy"
    np.save(path, np.ones((H, W), np.uint16))
    capture = open_capture(raw)
    with pytest.raises(ReaderError, match=r"depth/a\.npy must hold a 2-D float32 .* uint16"):
        capture.read("a")
    np.save(path, np.ones((H, W + 2), np.float32))
    with pytest.raises(ReaderError, match=r"depth/a\.npy is 66×48, camera\.json says 64×48"):
        capture.read("a")
    np.save(path, np.array([{"pickled": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(ReaderError, match=r"depth/a\.npy is not a readable \.npy array"):
        capture.read("a")
    np.save(path, np.ones((H, W), np.float32))
    path.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(ReaderError, match=r"depth/a\.npy is not a readable \.npy array"):
        capture.read("a")


# --------------------------------------------------------------------------- bad folders


def test_missing_path_and_file_are_rejected(tmp_path: Path) -> None:
    with pytest.raises(ReaderError, match=r"capture folder .*nowhere does not exist"):
        open_capture(tmp_path / "nowhere")
    (tmp_path / "file.txt").write_text("x")
    with pytest.raises(ReaderError, match=r"file\.txt is not a folder"):
        open_capture(tmp_path / "file.txt")


def test_empty_folder_is_rejected(tmp_path: Path) -> None:
    with pytest.raises(ReaderError, match=r"has no camera\.json"):
        open_capture(tmp_path)
    write_camera_json(tmp_path)
    with pytest.raises(ReaderError, match=r"has no color/ folder"):
        open_capture(tmp_path)
    (tmp_path / "color").mkdir()
    with pytest.raises(ReaderError, match=r"has no depth/ folder"):
        open_capture(tmp_path)
    (tmp_path / "depth").mkdir()
    with pytest.raises(ReaderError, match=r"has no frames: color/ and depth/ hold no images"):
        open_capture(tmp_path)
    cv2.imwrite(str(tmp_path / "color" / "x.png"), np.zeros((H, W, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "depth" / "y.png"), np.ones((H, W), np.uint16))
    with pytest.raises(ReaderError, match=r"has no frames: .* matching names"):
        open_capture(tmp_path)


def test_two_images_with_one_name_are_rejected(raw: Path) -> None:
    cv2.imwrite(str(raw / "color" / "a.jpg"), np.zeros((H, W, 3), np.uint8))
    with pytest.raises(ReaderError, match=r"color/ holds both a\.jpg and a\.png"):
        open_capture(raw)


def test_garbage_camera_json_is_rejected(raw: Path) -> None:
    (raw / "camera.json").write_text("{width: 640")
    with pytest.raises(ReaderError, match=r"camera\.json is not valid JSON \(.* line 1 column"):
        open_capture(raw)
    (raw / "camera.json").write_text("[1, 2]")
    with pytest.raises(ReaderError, match=r"camera\.json must hold a JSON object, got an array"):
        open_capture(raw)
    (raw / "camera.json").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ReaderError, match=r"camera\.json is not UTF-8 text"):
        open_capture(raw)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"intrinsic_matrix": None}, r"\"intrinsic_matrix\" must be a list of 9 numbers, got null"),
        ({"intrinsic_matrix": [1.0] * 8}, r"list of 9 numbers, got 8 items"),
        ({"intrinsic_matrix": [60, 0, 0, 0, 61, 0, 31, "23", 1]}, r"only numbers, got '23'"),
        ({"intrinsic_matrix": [float("nan"), 0, 0, 0, 61, 0, 31, 23, 1]}, r"finite numbers"),
        ({"intrinsic_matrix": [-60, 0, 0, 0, 61, 0, 31, 23, 1]}, r"focal lengths must be positive"),
        ({"intrinsic_matrix": [60, 0, 0, 0, 0, 0, 31, 23, 1]}, r"focal lengths must be positive"),
        (
            {"intrinsic_matrix": [60, 0, 0, 0, 61, 0, 70, 23, 1]},
            r"\(70, 23\) lies outside the 64×48",
        ),
        ({"intrinsic_matrix": [60, 0, 0, 0, 61, 0, 31, -1, 1]}, r"principal point .* outside"),
        ({"intrinsic_matrix": [60, 0, 31, 0, 61, 23, 0, 0, 1]}, r"column-major .*looks row-major"),
        ({"width": 0}, r"\"width\" must be a positive integer, got 0"),
        ({"width": "64"}, r"\"width\" must be a positive integer, got '64'"),
        ({"height": 48.5}, r"\"height\" must be a positive integer, got 48\.5"),
        ({"height": True}, r"\"height\" must be a positive integer, got True"),
        ({"depth_scale": 0}, r"\"depth_scale\" \(metres per depth unit\) must be a positive"),
        ({"depth_scale": -0.001}, r"\"depth_scale\" .* must be a positive number"),
        ({"distortion": [0.1, 0.2]}, r"\"distortion\" must be a list of 5 numbers, got 2 items"),
    ],
)
def test_malformed_camera_json_is_rejected(raw: Path, overrides: dict, message: str) -> None:
    write_camera_json(raw, **overrides)
    with pytest.raises(ReaderError, match=message):
        open_capture(raw)


def test_camera_json_missing_keys_is_rejected(raw: Path) -> None:
    (raw / "camera.json").write_text(json.dumps({"width": W}))
    with pytest.raises(ReaderError, match=r"missing \"height\", \"intrinsic_matrix\""):
        open_capture(raw)


def test_camera_json_defaults(raw: Path) -> None:
    data = json.loads((raw / "camera.json").read_text())
    del data["depth_scale"]
    data["distortion"] = None
    (raw / "camera.json").write_text(json.dumps(data))
    capture = open_capture(raw)
    assert capture.depth_scale == 0.001
    assert capture.intrinsics.distortion is None
    assert (capture.intrinsics.width, capture.intrinsics.height) == (W, H)


def _write_extrinsics(folder: Path, value: object) -> None:
    (folder / "extrinsics.json").write_text(json.dumps(value))


def test_extrinsics_are_read(raw: Path) -> None:
    T = make_rigid(np.random.default_rng(5))
    _write_extrinsics(raw, {"T_base_camera": T.tolist()})
    np.testing.assert_array_equal(read_extrinsics_json(raw / "extrinsics.json"), T)
    capture = open_capture(raw)
    assert capture.T_base_camera is not None
    np.testing.assert_array_equal(capture.T_base_camera, T)


def _with(T: np.ndarray, index: tuple[int, int], value: float) -> list:
    T = T.copy()
    T[index] = value
    return T.tolist()


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ({"T": np.eye(4).tolist()}, r"has no \"T_base_camera\" key"),
        ({"T_base_camera": np.eye(4)[:3].tolist()}, r"must be a 4×4 nested list .* got 3×4"),
        ({"T_base_camera": np.eye(4).ravel().tolist()}, r"4×4 nested list .* got 16 numbers"),
        ({"T_base_camera": (2 * np.eye(4)).tolist()}, r"last row must be \[0, 0, 0, 1\]"),
        ({"T_base_camera": np.diag([2.0, 1, 1, 1]).tolist()}, r"not orthonormal"),
        ({"T_base_camera": np.diag([-1.0, 1, 1, 1]).tolist()}, r"det\(R\) = -1"),
        ({"T_base_camera": _with(np.eye(4), (0, 1), 0.01)}, r"not a rigid transform"),
        ({"T_base_camera": _with(np.eye(4), (3, 0), 0.5)}, r"last row"),
        ([1, 2, 3], r"must hold a JSON object"),
    ],
)
def test_malformed_extrinsics_are_rejected(raw: Path, value: object, message: str) -> None:
    _write_extrinsics(raw, value)
    with pytest.raises(ReaderError, match=message):
        open_capture(raw)


def test_extrinsics_within_tolerance_are_accepted(raw: Path) -> None:
    _write_extrinsics(raw, {"T_base_camera": _with(np.eye(4), (0, 1), 2e-4)})
    assert open_capture(raw).T_base_camera is not None


def test_garbage_extrinsics_are_rejected(raw: Path) -> None:
    (raw / "extrinsics.json").write_text("not json")
    with pytest.raises(ReaderError, match=r"extrinsics\.json is not valid JSON"):
        open_capture(raw)


@pytest.mark.parametrize(
    ("document", "message"),
    [
        ({"things": []}, r"\"objects\" must be an array of objects, got no such key"),
        ({"objects": [3]}, r"object 0 must be a JSON object"),
        ({"objects": [{"bbox_xyxy": [0, 0, 1, 1]}]}, r"\"class\" must be a non-empty string"),
        ({"objects": [{"class": "a", "bbox_xyxy": [5, 0, 1, 1]}]}, r"x1 > x0 and y1 > y0"),
        ({"objects": [{"class": "a", "bbox_xyxy": [0.5, 0, 1, 1]}]}, r"whole pixels"),
        ({"objects": [{"class": "a", "size": [0.1, 0.0, 0.1]}]}, r"\"size\" must be positive"),
        ({"objects": [{"class": "a", "T_camera_object": [[1]]}]}, r"4×4 nested list"),
    ],
)
def test_malformed_truth_is_rejected(raw: Path, document: dict, message: str) -> None:
    (raw / "truth").mkdir()
    (raw / "truth" / "a.json").write_text(json.dumps(document))
    with pytest.raises(ReaderError, match=rf"truth/a\.json.*{message}"):
        open_capture(raw).truth("a")


def test_truth_without_extrinsics_keeps_base_pose_only(raw: Path) -> None:
    T = make_rigid(np.random.default_rng(6))
    (raw / "truth").mkdir()
    (raw / "truth" / "a.json").write_text(
        json.dumps({"objects": [{"class": "a", "T_base_object": T.tolist()}]})
    )
    (obj,) = open_capture(raw).truth("a") or ()
    assert obj.T_camera_object is None
    assert obj.T_base_object is not None
    np.testing.assert_array_equal(obj.T_base_object, T)


# --------------------------------------------------------------------------- writing


def _leftovers(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir())


def test_write_with_differing_intrinsics_leaves_nothing(tmp_path: Path) -> None:
    rng = np.random.default_rng(8)
    frames = [make_frame("a", rng), make_frame("b", rng, make_intrinsics(fx=61.0))]
    with pytest.raises(ReaderError, match=r"frame 1 \('b'\) has other intrinsics than frame 0"):
        write_capture(tmp_path / "cap", frames)
    assert _leftovers(tmp_path) == []


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"T_base_camera": np.eye(4)}, r"frame 1 \('b'\) has another T_base_camera"),
        ({"name": "a"}, r"frame 1 \('a'\): another frame has the same name"),
        ({"name": "../b"}, r"frame 1: the name must be a file stem"),
        ({"name": ""}, r"frame 1: the name must be a file stem"),
        ({"color": np.zeros((H, W), np.uint8)}, r"color must be \(48, 64, 3\) uint8 RGB"),
        ({"color": np.zeros((H, W, 3), np.float32)}, r"color must be .* got \(48, 64, 3\) float32"),
        ({"depth_m": np.zeros((H, W), np.uint16)}, r"depth_m must be \(48, 64\) float metres"),
        ({"depth_m": np.zeros((H, 1), np.float32)}, r"depth_m must be .* got \(48, 1\) float32"),
    ],
)
def test_write_rejects_bad_frames(tmp_path: Path, change: dict, message: str) -> None:
    rng = np.random.default_rng(9)
    a = make_frame("a", rng)
    b = make_frame("b", rng, a.intrinsics)
    fields: dict[str, Any] = {
        "name": b.name,
        "color": b.color,
        "depth_m": b.depth_m,
        "T_base_camera": None,
    }
    fields.update(change)
    bad = Frame(
        fields["name"], fields["color"], fields["depth_m"], a.intrinsics, fields["T_base_camera"]
    )
    with pytest.raises(ReaderError, match=message):
        write_capture(tmp_path / "cap", [a, bad])
    assert _leftovers(tmp_path) == []


def test_write_rejects_bad_arguments(tmp_path: Path) -> None:
    rng = np.random.default_rng(10)
    frame = make_frame("a", rng)
    with pytest.raises(ReaderError, match=r"needs at least one frame"):
        write_capture(tmp_path / "cap", [])
    with pytest.raises(ReaderError, match=r"depth_scale must be a positive number, got 0"):
        write_capture(tmp_path / "cap", [frame], depth_scale=0)
    with pytest.raises(ReaderError, match=r"truth is given for 'zzz'"):
        write_capture(tmp_path / "cap", [frame], {"zzz": []})
    with pytest.raises(ReaderError, match=r"cannot be written as JSON"):
        write_capture(tmp_path / "cap", [frame], {"a": [{"class": "x", "v": float("nan")}]})
    with pytest.raises(ReaderError, match=r"truth for frame 'a' object 0: \"class\""):
        write_capture(tmp_path / "cap", [frame], {"a": [{"bbox_xyxy": [0, 0, 1, 1]}]})
    mirror = Frame("a", frame.color, frame.depth_m, frame.intrinsics, np.diag([1.0, 1, -1, 1]))
    with pytest.raises(ReaderError, match=r"T_base_camera is not a rigid transform"):
        write_capture(tmp_path / "cap", [mirror])
    assert _leftovers(tmp_path) == []


def test_write_refuses_a_non_empty_folder_unless_overwrite(tmp_path: Path) -> None:
    rng = np.random.default_rng(11)
    folder = tmp_path / "cap"
    folder.mkdir()
    write_capture(folder, [make_frame("a", rng)])  # an empty folder may be filled
    with pytest.raises(ReaderError, match=r"exists and is not empty; pass overwrite"):
        write_capture(folder, [make_frame("b", rng)])
    assert open_capture(folder).names == ("a",)
    (folder / "stray.txt").write_text("old")
    write_capture(folder, [make_frame("b", rng)], overwrite=True)
    assert open_capture(folder).names == ("b",)
    assert not (folder / "stray.txt").exists()
    assert _leftovers(tmp_path) == ["cap"]
    (tmp_path / "file").write_text("x")
    with pytest.raises(ReaderError, match=r"exists and is not a folder"):
        write_capture(tmp_path / "file", [make_frame("c", rng)], overwrite=True)


def test_failure_while_writing_leaves_no_partial_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    rng = np.random.default_rng(12)
    frames = [make_frame(n, rng) for n in "abc"]
    real_write_frame = capture_write_module._write_frame
    calls = []

    def failing_write_frame(folder: Path, frame: Frame, depth_scale: float, suffix: str) -> None:
        calls.append(frame.name)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        real_write_frame(folder, frame, depth_scale, suffix)

    monkeypatch.setattr(capture_write_module, "_write_frame", failing_write_frame)
    with pytest.raises(ReaderError, match=r"cannot write capture folder .*No space left"):
        write_capture(tmp_path / "new", frames)
    assert _leftovers(tmp_path) == []

    monkeypatch.setattr(capture_write_module, "_write_frame", real_write_frame)
    write_capture(tmp_path / "old", frames[:1])
    monkeypatch.setattr(capture_write_module, "_write_frame", failing_write_frame)
    calls.clear()
    with pytest.raises(ReaderError, match=r"No space left"):
        write_capture(tmp_path / "old", frames, overwrite=True)
    assert _leftovers(tmp_path) == ["old"]
    assert open_capture(tmp_path / "old").names == ("a",)


def test_module_import_does_not_load_opencv() -> None:
    code = "import sys, bevgrasp_cli.io.capture; print('cv2' in sys.modules)"
    root = Path(__file__).resolve().parents[1]
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=root
    )
    assert result.stdout.strip() == "False"


# --------------------------------------------------------------------------- real captures


def _real(name: str) -> Path:
    if not (REAL / name).is_dir():
        pytest.skip(f"real captures not found at {REAL}")
    return REAL / name


def test_real_6dof_graspnet_capture_reads() -> None:
    capture = open_capture(_real("6dof_graspnet"))
    assert len(capture.names) == 10
    assert capture.unpaired == ()
    assert capture.depth_scale == 0.001
    assert capture.T_base_camera is None
    K = capture.intrinsics.K
    for name in capture.names:
        frame = capture.read(name)
        assert frame.color.shape == (480, 640, 3)
        assert frame.depth_m.shape == (480, 640)
        valid = frame.depth_m > 0
        assert valid.mean() > 0.3
        assert frame.depth_m[valid].min() > 0.2
        assert frame.depth_m.max() < 1.0
        objects = capture.truth(name)
        assert objects is not None and len(objects) == 1
        (obj,) = objects
        assert obj.class_name == name
        assert obj.T_camera_object is None and obj.T_base_object is None
        x, y, z = obj.extra["centroid_camera"]
        assert 0.3 < z < 0.9
        u, v = K[0, 0] * x / z + K[0, 2], K[1, 1] * y / z + K[1, 2]
        assert obj.bbox_xyxy is not None
        x0, y0, x1, y1 = obj.bbox_xyxy
        assert x0 <= u < x1 and y0 <= v < y1


def test_real_posecnn_capture_reads_with_its_depth_scale() -> None:
    capture = open_capture(_real("posecnn_demo"))
    assert capture.names == ("000001", "000002", "000003", "000004", "000005")
    assert capture.depth_scale == 0.0001
    assert capture.intrinsics.fx == pytest.approx(1066.778)
    for name in capture.names:
        frame = capture.read(name)
        assert frame.color.shape == (480, 640, 3)
        depth = frame.depth_m[frame.depth_m > 0]
        assert depth.size > 0.5 * frame.depth_m.size
        low, median = np.percentile(depth, [1, 50])
        assert low > 0.3
        assert median < 3.0
        assert depth.max() < 4.0
        assert capture.truth(name) is None


def test_write_capture_with_jpeg_colour_reads_back_close(tmp_path: Path) -> None:
    rng = np.random.default_rng(21)
    frames = [make_frame(n, rng) for n in "ab"]
    h, w = frames[0].color.shape[:2]
    smooth = np.zeros((h, w, 3), np.uint8)  # JPEG is for photographs, not for noise
    smooth[..., 0] = np.linspace(0, 255, w, dtype=np.uint8)[None, :]
    smooth[..., 1] = np.linspace(0, 255, h, dtype=np.uint8)[:, None]
    frames = [Frame(f.name, smooth, f.depth_m, f.intrinsics) for f in frames]
    write_capture(tmp_path / "cap", frames, color_format="jpg")
    assert sorted(p.name for p in (tmp_path / "cap" / "color").iterdir()) == ["a.jpg", "b.jpg"]
    cap = open_capture(tmp_path / "cap")
    back = cap.read("a")
    assert back.color.shape == frames[0].color.shape
    assert np.abs(back.color.astype(int) - smooth.astype(int)).mean() < 3
    with pytest.raises(ReaderError, match="color_format must be 'png' or 'jpg'"):
        write_capture(tmp_path / "other", frames, color_format="tiff")
