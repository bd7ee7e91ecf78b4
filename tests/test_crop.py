"""Tests of bevgrasp_cli.crop: the frustum crop of a detection box (eq. 13)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from bevgrasp_cli.camera import points_from_depth
from bevgrasp_cli.crop import Crop, frustum_crop, widen_box
from bevgrasp_cli.synth import default_intrinsics
from bevgrasp_cli.types import Failure

W, H = 64, 48
INTR = default_intrinsics(W, H)


def flat_depth(value: float = 1.0) -> np.ndarray:
    return np.full((H, W), value, dtype=np.float32)


def crop_ok(*args, **kwargs) -> Crop:
    crop = frustum_crop(*args, **kwargs)
    assert isinstance(crop, Crop), crop
    return crop


@pytest.mark.parametrize(
    ("box", "pattern"),
    [
        ((10, 10, 10, 20), r"box \[10, 10, 10, 20\] is empty"),
        ((30, 20, 10, 40), r"is empty \(x1 must exceed x0, y1 exceed y0\)"),
        ((70, 0, 80, 10), r"box \[70, 0, 80, 10\] lies outside the 64×48 image"),
        ((0, 48, 10, 60), r"lies outside the 64×48 image"),
        ((-20, -20, 0, 0), r"lies outside the 64×48 image"),
    ],
)
def test_unusable_boxes_are_failures(box, pattern):
    out = frustum_crop(flat_depth(), INTR, box)
    assert isinstance(out, Failure) and not out
    assert re.search(pattern, out.reason), out.reason


def test_box_without_depth_is_a_failure():
    depth = flat_depth()
    depth[:30, :40] = 0.0
    out = frustum_crop(depth, INTR, (10, 5, 20, 15), margin=0.0, min_margin_px=2)
    assert isinstance(out, Failure)
    assert out.reason == "box [10, 5, 20, 15] holds no depth readings between 0.1 and 3.0 m"
    # Readings outside [near, far] (and NaN) do not count either.
    depth[:30, :40] = 5.0
    depth[0, 0] = np.nan
    out = frustum_crop(depth, INTR, (0, 0, 20, 15), margin=0.0, min_margin_px=2)
    assert isinstance(out, Failure) and "no depth readings" in out.reason


def test_widen_box_margin_and_minimum():
    # 20 × 20 box, 30 %: 6 px on each side.
    assert widen_box((20, 10, 40, 30), W, H, margin=0.3, min_margin_px=0) == (14, 4, 46, 36)
    # the minimum wins over a small fraction, and the result is clipped to the image.
    assert widen_box((20, 10, 40, 30), W, H, margin=0.3, min_margin_px=12) == (8, 0, 52, 42)
    # unequal sides get unequal margins.
    assert widen_box((10, 10, 50, 20), W, H, margin=0.3, min_margin_px=1) == (0, 7, 62, 23)
    assert widen_box((0, 0, W, H), W, H, margin=0.5, min_margin_px=5) == (0, 0, W, H)


def test_crop_box_is_widened_and_clipped():
    crop = crop_ok(flat_depth(), INTR, (20, 10, 40, 30), margin=0.3, min_margin_px=0)
    assert crop.tight_xyxy == (20, 10, 40, 30)
    assert crop.box_xyxy == (14, 4, 46, 36)
    assert len(crop.points_camera) == 32 * 32
    # A box hanging over the corner is clipped first, then widened from the clipped size.
    crop = crop_ok(flat_depth(), INTR, (-10, -5, 10, 10), margin=0.5, min_margin_px=0)
    assert crop.tight_xyxy == (0, 0, 10, 10)
    assert crop.box_xyxy == (0, 0, 15, 15)
    crop = crop_ok(flat_depth(), INTR, (50, 40, 99, 99), margin=0.1, min_margin_px=3)
    assert crop.tight_xyxy == (50, 40, W, H)
    assert crop.box_xyxy == (47, 37, W, H)


def test_in_box_marks_exactly_the_tight_box():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 2.0, (H, W)).astype(np.float32)
    depth[rng.random((H, W)) < 0.2] = 0.0
    box = (17, 9, 33, 26)
    crop = crop_ok(depth, INTR, box, margin=0.4, min_margin_px=4)
    x0, y0, x1, y1 = box
    bx0, by0, bx1, by1 = crop.box_xyxy
    valid = depth > 0
    assert crop.uv.dtype == np.int32 and crop.uv.shape == (valid[by0:by1, bx0:bx1].sum(), 2)
    assert crop.in_box.dtype == bool
    u, v = crop.uv[:, 0], crop.uv[:, 1]
    inside = (u >= x0) & (u < x1) & (v >= y0) & (v < y1)
    np.testing.assert_array_equal(crop.in_box, inside)
    assert crop.in_box.sum() == valid[y0:y1, x0:x1].sum()
    # every valid pixel of the widened box appears once, and only those
    got = np.zeros((H, W), dtype=int)
    np.add.at(got, (v, u), 1)
    expected = np.zeros((H, W), dtype=int)
    expected[by0:by1, bx0:bx1] = valid[by0:by1, bx0:bx1]
    np.testing.assert_array_equal(got, expected)


def test_crop_points_are_the_back_projected_pixels():
    rng = np.random.default_rng(1)
    depth = rng.uniform(0.5, 2.0, (H, W)).astype(np.float32)
    crop = crop_ok(depth, INTR, (5, 5, 25, 25))
    expected = points_from_depth(depth, INTR, crop.uv[:, 1], crop.uv[:, 0])
    np.testing.assert_array_equal(crop.points_camera, expected)
    np.testing.assert_array_equal(crop.points_camera[:, 2], depth[crop.uv[:, 1], crop.uv[:, 0]])


def test_near_and_far_limits_are_inclusive_and_filter():
    depth = flat_depth(1.0)
    depth[10, 10] = 0.05  # too near
    depth[10, 11] = 5.0  # too far
    depth[10, 12] = 0.1  # exactly near: kept
    depth[10, 13] = 3.0  # exactly far: kept
    depth[10, 14] = np.nan  # not a reading
    depth[10, 15] = 0.0  # no reading
    crop = crop_ok(depth, INTR, (8, 8, 18, 13), margin=0.0, min_margin_px=0)
    assert crop.box_xyxy == (8, 8, 18, 13)
    kept = {tuple(p) for p in crop.uv.tolist()}
    assert len(kept) == 10 * 5 - 4
    assert {(10, 10), (11, 10), (14, 10), (15, 10)}.isdisjoint(kept)
    assert {(12, 10), (13, 10)} <= kept
    crop = crop_ok(depth, INTR, (8, 8, 18, 13), margin=0.0, min_margin_px=0, near_m=1.5)
    assert {tuple(p) for p in crop.uv.tolist()} == {(13, 10)}
