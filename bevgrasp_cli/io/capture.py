"""Capture folders (``DESIGN.md`` §3): open and read them frame by frame, write them atomically.

A capture folder holds::

    camera.json         Open3D PinholeCameraIntrinsic JSON ("width", "height",
                        "intrinsic_matrix" column-major; optional "depth_scale", "distortion")
    extrinsics.json     optional {"T_base_camera": 4×4 row-major nested list}
    color/NAME.png|jpg  8-bit colour
    depth/NAME.png      16-bit depth in depth_scale units (0 = no reading), or depth/NAME.npy
                        float32 metres
    truth/NAME.json     optional {"objects": [{"class", "bbox_xyxy", "T_base_object" or
                        "T_camera_object", "size", ...}]}

Frames pair by NAME (the file stem) and come in sorted NAME order. Every malformed input raises
:class:`~bevgrasp_cli.errors.ReaderError` with one sentence that names the file. Frames and
units follow ``docs/conventions.md``: metres, OpenCV optical camera frame, ``T_target_source``.
OpenCV is imported inside the functions that decode or encode images.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeGuard

import numpy as np

from bevgrasp_cli.errors import PipelineError, ReaderError
from bevgrasp_cli.transforms import check_transform
from bevgrasp_cli.types import Frame, Intrinsics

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


# --------------------------------------------------------------------------- images


@contextmanager
def _quiet_opencv() -> Iterator[None]:
    """Silence OpenCV's log (its warnings about corrupt files) while decoding."""
    import cv2

    logging = cv2.utils.logging
    previous = logging.getLogLevel()
    logging.setLogLevel(logging.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        logging.setLogLevel(previous)


def _decode(path: Path, rel: str) -> np.ndarray:
    import cv2

    try:
        data = path.read_bytes()
    except OSError as err:
        raise ReaderError(f"cannot read {rel}: {err.strerror or err}") from err
    if not data:
        raise ReaderError(f"{rel} is empty")
    try:
        with _quiet_opencv():
            image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as err:
        raise ReaderError(f"{rel} is not a readable image (OpenCV cannot decode it)") from err
    if image is None:
        raise ReaderError(f"{rel} is not a readable image (truncated or corrupt)")
    return np.asarray(image)


def _pixel_format(image: np.ndarray) -> str:
    channels = 1 if image.ndim == 2 else image.shape[2]
    kind = "float" if image.dtype.kind == "f" else "bit"
    return f"{image.dtype.itemsize * 8}-{kind} {channels}-channel"


def _check_size(image: np.ndarray, rel: str, intrinsics: Intrinsics) -> None:
    height, width = image.shape[:2]
    if (width, height) != (intrinsics.width, intrinsics.height):
        raise ReaderError(
            f"{rel} is {width}×{height}, camera.json says {intrinsics.width}×{intrinsics.height}"
        )


def _read_color(path: Path, rel: str, intrinsics: Intrinsics) -> np.ndarray:
    """(H, W, 3) uint8 RGB from an 8-bit grey, BGR or BGRA image file."""
    import cv2

    image = _decode(path, rel)
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.dtype != np.uint8 or not (image.ndim == 2 or image.shape[2] in (3, 4)):
        raise ReaderError(
            f"{rel} must be an 8-bit grey, colour or colour+alpha image, got {_pixel_format(image)}"
        )
    _check_size(image, rel, intrinsics)
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    code = cv2.COLOR_BGR2RGB if image.shape[2] == 3 else cv2.COLOR_BGRA2RGB
    return cv2.cvtColor(image, code)


def _read_depth_png(path: Path, rel: str, intrinsics: Intrinsics, lut: np.ndarray) -> np.ndarray:
    image = _decode(path, rel)
    if image.dtype != np.uint16 or image.ndim != 2:
        raise ReaderError(
            f"{rel} must be a 16-bit single-channel depth image, got {_pixel_format(image)}"
        )
    _check_size(image, rel, intrinsics)
    if not image.any():
        raise ReaderError(f"{rel} has no valid depth readings (all zero)")
    return lut[image]


def _read_depth_npy(path: Path, rel: str, intrinsics: Intrinsics) -> np.ndarray:
    try:
        loaded = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as err:
        raise ReaderError(f"{rel} is not a readable .npy array ({err})") from err
    if not isinstance(loaded, np.ndarray):
        if hasattr(loaded, "close"):
            loaded.close()
        raise ReaderError(f"{rel} must hold one .npy array, got a .npz archive")
    if loaded.dtype.kind != "f" or loaded.ndim != 2:
        raise ReaderError(
            f"{rel} must hold a 2-D float32 array of metres, "
            f"got {loaded.dtype} with shape {loaded.shape}"
        )
    _check_size(loaded, rel, intrinsics)
    with np.errstate(over="ignore", invalid="ignore"):
        depth_m = loaded.astype(np.float32)
        valid = np.isfinite(depth_m) & (depth_m > 0)
    if not valid.any():
        raise ReaderError(f"{rel} has no valid depth readings (all zero, NaN, inf or negative)")
    depth_m[~valid] = 0.0
    return depth_m


# --------------------------------------------------------------------------- reading


def _list_images(folder: Path, suffixes: tuple[str, ...], label: str) -> dict[str, Path]:
    try:
        entries = sorted(folder.iterdir())
    except OSError as err:
        raise ReaderError(f"cannot list {folder}: {err.strerror or err}") from err
    files: dict[str, Path] = {}
    for entry in entries:
        if entry.name.startswith(".") or entry.suffix.lower() not in suffixes:
            continue
        if not entry.is_file():
            continue
        if entry.stem in files:
            raise ReaderError(
                f"{label}/ holds both {files[entry.stem].name} and {entry.name}; "
                "keep one file per frame name"
            )
        files[entry.stem] = entry
    return files


class Capture:
    """An opened capture folder; frames are read on demand with :meth:`read`.

    Attributes:
        path: The capture folder.
        names: Sorted names of the frames that have both a colour and a depth image.
        intrinsics: Camera intrinsics from ``camera.json`` (pixels).
        depth_scale: Metres per unit of the 16-bit depth PNGs.
        T_base_camera: (4, 4) float64 camera pose in the robot base frame from
            ``extrinsics.json``, or None when the folder has none.
        unpaired: Sorted names that have only a colour image or only a depth image; they are
            not in ``names``.
    """

    def __init__(
        self,
        path: Path,
        *,
        intrinsics: Intrinsics,
        depth_scale: float,
        T_base_camera: np.ndarray | None,
        color_files: Mapping[str, Path],
        depth_files: Mapping[str, Path],
    ) -> None:
        self.path = path
        self.intrinsics = intrinsics
        self.depth_scale = depth_scale
        self.T_base_camera = T_base_camera
        self.names: tuple[str, ...] = tuple(sorted(color_files.keys() & depth_files.keys()))
        self.unpaired: tuple[str, ...] = tuple(sorted(color_files.keys() ^ depth_files.keys()))
        self._color_files = dict(color_files)
        self._depth_files = dict(depth_files)
        self._lut: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.names)

    def __repr__(self) -> str:
        return f"Capture({str(self.path)!r}, {len(self.names)} frames)"

    def _check_name(self, name: str) -> None:
        if name in self._color_files and name in self._depth_files:
            return
        if name in self._color_files:
            raise ReaderError(f"frame {name!r} has a colour image but no depth/{name}.png or .npy")
        if name in self._depth_files:
            raise ReaderError(f"frame {name!r} has a depth image but no color/{name}.png or .jpg")
        raise ReaderError(f"{self.path} has no frame named {name!r}")

    def read(self, name: str) -> Frame:
        """Read one frame.

        Args:
            name: A frame name from :attr:`names`.

        Returns:
            The frame: ``color`` (H, W, 3) uint8 RGB; ``depth_m`` (H, W) float32 metres along
            the optical axis, 0 where there is no reading (NaN, inf and negative values of
            ``.npy`` depth become 0); the capture's intrinsics and a copy of its
            ``T_base_camera``.

        Raises:
            ReaderError: The name is not a paired frame, an image is unreadable or truncated,
                the colour is not 8-bit, the depth not 16-bit single-channel (or a 2-D float
                ``.npy``), a size differs from camera.json, or the depth has no valid reading.
        """
        self._check_name(name)
        color_file, depth_file = self._color_files[name], self._depth_files[name]
        color = _read_color(color_file, f"color/{color_file.name}", self.intrinsics)
        rel = f"depth/{depth_file.name}"
        if depth_file.suffix.lower() == ".npy":
            depth_m = _read_depth_npy(depth_file, rel, self.intrinsics)
        else:
            if self._lut is None:
                units = np.arange(65536, dtype=np.float64)
                self._lut = (units * self.depth_scale).astype(np.float32)
            depth_m = _read_depth_png(depth_file, rel, self.intrinsics, self._lut)
        T = None if self.T_base_camera is None else self.T_base_camera.copy()
        return Frame(
            name=name, color=color, depth_m=depth_m, intrinsics=self.intrinsics, T_base_camera=T
        )

    def truth(self, name: str) -> tuple[TruthObject, ...] | None:
        """Read the ground truth of one frame from ``truth/NAME.json``.

        Args:
            name: A frame name from :attr:`names`.

        Returns:
            The frame's objects (poses (4, 4) float64, metres; see :class:`TruthObject`), or
            None when the frame has no truth file.

        Raises:
            ReaderError: The name is not a paired frame, or the truth file is malformed.
        """
        self._check_name(name)
        path = self.path / "truth" / f"{name}.json"
        if not path.is_file():
            return None
        where = f"truth/{name}.json"
        return _truth_objects(_load_json_object(path, where), where, self.T_base_camera)


def open_capture(path: Path) -> Capture:
    """Open a capture folder: read its camera files and list its frames.

    Args:
        path: The capture folder (layout in ``DESIGN.md`` §3 and this module's docstring).

    Returns:
        The capture; frames are decoded only by :meth:`Capture.read`.

    Raises:
        ReaderError: The path is missing or not a folder; camera.json is missing or malformed;
            extrinsics.json is malformed or not rigid; color/ or depth/ is missing; or no
            colour and depth image share a name.
    """
    root = Path(path)
    if not root.exists():
        raise ReaderError(f"capture folder {root} does not exist")
    if not root.is_dir():
        raise ReaderError(
            f"{root} is not a folder (a capture folder holds camera.json, color/ and depth/)"
        )
    camera = root / "camera.json"
    if not camera.is_file():
        raise ReaderError(f"{root} has no camera.json (the camera intrinsics)")
    intrinsics, depth_scale = read_intrinsics_json(camera)
    extrinsics = root / "extrinsics.json"
    T_base_camera = read_extrinsics_json(extrinsics) if extrinsics.exists() else None
    for sub in ("color", "depth"):
        if not (root / sub).is_dir():
            raise ReaderError(f"{root} has no {sub}/ folder")
    capture = Capture(
        root,
        intrinsics=intrinsics,
        depth_scale=depth_scale,
        T_base_camera=T_base_camera,
        color_files=_list_images(root / "color", COLOR_SUFFIXES, "color"),
        depth_files=_list_images(root / "depth", DEPTH_SUFFIXES, "depth"),
    )
    if not capture.names:
        raise ReaderError(
            f"{root} has no frames: color/ and depth/ hold no images with matching names"
        )
    return capture


# --------------------------------------------------------------------------- writing


def _jsonable(value: Any) -> Any:
    """Nested numpy arrays, scalars and tuples as plain JSON values."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {key: _jsonable(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(item) for item in value]
    return value


def _same_intrinsics(a: Intrinsics, b: Intrinsics) -> bool:
    if a is b:
        return True
    if (a.width, a.height) != (b.width, b.height) or not np.array_equal(a.K, b.K):
        return False
    if a.distortion is None or b.distortion is None:
        return a.distortion is None and b.distortion is None
    return bool(np.array_equal(a.distortion, b.distortion))


def _same_pose(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return bool(np.array_equal(a, b))


def _check_frame_name(name: object, where: str) -> str:
    if (
        not isinstance(name, str)
        or not name
        or name.startswith(".")
        or any(c in name for c in "/\\\0")
    ):
        raise ReaderError(
            f"{where}: the name must be a file stem (not empty, no '/', '\\', no leading '.'), "
            f"got {_short(name)}"
        )
    return name


def _check_frames(frames: Sequence[Frame], depth_scale: float) -> np.ndarray | None:
    """Check the frames share a valid camera and an optional rigid T_base_camera."""
    if not frames:
        raise ReaderError("write_capture needs at least one frame")
    first = frames[0]
    _intrinsics_from_json(_intrinsics_to_json(first.intrinsics, depth_scale), "frame 0 intrinsics")
    width, height = first.intrinsics.width, first.intrinsics.height
    names: set[str] = set()
    for i, frame in enumerate(frames):
        where = f"frame {i}"
        name = _check_frame_name(frame.name, where)
        where = f"frame {i} ({name!r})"
        if name in names:
            raise ReaderError(f"{where}: another frame has the same name")
        names.add(name)
        if not _same_intrinsics(frame.intrinsics, first.intrinsics):
            raise ReaderError(
                f"{where} has other intrinsics than frame 0; a capture has one camera.json"
            )
        color, depth = np.asarray(frame.color), np.asarray(frame.depth_m)
        if color.dtype != np.uint8 or color.shape != (height, width, 3):
            raise ReaderError(
                f"{where}: color must be ({height}, {width}, 3) uint8 RGB like its intrinsics, "
                f"got {color.shape} {color.dtype}"
            )
        if depth.dtype.kind != "f" or depth.shape != (height, width):
            raise ReaderError(
                f"{where}: depth_m must be ({height}, {width}) float metres like its "
                f"intrinsics, got {depth.shape} {depth.dtype}"
            )
        if not _same_pose(frame.T_base_camera, first.T_base_camera):
            raise ReaderError(
                f"{where} has another T_base_camera than frame 0; a capture has one extrinsics.json"
            )
    if first.T_base_camera is None:
        return None
    T = np.asarray(first.T_base_camera, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ReaderError(f"frame 0: T_base_camera must be (4, 4) finite, got shape {T.shape}")
    return _check_rigid(T, "frame 0 T_base_camera")


def _truth_documents(
    truth: Mapping[str, Sequence[Mapping[str, Any]]] | None,
    names: set[str],
    T_base_camera: np.ndarray | None,
) -> dict[str, dict[str, Any]]:
    documents: dict[str, dict[str, Any]] = {}
    for name, objects in (truth or {}).items():
        if name not in names:
            raise ReaderError(f"truth is given for {name!r}, which is not among the frames")
        where = f"truth for frame {name!r}"
        document = {"objects": [_jsonable(obj) for obj in objects]}
        try:
            json.dumps(document, allow_nan=False)
        except (TypeError, ValueError) as err:
            raise ReaderError(f"{where} cannot be written as JSON: {err}") from err
        _truth_objects(document, where, T_base_camera)
        documents[name] = document
    return documents


def _depth_units(depth_m: np.ndarray, depth_scale: float) -> np.ndarray:
    """(H, W) float metres as uint16 depth units; 0, invalid and out-of-range values → 0."""
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        units = np.rint(np.asarray(depth_m, dtype=np.float64) / depth_scale)
        fits = np.isfinite(units) & (units > 0) & (units <= 65535)
    return np.where(fits, units, 0).astype(np.uint16)


def _encode(image: np.ndarray, what: str, suffix: str = ".png") -> bytes:
    import cv2

    params = [cv2.IMWRITE_JPEG_QUALITY, 92] if suffix == ".jpg" else []
    ok, buffer = cv2.imencode(suffix, image, params)
    if not ok:
        raise ReaderError(f"cannot encode {what} as {suffix[1:].upper()}")
    return buffer.tobytes()


def _write_json(path: Path, data: Any) -> None:
    with path.open("w", encoding="utf-8") as file:
        json.dump(data, file, indent=1, allow_nan=False)
        file.write("\n")


def _write_frame(folder: Path, frame: Frame, depth_scale: float, color_suffix: str) -> None:
    import cv2

    bgr = cv2.cvtColor(np.ascontiguousarray(frame.color), cv2.COLOR_RGB2BGR)
    (folder / "color" / f"{frame.name}{color_suffix}").write_bytes(
        _encode(bgr, f"the colour of frame {frame.name!r}", color_suffix)
    )
    (folder / "depth" / f"{frame.name}.png").write_bytes(
        _encode(_depth_units(frame.depth_m, depth_scale), f"the depth of frame {frame.name!r}")
    )


def _write_tree(
    folder: Path,
    frames: Sequence[Frame],
    T_base_camera: np.ndarray | None,
    truth: Mapping[str, dict[str, Any]],
    depth_scale: float,
    color_suffix: str,
) -> None:
    _write_json(folder / "camera.json", _intrinsics_to_json(frames[0].intrinsics, depth_scale))
    if T_base_camera is not None:
        _write_json(folder / "extrinsics.json", {"T_base_camera": T_base_camera.tolist()})
    (folder / "color").mkdir()
    (folder / "depth").mkdir()
    for frame in frames:
        _write_frame(folder, frame, depth_scale, color_suffix)
    if truth:
        (folder / "truth").mkdir()
        for name, document in truth.items():
            _write_json(folder / "truth" / f"{name}.json", document)


def _move_into_place(staging: Path, folder: Path) -> None:
    import shutil

    if not (folder.exists() or folder.is_symlink()):
        staging.replace(folder)
        return
    old = folder.with_name(f".{folder.name}.{os.urandom(4).hex()}.old")
    folder.replace(old)
    try:
        staging.replace(folder)
    except OSError:
        old.replace(folder)
        raise
    shutil.rmtree(old, ignore_errors=True)


def write_capture(
    folder: Path,
    frames: Sequence[Frame],
    truth: Mapping[str, Sequence[Mapping[str, Any]]] | None = None,
    *,
    depth_scale: float = DEFAULT_DEPTH_SCALE,
    overwrite: bool = False,
    color_format: str = "png",
) -> None:
    """Write frames as a capture folder, whole or not at all.

    Everything is written into a hidden sibling folder first and renamed into place at the
    end, so a failure leaves no partial capture (and, with ``overwrite``, the old one intact).

    Args:
        folder: The capture folder to create.
        frames: Frames sharing one set of intrinsics (written to camera.json) and one
            ``T_base_camera`` (written to extrinsics.json unless None). ``color`` (H, W, 3)
            uint8 RGB goes to ``color/NAME.png`` (or ``.jpg``); ``depth_m`` (H, W) float
            metres goes to ``depth/NAME.png`` as uint16 ``round(depth_m / depth_scale)``,
            with 0, NaN, negative and too-large values written as 0 (no reading).
        truth: Optional ground truth per frame name: a list of objects as in
            ``truth/NAME.json`` (``"class"``, ``"bbox_xyxy"``, ``"T_base_object"`` or
            ``"T_camera_object"``, ``"size"``, other keys); numpy arrays become lists.
        depth_scale: Metres per depth unit, written to camera.json.
        overwrite: Replace ``folder`` whole when it exists and is not empty.
        color_format: ``"png"`` (lossless) or ``"jpg"`` (quality 92, a tenth of the size).

    Raises:
        ReaderError: No frames, frames that differ in intrinsics or T_base_camera, wrong
            shapes or dtypes, duplicate or unusable names, truth that cannot be read back,
            ``folder`` non-empty without ``overwrite`` (or not a folder), or an OS error.
    """
    import shutil

    if color_format not in ("png", "jpg"):
        raise ReaderError(f"color_format must be 'png' or 'jpg', got {color_format!r}")
    folder = Path(folder).absolute()
    frames = list(frames)
    depth_scale = _check_positive_real(depth_scale, "write_capture", "depth_scale")
    T_base_camera = _check_frames(frames, depth_scale)
    documents = _truth_documents(truth, {frame.name for frame in frames}, T_base_camera)
    if folder.exists() or folder.is_symlink():
        if not folder.is_dir():
            raise ReaderError(f"{folder} exists and is not a folder")
        if not overwrite and any(folder.iterdir()):
            raise ReaderError(f"{folder} exists and is not empty; pass overwrite to replace it")
    staging = folder.with_name(f".{folder.name}.{os.urandom(4).hex()}.partial")
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
        staging.mkdir()
        _write_tree(staging, frames, T_base_camera, documents, depth_scale, f".{color_format}")
        _move_into_place(staging, folder)
    except OSError as err:
        raise ReaderError(f"cannot write capture folder {folder}: {err}") from err
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
