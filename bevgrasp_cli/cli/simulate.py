"""``bevgrasp simulate``: seeded scenes of the pybullet world rendered to a capture folder."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from bevgrasp_cli.cli import _common as c


def simulate(
    out: Annotated[Path, typer.Argument(help="Capture folder to create.", show_default=False)],
    scenes: Annotated[int, typer.Option("--scenes", help="Number of scenes (frames).", min=1)] = 10,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the run.", min=0)] = 0,
    objects: Annotated[
        int, typer.Option("--objects", help="Objects per scene (3–6 make clutter).", min=0)
    ] = 1,
    tilt_deg: Annotated[
        float,
        typer.Option("--tilt-deg", help="Camera tilt from vertical, degrees.", min=0, max=89),
    ] = 40.0,
    retention: Annotated[
        float,
        typer.Option(
            "--retention", help="Share of the depth readings kept (sparse test).", min=0.001, max=1
        ),
    ] = 1.0,
    distance: Annotated[
        float, typer.Option("--distance", help="Camera distance to the table centre, m.", min=0.2)
    ] = 0.75,
    width: Annotated[int, typer.Option("--width", help="Image width, pixels.", min=32)] = 640,
    height: Annotated[int, typer.Option("--height", help="Image height, pixels.", min=24)] = 480,
    touching: Annotated[
        bool | None,
        typer.Option(
            "--touching/--apart", help="Objects in contact, or 1 cm apart (default: mixed)."
        ),
    ] = None,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace OUT if it exists.")
    ] = False,
    quiet: c.QuietOpt = False,
) -> None:
    """Render seeded tabletop scenes of the pybullet world into a capture folder with truth.

    One fixed eye-to-hand camera beside the arm looks at the table centre; each scene holds
    boxes, bottles and blocks of random sizes, masses, colours and poses, settled under
    gravity; the depth has RealSense-like noise and missing readings. The folder has
    extrinsics.json (the true T_base_camera) and truth/ (class, box, T_base_object, size and
    what rebuilds the scene). The same arguments give the same files.

    Example:

        bevgrasp simulate sim/ --scenes 20 --seed 1 --objects 4 --tilt-deg 40
    """  # noqa: D412
    if out.exists() and not overwrite and (not out.is_dir() or any(out.iterdir())):
        c.die(f"{out} exists and is not empty; use --overwrite to replace it")
    with c.user_errors():
        from bevgrasp_cli.sim.simulate import simulate_captures

        with c.progress_bar("simulate", scenes, quiet=quiet) as advance:
            simulate_captures(
                out,
                scenes=scenes,
                seed=seed,
                objects=objects,
                tilt_deg=tilt_deg,
                retention=retention,
                distance_m=distance,
                width=width,
                height=height,
                touching=touching,
                overwrite=overwrite,
                on_scene=lambda _i: advance(),
            )
        c.note(f"{scenes} scenes written to {out}/")
