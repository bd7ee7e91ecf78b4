"""Output files written whole or not at all: a temporary sibling, renamed into place."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from bevgrasp_cli.errors import ReaderError


def ensure_dir(path: Path) -> Path:
    """Create an output folder (and parents); ReaderError when that is impossible."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ReaderError(f"cannot create output folder {path}: {err.strerror}") from err
    return path


def default_file_mode() -> int:
    """The permissions a new file gets under the current umask (``mkstemp`` gives 0o600)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def write_atomic(path: Path, write: Callable[[Path], None]) -> None:
    """Call ``write(tmp)`` on a temporary path beside ``path`` (same suffix), then rename it.

    Raises:
        ReaderError: The file cannot be created or renamed into place.
    """
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    except OSError as err:
        raise ReaderError(f"cannot write {path}: {err.strerror or err}") from err
    os.close(fd)
    try:
        write(Path(tmp))
        Path(tmp).chmod(default_file_mode())
        Path(tmp).replace(path)
    except OSError as err:
        Path(tmp).unlink(missing_ok=True)
        raise ReaderError(f"cannot write {path}: {err.strerror or err}") from err
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_png(path: Path, image_bgr: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 BGR or (H, W) image as PNG, atomically."""
    import cv2

    def _write(tmp: Path) -> None:
        if not cv2.imwrite(str(tmp), image_bgr):
            raise ReaderError(f"cannot write image {path}")

    write_atomic(path, _write)


def write_ply(path: Path, points: np.ndarray, colors_rgb: np.ndarray | None = None) -> None:
    """Write (N, 3) points (metres) with optional (N, 3) uint8 RGB colours as a binary PLY."""
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    if colors_rgb is not None:
        cloud.colors = o3d.utility.Vector3dVector(np.asarray(colors_rgb, np.float64) / 255.0)

    def _write(tmp: Path) -> None:
        if not o3d.io.write_point_cloud(tmp, cloud, write_ascii=False):
            raise ReaderError(f"cannot write point cloud {path}")

    write_atomic(path, _write)
