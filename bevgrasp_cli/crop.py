"""Frustum crop (the paper's eq. 13): the points seen through a detection box.

The box is widened by a margin so that the crop holds a ring of table around the object: the
plane fit uses that ring, and the object's hole in the bird's-eye view is then enclosed by
table points on every side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bevgrasp_cli.camera import points_from_depth
from bevgrasp_cli.types import Failure, Intrinsics


@dataclass(frozen=True, eq=False)
class Crop:
    """The points of one frustum crop.

    Attributes:
        box_xyxy: The widened box actually cut, clipped to the image (pixels, x1/y1 exclusive).
        tight_xyxy: The detection box, clipped to the image.
        points_camera: (N, 3) float32 points in the camera frame, metres.
        uv: (N, 2) int32 pixel coordinates ``(u, v)`` of the points.
        in_box: (N,) bool, True for points inside the tight detection box.
    """

    box_xyxy: tuple[int, int, int, int]
    tight_xyxy: tuple[int, int, int, int]
    points_camera: np.ndarray
    uv: np.ndarray
    in_box: np.ndarray


def widen_box(
    bbox_xyxy: tuple[int, int, int, int],
    width: int,
    height: int,
    *,
    margin: float,
    min_margin_px: int,
) -> tuple[int, int, int, int]:
    """Widen a pixel box by ``margin`` × its size (at least ``min_margin_px``), clipped."""
    x0, y0, x1, y1 = bbox_xyxy
    mx = max(round(margin * (x1 - x0)), min_margin_px)
    my = max(round(margin * (y1 - y0)), min_margin_px)
    return (max(x0 - mx, 0), max(y0 - my, 0), min(x1 + mx, width), min(y1 + my, height))


def auto_stride(
    depth_window_m: np.ndarray,
    focal_px: float,
    resolution_m: float,
    *,
    points_per_cell: float = 1.5,
    obliquity: float = 1.5,
) -> int:
    """The coarsest pixel stride that still puts ``points_per_cell`` points in a BEV cell.

    A pixel at depth z covers about ``z / f`` metres, stretched by ``obliquity`` on a table
    seen at a slant; the share of pixels with a reading thins the points further. The
    estimate uses a 4×-subsampled view of the window.

    Args:
        depth_window_m: (h, w) depth of the crop window, metres, 0 = no reading.
        focal_px: Focal length, pixels.
        resolution_m: BEV cell size δ, metres.
        points_per_cell: Points wanted per cell on the table.
        obliquity: Stretch of a pixel's footprint on the table.
    """
    sample = depth_window_m[::4, ::4]
    valid = sample[sample > 0]
    if valid.size == 0:
        return 1
    share = valid.size / sample.size
    pixel_m = float(np.median(valid)) / focal_px * obliquity
    per_cell_at_1 = share * (resolution_m / pixel_m) ** 2
    return max(1, int(np.sqrt(per_cell_at_1 / points_per_cell)))


def frustum_crop(
    depth_m: np.ndarray,
    intrinsics: Intrinsics,
    bbox_xyxy: tuple[int, int, int, int],
    *,
    margin: float = 0.2,
    min_margin_px: int = 12,
    near_m: float = 0.1,
    far_m: float = 3.0,
    stride: int = 1,
) -> Crop | Failure:
    """Cut the points inside a (widened) detection box with depth in ``[near_m, far_m]``.

    Args:
        depth_m: (H, W) float32 depth image in metres, 0 = no reading.
        intrinsics: Intrinsics of the image.
        bbox_xyxy: Detection box ``(x0, y0, x1, y1)`` in pixels, x1/y1 exclusive.
        margin: How much to widen the box on each side, as a fraction of its width/height.
        min_margin_px: The least widening on each side, pixels.
        near_m: Nearest depth kept, metres (eq. 13's Z_near).
        far_m: Farthest depth kept, metres (eq. 13's Z_far).
        stride: Keep every ``stride``-th pixel along each axis (see :func:`auto_stride`).

    Returns:
        A :class:`Crop`, or a :class:`Failure` when the box lies outside the image or holds
        no valid depth.
    """
    h, w = depth_m.shape
    x0, y0, x1, y1 = (int(c) for c in bbox_xyxy)
    if x1 <= x0 or y1 <= y0:
        return Failure(f"box {list(bbox_xyxy)} is empty (x1 must exceed x0, y1 exceed y0)")
    if x1 <= 0 or y1 <= 0 or x0 >= w or y0 >= h:
        return Failure(f"box {list(bbox_xyxy)} lies outside the {w}×{h} image")
    tight = (max(x0, 0), max(y0, 0), min(x1, w), min(y1, h))
    box = widen_box(tight, w, h, margin=margin, min_margin_px=min_margin_px)
    bx0, by0, bx1, by1 = box
    window = depth_m[by0:by1:stride, bx0:bx1:stride]
    valid = (window >= near_m) & (window <= far_m)
    vv, uu = np.nonzero(valid)
    vv *= stride
    uu *= stride
    if vv.size == 0:
        return Failure(
            f"box {list(bbox_xyxy)} holds no depth readings between {near_m} and {far_m} m"
        )
    vv = vv + by0
    uu = uu + bx0
    points = points_from_depth(depth_m, intrinsics, vv, uu)
    in_box = (uu >= tight[0]) & (uu < tight[2]) & (vv >= tight[1]) & (vv < tight[3])
    uv = np.column_stack([uu, vv]).astype(np.int32)
    return Crop(box_xyxy=box, tight_xyxy=tight, points_camera=points, uv=uv, in_box=in_box)
