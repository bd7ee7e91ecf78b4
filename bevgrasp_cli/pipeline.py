"""The backend for one object: crop → segment → bev → pose, and the frame-level driver.

Every step is a function of the previous one's arrays; expected failures come back as
:class:`~bevgrasp_cli.types.Failure` values so that a batch goes on with the next object.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from bevgrasp_cli import bev, pose
from bevgrasp_cli.crop import Crop, auto_stride, frustum_crop
from bevgrasp_cli.errors import PipelineError
from bevgrasp_cli.segment import segment_table, split_points, table_normal_camera
from bevgrasp_cli.transforms import invert_transform, transform_points
from bevgrasp_cli.types import Detection, Failure, Frame, Grasp, Gripper, Method, Plane

_HEIGHT_PERCENTILE = 95.0
_FULL_DENSITY_PX = 64 * 64


@dataclass(frozen=True)
class PipelineConfig:
    """Parameters of the backend (defaults are the measured best; see ``docs/``).

    Attributes:
        method: Footprint method.
        resolution_m: BEV cell size δ.
        plane_threshold_m: RANSAC inlier distance τ and the table/object split.
        margin: Crop widening on each side, fraction of the box size.
        near_m: Nearest depth kept.
        far_m: Farthest depth kept.
        gripper: The gripper the grasps are for.
        seed: RANSAC seed.
        stride: Pixel stride of the crop; None keeps every pixel of boxes up to 64×64 and
            otherwise picks the coarsest stride that still gives the BEV grid enough points
            (:func:`~bevgrasp_cli.crop.auto_stride`).
    """

    method: Method = Method.FUSED
    resolution_m: float = 0.005
    plane_threshold_m: float = 0.005
    margin: float = 0.2
    near_m: float = 0.1
    far_m: float = 3.0
    gripper: Gripper = field(default_factory=Gripper)
    seed: int = 0
    stride: int | None = None

    def __post_init__(self) -> None:
        for name in ("resolution_m", "plane_threshold_m", "near_m", "far_m"):
            if not getattr(self, name) > 0:
                raise PipelineError(f"{name} must be positive, got {getattr(self, name)}")
        if self.far_m <= self.near_m:
            raise PipelineError(f"far_m ({self.far_m}) must exceed near_m ({self.near_m})")
        if self.stride is not None and self.stride < 1:
            raise PipelineError(f"stride must be at least 1, got {self.stride}")
        if not 0 <= self.margin <= 3:
            raise PipelineError(f"margin must be between 0 and 3, got {self.margin}")


@dataclass(frozen=True, eq=False)
class ObjectResult:
    """Everything the backend made for one detection (for records and diagnostics).

    Attributes:
        detection: The detection it started from.
        outcome: The grasp, or why there is none; None when asked to stop before the pose.
        crop: The frustum crop, when it succeeded.
        plane: The table plane, when found.
        object_points: (N,) bool over the crop points: the object's own points (above the
            table, inside the tight box), when the plane was found.
        grid: The BEV grid, when built.
        footprint: (rows, cols) bool footprint mask in ``grid``, when found.
        shape: Centre and axes of the footprint, when found.
        object_height_m: Object top above the table, when measured.
    """

    detection: Detection
    outcome: Grasp | Failure | None
    crop: Crop | None = None
    plane: Plane | None = None
    object_points: np.ndarray | None = None
    grid: bev.BevGrid | None = None
    footprint: np.ndarray | None = None
    shape: pose.FootprintShape | None = None
    object_height_m: float | None = None


class Stage(StrEnum):
    """The backend's stages, in order."""

    CROP = "crop"
    SEGMENT = "segment"
    BEV = "bev"
    POSE = "pose"


def grasp_object(
    frame: Frame, detection: Detection, config: PipelineConfig, *, until: Stage = Stage.POSE
) -> ObjectResult:
    """Run crop → segment → bev → pose for one detection in one frame.

    Args:
        frame: The frame.
        detection: One detection in it.
        config: Backend parameters.
        until: Last stage to run; earlier stops leave ``outcome`` None unless a stage failed.
    """
    t0 = time.perf_counter()
    timing: dict[str, float] = {}

    def lap(stage: str) -> None:
        nonlocal t0
        t1 = time.perf_counter()
        timing[stage] = round((t1 - t0) * 1e3, 4)
        t0 = t1

    def fail(reason: str, **partial: object) -> ObjectResult:
        return ObjectResult(detection, Failure(reason), **partial)  # type: ignore[arg-type]

    stride = config.stride
    if stride is None:
        # Small objects are cheap and need every pixel for their yaw; large ones are thinned.
        x0, y0, x1, y1 = (int(v) for v in detection.bbox_xyxy)
        window = frame.depth_m[max(y0, 0) : max(y1, 0), max(x0, 0) : max(x1, 0)]
        focal = 0.5 * (frame.intrinsics.fx + frame.intrinsics.fy)
        stride = 1
        if window.size > _FULL_DENSITY_PX:
            stride = auto_stride(window, focal, config.resolution_m)
    crop = frustum_crop(
        frame.depth_m,
        frame.intrinsics,
        detection.bbox_xyxy,
        margin=config.margin,
        near_m=config.near_m,
        far_m=config.far_m,
        stride=stride,
    )
    if isinstance(crop, Failure):
        return fail(crop.reason)
    lap("crop")
    if until is Stage.CROP:
        return ObjectResult(detection, None, crop=crop)

    prior = None if frame.T_base_camera is None else table_normal_camera(frame.T_base_camera)
    plane = segment_table(
        crop.points_camera,
        in_box=crop.in_box,
        normal_prior=prior,
        threshold_m=config.plane_threshold_m,
        seed=config.seed,
    )
    if isinstance(plane, Failure):
        return fail(plane.reason, crop=crop)
    height, table, above = split_points(
        crop.points_camera, plane, threshold_m=config.plane_threshold_m
    )
    above &= crop.in_box
    if not above.any():
        return fail("no object points above the table inside the box", crop=crop, plane=plane)
    lap("segment")
    if until is Stage.SEGMENT:
        return ObjectResult(detection, None, crop=crop, plane=plane, object_points=above)

    x_hint = (
        np.array([1.0, 0.0, 0.0]) if frame.T_base_camera is None else frame.T_base_camera[0, :3]
    )
    T_camera_plane = bev.plane_frame(plane, x_hint)
    T_plane_camera = invert_transform(T_camera_plane)
    # Plane-frame (x, y) of every crop point (float32 is ample at the millimetre scale).
    R_pc = T_plane_camera[:2, :3].astype(np.float32)
    xy = crop.points_camera @ R_pc.T + T_plane_camera[:2, 3].astype(np.float32)
    obj_xy = xy[above]
    grid = bev.bev_grid(xy[table], obj_xy, T_camera_plane, resolution_m=config.resolution_m)
    obj_row, obj_col = grid.cells_of(obj_xy)
    obj_height = height[above]

    coverage = None
    # The object's own blob of points (not a neighbour's reaching into the box), its hole.
    blob = bev.object_blob(grid, obj_row, obj_col, crop.uv[above], crop.tight_xyxy)
    if isinstance(blob, Failure):
        return fail(blob.reason, crop=crop, plane=plane, object_points=above, grid=grid)
    hole: np.ndarray | Failure | None = None
    if config.method is not Method.POSITIVE:
        hole = bev.negative_footprint(grid, blob)
        if isinstance(hole, Failure) and config.method is Method.FUSED:
            # A neighbour's shadow can open the hole to the crop's edge; the fused method
            # only keeps cells seen through the box, so an open hole will do.
            hole = bev.negative_footprint(grid, blob, enclosed_only=False)
        if isinstance(hole, Failure):
            return fail(hole.reason, crop=crop, plane=plane, object_points=above, grid=grid)
    in_region = blob[obj_row, obj_col]
    object_height_m = pose.quantile(obj_height[in_region], _HEIGHT_PERCENTILE / 100.0)

    if config.method is Method.FUSED:
        assert isinstance(hole, np.ndarray)
        fused: np.ndarray | Failure = bev.fused_footprint(
            grid,
            hole,
            blob,
            tight_xyxy=crop.tight_xyxy,
            depth_m=frame.depth_m,
            intrinsics=frame.intrinsics,
            camera_height_m=plane.d,
            object_height_m=object_height_m,
        )
        if isinstance(fused, Failure):
            mask: np.ndarray | Failure = fused
        else:
            coverage = fused
            mask = fused > 0
    elif config.method is Method.NEGATIVE:
        assert isinstance(hole, np.ndarray)
        mask = hole
    else:
        mask = blob
    partial: dict[str, object] = {
        "crop": crop,
        "plane": plane,
        "object_points": above,
        "grid": grid,
        "object_height_m": object_height_m,
    }
    if isinstance(mask, Failure):
        return fail(mask.reason, **partial)
    partial["footprint"] = mask
    # Centre from the footprint; extents and top face from the object's own points.
    own_xy = obj_xy[in_region].astype(np.float64)
    if config.method is Method.NEGATIVE:
        shape = pose.footprint_shape(mask, grid, points_xy_m=own_xy)
    else:
        top = obj_height[in_region] > object_height_m - config.plane_threshold_m
        shape = pose.footprint_shape(
            mask, grid, points_xy_m=own_xy, top_xy_m=own_xy[top], coverage=coverage
        )
    if isinstance(shape, Failure):
        return fail(shape.reason, **partial)
    partial["shape"] = shape
    lap("bev")
    if until is Stage.BEV:
        return ObjectResult(detection, None, **partial)  # type: ignore[arg-type]

    z_grasp = pose.grasp_height_m(object_height_m, config.gripper)
    if isinstance(z_grasp, Failure):
        return fail(z_grasp.reason, **partial)
    across = shape.extent_major_m if shape.kind is pose.ShapeKind.ROUND else shape.extent_minor_m
    width_m = across + 2.0 * config.gripper.clearance_m
    if width_m > config.gripper.max_opening_m:
        return fail(
            f"needs a {width_m:.3f} m opening, more than the gripper's "
            f"{config.gripper.max_opening_m} m",
            **partial,
        )
    preferred = _preferred_closing_xy(frame, T_plane_camera, shape.centre_xy_m)
    closing = pose.closing_axis_xy(shape, preferred)
    # Where a neighbour stands where a finger would go down, try the other free directions.
    is_raised = height >= config.plane_threshold_m
    raised = xy[is_raised]
    others = ~_in_cells(grid, bev.dilate(blob), raised)
    neighbours, neighbours_h = raised[others], height[is_raised][others]
    palm_h = z_grasp + config.gripper.finger_depth_m
    candidates = pose.alternative_closing_axes(shape, closing)
    free = [
        a
        for a in candidates
        if not pose.jaws_blocked(
            shape.centre_xy_m,
            a,
            width_m,
            neighbours,
            config.gripper,
            neighbours_height_m=neighbours_h,
            palm_height_m=palm_h,
        )
    ]
    if not free:
        return fail(
            "no room for the jaws: a neighbour stands where a finger or the palm would go down",
            **partial,
        )
    closing = free[0]
    T_camera_grasp = T_camera_plane @ pose.T_plane_grasp_from(shape.centre_xy_m, closing, z_grasp)
    frame_id = "camera"
    T_ref_grasp = T_camera_grasp
    if frame.T_base_camera is not None:
        frame_id = "base"
        T_ref_grasp = frame.T_base_camera @ T_camera_grasp
    lap("pose")
    grasp = Grasp(
        frame=frame.name,
        object=detection.object,
        class_name=detection.class_name,
        score=detection.score,
        T_ref_grasp=T_ref_grasp,
        frame_id=frame_id,
        width_m=float(width_m),
        object_height_m=object_height_m,
        yaw_defined=shape.kind is not pose.ShapeKind.ROUND,
        plane=plane,
        method=config.method,
        footprint_area_m2=shape.area_m2,
        timing_ms=timing,
    )
    return ObjectResult(detection, grasp, **partial)  # type: ignore[arg-type]


def _in_cells(grid: bev.BevGrid, mask: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(N,) bool: which plane-frame points fall in ``mask``'s cells (False outside the grid)."""
    row, col = grid.cells_of(xy)
    rows, cols = mask.shape
    ok = (row >= 0) & (row < rows) & (col >= 0) & (col < cols)
    out = np.zeros(len(xy), dtype=bool)
    out[ok] = mask[row[ok], col[ok]]
    return out


def _preferred_closing_xy(
    frame: Frame, T_plane_camera: np.ndarray, centre_xy_m: np.ndarray
) -> np.ndarray:
    """Closing direction for free yaw: across the line from the robot base, else plane x."""
    if frame.T_base_camera is not None:
        base_in_camera = invert_transform(frame.T_base_camera)[:3, 3]
        base_xy = transform_points(T_plane_camera, base_in_camera[None])[0, :2]
        radial = centre_xy_m - base_xy
        if np.linalg.norm(radial) > 1e-6:
            # Perpendicular to the radial line, pointing to the plane's +x side.
            perp = np.array([-radial[1], radial[0]])
            return perp if perp[0] >= 0 else -perp
    return np.array([1.0, 0.0])


def grasp_frame(
    frame: Frame, detections: list[Detection], config: PipelineConfig
) -> list[ObjectResult]:
    """Run the backend for every detection of a frame, in order."""
    return [grasp_object(frame, det, config) for det in detections]
