"""How the simulated world looks: meshes with texture coordinates, and procedural textures.

pybullet's own box shape maps textures badly, so visual shapes are meshes built here (boxes,
and cylinders as 72-sided prisms) with uv coordinates; the collision shapes stay primitive.
Each object gets a texture from its seed (a box's label panel, a bottle's label and cap, a
block's grain); the table has wood grain, the floor tiles.
"""

from __future__ import annotations

import colorsys
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from bevgrasp_cli.synth import ObjectKind

if TYPE_CHECKING:
    from bevgrasp_cli.sim.world import SimObject, WorldScene

_CYLINDER_SEGMENTS = 72
FLOOR_HALF_M = 5.0
_TEXTURE_PX = 128
_CAP_V = 0.9  # bottle textures: rows with v above this hold the cap colour
FLOOR_RGB = (72, 74, 80)


# --------------------------------------------------------------------------- meshes, textures


Mesh = tuple[list[list[float]], list[int], list[list[float]], list[list[float]]]
"""Vertices, triangle indices (counter-clockwise from outside), uvs, normals."""


def box_mesh(size: np.ndarray | Sequence[float]) -> Mesh:
    """A box centred at the origin; every face maps the whole texture (its unit uv square)."""
    h = np.asarray(size, dtype=np.float64) / 2
    vertices: list[list[float]] = []
    normals: list[list[float]] = []
    uvs: list[list[float]] = []
    indices: list[int] = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            a, b = ((1, 2), (2, 0), (0, 1))[axis]  # e_a × e_b = e_axis
            if sign < 0:
                a, b = b, a
            start = len(vertices)
            for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                q = n * h
                q[a], q[b] = su * h[a], sv * h[b]
                vertices.append(q.tolist())
                normals.append(n.tolist())
                uvs.append([(su + 1) / 2, (sv + 1) / 2])
            indices += [start, start + 1, start + 2, start, start + 2, start + 3]
    return vertices, indices, uvs, normals


def cylinder_mesh(radius: float, height: float, segments: int = _CYLINDER_SEGMENTS) -> Mesh:
    """An upright cylinder centred at the origin; side v in [0, _CAP_V], caps at v = 0.95."""
    angles = np.linspace(0.0, 2 * np.pi, segments + 1)
    vertices: list[list[float]] = []
    normals: list[list[float]] = []
    uvs: list[list[float]] = []
    indices: list[int] = []
    for k, a in enumerate(angles):
        c, s = float(np.cos(a)), float(np.sin(a))
        for z, v in ((-height / 2, 0.0), (height / 2, _CAP_V)):
            vertices.append([radius * c, radius * s, z])
            normals.append([c, s, 0.0])
            uvs.append([k / segments, v])
    for k in range(segments):
        b0, t0, b1, t1 = 2 * k, 2 * k + 1, 2 * k + 2, 2 * k + 3
        indices += [b0, b1, t1, b0, t1, t0]
    for z, nz in ((height / 2, 1.0), (-height / 2, -1.0)):
        centre = len(vertices)
        vertices.append([0.0, 0.0, z])
        normals.append([0.0, 0.0, nz])
        uvs.append([0.5, 0.95])
        for a in angles[:-1]:
            vertices.append([radius * float(np.cos(a)), radius * float(np.sin(a)), z])
            normals.append([0.0, 0.0, nz])
            uvs.append([0.5, 0.95])
        for k in range(segments):
            r0, r1 = centre + 1 + k, centre + 1 + (k + 1) % segments
            indices += [centre, r0, r1] if nz > 0 else [centre, r1, r0]
    return vertices, indices, uvs, normals


def _hsv(h: float, s: float, v: float) -> np.ndarray:
    return np.array(colorsys.hsv_to_rgb(h % 1.0, s, v)) * 255.0


def object_texture(obj: SimObject, seed: int) -> np.ndarray:
    """(S, S, 3) uint8 RGB texture; row r holds texture v = 1 − (r + 0.5)/S."""
    rng = np.random.default_rng(seed)
    S = _TEXTURE_PX
    v, u = np.meshgrid(1.0 - (np.arange(S) + 0.5) / S, (np.arange(S) + 0.5) / S, indexing="ij")
    base = np.asarray(obj.color_rgb, dtype=np.float64)
    hue = colorsys.rgb_to_hsv(*(base / 255.0))[0]
    image = np.broadcast_to(base, (S, S, 3)).copy()
    if obj.kind is ObjectKind.BLOCK:  # painted wood: diagonal grain and speckle
        grain = 0.92 + 0.08 * np.sin(2 * np.pi * (u + v) * rng.uniform(3.0, 6.0))
        image *= (grain + 0.03 * rng.standard_normal((S, S)))[..., None]
    elif obj.kind is ObjectKind.BOX:  # medicine box: a white panel with lines of text, a band
        u0, u1 = sorted(rng.uniform(0.05, 0.95, 2))
        band = (v > 0.1) & (v < rng.uniform(0.2, 0.35))
        image[band] = _hsv(hue + rng.uniform(0.3, 0.7), 0.8, 0.8)
        panel = (u > min(u0, 0.3)) & (u < max(u1, 0.7)) & (v > 0.45) & (v < 0.9)
        image[panel] = 235.0
        lines = panel & (np.sin(2 * np.pi * v * rng.uniform(12.0, 20.0)) > 0.6)
        lines &= np.sin(2 * np.pi * u * rng.uniform(20.0, 40.0)) > -0.7
        image[lines] = 40.0
    else:  # bottle: a light label band with lines, a darker cap at the top
        label = (v > 0.25 * _CAP_V) & (v < 0.7 * _CAP_V)
        image[label] = _hsv(hue + rng.uniform(-0.1, 0.1), 0.25, 0.95)
        lines = label & (np.sin(2 * np.pi * v * rng.uniform(15.0, 30.0)) > 0.7)
        image[lines & (u % 0.5 < 0.3)] = 50.0
        image[v > _CAP_V - 0.08] = 0.45 * base + 20.0
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def table_texture(scene: WorldScene, px: int = 512) -> np.ndarray:
    """Wood grain over the table top (the analytic renderer's pattern), (px, px, 3) uint8."""
    (cx, cy), (hx, hy) = scene.table_center_xy, scene.table_half_extent_m
    x = cx - hx + 2 * hx * (np.arange(px)[None, :] + 0.5) / px
    y = cy - hy + 2 * hy * (1.0 - (np.arange(px)[:, None] + 0.5) / px)
    g = 22.0 * y + 0.5 * np.sin(4.0 * x + 1.3) + 0.15 * np.sin(5.0 * y + 17.0 * x)
    w = 0.5 + 0.5 * np.sin(2.0 * np.pi * g)
    factor = 0.88 + 0.12 * w**3
    image = factor[..., None] * np.asarray(scene.table_color_rgb, dtype=np.float64)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def floor_texture(px: int = 256) -> np.ndarray:
    """Grey tiles of 0.3 m over the floor slab's top face, (px, px, 3) uint8."""
    x = -FLOOR_HALF_M + 2 * FLOOR_HALF_M * (np.arange(px) + 0.5) / px
    tiles = ((np.floor(x[None, :] / 0.3) + np.floor(x[:, None] / 0.3)).astype(int) & 1) * 0.15
    image = (0.85 + tiles)[..., None] * np.asarray(FLOOR_RGB, dtype=np.float64)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)
