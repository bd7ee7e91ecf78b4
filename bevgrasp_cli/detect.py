"""The geometric detector: pixels clearly above the table plane → connected components → boxes.

It needs no learned model. The table plane of the whole frame is found by the same RANSAC as
the per-object one, scored on a regular subsample of the image; with ``T_base_camera`` the
hypotheses must agree with the base z axis. A component becomes a detection when it is large
enough, not most of the image, and stands on the table: table pixels surround it.
"""

from __future__ import annotations

import numpy as np

from bevgrasp_cli.camera import points_from_depth
from bevgrasp_cli.crop import widen_box
from bevgrasp_cli.segment import segment_table, table_normal_camera
from bevgrasp_cli.types import Detection, Failure, Frame, Plane

GEOMETRIC_CLASS = "object"


def frame_table_plane(
    frame: Frame, *, threshold_m: float = 0.008, stride_px: int = 4, seed: int = 0
) -> Plane | Failure:
    """The dominant table plane of a whole frame (camera frame, normal towards the camera)."""
    d = frame.depth_m[::stride_px, ::stride_px]
    vv, uu = np.nonzero(d > 0)
    if vv.size == 0:
        return Failure("no table in view: the depth image has no readings")
    pts = points_from_depth(frame.depth_m, frame.intrinsics, vv * stride_px, uu * stride_px)
    prior = None if frame.T_base_camera is None else table_normal_camera(frame.T_base_camera)
    return segment_table(
        pts,
        normal_prior=prior,
        threshold_m=threshold_m,
        hypotheses=256,
        sample_size=2048,
        min_inlier_fraction=0.1,
        seed=seed,
    )


def detect_geometric(
    frame: Frame,
    *,
    min_height_m: float = 0.012,
    max_height_m: float = 0.5,
    min_area_px: int = 150,
    max_area_fraction: float = 0.4,
    min_table_ring: float = 0.3,
    seed: int = 0,
) -> list[Detection] | Failure:
    """Detect objects standing on the table.

    Args:
        frame: The RGB-D frame.
        min_height_m: Pixels at least this far above the table are object pixels.
        max_height_m: Pixels farther above the table than this are ignored (people, walls).
        min_area_px: Smallest component kept, pixels.
        max_area_fraction: Largest component kept, as a fraction of the image.
        min_table_ring: Least share of table pixels in a ring around the box.
        seed: RANSAC seed.

    Returns:
        Detections in image order (top to bottom, left to right) with class ``"object"`` and a
        score that grows with the share of the component standing well clear of the table,
        or a :class:`Failure` when there is no table in view.
    """
    import cv2

    plane = frame_table_plane(frame, seed=seed)
    if isinstance(plane, Failure):
        return plane
    h, w = frame.depth_m.shape
    valid = frame.depth_m > 0
    vv, uu = np.nonzero(valid)
    pts = points_from_depth(frame.depth_m, frame.intrinsics, vv, uu)
    height = np.zeros((h, w), dtype=np.float32)
    height[vv, uu] = plane.signed_distance_m(pts.astype(np.float64))
    below_max = valid & (height < max_height_m)
    seeds = (below_max & (height > min_height_m)).astype(np.uint8)
    seeds = cv2.morphologyEx(seeds, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    table = valid & (np.abs(height) < min_height_m / 2)
    # Hysteresis: grow the clearly-raised seeds into pixels just above the table, so that a
    # box reaches down to the object's base.
    low = (below_max & (height > min_height_m / 3)).astype(np.uint8)
    n_low, low_labels = cv2.connectedComponents(low, connectivity=8)
    seeded = np.zeros(n_low, dtype=bool)
    seeded[np.unique(low_labels[seeds > 0])] = True
    seeded[0] = False
    above = seeded[low_labels].astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(above, connectivity=8)
    found: list[tuple[int, int, int, int, float]] = []
    for i in range(1, n):
        x, y, bw, bh, area = (int(v) for v in stats[i])
        if area < min_area_px or area > max_area_fraction * h * w:
            continue
        box = (x, y, x + bw, y + bh)
        x0, y0, x1, y1 = widen_box(box, w, h, margin=0.15, min_margin_px=6)
        ring = np.ones((y1 - y0, x1 - x0), dtype=bool)
        ring[y - y0 : y + bh - y0, x - x0 : x + bw - x0] = False
        ring_table = table[y0:y1, x0:x1][ring]
        if ring_table.size == 0 or ring_table.mean() < min_table_ring:
            continue
        comp = labels[y : y + bh, x : x + bw] == i
        tall = height[y : y + bh, x : x + bw][comp] > 2 * min_height_m
        found.append((*box, float(tall.mean())))
    found.sort(key=lambda b: (b[1], b[0]))
    return [
        Detection(
            frame=frame.name,
            object=k,
            class_name=GEOMETRIC_CLASS,
            score=round(s, 3),
            bbox_xyxy=(x0, y0, x1, y1),
        )
        for k, (x0, y0, x1, y1, s) in enumerate(found)
    ]
