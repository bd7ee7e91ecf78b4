"""``bevgrasp eval``: closed-loop grasp trials in the simulated world, with the paper's figures."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from bevgrasp_cli.cli import _common as c


def evaluate(
    sim: Annotated[
        int, typer.Option("--sim", help="Run N closed-loop trials in the pybullet world.", min=1)
    ],
    seed: Annotated[int, typer.Option("--seed", help="Seed of the run.", min=0)] = 0,
    objects: Annotated[
        int, typer.Option("--objects", help="Objects per scene; > 1 runs clutter removal.", min=1)
    ] = 1,
    tilt_deg: Annotated[
        float, typer.Option("--tilt-deg", help="Camera tilt from vertical, degrees.", min=0, max=89)
    ] = 40.0,
    azimuth_deg: Annotated[
        float, typer.Option("--azimuth-deg", help="Camera direction from the table centre.")
    ] = 180.0,
    retention: Annotated[
        float,
        typer.Option("--retention", help="Share of depth readings kept.", min=0.001, max=1),
    ] = 1.0,
    touching: Annotated[
        bool | None,
        typer.Option("--touching/--apart", help="Objects in contact, or apart (default: mixed)."),
    ] = None,
    method: c.MethodOpt = "fused",
    detector: c.DetectorOpt = "geometric",
    gripper: c.GripperOpt = None,
    json_out: Annotated[
        Path | None, typer.Option("--json", help="Write the figures to FILE (JSON).")
    ] = None,
    diag: Annotated[
        Path | None, typer.Option("--diag", help="Folder for pictures of the failed grasps.")
    ] = None,
    quiet: c.QuietOpt = False,
) -> None:
    """Run seeded closed-loop trials: new scene → render → pose → execute → success.

    Prints the paper's Table 4 quantities (recognition rate, grasp success, overall success,
    time per grasp: perception alone and whole trial), per class; with several objects per
    scene it clears the table like VGN/GIGA (grasp until clear or two failures in a row) and
    reports the cleared share. --json writes the figures (keys trials, recognition_rate,
    grasp_success_rate, overall_success_rate, cleared_rate, ms_per_grasp, ...).

    Example:

        bevgrasp eval --sim 20 --seed 1 --objects 4 --tilt-deg 40 --json out/clutter.json
    """  # noqa: D412
    c.check_choice(method, c.METHODS, "--method")
    c.check_choice(detector, c.DETECTORS, "--detector")
    with c.user_errors():
        from bevgrasp_cli.detect import detect_geometric
        from bevgrasp_cli.sim.trials import Attempt, TrialConfig, run_trials

        config = TrialConfig(
            trials=sim,
            seed=seed,
            objects=objects,
            tilt_deg=tilt_deg,
            azimuth_deg=azimuth_deg,
            retention=retention,
            touching=touching,
            pipeline=c.config_from(method=method, gripper=gripper),
        )
        if diag is not None:
            from bevgrasp_cli.io.outputs import ensure_dir

            ensure_dir(diag)

        def picture(frame: Any, result: Any, attempt: Attempt) -> None:
            if diag is None or attempt.success:
                return
            from bevgrasp_cli.diag import bev_image, overlay_image
            from bevgrasp_cli.io.outputs import write_png

            stem = f"trial{attempt.trial:04d}_{len(stats_holder)}"
            stats_holder.append(stem)
            write_png(diag / f"{stem}.png", overlay_image(frame, [result]))
            bev = bev_image(result)
            if bev is not None:
                write_png(diag / f"{stem}_bev.png", bev)

        stats_holder: list[str] = []
        with c.progress_bar("trials", sim, quiet=quiet) as advance:
            stats = run_trials(
                config,
                lambda frame: detect_geometric(frame, seed=seed),
                on_trial=lambda _i: advance(),
                on_attempt=picture,
            )
        figures = stats.summary(config)
        typer.echo(_table(figures))
        if json_out is not None:
            from bevgrasp_cli.io.outputs import write_atomic

            text = json.dumps(figures, indent=1) + "\n"

            def _write(tmp: Path) -> None:
                tmp.write_text(text, encoding="utf-8")

            write_atomic(json_out, _write)
        if diag is not None:
            c.note(f"pictures of {len(stats_holder)} failed grasps in {diag}/")


def _pct(value: float | None) -> str:
    return "—" if value is None else f"{100 * value:.1f} %"


def _table(f: dict[str, Any]) -> str:
    rows = [
        ("trials", str(f["trials"])),
        ("method", f["method"]),
        ("recognition rate", _pct(f["recognition_rate"])),
        ("grasp success rate", _pct(f["grasp_success_rate"])),
        ("overall success rate", _pct(f["overall_success_rate"])),
    ]
    if f.get("success_given_recognition") is not None:
        rows.append(("success given recognition", _pct(f["success_given_recognition"])))
    if "cleared_rate" in f:
        rows.append(("cleared", _pct(f["cleared_rate"])))
    ms, pms = f["ms_per_grasp"], f["perception_ms_per_grasp"]
    rows.append(("time per grasp (trial)", "—" if ms is None else f"{ms:.0f} ms"))
    rows.append(("time per grasp (perception)", "—" if pms is None else f"{pms:.1f} ms"))
    rows.append(("grasps (refused)", f"{f['grasps']} ({f['refused']})"))
    for name, cls in f["per_class"].items():
        rows.append((f"  {name}", f"{_pct(cls['grasp_success_rate'])} of {cls['grasps']}"))
    if f["failure_reasons"]:
        reasons = ", ".join(f"{k}: {v}" for k, v in f["failure_reasons"].items())
        rows.append(("failures", reasons))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)
