"""The JSON files of a capture folder: camera.json, extrinsics.json and truth/NAME.json.

Parsing and checking; every malformed value raises :class:`~bevgrasp_cli.errors.ReaderError`
with one sentence that names the file and says what was expected and what came.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeGuard

import numpy as np

from bevgrasp_cli.errors import PipelineError, ReaderError
from bevgrasp_cli.transforms import check_transform
from bevgrasp_cli.types import Intrinsics

DEFAULT_DEPTH_SCALE = 0.001
"""Metres per depth unit when camera.json gives no "depth_scale" (millimetres)."""
COLOR_SUFFIXES = (".png", ".jpg", ".jpeg")
DEPTH_SUFFIXES = (".png", ".npy")
RIGID_TOLERANCE = 1e-3
"""Largest ``|R·Rᵀ − I|`` entry accepted for the rotation part of a rigid transform."""

_TRUTH_KEYS = ("class", "bbox_xyxy", "T_base_object", "T_camera_object", "size")


# --------------------------------------------------------------------------- checks


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _kind(value: object) -> str:
    names = {dict: "an object", list: "an array", str: "a string", bool: "a boolean"}
    if value is None:
        return "null"
    return names.get(type(value), f"{type(value).__name__} {_short(value)}")


def _is_real(value: object) -> TypeGuard[float]:
    """True for an int or float (Python or numpy), False for a bool or anything else."""
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)


def _check_positive_int(value: object, where: str, key: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
        raise ReaderError(f'{where}: "{key}" must be a positive integer, got {_short(value)}')
    return value


def _check_positive_real(value: object, where: str, what: str) -> float:
    if not _is_real(value) or not np.isfinite(float(value)) or float(value) <= 0:
        raise ReaderError(f"{where}: {what} must be a positive number, got {_short(value)}")
    return float(value)


def _check_reals(value: object, where: str, key: str, count: int) -> np.ndarray:
    """A JSON list of ``count`` finite numbers as a (count,) float64 array."""
    if not isinstance(value, list) or len(value) != count:
        got = f"{len(value)} items" if isinstance(value, list) else _kind(value)
        raise ReaderError(f'{where}: "{key}" must be a list of {count} numbers, got {got}')
    bad = [v for v in value if not _is_real(v)]
    if bad:
        raise ReaderError(f'{where}: "{key}" must hold only numbers, got {_short(bad[0])}')
    try:
        array = np.array(value, dtype=np.float64)
    except OverflowError:
        array = np.full(count, np.inf)
    if not np.isfinite(array).all():
        raise ReaderError(f'{where}: "{key}" must hold finite numbers, got {_short(value)}')
    return array


def _check_matrix(value: object, where: str, key: str, rows: int, cols: int) -> np.ndarray:
    """A JSON nested list (row-major) of finite numbers as a (rows, cols) float64 array."""
    if not (
        isinstance(value, list)
        and len(value) == rows
        and all(isinstance(row, list) and len(row) == cols for row in value)
    ):
        got = _kind(value)
        if isinstance(value, list):
            lengths = {len(row) if isinstance(row, list) else -1 for row in value}
            got = f"{len(value)}×{lengths.pop()}" if len(lengths) == 1 else f"{len(value)} rows"
            got = got.replace("×-1", " numbers")
        raise ReaderError(
            f'{where}: "{key}" must be a {rows}×{cols} nested list of numbers, got {got}'
        )
    flat = [v for row in value for v in row]
    return _check_reals(flat, where, key, rows * cols).reshape(rows, cols)


def _check_rigid(T: np.ndarray, where: str) -> np.ndarray:
    """Check that a (4, 4) float64 array is a rigid transform (rotation + translation)."""
    try:
        return check_transform(T, name=where, tol=RIGID_TOLERANCE)
    except PipelineError as err:
        raise ReaderError(str(err)) from err


def _load_json_object(path: Path, where: str) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        raise ReaderError(f"{where} does not exist") from err
    except UnicodeDecodeError as err:
        raise ReaderError(f"{where} is not UTF-8 text") from err
    except OSError as err:
        raise ReaderError(f"cannot read {where}: {err.strerror or err}") from err
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise ReaderError(
            f"{where} is not valid JSON ({err.msg} at line {err.lineno} column {err.colno})"
        ) from err
    except RecursionError as err:
        raise ReaderError(f"{where} is not valid JSON (nested too deeply)") from err
    if not isinstance(data, dict):
        raise ReaderError(f"{where} must hold a JSON object, got {_kind(data)}")
    return data


# --------------------------------------------------------------------------- camera.json


def _intrinsics_from_json(data: Mapping[str, Any], where: str) -> tuple[Intrinsics, float]:
    missing = [f'"{key}"' for key in ("width", "height", "intrinsic_matrix") if key not in data]
    if missing:
        raise ReaderError(
            f"{where} is missing {', '.join(missing)} (an Open3D PinholeCameraIntrinsic needs "
            '"width", "height" and "intrinsic_matrix")'
        )
    width = _check_positive_int(data["width"], where, "width")
    height = _check_positive_int(data["height"], where, "height")
    m = _check_reals(data["intrinsic_matrix"], where, "intrinsic_matrix", 9)
    if m[1] != 0 or m[2] != 0 or m[3] != 0 or m[5] != 0 or m[8] != 1:
        looks_row_major = m[2] != 0 and m[5] != 0 and m[6] == 0 and m[7] == 0
        raise ReaderError(
            f'{where}: "intrinsic_matrix" must be column-major [fx, 0, 0, 0, fy, 0, cx, cy, 1], '
            f"got {m.tolist()}" + (" (it looks row-major)" if looks_row_major else "")
        )
    K = m.reshape(3, 3).T.copy()
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if fx <= 0 or fy <= 0:
        raise ReaderError(f"{where}: focal lengths must be positive, got fx={fx:g}, fy={fy:g}")
    if not (0 <= cx <= width and 0 <= cy <= height):
        raise ReaderError(
            f"{where}: principal point ({cx:g}, {cy:g}) lies outside the {width}×{height} image"
        )
    depth_scale = DEFAULT_DEPTH_SCALE
    if "depth_scale" in data:
        depth_scale = _check_positive_real(
            data["depth_scale"], where, '"depth_scale" (metres per depth unit)'
        )
    distortion = None
    if data.get("distortion") is not None:
        distortion = _check_reals(data["distortion"], where, "distortion", 5)
    return Intrinsics(width=width, height=height, K=K, distortion=distortion), depth_scale


def read_intrinsics_json(path: Path) -> tuple[Intrinsics, float]:
    """Read an Open3D PinholeCameraIntrinsic JSON file (a capture's ``camera.json``).

    Args:
        path: The JSON file: ``"width"``, ``"height"`` (pixels), ``"intrinsic_matrix"``
            (9 numbers, column-major ``[fx, 0, 0, 0, fy, 0, cx, cy, 1]``, pixels), optional
            ``"depth_scale"`` (metres per depth unit) and ``"distortion"`` (5 numbers,
            OpenCV ``k1 k2 p1 p2 k3``).

    Returns:
        The intrinsics (``K`` a (3, 3) float64 matrix in pixels, ``distortion`` (5,) float64 or
        None) and the depth scale in metres per depth unit (0.001 when absent).

    Raises:
        ReaderError: The file is missing, not JSON, lacks a key, has the wrong count of numbers,
            non-finite or non-positive focal lengths, a principal point outside the image,
            a non-positive size or depth scale.
    """
    path = Path(path)
    return _intrinsics_from_json(_load_json_object(path, str(path)), str(path))


def _intrinsics_to_json(intrinsics: Intrinsics, depth_scale: float) -> dict[str, Any]:
    data: dict[str, Any] = {
        "width": int(intrinsics.width),
        "height": int(intrinsics.height),
        "intrinsic_matrix": np.asarray(intrinsics.K, dtype=np.float64).T.ravel().tolist(),
        "depth_scale": float(depth_scale),
    }
    if intrinsics.distortion is not None:
        data["distortion"] = np.asarray(intrinsics.distortion, dtype=np.float64).tolist()
    return data


def read_extrinsics_json(path: Path) -> np.ndarray:
    """Read ``extrinsics.json``: the camera pose in the robot base frame.

    Args:
        path: JSON file ``{"T_base_camera": [[...], [...], [...], [...]]}`` (4×4 row-major,
            translation in metres), as ``bevgrasp calibrate`` writes it.

    Returns:
        ``T_base_camera``: (4, 4) float64 transform mapping camera-frame points to the base
        frame, ``p_base = T_base_camera @ p_camera``.

    Raises:
        ReaderError: The file is missing or not JSON, the key is absent, the matrix is not
            4×4 finite numbers, or it is not rigid (rotation orthonormal within 1e-3 with
            determinant +1, last row ``0 0 0 1``).
    """
    path = Path(path)
    where = str(path)
    data = _load_json_object(path, where)
    if "T_base_camera" not in data:
        raise ReaderError(f'{where} has no "T_base_camera" key')
    T = _check_matrix(data["T_base_camera"], where, "T_base_camera", 4, 4)
    return _check_rigid(T, f'{where}: "T_base_camera"')


# --------------------------------------------------------------------------- truth


@dataclass(frozen=True, eq=False)
class TruthObject:
    """One ground-truth object of a frame, from ``truth/NAME.json``.

    Attributes:
        class_name: The object's class (the JSON key ``"class"``).
        bbox_xyxy: ``(x0, y0, x1, y1)`` box in the colour image, pixels, x1 and y1 exclusive;
            None when not given.
        T_camera_object: (4, 4) float64 object pose in the camera frame; given, or computed
            as ``inv(T_base_camera) @ T_base_object`` when the capture has extrinsics. None
            when neither is possible.
        T_base_object: (4, 4) float64 object pose in the robot base frame; given, or computed
            as ``T_base_camera @ T_camera_object`` when the capture has extrinsics; or None.
        size_m: (3,) float64 object extent along its own x, y, z axes, metres; or None.
        extra: Every other key of the JSON object, unchanged (e.g. ``"centroid_camera"``).
    """

    class_name: str
    bbox_xyxy: tuple[int, int, int, int] | None = None
    T_camera_object: np.ndarray | None = None
    T_base_object: np.ndarray | None = None
    size_m: np.ndarray | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def _check_bbox(value: object, where: str) -> tuple[int, int, int, int]:
    box = _check_reals(value, where, "bbox_xyxy", 4)
    if not np.array_equal(box, np.round(box)):
        raise ReaderError(f'{where}: "bbox_xyxy" must hold whole pixels, got {box.tolist()}')
    x0, y0, x1, y1 = (int(v) for v in box)
    if x1 <= x0 or y1 <= y0:
        raise ReaderError(
            f'{where}: "bbox_xyxy" must have x1 > x0 and y1 > y0, got {[x0, y0, x1, y1]}'
        )
    return x0, y0, x1, y1


def _truth_object(obj: object, where: str, T_base_camera: np.ndarray | None) -> TruthObject:
    if not isinstance(obj, dict):
        raise ReaderError(f"{where} must be a JSON object, got {_kind(obj)}")
    class_name = obj.get("class")
    if not isinstance(class_name, str) or not class_name:
        got = _short(class_name) if "class" in obj else "nothing"
        raise ReaderError(f'{where}: "class" must be a non-empty string, got {got}')
    bbox = None if obj.get("bbox_xyxy") is None else _check_bbox(obj["bbox_xyxy"], where)
    poses: dict[str, np.ndarray | None] = {}
    for key in ("T_base_object", "T_camera_object"):
        poses[key] = None
        if obj.get(key) is not None:
            T = _check_matrix(obj[key], where, key, 4, 4)
            poses[key] = _check_rigid(T, f'{where}: "{key}"')
    T_base_object, T_camera_object = poses["T_base_object"], poses["T_camera_object"]
    if T_base_camera is not None:
        if T_camera_object is None and T_base_object is not None:
            T_camera_object = np.linalg.inv(T_base_camera) @ T_base_object
        elif T_base_object is None and T_camera_object is not None:
            T_base_object = T_base_camera @ T_camera_object
    size_m = None
    if obj.get("size") is not None:
        size_m = _check_reals(obj["size"], where, "size", 3)
        if (size_m <= 0).any():
            raise ReaderError(f'{where}: "size" must be positive metres, got {size_m.tolist()}')
    return TruthObject(
        class_name=class_name,
        bbox_xyxy=bbox,
        T_camera_object=T_camera_object,
        T_base_object=T_base_object,
        size_m=size_m,
        extra={key: value for key, value in obj.items() if key not in _TRUTH_KEYS},
    )


def _truth_objects(
    data: Mapping[str, Any], where: str, T_base_camera: np.ndarray | None
) -> tuple[TruthObject, ...]:
    objects = data.get("objects")
    if not isinstance(objects, list):
        got = _kind(objects) if "objects" in data else "no such key"
        raise ReaderError(f'{where}: "objects" must be an array of objects, got {got}')
    return tuple(
        _truth_object(obj, f"{where} object {i}", T_base_camera) for i, obj in enumerate(objects)
    )
