"""Regenerate ``sample_data/``: analytic ray-cast scenes seen by one fixed camera, with truth.

    python scripts/make_sample_data.py sample_data

A fixed eye-to-hand camera 0.75 m from the table centre, tilted 40° from vertical; five
scenes: single objects of each class, clutter of four, and a touching pair. RealSense-like
depth noise and missing readings (bevgrasp_cli.synth.NoiseModel defaults).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from bevgrasp_cli.io.capture import write_capture
from bevgrasp_cli.synth import ObjectKind, synth_frame

SEED = 2026
TILT_DEG = 40.0
DISTANCE_M = 0.75
TARGET_BASE = np.array([0.5, 0.0, 0.0])
SCENES = [
    {"n_objects": 1, "kinds": [ObjectKind.BOX]},
    {"n_objects": 1, "kinds": [ObjectKind.BOTTLE]},
    {"n_objects": 1, "kinds": [ObjectKind.BLOCK]},
    {"n_objects": 4},
    {"n_objects": 2, "touching": True},
]


def main(out: Path) -> None:
    """Render the scenes and write them as one capture folder at ``out``."""
    rng = np.random.default_rng(SEED)
    frames, truth = [], {}
    for i, spec in enumerate(SCENES):
        frame, doc = synth_frame(
            rng,
            tilt_deg=TILT_DEG,
            distance_m=DISTANCE_M,
            azimuth_deg=180.0,
            target_base=TARGET_BASE,
            name=f"{i:06d}",
            **spec,  # type: ignore[arg-type]
        )
        frames.append(frame)
        truth[frame.name] = doc["objects"]
    write_capture(out, frames, truth, overwrite=True)


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "sample_data"))
