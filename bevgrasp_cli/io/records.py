"""JSON Lines records (DESIGN §3): detections and grasps out, detections back in.

Data records go to stdout or to ``--out FILE``; a file is written whole or not at all
(a temporary sibling renamed into place on success). Stdout is flushed per frame so that
stages compose in shell pipelines.
"""

from __future__ import annotations

import json
import math
import os
import sys
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from types import TracebackType
from typing import IO, Any, TypeVar

import numpy as np

from bevgrasp_cli.errors import ReaderError
from bevgrasp_cli.io.outputs import default_file_mode
from bevgrasp_cli.transforms import quaternion_xyzw_from_matrix, rpy_from_matrix
from bevgrasp_cli.types import Detection, Grasp

_ROUND = 6
T = TypeVar("T")


def _r(x: float) -> float:
    return round(float(x), _ROUND)


def detection_record(det: Detection) -> dict[str, Any]:
    """A detection as its DESIGN §3 record."""
    return {
        "frame": det.frame,
        "object": det.object,
        "class": det.class_name,
        "score": _r(det.score),
        "bbox_xyxy": [int(v) for v in det.bbox_xyxy],
    }


def error_record(frame: str, reason: str, obj: int | None = None) -> dict[str, Any]:
    """A frame (or, with ``obj``, an object) that got no result, and why."""
    rec: dict[str, Any] = {"frame": frame}
    if obj is not None:
        rec["object"] = obj
    rec["error"] = reason
    return rec


def grasp_record(grasp: Grasp, detection: Detection, T_ref_camera: np.ndarray) -> dict[str, Any]:
    """A grasp as its DESIGN §3 record.

    Args:
        grasp: The grasp.
        detection: The detection it came from (for the box).
        T_ref_camera: (4, 4) camera pose in the grasp's reference frame (identity for
            "camera"), used to express the table plane in that frame.
    """
    T = grasp.T_ref_grasp
    n = T_ref_camera[:3, :3] @ grasp.plane.normal
    d = grasp.plane.d - float(n @ T_ref_camera[:3, 3])
    return {
        **detection_record(detection),
        "frame_id": grasp.frame_id,
        "position": [_r(v) for v in T[:3, 3]],
        "quaternion_xyzw": [_r(v) for v in quaternion_xyzw_from_matrix(T[:3, :3])],
        "rpy": [_r(v) for v in rpy_from_matrix(T[:3, :3])],
        "width": _r(grasp.width_m),
        "object_height": _r(grasp.object_height_m),
        "yaw_defined": grasp.yaw_defined,
        "table": {"normal": [_r(v) for v in n], "d": _r(d)},
        "method": grasp.method.value,
        "footprint_area_m2": _r(grasp.footprint_area_m2),
        "timing_ms": {k: round(v, 3) for k, v in grasp.timing_ms.items()},
    }


def _short(value: object) -> str:
    """``repr(value)``, cut to 60 characters for an error message."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _is_finite_number(value: object) -> bool:
    """True for a finite int or float; False for a bool, an int too large for a float, or else."""
    if not isinstance(value, int | float) or isinstance(value, bool):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def _check_detection(rec: object, where: str) -> Detection:
    if not isinstance(rec, Mapping):
        raise ReaderError(f"{where}: a record must be a JSON object, got {type(rec).__name__}")
    for key in ("frame", "bbox_xyxy"):
        if key not in rec:
            raise ReaderError(f"{where}: detection record has no {key!r}")
    box = rec["bbox_xyxy"]
    if not isinstance(box, list) or len(box) != 4 or not all(_is_finite_number(v) for v in box):
        raise ReaderError(f"{where}: 'bbox_xyxy' must be 4 finite numbers, got {_short(box)}")
    score = rec.get("score", 1.0)
    if not _is_finite_number(score):
        raise ReaderError(f"{where}: 'score' must be a finite number, got {_short(score)}")
    obj = rec.get("object", 0)
    if not isinstance(obj, int) or isinstance(obj, bool) or obj < 0:
        raise ReaderError(f"{where}: 'object' must be a non-negative integer, got {_short(obj)}")
    return Detection(
        frame=str(rec["frame"]),
        object=obj,
        class_name=str(rec.get("class", "object")),
        score=float(score),
        bbox_xyxy=tuple(round(v) for v in box),
    )


def json_lines(lines: Iterable[str], *, source: str) -> Iterator[tuple[str, Any]]:
    """Parse JSON Lines: yields ``(where, value)`` per non-blank line, ``where`` = "SOURCE line N".

    Raises:
        ReaderError: A line is not JSON (or is nested too deeply to parse).
    """
    for i, line in enumerate(lines, start=1):
        text = line.strip()
        if not text:
            continue
        where = f"{source} line {i}"
        try:
            yield where, json.loads(text)
        except json.JSONDecodeError as err:
            raise ReaderError(f"{where} is not JSON: {err.msg}") from err
        except RecursionError as err:
            raise ReaderError(f"{where} is not JSON: nested too deeply") from err


def read_detections(
    lines: Iterable[str], *, source: str = "detections"
) -> tuple[dict[str, list[Detection]], dict[str, str]]:
    """Parse detection records (JSON Lines).

    Args:
        lines: The lines of a detections file or stream.
        source: Name used in error messages.

    Returns:
        ``(detections, errors)``: detections per frame name in record order, and for frames
        whose upstream stage failed, its error sentence. Records of other kinds (grasps with
        extra keys) are read as detections.

    Raises:
        ReaderError: A line is not JSON or not a valid detection record.
    """
    dets: dict[str, list[Detection]] = {}
    errors: dict[str, str] = {}
    for where, rec in json_lines(lines, source=source):
        if isinstance(rec, Mapping) and "error" in rec:
            if "object" not in rec:
                errors[str(rec.get("frame", "?"))] = str(rec["error"])
            continue
        det = _check_detection(rec, where)
        dets.setdefault(det.frame, []).append(det)
    return dets, errors


def read_records_path(path: str, parse: Callable[[Iterable[str], str], T], *, what: str) -> T:
    """Call ``parse(lines, source)`` on a file's lines, or on stdin when ``path`` is ``-``.

    Args:
        path: A file path, or ``-`` for standard input.
        parse: The record parser, e.g. :func:`read_detections`.
        what: What the records are, for error messages ("detections", "grasps").

    Raises:
        ReaderError: The file cannot be read or is not UTF-8 text (or ``parse`` raised it).
    """
    if path == "-":
        try:
            return parse(sys.stdin, "stdin")
        except UnicodeDecodeError as err:
            raise ReaderError("stdin is not UTF-8 text of JSON lines") from err
    p = Path(path)
    try:
        with p.open(encoding="utf-8") as f:
            return parse(f, str(p))
    except OSError as err:
        raise ReaderError(f"cannot read {what} {p}: {err.strerror}") from err
    except UnicodeDecodeError as err:
        raise ReaderError(f"{p} is not a text file of JSON lines") from err


def read_detections_path(path: str) -> tuple[dict[str, list[Detection]], dict[str, str]]:
    """:func:`read_detections` from a file path, or from stdin when ``path`` is ``-``."""
    return read_records_path(
        path, lambda lines, source: read_detections(lines, source=source), what="detections"
    )


class RecordWriter:
    """Writes JSON Lines to stdout (flushed per :meth:`flush`) or atomically to a file.

    Use as a context manager; on an exception the partial file is removed and the
    destination left untouched.
    """

    def __init__(self, out: Path | None) -> None:
        self._out = out
        self._tmp: str | None = None
        self._stream: IO[str]
        if out is None:
            self._stream = sys.stdout
        else:
            parent = out.parent if str(out.parent) else Path()
            if not parent.is_dir():
                raise ReaderError(f"cannot write {out}: folder {parent} does not exist")
            if out.is_dir():
                raise ReaderError(f"cannot write {out}: it is a folder")
            try:
                fd, self._tmp = tempfile.mkstemp(prefix=f".{out.name}.", dir=parent)
            except OSError as err:
                raise ReaderError(f"cannot write {out}: {err.strerror or err}") from err
            os.fchmod(fd, default_file_mode())
            self._stream = os.fdopen(fd, "w", encoding="utf-8")
        self.count = 0

    def write(self, record: Mapping[str, Any]) -> None:
        """Write one record as one line."""
        self._stream.write(json.dumps(record, separators=(", ", ": ")) + "\n")
        self.count += 1

    def flush(self) -> None:
        """Flush (stdout only: a file is published whole at the end)."""
        if self._out is None:
            self._stream.flush()

    def __enter__(self) -> RecordWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._out is None:
            if exc_type is None:
                self._stream.flush()
            return
        assert self._tmp is not None
        tmp = Path(self._tmp)
        try:
            self._stream.close()
            if exc_type is None:
                tmp.replace(self._out)
        except OSError as err:
            tmp.unlink(missing_ok=True)
            raise ReaderError(f"cannot write {self._out}: {err.strerror or err}") from err
        if exc_type is not None:
            tmp.unlink(missing_ok=True)
