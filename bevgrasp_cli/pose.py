"""Image moments of the footprint (eq. 18–20) → centre and axes → a 6-DoF top grasp.

Grasp frame (``docs/conventions.md``): origin midway between the fingertips, z = approach
(down, along the inverse table normal), x = the direction the fingers close along (the
footprint's minor axis), y = z × x.

Yaw: eq. 20 gives the principal axis of an elongated footprint, but square and round
footprints have isotropic second moments. With the object's top-face points at hand, their
convex hull decides first: a hull that fills ≥ 90 % of its minimum-area rectangle is a
rectangle, whose sides give the axes exactly (square when its sides differ by < 15 %: yaw
modulo 90°); otherwise eq. 20 on the points, and an isotropic one is round (yaw is free: the
fingers then close across the line from the robot base to the object, or along the plane x
axis when the base is unknown, and the record says ``yaw_defined: false``).

Grasp height rule: the grasp centre sits at half the object's height, raised where needed so
that the palm stays ``clearance_m`` above the object's top (tall objects are held near their
top), and never lower than 5 mm above the table.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from bevgrasp_cli.bev import BevGrid
from bevgrasp_cli.types import Failure, Gripper

_ISOTROPIC_RATIO = 0.8
_RECT_FILL = 0.9
_SQUARE_ASPECT = 1.15
_MIN_TIP_HEIGHT_M = 0.005
_MIN_OVERLAP_M = 0.01


class ShapeKind(StrEnum):
    """What the footprint's moments say about its shape."""

    ELONGATED = "elongated"
    SQUARE = "square"
    ROUND = "round"


@dataclass(frozen=True, eq=False)
class FootprintShape:
    """Centre and axes of a footprint in the plane frame.

    Attributes:
        centre_xy_m: (2,) plane-frame centroid (eq. 19), metres.
        major_axis_xy: (2,) unit vector along the principal (long) axis (eq. 20).
        extent_major_m: Footprint length along the major axis, metres.
        extent_minor_m: Footprint length across it, metres.
        area_m2: Footprint area (eq. 18's m00 × δ²).
        kind: Elongated, square or round.
    """

    centre_xy_m: np.ndarray
    major_axis_xy: np.ndarray
    extent_major_m: float
    extent_minor_m: float
    area_m2: float
    kind: ShapeKind


def quantile(values: np.ndarray, q: float) -> float:
    """The ``q``-quantile (0..1) of a 1-D array, nearest rank (cheaper than ``np.percentile``)."""
    k = min(int(q * (len(values) - 1) + 0.5), len(values) - 1)
    return float(np.partition(values, k)[k])


def _spread(values: np.ndarray, q: float) -> float:
    """Distance between the ``1 − q`` and ``q`` quantiles of a 1-D array."""
    n = len(values)
    hi = min(int(q * (n - 1) + 0.5), n - 1)
    lo = n - 1 - hi
    part = np.partition(values, [lo, hi])
    return float(part[hi] - part[lo])


def _principal_axis(mu20: float, mu02: float, mu11: float) -> tuple[float, float, float]:
    """Eq. 20's angle of the major axis and the two eigenvalues of the second moments."""
    theta = 0.5 * np.arctan2(2.0 * mu11, mu20 - mu02)
    spread = np.hypot(0.5 * (mu20 - mu02), mu11)
    mean = 0.5 * (mu20 + mu02)
    return float(theta), float(mean + spread), float(mean - spread)


def _refine_rectangle_angle(points_xy: np.ndarray, theta: float, spacing_m: float) -> float:
    """Refine a rectangle's side angle (radians) by line fits to the points along its sides.

    The minimum-area rectangle of sampled points is only as good as the sampling (a pixel
    over a side's length); a least-squares direction of the band of points along each side
    averages the staircase out.
    """
    corrections, weights = [], []
    band = 1.2 * spacing_m
    for base in (theta, theta + 0.5 * np.pi):
        normal = np.array([-np.sin(base), np.cos(base)])
        across = points_xy @ normal
        for edge in (across.min(), across.max()):
            sel = np.abs(across - edge) < band
            if np.count_nonzero(sel) < 8:
                continue
            q = points_xy[sel] - points_xy[sel].mean(axis=0)
            cov = q.T @ q
            phi = 0.5 * np.arctan2(2.0 * cov[0, 1], cov[0, 0] - cov[1, 1])
            delta = (phi - base + 0.5 * np.pi) % np.pi - 0.5 * np.pi
            if abs(delta) < np.radians(10.0):
                corrections.append(delta)
                weights.append(np.count_nonzero(sel))
    if not weights:
        return theta
    return theta + float(np.average(corrections, weights=weights))


def footprint_shape(
    mask: np.ndarray,
    grid: BevGrid,
    *,
    points_xy_m: np.ndarray | None = None,
    top_xy_m: np.ndarray | None = None,
    coverage: np.ndarray | None = None,
) -> FootprintShape | Failure:
    """Centre, axes and extents of a footprint.

    The centre is always the centroid of the footprint cells (eq. 18–19). Without top-face
    points, the axis is eq. 20 on the cells, as the paper does. With them, a rectangular top
    face (its hull fills its minimum-area rectangle) gives its sides as the axes, and any other
    gets eq. 20 on the points (continuous, free of the grid's staircase), round if isotropic.

    Args:
        mask: (rows, cols) bool footprint in ``grid``.
        grid: The BEV grid.
        points_xy_m: (N, 2) plane-frame positions of the object's points inside the footprint;
            when given, the extents are measured on them.
        top_xy_m: (M, 2) plane-frame positions of the object's top-face points.
        coverage: (rows, cols) float32 share of each cell the footprint covers; the moments
            are then weighted by it (default: the mask, each cell whole).
    """
    import cv2

    if coverage is None:
        m = cv2.moments(mask.astype(np.uint8), binaryImage=True)
    else:
        m = cv2.moments(coverage.astype(np.float32), binaryImage=False)
    if m["m00"] < 3:
        return Failure(f"footprint too small: {int(m['m00'])} cells")
    delta = grid.resolution_m
    col_c, row_c = m["m10"] / m["m00"], m["m01"] / m["m00"]
    centre = grid.origin_xy_m + (np.array([col_c, row_c]) + 0.5) * delta
    rr, cc = np.nonzero(mask)
    cells_xy = grid.origin_xy_m + (np.column_stack([cc, rr]) + 0.5) * delta
    kind = ShapeKind.ELONGATED
    if top_xy_m is not None and len(top_xy_m) >= 20:
        hull = cv2.convexHull(top_xy_m.astype(np.float32))
        (_, _), (w, h), angle_deg = cv2.minAreaRect(hull)
        if w * h > 0 and cv2.contourArea(hull) / (w * h) >= _RECT_FILL:
            # A rectangular top face: its minimum-area rectangle gives the axes exactly,
            # however unevenly the points are spread over it.
            theta = float(np.radians(angle_deg if w >= h else angle_deg + 90.0))
            theta = _refine_rectangle_angle(top_xy_m, theta, np.sqrt(w * h / len(top_xy_m)))
            if max(w, h) < _SQUARE_ASPECT * min(w, h):
                kind = ShapeKind.SQUARE
        else:
            d = top_xy_m - top_xy_m.mean(axis=0)
            cov = d.T @ d / len(d)
            theta, lam1, lam2 = _principal_axis(cov[0, 0], cov[1, 1], cov[0, 1])
            if lam2 > _ISOTROPIC_RATIO * lam1:
                kind = ShapeKind.ROUND
    else:
        theta, lam1, lam2 = _principal_axis(
            m["mu20"] / m["m00"], m["mu02"] / m["m00"], m["mu11"] / m["m00"]
        )
    axis = np.array([np.cos(theta), np.sin(theta)])
    minor = np.array([-axis[1], axis[0]])
    if points_xy_m is not None and len(points_xy_m) >= 10:
        along, across = points_xy_m @ axis, points_xy_m @ minor
        ext_major = _spread(along, 0.999)
        ext_minor = _spread(across, 0.999)
    else:
        ext_major = float(np.ptp(cells_xy @ axis) + delta)
        ext_minor = float(np.ptp(cells_xy @ minor) + delta)
    if ext_minor > ext_major:
        axis = minor
        ext_major, ext_minor = ext_minor, ext_major
    return FootprintShape(
        centre_xy_m=centre,
        major_axis_xy=axis,
        extent_major_m=ext_major,
        extent_minor_m=ext_minor,
        area_m2=float(m["m00"] * delta * delta),
        kind=kind,
    )


def closing_axis_xy(shape: FootprintShape, preferred_xy: np.ndarray) -> np.ndarray:
    """Unit (2,) direction the fingers close along, in the plane frame.

    Elongated: across the major axis. Square: whichever side direction is nearer the
    preferred one. Round: the preferred direction. The sign is chosen to point along
    ``preferred_xy`` (so equivalent grasps get one answer).
    """
    pref = preferred_xy / np.linalg.norm(preferred_xy)
    minor = np.array([-shape.major_axis_xy[1], shape.major_axis_xy[0]])
    if shape.kind is ShapeKind.ROUND:
        axis = pref
    elif shape.kind is ShapeKind.SQUARE and abs(shape.major_axis_xy @ pref) > abs(minor @ pref):
        axis = shape.major_axis_xy
    else:
        axis = minor
    return axis if axis @ pref >= 0 else -axis


def alternative_closing_axes(shape: FootprintShape, closing_xy: np.ndarray) -> list[np.ndarray]:
    """The closing directions to try, best first: the chosen one, then those the shape allows.

    A square may also be grasped across its other side; a round footprint from any side (every
    45°); an elongated one only across its minor axis.
    """
    c, s_ = closing_xy
    turn = [
        np.array([c * np.cos(a) - s_ * np.sin(a), c * np.sin(a) + s_ * np.cos(a)])
        for a in (np.pi / 2, np.pi / 4, -np.pi / 4)
    ]
    if shape.kind is ShapeKind.SQUARE:
        return [closing_xy, turn[0]]
    if shape.kind is ShapeKind.ROUND:
        return [closing_xy, turn[0], turn[1], turn[2]]
    return [closing_xy]


def jaws_blocked(
    centre_xy_m: np.ndarray,
    closing_xy: np.ndarray,
    width_m: float,
    neighbours_xy_m: np.ndarray,
    gripper: Gripper,
    *,
    neighbours_height_m: np.ndarray | None = None,
    palm_height_m: float | None = None,
    pad_thickness_m: float = 0.015,
    min_points: int = 3,
) -> bool:
    """Whether other objects' points stand where a finger, or the palm, would go down.

    Each finger comes down at ``centre ± width/2`` along the closing direction, over a patch
    ``pad_thickness_m`` deep and ``finger_width_m`` + 1 cm wide. With heights, points reaching
    up to the palm (``palm_height_m`` above the table, less 5 mm) under its footprint block too.

    Args:
        centre_xy_m: (2,) grasp centre in the plane frame, metres.
        closing_xy: (2,) unit closing direction.
        width_m: Jaw opening, metres.
        neighbours_xy_m: (N, 2) plane-frame positions of other objects' points, metres.
        gripper: The gripper (finger width).
        pad_thickness_m: Depth of a finger's landing patch along the closing direction.
        min_points: Points in a patch that make it blocked.
        neighbours_height_m: (N,) heights of those points above the table, metres.
        palm_height_m: Height of the palm's underside above the table at the grasp, metres.
    """
    if len(neighbours_xy_m) == 0:
        return False
    d = neighbours_xy_m - centre_xy_m
    along = np.abs(d @ closing_xy)
    across = np.abs(d @ np.array([-closing_xy[1], closing_xy[0]]))
    in_patch = (
        np.abs(along - 0.5 * width_m - 0.5 * pad_thickness_m) <= 0.5 * pad_thickness_m + 0.003
    ) & (across <= 0.5 * gripper.finger_width_m + 0.005)
    # Both patches are counted together: ± along the axis are folded by the absolute value.
    if int(np.count_nonzero(in_patch)) >= min_points:
        return True
    if neighbours_height_m is None or palm_height_m is None:
        return False
    under_palm = (
        (along <= 0.5 * gripper.palm_length_m + 0.005)
        & (across <= 0.5 * gripper.palm_width_m + 0.005)
        & (neighbours_height_m >= palm_height_m - 0.005)
    )
    return int(np.count_nonzero(under_palm)) >= min_points


def grasp_height_m(object_height_m: float, gripper: Gripper) -> float | Failure:
    """Height of the grasp centre above the table by the rule in this module's docstring."""
    overlap = min(_MIN_OVERLAP_M, 0.5 * object_height_m)
    if object_height_m - _MIN_TIP_HEIGHT_M < overlap:
        return Failure(
            f"the object is too flat to grasp: its top is {object_height_m:.3f} m above the "
            f"table and the fingertips stay {_MIN_TIP_HEIGHT_M} m above it"
        )
    z = max(
        0.5 * object_height_m,
        object_height_m + gripper.clearance_m - gripper.finger_depth_m,
        _MIN_TIP_HEIGHT_M,
    )
    if z > object_height_m - overlap:
        return Failure(
            f"the palm would hit the object's top: fingers of {gripper.finger_depth_m} m cannot "
            f"reach around a {object_height_m:.3f} m tall object with {gripper.clearance_m} m "
            "clearance"
        )
    return z


def T_plane_grasp_from(
    centre_xy_m: np.ndarray, closing_xy: np.ndarray, height_m: float
) -> np.ndarray:
    """(4, 4) top grasp in the plane frame: z down, x = closing direction, at ``height_m``."""
    x = np.array([closing_xy[0], closing_xy[1], 0.0])
    z = np.array([0.0, 0.0, -1.0])
    y = np.array([x[1], -x[0], 0.0])  # z × x for z = (0, 0, −1)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = x, y, z
    T[:3, 3] = [centre_xy_m[0], centre_xy_m[1], height_m]
    return T
