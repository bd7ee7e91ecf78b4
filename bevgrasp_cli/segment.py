"""Table plane by RANSAC (the paper's eq. 4–5 and 14–15), made hard to fool.

A plain RANSAC on a tight crop can lock onto a large object face. Three things keep it on the
table here: hypotheses are drawn from, and scored on, the ring of points *outside* the tight
detection box (mostly table); when the table normal is known (from ``T_base_camera``)
hypotheses whose normal strays from it are rejected; and the winner is refined by least squares
on its inliers. The normal is oriented towards the camera, so the camera origin is at height
``d > 0`` and object points have positive height.
"""

from __future__ import annotations

import functools

import numpy as np

from bevgrasp_cli.errors import PipelineError
from bevgrasp_cli.types import Failure, Plane

_MIN_TABLE_POINTS = 30
_REFINE_POINTS = 1024


@functools.lru_cache(maxsize=16)
def _uniforms(seed: int, count: int) -> np.ndarray:
    """``count`` uniform numbers in [0, 1) from ``seed``, drawn once and reused (read-only)."""
    values = np.random.default_rng(seed).random(count)
    values.flags.writeable = False
    return values


def _cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of two (N, 3) arrays."""
    return np.column_stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ]
    )


def table_normal_camera(T_base_camera: np.ndarray) -> np.ndarray:
    """The base frame's +z (up) expressed in the camera frame: (3,) float64 unit vector."""
    return np.asarray(T_base_camera, dtype=np.float64)[2, :3].copy()


def _fit_lsq(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane through (N, 3) points: unit normal (3,) and offset d."""
    centroid = points.sum(axis=0) / points.shape[0]
    centred = points - centroid
    _, vecs = np.linalg.eigh(centred.T @ centred)
    normal = vecs[:, 0]
    return normal, float(-normal @ centroid)


def segment_table(
    points_camera: np.ndarray,
    *,
    in_box: np.ndarray | None = None,
    normal_prior: np.ndarray | None = None,
    threshold_m: float = 0.005,
    max_tilt_deg: float = 15.0,
    hypotheses: int = 64,
    sample_size: int = 512,
    min_inlier_fraction: float = 0.2,
    seed: int = 0,
) -> Plane | Failure:
    """Find the table plane under an object.

    Args:
        points_camera: (N, 3) float32/float64 crop points in the camera frame, metres.
        in_box: (N,) bool, True for points inside the tight detection box. Hypotheses are drawn
            from and scored on the others (the ring) when there are enough of them.
        normal_prior: (3,) table normal in the camera frame when known (the base z axis), or
            None. Hypotheses more than ``max_tilt_deg`` from it are rejected.
        threshold_m: RANSAC inlier distance τ, metres.
        max_tilt_deg: Largest angle between a hypothesis and ``normal_prior``, degrees.
        hypotheses: Number of three-point samples drawn.
        sample_size: Number of points hypotheses are scored on (a fixed random subset).
        min_inlier_fraction: Below this share of scored points in the best plane, there is no
            table in view.
        seed: Seed of the random sampling; the same inputs and seed give the same plane.

    Returns:
        The refined :class:`Plane` (normal towards the camera), or a :class:`Failure`.
    """
    pts = np.asarray(points_camera, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise PipelineError(f"points_camera must be (N, 3), got {pts.shape}")
    if threshold_m <= 0:
        raise PipelineError(f"threshold_m must be positive, got {threshold_m}")
    if pts.shape[0] < _MIN_TABLE_POINTS:
        return Failure(f"no table in view: only {pts.shape[0]} points in the crop")
    u = _uniforms(seed, 3 * hypotheses + sample_size)
    candidates = np.arange(pts.shape[0])
    ring = None
    if in_box is not None:
        outside = np.flatnonzero(~np.asarray(in_box, dtype=bool))
        if outside.size >= 4 * _MIN_TABLE_POINTS:
            candidates = ring = outside
    if candidates.size > sample_size:
        candidates = candidates[(u[3 * hypotheses :] * candidates.size).astype(np.intp)]
    pool = pts[candidates]
    prior = None
    if normal_prior is not None:
        prior = np.asarray(normal_prior, dtype=np.float64)
        prior = prior / np.linalg.norm(prior)

    idx = (u[: 3 * hypotheses].reshape(hypotheses, 3) * pool.shape[0]).astype(np.intp)
    a, b, c = pool[idx[:, 0]], pool[idx[:, 1]], pool[idx[:, 2]]
    normals = _cross_rows(b - a, c - a)
    norms = np.sqrt(np.einsum("ij,ij->i", normals, normals))
    ok = norms > 1e-9
    normals = normals[ok] / norms[ok, None]
    a = a[ok]
    if prior is not None:
        keep = np.abs(normals @ prior) >= np.cos(np.radians(max_tilt_deg))
        normals, a = normals[keep], a[keep]
    if normals.shape[0] == 0:
        return Failure("no table in view: no plane candidate matches the expected table normal")
    offsets = -np.einsum("ij,ij->i", normals, a)
    dist = np.abs(pool @ normals.T + offsets)
    counts = np.count_nonzero(dist < threshold_m, axis=0)
    best = int(np.argmax(counts))
    if counts[best] < max(min_inlier_fraction * pool.shape[0], _MIN_TABLE_POINTS // 2):
        return Failure(
            f"no table in view: the best plane holds {int(counts[best])} of {pool.shape[0]} points"
        )
    normal, d = normals[best], float(offsets[best])

    # Least-squares refinement on the inliers (at most _REFINE_POINTS of them, evenly
    # spread), twice; on the ring only when there is one, as the lowest few millimetres of
    # the object's sides inside the box would tilt and lift the plane.
    fit_pts = pts if ring is None else pts[ring]
    for _ in range(2):
        inliers = np.flatnonzero(np.abs(fit_pts @ normal + d) < threshold_m)
        if inliers.size < 3:
            break
        step = max(1, inliers.size // _REFINE_POINTS)
        normal, d = _fit_lsq(fit_pts[inliers[::step]])
    if d < 0:
        normal, d = -normal, -d
    if prior is not None and normal @ prior < np.cos(np.radians(max_tilt_deg)):
        return Failure(
            "no table in view: the plane found is tilted more than "
            f"{max_tilt_deg:g}° from the table normal given by T_base_camera"
        )
    resid = pts @ normal + d
    near = resid[np.abs(resid) < threshold_m]
    rms = float(np.sqrt(near @ near / near.size)) if near.size else 0.0
    return Plane(normal=normal, d=d, inlier_count=int(near.size), rms_m=rms)


def segment_table_open3d(
    points_camera: np.ndarray,
    *,
    threshold_m: float = 0.005,
    iterations: int = 96,
    seed: int = 0,
) -> Plane | Failure:
    """Open3D's ``segment_plane`` on the same points, for comparison (see ``docs/``).

    It has no notion of a ring or a normal prior: the largest plane wins.
    """
    import open3d as o3d

    pts = np.asarray(points_camera, dtype=np.float64)
    if pts.shape[0] < _MIN_TABLE_POINTS:
        return Failure(f"no table in view: only {pts.shape[0]} points in the crop")
    o3d.utility.random.seed(seed)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    model, inliers = cloud.segment_plane(threshold_m, 3, iterations)
    normal = np.asarray(model[:3], dtype=np.float64)
    scale = np.linalg.norm(normal)
    normal, d = normal / scale, float(model[3] / scale)
    if d < 0:
        normal, d = -normal, -d
    return Plane(normal=normal, d=d, inlier_count=len(inliers))


def split_points(
    points_camera: np.ndarray, plane: Plane, *, threshold_m: float = 0.005
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split crop points into table and object points (eq. 15).

    Args:
        points_camera: (N, 3) points in the camera frame, metres.
        plane: The table plane.
        threshold_m: Points within this distance of the plane are table.

    Returns:
        ``(height_m, table, above)``: (N,) float64 signed heights above the plane in metres,
        (N,) bool table inliers, (N,) bool points more than ``threshold_m`` above the plane.
    """
    height = plane.signed_distance_m(np.asarray(points_camera, dtype=np.float64))
    table = np.abs(height) < threshold_m
    above = height >= threshold_m
    return height, table, above
