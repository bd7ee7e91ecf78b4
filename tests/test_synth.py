"""Tests of the analytic ray-cast scenes: exact geometry, truth records, noise, seeding."""

import json

import numpy as np
import pytest

from bevgrasp_cli.errors import PipelineError
from bevgrasp_cli.synth import (
    PLACEMENT_X_M,
    PLACEMENT_Y_M,
    NoiseModel,
    ObjectKind,
    Scene,
    SceneObject,
    default_intrinsics,
    look_at_camera,
    random_scene,
    render,
    scene_from_truth,
    synth_frame,
    truth_document,
    truth_objects,
)
from bevgrasp_cli.types import Frame, Intrinsics

SMALL = default_intrinsics(160, 120)
EXACT = NoiseModel.none()


def pose(x, y, yaw):
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = x, y
    return T


def project(intr: Intrinsics, T_base_camera, point_base):
    p = np.linalg.inv(T_base_camera) @ np.append(point_base, 1.0)
    return intr.fx * p[0] / p[2] + intr.cx, intr.fy * p[1] / p[2] + intr.cy


def back_project(depth, intr: Intrinsics, T_base_camera, mask):
    """Base-frame points (N, 3) of the pixels in mask, from float32 depth."""
    v, u = np.nonzero(mask)
    z = depth[v, u].astype(np.float64)
    p_cam = np.stack([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z], axis=1)
    return p_cam @ T_base_camera[:3, :3].T + T_base_camera[:3, 3]


def three_object_scene():
    return Scene(
        objects=(
            SceneObject(
                ObjectKind.BOX, np.array([0.1, 0.05, 0.04]), pose(0.5, 0.1, 0.4), (200, 40, 40)
            ),
            SceneObject(
                ObjectKind.BOTTLE,
                np.array([0.06, 0.06, 0.15]),
                pose(0.45, -0.08, 0.0),
                (30, 160, 60),
            ),
            SceneObject(
                ObjectKind.BLOCK,
                np.array([0.05, 0.05, 0.05]),
                pose(0.6, -0.05, -1.1),
                (40, 60, 210),
            ),
        )
    )


def test_box_top_depth_straight_down_is_exact():
    box = SceneObject(
        ObjectKind.BOX, np.array([0.1, 0.05, 0.04]), pose(0.5, 0.02, 0.3), (200, 30, 30)
    )
    T = look_at_camera(np.array([0.5, 0.0, 0.0]), 0.6, 0.0)
    r = render(Scene(objects=(box,)), SMALL, T, noise=EXACT)
    u, v = project(SMALL, T, [0.5, 0.02, 0.04])
    ui, vi = round(u), round(v)
    assert r.instance[vi, ui] == 0
    assert r.depth_m[vi, ui] == pytest.approx(0.6 - 0.04, abs=1e-6)
    np.testing.assert_array_equal(r.depth_m, r.depth_exact_m)
    assert r.color.dtype == np.uint8 and r.color.shape == (120, 160, 3)
    assert r.depth_m.dtype == np.float32 and r.instance.dtype == np.int16


def test_table_depth_is_the_ray_plane_intersection():
    T = look_at_camera(np.array([0.5, 0.0, 0.0]), 0.7, 40.0, 200.0)
    r = render(three_object_scene(), SMALL, T, noise=EXACT)
    R, o = T[:3, :3], T[:3, 3]
    checked = 0
    for v in range(0, 120, 7):
        for u in range(0, 160, 9):
            ray = R @ np.array([(u - SMALL.cx) / SMALL.fx, (v - SMALL.cy) / SMALL.fy, 1.0])
            t = -o[2] / ray[2]
            hit = o + t * ray
            on_table = abs(hit[0] - 0.5) <= 0.45 and abs(hit[1]) <= 0.6
            if r.instance[v, u] == -1 and on_table:
                assert r.depth_m[v, u] == pytest.approx(t, abs=1e-6)
                checked += 1
    assert checked > 100


def test_table_and_floor_pixels_back_project_onto_their_planes():
    scene = three_object_scene()
    T = look_at_camera(np.array([0.5, 0.0, 0.0]), 0.7, 40.0)
    r = render(scene, SMALL, T, noise=EXACT)
    p = back_project(r.depth_m, SMALL, T, (r.instance == -1) & (r.depth_m > 0))
    table = p[:, 2] > scene.floor_z_m / 2
    assert table.sum() > 1000 and (~table).sum() > 50  # both planes are in view
    np.testing.assert_allclose(p[table, 2], 0.0, atol=1e-6)
    np.testing.assert_allclose(p[~table, 2], scene.floor_z_m, atol=1e-6)
    assert np.all(np.abs(p[table, 0] - 0.5) <= 0.45 + 1e-6)
    assert np.all(np.abs(p[table, 1]) <= 0.6 + 1e-6)
    outside = (np.abs(p[~table, 0] - 0.5) > 0.45 - 1e-6) | (np.abs(p[~table, 1]) > 0.6 - 1e-6)
    assert np.all(outside)


@pytest.mark.parametrize(("tilt_deg", "azimuth_deg"), [(0.0, 180.0), (40.0, 180.0), (55.0, 120.0)])
def test_object_pixels_lie_on_their_object(tilt_deg, azimuth_deg):
    scene = three_object_scene()
    T = look_at_camera(np.array([0.52, 0.0, 0.0]), 0.7, tilt_deg, azimuth_deg)
    r = render(scene, SMALL, T, noise=EXACT)
    for i, obj in enumerate(scene.objects):
        p_base = back_project(r.depth_m, SMALL, T, r.instance == i)
        assert len(p_base) > 20
        Tb = obj.T_base_object
        p = (p_base - Tb[:3, 3]) @ Tb[:3, :3]
        sx, sy, sz = obj.size_m
        assert np.all(p[:, 2] >= -1e-6) and np.all(p[:, 2] <= sz + 1e-6)
        if obj.kind is ObjectKind.BOTTLE:
            radial = np.hypot(p[:, 0], p[:, 1])
            assert np.all(radial <= sx / 2 + 1e-6)
            on_surface = (np.abs(radial - sx / 2) <= 1e-6) | (np.abs(p[:, 2] - sz) <= 1e-6)
            cap = radial < sx / 2 - 0.002
            assert cap.sum() > 5
            np.testing.assert_allclose(p[cap, 2], sz, atol=1e-6)
        else:
            assert np.all(np.abs(p[:, 0]) <= sx / 2 + 1e-6)
            assert np.all(np.abs(p[:, 1]) <= sy / 2 + 1e-6)
            faces = np.stack(
                [
                    np.abs(np.abs(p[:, 0]) - sx / 2),
                    np.abs(np.abs(p[:, 1]) - sy / 2),
                    np.abs(p[:, 2] - sz),
                ]
            )
            on_surface = faces.min(axis=0) <= 1e-6
        assert np.all(on_surface)


def test_truth_objects_boxes_contain_projected_centres():
    scene = three_object_scene()
    T = look_at_camera(np.array([0.5, 0.0, 0.0]), 0.7, 40.0)
    r = render(scene, SMALL, T, noise=EXACT)
    records = truth_objects(scene, SMALL, T, r.instance)
    assert len(records) == 3
    json.dumps(records)
    for i, (obj, rec) in enumerate(zip(scene.objects, records, strict=True)):
        x0, y0, x1, y1 = rec["bbox_xyxy"]
        centre = obj.T_base_object[:3, 3] + [0.0, 0.0, obj.size_m[2] / 2]
        u, v = project(SMALL, T, centre)
        assert x0 <= u < x1 and y0 <= v < y1
        mask = r.instance == i
        assert rec["visible_px"] == mask.sum()
        assert mask[y0:y1, x0:x1].sum() == mask.sum()
        assert mask[y0, x0:x1].any() and mask[y1 - 1, x0:x1].any()
        assert rec["class"] == obj.kind.value
        np.testing.assert_allclose(
            np.array(rec["T_camera_object"]), np.linalg.inv(T) @ obj.T_base_object, atol=1e-12
        )


def test_truth_bbox_is_none_for_an_object_out_of_view():
    far = SceneObject(ObjectKind.BLOCK, np.full(3, 0.04), pose(0.5, 0.55, 0.0), (9, 9, 9))
    T = look_at_camera(np.array([0.5, 0.0, 0.0]), 0.5, 0.0)
    r = render(Scene(objects=(far,)), SMALL, T, noise=EXACT)
    (rec,) = truth_objects(Scene(objects=(far,)), SMALL, T, r.instance)
    assert rec["bbox_xyxy"] is None and rec["visible_px"] == 0


@pytest.mark.parametrize(
    ("tilt_deg", "azimuth_deg"),
    [(0.0, 180.0), (25.0, 180.0), (40.0, 0.0), (70.0, 90.0), (33.0, -135.0)],
)
def test_look_at_camera_geometry(tilt_deg, azimuth_deg):
    target = np.array([0.5, -0.1, 0.02])
    T = look_at_camera(target, 0.8, tilt_deg, azimuth_deg)
    R, position = T[:3, :3], T[:3, 3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
    assert np.linalg.norm(target - position) == pytest.approx(0.8, abs=1e-12)
    np.testing.assert_allclose(R[:, 2], (target - position) / 0.8, atol=1e-12)
    tilt = np.degrees(np.arccos(-R[2, 2]))
    assert tilt == pytest.approx(tilt_deg, abs=1e-9)
    assert R[2, 0] == pytest.approx(0.0, abs=1e-12)  # camera x horizontal
    assert R[2, 1] <= 1e-12  # image down never points up
    az = np.radians(azimuth_deg)
    np.testing.assert_allclose(
        position[:2] - target[:2],
        0.8 * np.sin(np.radians(tilt_deg)) * np.array([np.cos(az), np.sin(az)]),
        atol=1e-12,
    )
    u, v = project(SMALL, T, target)
    assert (u, v) == (pytest.approx(SMALL.cx), pytest.approx(SMALL.cy))


def test_look_at_camera_straight_down_uses_minus_base_y_as_image_right():
    T = look_at_camera(np.array([0.5, 0.0, 0.0]), 0.6, 0.0)
    np.testing.assert_allclose(T[:3, 0], [0.0, -1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, -1.0], atol=1e-15)
    np.testing.assert_allclose(T[:3, 3], [0.5, 0.0, 0.6], atol=1e-15)


def test_look_at_camera_rejects_bad_arguments():
    with pytest.raises(PipelineError, match="tilt_deg in"):
        look_at_camera(np.zeros(3), 0.5, 90.0)
    with pytest.raises(PipelineError, match=r"target_base must be a finite \(3,\) point"):
        look_at_camera(np.zeros(2), 0.5, 10.0)


def test_default_intrinsics():
    intr = default_intrinsics()
    assert (intr.width, intr.height, intr.fx, intr.fy) == (640, 480, 615.0, 615.0)
    assert (intr.cx, intr.cy) == (319.5, 239.5)
    assert SMALL.fx == pytest.approx(615.0 / 4) and SMALL.cx == 79.5


def test_synth_frame_is_seeded():
    a, truth_a = synth_frame(np.random.default_rng(5), n_objects=2, intrinsics=SMALL)
    b, truth_b = synth_frame(np.random.default_rng(5), n_objects=2, intrinsics=SMALL)
    c, truth_c = synth_frame(np.random.default_rng(6), n_objects=2, intrinsics=SMALL)
    np.testing.assert_array_equal(a.color, b.color)
    np.testing.assert_array_equal(a.depth_m, b.depth_m)
    assert truth_a == truth_b
    assert not np.array_equal(a.depth_m, c.depth_m)
    assert not np.array_equal(a.color, c.color)
    assert truth_a != truth_c


def test_synth_frame_builds_a_frame_looking_at_the_objects():
    frame, truth = synth_frame(
        np.random.default_rng(2), n_objects=3, intrinsics=SMALL, name="000007"
    )
    assert isinstance(frame, Frame) and frame.name == "000007"
    assert frame.color.shape == (120, 160, 3) and frame.depth_m.shape == (120, 160)
    assert frame.depth_m.dtype == np.float32 and frame.T_base_camera is not None
    centres = np.array([o["T_base_object"] for o in truth["objects"]])[:, :3, 3]
    u, v = project(SMALL, frame.T_base_camera, centres.mean(axis=0))
    assert (u, v) == (pytest.approx(SMALL.cx), pytest.approx(SMALL.cy))
    assert all(o["visible_px"] > 0 for o in truth["objects"])
    az = np.degrees(np.arctan2(*(frame.T_base_camera[1::-1, 3] - centres.mean(axis=0)[1::-1])))
    assert 150.0 <= az % 360.0 <= 210.0


def test_synth_frame_with_no_objects_sees_the_table():
    frame, truth = synth_frame(np.random.default_rng(0), n_objects=0, intrinsics=SMALL, noise=EXACT)
    assert truth["objects"] == [] and np.all(frame.depth_m[60:] > 0)


def _outline(obj: SceneObject, n: int = 400) -> np.ndarray:
    """Boundary points (n, 2) of the footprint in base xy, corners included."""
    sx, sy = obj.size_m[:2]
    if obj.kind is ObjectKind.BOTTLE:
        a = np.linspace(0, 2 * np.pi, n, endpoint=False)
        local = np.stack([np.cos(a), np.sin(a)], axis=1) * sx / 2
    else:
        s = np.linspace(-0.5, 0.5, n // 4, endpoint=False)[:, None]
        one = np.ones_like(s)
        local = np.concatenate(
            [
                np.hstack([s, -0.5 * one]),
                np.hstack([0.5 * one, s]),
                np.hstack([-s, 0.5 * one]),
                np.hstack([-0.5 * one, -s]),
            ]
        ) * [sx, sy]
    T = obj.T_base_object
    return local @ T[:2, :2].T + T[:2, 3]


def _strictly_inside(obj: SceneObject, pts: np.ndarray) -> np.ndarray:
    T = obj.T_base_object
    local = (pts - T[:2, 3]) @ T[:2, :2]
    if obj.kind is ObjectKind.BOTTLE:
        return np.hypot(local[:, 0], local[:, 1]) < obj.size_m[0] / 2 - 1e-7
    return np.all(np.abs(local) < obj.size_m[:2] / 2 - 1e-7, axis=1)


def _sampled_gap(a: SceneObject, b: SceneObject) -> float:
    """Footprint gap from boundary samples (≥ the true gap); -1 when they interpenetrate."""
    pa, pb = _outline(a), _outline(b)
    if _strictly_inside(a, pb).any() or _strictly_inside(b, pa).any():
        return -1.0
    d2 = (pa**2).sum(1)[:, None] + (pb**2).sum(1)[None] - 2.0 * pa @ pb.T
    return float(np.sqrt(max(d2.min(), 0.0)))


@pytest.mark.parametrize("touching", [False, True])
def test_random_scene_objects_do_not_overlap(touching):
    for seed in range(10):
        scene = random_scene(np.random.default_rng(seed), 5, touching=touching)
        objs = scene.objects
        assert len(objs) == 5
        for o in objs:
            pts = _outline(o)
            assert np.all(
                (pts[:, 0] >= PLACEMENT_X_M[0] - 1e-9) & (pts[:, 0] <= PLACEMENT_X_M[1] + 1e-9)
            )
            assert np.all(
                (pts[:, 1] >= PLACEMENT_Y_M[0] - 1e-9) & (pts[:, 1] <= PLACEMENT_Y_M[1] + 1e-9)
            )
            np.testing.assert_allclose(o.T_base_object[2, 3], 0.0)
        gaps = {(i, j): _sampled_gap(objs[i], objs[j]) for i in range(5) for j in range(i)}
        if not touching:
            assert min(gaps.values()) >= 0.01 - 1e-9
        else:
            assert min(gaps.values()) >= 0.0
            for i in range(1, 5):
                assert min(gaps[i, j] for j in range(i)) <= 0.003 + 5e-4


def test_random_scene_sizes_and_kinds():
    scene = random_scene(np.random.default_rng(3), 6, kinds=[ObjectKind.BOX, ObjectKind.BOTTLE])
    assert [o.kind for o in scene.objects] == [ObjectKind.BOX, ObjectKind.BOTTLE] * 3
    for o in scene.objects:
        sx, sy, sz = o.size_m
        if o.kind is ObjectKind.BOX:
            assert 0.06 <= sx <= 0.12 and 0.03 <= sy <= min(0.07, sx) and 0.02 <= sz <= 0.06
        else:
            assert sx == sy and 0.02 <= sx / 2 <= 0.04 and 0.08 <= sz <= 0.20
    blocks = random_scene(np.random.default_rng(4), 2, kinds=[ObjectKind.BLOCK]).objects
    assert all(
        o.size_m[0] == o.size_m[1] == o.size_m[2] and 0.03 <= o.size_m[0] <= 0.06 for o in blocks
    )
    with pytest.raises(PipelineError, match="could not place 40 objects"):
        random_scene(np.random.default_rng(0), 40)


def test_retention_keeps_the_requested_fraction():
    scene = three_object_scene()
    T = look_at_camera(np.array([0.5, 0.0, 0.0]), 0.7, 40.0)
    exact = render(scene, SMALL, T, noise=EXACT)
    sparse_model = NoiseModel(0.0, 0.0, 0.0, 0, 0.2, 0.0)
    sparse = render(scene, SMALL, T, noise=sparse_model, rng=np.random.default_rng(1))
    n_exact = np.count_nonzero(exact.depth_m)
    assert np.count_nonzero(sparse.depth_m) / n_exact == pytest.approx(0.2, abs=0.03)
    kept = sparse.depth_m > 0
    np.testing.assert_array_equal(sparse.depth_m[kept], exact.depth_m[kept])
    np.testing.assert_array_equal(sparse.color, exact.color)


def test_default_noise_is_plausible_and_reproducible():
    scene = three_object_scene()
    T = look_at_camera(np.array([0.5, 0.0, 0.0]), 0.7, 40.0)
    a = render(scene, SMALL, T, rng=np.random.default_rng(3))
    b = render(scene, SMALL, T, rng=np.random.default_rng(3))
    c = render(scene, SMALL, T)
    d = render(scene, SMALL, T)
    np.testing.assert_array_equal(a.depth_m, b.depth_m)
    np.testing.assert_array_equal(c.depth_m, d.depth_m)
    np.testing.assert_array_equal(a.instance, render(scene, SMALL, T, noise=EXACT).instance)
    valid = a.depth_m > 0
    z = a.depth_exact_m
    assert 0.9 < valid.sum() / np.count_nonzero(z) < 0.99
    err = a.depth_m[valid] - z[valid]
    assert np.all(np.abs(err) <= 5 * 0.0015 * z[valid] ** 2 + 0.0006)
    np.testing.assert_allclose(
        a.depth_m[valid] * 1000, np.round(a.depth_m[valid] * 1000), atol=1e-3
    )
    edge = np.zeros_like(valid)  # the pixels on both sides of a silhouette jump are dropped
    jump = np.abs(np.diff(z, axis=1)) > 0.01 + 0.02 * np.maximum(z[:, 1:], z[:, :-1])
    edge[:, 1:] |= jump
    edge[:, :-1] |= jump
    assert edge.sum() > 20 and not valid[edge].any()
    assert not np.array_equal(a.color, render(scene, SMALL, T, noise=EXACT).color)


def test_truth_document_round_trips_to_an_identical_render():
    rng = np.random.default_rng(11)
    scene = random_scene(rng, 4, touching=True)
    T = look_at_camera(np.array([0.5, 0.0, 0.0]), 0.7, 40.0, 170.0)
    first = render(scene, SMALL, T, noise=EXACT)
    doc = json.loads(json.dumps(truth_document(scene, SMALL, T, first.instance)))
    assert set(doc["scene"]) == {
        "table_center_xy",
        "table_half_extent_m",
        "floor_z_m",
        "table_color_rgb",
    }
    np.testing.assert_array_equal(np.array(doc["camera"]["T_base_camera"]), T)
    rebuilt = scene_from_truth(doc)
    again = render(rebuilt, SMALL, T, noise=EXACT)
    np.testing.assert_array_equal(first.color, again.color)
    np.testing.assert_array_equal(first.depth_m, again.depth_m)
    np.testing.assert_array_equal(first.instance, again.instance)


def test_scene_from_truth_rejects_malformed_documents():
    with pytest.raises(PipelineError, match="truth document is malformed"):
        scene_from_truth({"objects": [{"class": "box", "size": [0.1, 0.05]}]})
    with pytest.raises(PipelineError, match="truth document is malformed"):
        scene_from_truth(
            {"objects": [{"class": "cone", "size": [1, 1, 1], "T_base_object": np.eye(4).tolist()}]}
        )


def test_render_rejects_bad_inputs():
    with pytest.raises(PipelineError, match=r"T_base_camera must be 4×4, got shape \(3, 3\)"):
        render(Scene(), SMALL, np.eye(3))
    distorted = Intrinsics(160, 120, SMALL.K, np.array([0.1, 0, 0, 0, 0]))
    with pytest.raises(PipelineError, match="undistorted pinhole"):
        render(Scene(), distorted, np.eye(4))
    with pytest.raises(PipelineError, match=r"instance must be \(120, 160\)"):
        truth_objects(Scene(), SMALL, np.eye(4), np.zeros((10, 10), dtype=np.int16))


def test_scene_from_truth_accepts_camera_frame_poses():
    scene = three_object_scene()
    T = look_at_camera(np.array([0.5, 0.0, 0.0]), 0.7, 40.0)
    r = render(scene, SMALL, T, noise=EXACT)
    doc = truth_document(scene, SMALL, T, r.instance)
    for rec in doc["objects"]:
        del rec["T_base_object"]
    rebuilt = scene_from_truth(doc)
    for a, b in zip(scene.objects, rebuilt.objects, strict=True):
        np.testing.assert_allclose(b.T_base_object, a.T_base_object, atol=1e-12)
        assert b.kind is a.kind and b.color_rgb == a.color_rgb


def test_noise_model_validates_and_none_is_none():
    assert NoiseModel.none().is_none and not NoiseModel().is_none
    with pytest.raises(PipelineError, match="retention in"):
        NoiseModel(retention=1.5)
    with pytest.raises(PipelineError, match="magnitudes must be"):
        NoiseModel(sigma_at_1m_m=-1.0)
