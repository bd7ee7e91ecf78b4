"""The gripper file (DESIGN §4): JSON of the gripper's sizes in metres.

Keys ``max_opening_m``, ``finger_depth_m``, ``finger_width_m`` and ``clearance_m``; missing keys
keep the defaults.
"""

from __future__ import annotations

import json
import math
from dataclasses import fields, replace
from pathlib import Path

from bevgrasp_cli.errors import ReaderError
from bevgrasp_cli.types import Gripper


def read_gripper(path: Path) -> Gripper:
    """Read a gripper JSON file; unknown keys and non-positive sizes are errors."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as err:
        raise ReaderError(f"cannot read gripper file {path}: {err.strerror}") from err
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ReaderError(f"gripper file {path} is not JSON") from err
    if not isinstance(doc, dict):
        raise ReaderError(f"gripper file {path} must hold a JSON object")
    known = {f.name for f in fields(Gripper)}
    unknown = sorted(set(doc) - known)
    if unknown:
        raise ReaderError(
            f"gripper file {path}: unknown keys {unknown}; expected some of {sorted(known)}"
        )
    for key, value in doc.items():
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        try:
            ok = ok and math.isfinite(value)
        except OverflowError:  # an integer too large for a float
            ok = False
        if not ok or value < 0 or (key != "clearance_m" and value == 0):
            got = repr(value) if len(repr(value)) <= 60 else repr(value)[:57] + "..."
            raise ReaderError(
                f"gripper file {path}: {key} must be a positive number of metres, got {got}"
            )
    return replace(Gripper(), **{k: float(v) for k, v in doc.items()})
