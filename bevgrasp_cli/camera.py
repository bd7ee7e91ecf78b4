"""Pinhole camera geometry: pixel rays, back-projection of depth (eq. 12) and projection (eq. 11).

Pixels are addressed by integer ``(u, v)`` = (column, row); the centre of pixel (u, v) is at
image coordinate (u, v), as in OpenCV. Depth is along the optical axis (camera z), metres.
"""

from __future__ import annotations

import numpy as np

from bevgrasp_cli.errors import PipelineError
from bevgrasp_cli.types import Intrinsics

_RAY_CACHE: dict[tuple[object, ...], np.ndarray] = {}


def check_intrinsics(intrinsics: Intrinsics) -> Intrinsics:
    """Return ``intrinsics`` if usable, else raise :class:`PipelineError` saying why."""
    K = np.asarray(intrinsics.K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise PipelineError(f"intrinsic matrix must be 3×3 and finite, got shape {K.shape}")
    if intrinsics.width <= 0 or intrinsics.height <= 0:
        raise PipelineError(
            f"image size must be positive, got {intrinsics.width}×{intrinsics.height}"
        )
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise PipelineError(f"focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
    return intrinsics


def pixel_rays(intrinsics: Intrinsics) -> np.ndarray:
    """Normalised ray of every pixel: (H, W, 2) float32 ``(x/z, y/z)`` in the camera frame.

    Lens distortion, when the intrinsics carry it, is removed with OpenCV. Results are cached
    per camera, so the cost is paid once per capture.
    """
    dist = intrinsics.distortion
    key = (
        intrinsics.width,
        intrinsics.height,
        np.asarray(intrinsics.K, dtype=np.float64).tobytes(),
        None if dist is None else np.asarray(dist, dtype=np.float64).tobytes(),
    )
    rays = _RAY_CACHE.get(key)
    if rays is not None:
        return rays
    w, h = intrinsics.width, intrinsics.height
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    if dist is None or not np.any(dist):
        x = (u - intrinsics.cx) / intrinsics.fx
        y = (v - intrinsics.cy) / intrinsics.fy
        rays = np.stack([x, y], axis=-1).astype(np.float32)
    else:
        import cv2

        pix = np.stack([u.ravel(), v.ravel()], axis=-1).reshape(-1, 1, 2)
        # The default 5 iterations leave ~0.02 px of error on strong distortion: iterate on.
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
        und = cv2.undistortPointsIter(
            pix,
            np.asarray(intrinsics.K),
            np.asarray(dist, np.float64),
            np.eye(3),  # no rectification
            np.eye(3),  # identity projection: normalised coordinates
            criteria,
        )
        rays = und.reshape(h, w, 2).astype(np.float32)
    if len(_RAY_CACHE) > 8:
        _RAY_CACHE.clear()
    _RAY_CACHE[key] = rays
    return rays


def points_from_depth(
    depth_m: np.ndarray, intrinsics: Intrinsics, v: np.ndarray, u: np.ndarray
) -> np.ndarray:
    """Back-project pixels (eq. 12): (N, 3) float32 ``points_camera`` in metres.

    Args:
        depth_m: (H, W) float32 depth image in metres.
        intrinsics: Camera intrinsics of the image.
        v: (N,) integer pixel rows.
        u: (N,) integer pixel columns.
    """
    rays = pixel_rays(intrinsics)[v, u]
    z = depth_m[v, u]
    return np.column_stack([rays[:, 0] * z, rays[:, 1] * z, z])


def project_points(points_camera: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Project (N, 3) camera-frame points to (N, 2) float64 pixel coordinates ``(u, v)`` (eq. 11).

    Points must lie in front of the camera (z > 0); distortion is applied when present.
    """
    pts = np.asarray(points_camera, dtype=np.float64)
    dist = intrinsics.distortion
    if dist is not None and np.any(dist):
        import cv2

        uv, _ = cv2.projectPoints(
            pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), np.asarray(intrinsics.K), dist
        )
        return uv.reshape(-1, 2)
    z = pts[:, 2]
    return np.column_stack(
        [
            intrinsics.fx * pts[:, 0] / z + intrinsics.cx,
            intrinsics.fy * pts[:, 1] / z + intrinsics.cy,
        ]
    )
