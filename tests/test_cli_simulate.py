"""`bevgrasp simulate` as a user calls it: a capture folder that the pipeline reads."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from bevgrasp_cli.cli.app import app
from bevgrasp_cli.io.capture import open_capture

ARGS = ["--scenes", "2", "--seed", "3", "--objects", "2", "--width", "320", "--height", "240"]


def _digest(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(p.relative_to(folder).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def test_simulate_writes_a_capture_the_pipeline_reads(tmp_path: Path) -> None:
    out = tmp_path / "sim"
    result = CliRunner().invoke(app, ["simulate", str(out), *ARGS, "--apart", "-q"])
    assert result.exit_code == 0, result.stderr
    cap = open_capture(out)
    assert cap.names == ("000000", "000001")
    assert cap.T_base_camera is not None
    tilt = np.degrees(np.arccos(-cap.T_base_camera[2, 2]))  # optical axis vs straight down
    assert abs(tilt - 40.0) < 1e-6
    truth = cap.truth("000000")
    assert truth is not None and len(truth) == 2
    frame = cap.read("000000")
    assert frame.depth_m.shape == (240, 320) and (frame.depth_m > 0).mean() > 0.9
    posed = CliRunner().invoke(app, ["pose", str(out), "-q"])
    assert posed.exit_code in (0, 1), posed.stderr
    assert '"position"' in posed.stdout


def test_same_seed_same_files_and_an_existing_folder_is_kept(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        assert CliRunner().invoke(app, ["simulate", str(out), *ARGS, "-q"]).exit_code == 0
    assert _digest(a) == _digest(b)
    again = CliRunner().invoke(app, ["simulate", str(a), *ARGS, "-q"])
    assert again.exit_code == 2
    assert again.stderr.strip().splitlines() == [
        f"bevgrasp: error: {a} exists and is not empty; use --overwrite to replace it"
    ]
    assert _digest(a) == _digest(b)
    replaced = CliRunner().invoke(
        app, ["simulate", str(a), *ARGS, "--seed", "4", "-q", "--overwrite"]
    )
    assert replaced.exit_code == 0
    assert _digest(a) != _digest(b)
