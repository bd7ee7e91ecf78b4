"""Closed-loop trials in the pybullet world, and `bevgrasp eval --sim` as a user calls it.

A handful of trials keep the loop working in CI; the full runs are benchmarks (`make eval`).
"""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from bevgrasp_cli.cli.app import app
from bevgrasp_cli.detect import detect_geometric
from bevgrasp_cli.sim.trials import TrialConfig, run_trials


def test_single_object_trials_succeed_and_are_counted() -> None:
    cfg = TrialConfig(trials=3, seed=1, objects=1)
    stats = run_trials(cfg, detect_geometric)
    f = stats.summary(cfg)
    assert f["trials"] == 3
    assert f["recognition_rate"] == 1.0
    assert f["grasps"] == 3 and f["refused"] == 0
    assert f["grasp_success_rate"] == 1.0 and f["overall_success_rate"] == 1.0
    assert f["ms_per_grasp"] > f["perception_ms_per_grasp"] > 0
    assert sum(c["grasps"] for c in f["per_class"].values()) == 3


def test_clutter_removal_counts_what_was_cleared() -> None:
    cfg = TrialConfig(trials=1, seed=2, objects=3, touching=False)
    stats = run_trials(cfg, detect_geometric)
    f = stats.summary(cfg)
    assert f["trials"] == 1 and stats.objects == 3
    assert 1 <= f["grasps"] <= 3 + 2
    assert f["cleared_rate"] == stats.removed / 3
    assert stats.removed == sum(a.success for a in stats.attempts)
    assert f["cleared_rate"] > 0


def test_eval_cli_prints_the_table_and_writes_the_json(tmp_path: Path) -> None:
    out = tmp_path / "fig.json"
    result = CliRunner().invoke(
        app,
        ["eval", "--sim", "2", "--seed", "3", "--json", str(out), "--diag", str(tmp_path / "d")],
    )
    assert result.exit_code == 0, result.stderr
    assert "recognition rate" in result.stdout and "overall success rate" in result.stdout
    figures = json.loads(out.read_text())
    for key in (
        "trials",
        "recognition_rate",
        "grasp_success_rate",
        "overall_success_rate",
        "ms_per_grasp",
    ):
        assert key in figures
    assert figures["trials"] == 2
    failed = figures["grasps"] - round(figures["grasp_success_rate"] * figures["grasps"])
    assert len(list((tmp_path / "d").glob("*_bev.png"))) == failed


def test_eval_cli_refuses_unusable_options() -> None:
    result = CliRunner().invoke(app, ["eval", "--sim", "1", "--method", "hole"])
    assert result.exit_code == 2
    assert "--method" in result.stderr
