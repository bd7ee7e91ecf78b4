"""Regenerate ``sample_data/``: analytic ray-cast scenes with exact ground truth.

    python scripts/make_sample_data.py sample_data

Three capture folders, each seen by one fixed eye-to-hand camera 0.75 m from the table
centre (a capture folder has one ``extrinsics.json``):

- ``sample_data/`` itself, camera tilted 40° from vertical: single objects of each class,
  clutter of four, and a touching pair;
- ``sample_data/topdown/``, looking straight down: a single object and clutter of three;
- ``sample_data/steep/``, tilted 50°: a tall bottle and clutter of three.

RealSense-like depth noise and missing readings (``bevgrasp_cli.synth.NoiseModel`` defaults);
colour as JPEG to keep the folder small.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

from bevgrasp_cli.io.capture import write_capture
from bevgrasp_cli.synth import ObjectKind, synth_frame

SEED = 2026
DISTANCE_M = 0.75
TARGET_BASE = np.array([0.5, 0.0, 0.0])
CAPTURES: dict[str, tuple[float, list[dict[str, Any]]]] = {
    ".": (
        40.0,
        [
            {"n_objects": 1, "kinds": [ObjectKind.BOX]},
            {"n_objects": 1, "kinds": [ObjectKind.BOTTLE]},
            {"n_objects": 1, "kinds": [ObjectKind.BLOCK]},
            {"n_objects": 4},
            {"n_objects": 2, "touching": True},
        ],
    ),
    "topdown": (0.0, [{"n_objects": 1, "kinds": [ObjectKind.BOX]}, {"n_objects": 3}]),
    "steep": (50.0, [{"n_objects": 1, "kinds": [ObjectKind.BOTTLE]}, {"n_objects": 3}]),
}


def main(out: Path) -> None:
    """Render the scenes and write the capture folders under ``out``."""
    rng = np.random.default_rng(SEED)
    for sub, (tilt_deg, scenes) in CAPTURES.items():
        frames, truth = [], {}
        for i, spec in enumerate(scenes):
            frame, doc = synth_frame(
                rng,
                tilt_deg=tilt_deg,
                distance_m=DISTANCE_M,
                azimuth_deg=180.0,
                target_base=TARGET_BASE,
                name=f"{i:06d}",
                **spec,
            )
            frames.append(frame)
            truth[frame.name] = doc["objects"]
        # The root first: writing it replaces the whole folder.
        write_capture(out / sub, frames, truth, overwrite=True, color_format="jpg")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "sample_data"))
