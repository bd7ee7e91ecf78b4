"""``bevgrasp pose``: the whole pipeline, the main job."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from bevgrasp_cli.cli import _common as c


def pose(
    capture: c.InputArg,
    method: c.MethodOpt = "fused",
    detections: c.DetectionsOpt = None,
    detector: c.DetectorOpt = "geometric",
    gripper: c.GripperOpt = None,
    diag: Annotated[
        Path | None,
        typer.Option("--diag", help="Folder for overlay pictures (colour + BEV per object)."),
    ] = None,
    resolution: c.ResolutionOpt = 0.005,
    plane_threshold: c.ThresholdOpt = 0.005,
    margin: c.MarginOpt = 0.2,
    near: c.NearOpt = 0.1,
    far: c.FarOpt = 3.0,
    seed: c.SeedOpt = 0,
    out: c.OutOpt = None,
    quiet: c.QuietOpt = False,
) -> None:
    """Compute a 6-DoF top grasp for every object in every frame.

    One record per object (JSON Lines): position, quaternion_xyzw and rpy of the grasp frame
    (z = approach, x = closing direction) in the robot base frame when the capture has
    extrinsics.json, else in the camera frame; the jaw width, object height, table plane and
    per-stage timing. An object without a grasp gets a record saying why; a frame that cannot
    be read gets one too, and the run goes on (exit code 1).

    Examples:

        bevgrasp pose sample_data/ --diag diag/ > grasps.jsonl

        bevgrasp detect sample_data/ | bevgrasp pose sample_data/ --detections - --method negative
    """  # noqa: D412 (click needs the blank line)
    c.check_choice(detector, c.DETECTORS, "--detector")
    c.check_choice(method, c.METHODS, "--method")
    with c.user_errors():
        import numpy as np

        from bevgrasp_cli.io.outputs import ensure_dir, write_png
        from bevgrasp_cli.io.records import RecordWriter, error_record, grasp_record
        from bevgrasp_cli.pipeline import grasp_frame
        from bevgrasp_cli.types import Failure, Frame

        config = c.config_from(
            method=method,
            resolution_m=resolution,
            plane_threshold_m=plane_threshold,
            margin=margin,
            near_m=near,
            far_m=far,
            gripper=gripper,
            seed=seed,
        )
        cap = c.open_input(capture)
        source = c.DetectionSource.from_options(detector, detections, seed)
        for name in source.missing(cap):
            c.note(f"detections name frame {name}, which {capture} does not have")
        if diag is not None:
            ensure_dir(diag)

        def per_frame(frame: Frame) -> list[dict[str, Any]]:
            found = source.detect(frame)
            if isinstance(found, str):
                return [error_record(frame.name, found)]
            if not found:
                return [error_record(frame.name, "no objects detected")]
            results = grasp_frame(frame, found, config)
            T_ref_camera = np.eye(4) if frame.T_base_camera is None else frame.T_base_camera
            records = []
            for res in results:
                if isinstance(res.outcome, Failure) or res.outcome is None:
                    reason = res.outcome.reason if res.outcome is not None else "no grasp"
                    records.append(error_record(frame.name, reason, res.detection.object))
                else:
                    records.append(grasp_record(res.outcome, res.detection, T_ref_camera))
            if diag is not None:
                from bevgrasp_cli.diag import bev_image, overlay_image

                write_png(diag / f"{frame.name}.png", overlay_image(frame, results))
                for res in results:
                    img = bev_image(res)
                    if img is not None:
                        write_png(diag / f"{frame.name}_obj{res.detection.object}_bev.png", img)
            return records

        with RecordWriter(out) as writer:
            status = c.run_frames(cap, cap.names, writer, per_frame, quiet=quiet, label="pose")
        if diag is not None:
            c.note(f"diagnostic pictures in {diag}/")
    raise typer.Exit(status)
