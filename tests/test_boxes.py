"""3D box corners, converters and the four 2D-box rules."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
from pyquaternion import Quaternion

import depthlabels as dl
from depthlabels._kernels.constants import BOX_EDGES
from depthlabels.errors import ConfigError
from tests._devkit import run_devkit
from depthlabels.testing import camera_rig, random_boxes

IMAGE = (900, 1600)


def devkit_corners(box7):
    """Box.corners() of the devkit, written out with pyquaternion (the devkit's own formula)."""
    x, y, z, l, w, h, yaw = box7
    xc = l / 2 * np.array([1, 1, 1, 1, -1, -1, -1, -1])
    yc = w / 2 * np.array([1, -1, -1, 1, 1, -1, -1, 1])
    zc = h / 2 * np.array([1, 1, -1, -1, 1, 1, -1, -1])
    rot = Quaternion(axis=[0, 0, 1], radians=yaw).rotation_matrix
    return (rot @ np.vstack([xc, yc, zc])).T + [x, y, z]


class TestCorners:
    def test_matches_devkit_formula(self):
        boxes = random_boxes(np.random.default_rng(1), 40)
        ours = dl.box_corners(boxes)
        assert ours.shape == (40, 8, 3)
        for b, c in zip(boxes, ours):
            np.testing.assert_allclose(c, devkit_corners(b), atol=1e-12)

    def test_edges_have_box_lengths(self):
        box = np.array([[1.0, 2.0, 3.0, 4.0, 2.0, 1.5, 0.7]])
        c = dl.box_corners(box)[0]
        lengths = np.linalg.norm(c[BOX_EDGES[:, 0]] - c[BOX_EDGES[:, 1]], axis=1)
        np.testing.assert_allclose(np.sort(lengths), np.sort([2.0] * 4 + [1.5] * 4 + [4.0] * 4))

    def test_empty_and_bad_shape(self):
        assert dl.box_corners(np.zeros((0, 7))).shape == (0, 8, 3)
        with pytest.raises(ConfigError, match=r"\(N, 7\)"):
            dl.box_corners(np.zeros((3, 6)))


def _devkit_case(tmp_path, boxes, lidar2cam, K):
    spec = {"boxes": boxes.tolist(), "lidar2cam": lidar2cam.tolist(), "intrinsic": [K.tolist()] * len(lidar2cam),
            "image_size": list(IMAGE)}
    path = tmp_path / "case.json"
    path.write_text(json.dumps(spec))
    return run_devkit("boxes_devkit.py", path)


@pytest.mark.devkit
class TestAgainstDevkit:
    def test_corners_and_devkit_rule(self, tmp_path):
        rng = np.random.default_rng(7)
        boxes = random_boxes(rng, 120, radius=(0.5, 60.0))
        lidar2img, lidar2cam, K = camera_rig(IMAGE)
        out = _devkit_case(tmp_path, boxes, lidar2cam, K)
        np.testing.assert_allclose(dl.box_corners(boxes), np.array(out["corners"]), atol=1e-9)
        ours = dl.boxes_2d(boxes, lidar2img, IMAGE, dl.DepthConfig(depth_filter=False), rule="devkit")
        n_checked = 0
        for m, row in enumerate(out["boxes2d"]):
            for n, ref in enumerate(row):
                if ref is None or ref == "error":
                    assert not ours.valid[m, n], (m, n)
                else:
                    assert ours.valid[m, n], (m, n, ref)
                    np.testing.assert_allclose(ours.uv[m, n], ref, atol=1e-6)
                    n_checked += 1
        assert n_checked > 50  # the case exercises many visible boxes


def _exact_reference(corners_cam, K, width, height, z_near):
    """Slow reference: clip each of the 6 faces (Sutherland–Hodgman) at z >= z_near, project, min/max, ∩ canvas."""
    faces = [[0, 1, 2, 3], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
    kept = []
    for face in faces:
        poly = [corners_cam[i] for i in face]
        for i in range(len(poly)):
            a, b = poly[i], poly[(i + 1) % len(poly)]
            if a[2] >= z_near:
                kept.append(a)
            if (a[2] >= z_near) != (b[2] >= z_near):
                t = (z_near - a[2]) / (b[2] - a[2])
                kept.append(a + t * (b - a))
    if not kept:
        return None
    pix = (K @ np.array(kept).T).T
    uv = pix[:, :2] / pix[:, 2:]
    u1, v1 = max(uv[:, 0].min(), 0), max(uv[:, 1].min(), 0)
    u2, v2 = min(uv[:, 0].max(), width), min(uv[:, 1].max(), height)
    return [u1, v1, u2, v2] if u2 > u1 and v2 > v1 else None


class TestExactRule:
    def test_against_face_clipping_reference(self):
        rng = np.random.default_rng(3)
        boxes = random_boxes(rng, 300, radius=(0.3, 40.0))
        lidar2img, lidar2cam, K = camera_rig(IMAGE)
        ours = dl.boxes_2d(boxes, lidar2img, IMAGE, dl.DepthConfig(depth_filter=False))
        corners = dl.box_corners(boxes)
        straddling = 0
        for m in range(len(lidar2cam)):
            cam = (lidar2cam[m][:3, :3] @ corners.reshape(-1, 3).T).T.reshape(-1, 8, 3) + lidar2cam[m][:3, 3]
            for n in range(len(boxes)):
                ref = _exact_reference(cam[n], K, IMAGE[1], IMAGE[0], 0.1)
                assert ours.valid[m, n] == (ref is not None), (m, n)
                if ref is not None:
                    np.testing.assert_allclose(ours.uv[m, n], ref, atol=1e-6)
                    straddling += bool((cam[n][:, 2] < 0.1).any())
        assert straddling > 10  # the random set includes boxes crossing the near plane

    def test_straddling_pedestrian_naive_minmax_is_wrong(self):
        """A pedestrian beside the car, half behind the side camera's image plane."""
        lidar2img, lidar2cam, K = camera_rig(IMAGE, yaws_deg=[90.0])  # a camera looking left (+y)
        ped = np.array([[1.0, 0.9, 0.0, 0.8, 1.4, 1.8, 0.0]])  # spans the camera plane (camera at y = 0.5)
        corners_cam = (lidar2cam[0][:3, :3] @ dl.box_corners(ped)[0].T).T + lidar2cam[0][:3, 3]
        assert (corners_cam[:, 2] < 0).any() and (corners_cam[:, 2] > 0.1).any()

        exact = dl.boxes_2d(ped, lidar2img, IMAGE, dl.DepthConfig(depth_filter=False))
        assert exact.valid[0, 0]
        # dense sampling of the box's visible volume: the exact box must contain every visible sample
        g = np.linspace(-0.5, 0.5, 41)
        local = np.stack(np.meshgrid(g, g, g), -1).reshape(-1, 3) * ped[0, 3:6]
        u, v, d = dl.project(lidar2img[0], local + ped[0, :3])
        seen = (d >= 0.1) & (u >= 0) & (u <= IMAGE[1]) & (v >= 0) & (v <= IMAGE[0])
        assert seen.sum() > 100, seen.sum()
        u1, v1, u2, v2 = exact.uv[0, 0]
        assert u1 <= u[seen].min() + 1e-6 and u2 >= u[seen].max() - 1e-6
        assert v1 <= v[seen].min() + 1e-6 and v2 >= v[seen].max() - 1e-6
        # ... and is tight: within a few pixels of the sampled extent (clipped to the canvas)
        assert u2 - u1 <= (min(u[seen].max(), IMAGE[1]) - max(u[seen].min(), 0)) + 40

        # the naive min/max of all 8 projected corners (negative depths included) gets it wrong
        uc, vc, dc = dl.project(lidar2img[0], dl.box_corners(ped)[0])
        naive = np.clip([uc.min(), vc.min(), uc.max(), vc.max()], 0, [IMAGE[1], IMAGE[0]] * 2)
        covers_truth = (naive[0] <= u[seen].min() and naive[2] >= u[seen].max()
                        and naive[1] <= v[seen].min() and naive[3] >= v[seen].max())
        assert not covers_truth or np.abs(naive - exact.uv[0, 0]).max() > 100

        # the corners rule drops the box: not every corner is in front of z_near
        assert not dl.boxes_2d(ped, lidar2img, IMAGE, rule="corners", config=dl.DepthConfig(depth_filter=False)).valid[0, 0]

    def test_equals_corners_rule_when_all_corners_in_front(self):
        rng = np.random.default_rng(4)
        boxes = random_boxes(rng, 200, radius=(8.0, 60.0))
        lidar2img, _, _ = camera_rig(IMAGE)
        cfg = dl.DepthConfig(depth_filter=False)
        exact = dl.boxes_2d(boxes, lidar2img, IMAGE, cfg)
        corners = dl.boxes_2d(boxes, lidar2img, IMAGE, cfg, rule="corners")
        both = corners.valid
        assert both.sum() > 50
        np.testing.assert_array_equal(exact.valid[both], True)
        np.testing.assert_allclose(exact.uv[both], corners.uv[both], atol=1e-9)


class TestCornersRule:
    def test_against_reference(self):
        rng = np.random.default_rng(6)
        boxes = random_boxes(rng, 300, radius=(0.5, 60.0))
        lidar2img, _, _ = camera_rig(IMAGE)
        cfg = dl.DepthConfig(depth_filter=False)
        ours = dl.boxes_2d(boxes, lidar2img, IMAGE, cfg, rule="corners")
        corners = dl.box_corners(boxes)
        hits = 0
        for m in range(len(lidar2img)):
            for n in range(len(boxes)):
                h = (lidar2img[m][:3, :3] @ corners[n].T).T + lidar2img[m][:3, 3]
                ref = None
                if np.all(h[:, 2] > cfg.z_near):
                    u, v = h[:, 0] / h[:, 2], h[:, 1] / h[:, 2]
                    box = [max(u.min(), 0), max(v.min(), 0), min(u.max(), IMAGE[1]), min(v.max(), IMAGE[0])]
                    ref = box if box[2] > box[0] and box[3] > box[1] else None
                assert ours.valid[m, n] == (ref is not None)
                if ref is not None:
                    hits += 1
                    np.testing.assert_allclose(ours.uv[m, n], ref, atol=1e-9)
        assert hits > 50


def _crossdtr_reference(corners_img_h, width, height):
    d = corners_img_h[:, 2]
    u, v = corners_img_h[:, 0] / d, corners_img_h[:, 1] / d
    visible = np.any((u > 0) & (u < width) & (v > 0) & (v < height) & (d > 1))
    if not (visible and np.all(d > 0.1)):
        return None
    return [np.clip(u.min(), 0, width), np.clip(v.min(), 0, height), np.clip(u.max(), 0, width), np.clip(v.max(), 0, height)]


class TestCrossdtrRule:
    def test_against_reference(self):
        rng = np.random.default_rng(5)
        boxes = random_boxes(rng, 300, radius=(0.5, 80.0))
        lidar2img, _, _ = camera_rig(IMAGE)
        ours = dl.boxes_2d(boxes, lidar2img, IMAGE, dl.DepthConfig.preset("crossdtr"))
        corners = dl.box_corners(boxes)
        hits = 0
        for m in range(len(lidar2img)):
            for n in range(len(boxes)):
                h = (lidar2img[m][:3, :3] @ corners[n].T).T + lidar2img[m][:3, 3]
                ref = _crossdtr_reference(h, IMAGE[1], IMAGE[0])
                assert ours.valid[m, n] == (ref is not None)
                if ref is not None:
                    hits += 1
                    np.testing.assert_allclose(ours.uv[m, n], ref, atol=1e-9)
        assert hits > 50

    def test_preset_keeps_far_boxes_default_drops_them(self):
        lidar2img, _, _ = camera_rig(IMAGE, yaws_deg=[0.0])
        far = np.array([[80.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0]])
        assert dl.boxes_2d(far, lidar2img, IMAGE, dl.DepthConfig.preset("crossdtr")).valid[0, 0]
        assert not dl.boxes_2d(far, lidar2img, IMAGE, dl.DepthConfig()).valid[0, 0]
        assert dl.boxes_2d(far, lidar2img, IMAGE, dl.DepthConfig(depth_max=100.0)).valid[0, 0]


class TestValidity:
    def test_box_behind_and_outside_are_invalid(self):
        lidar2img, _, _ = camera_rig(IMAGE, yaws_deg=[0.0])
        boxes = np.array([[-10.0, 0, 0, 4, 2, 1.5, 0], [10.0, 40, 0, 4, 2, 1.5, 0], [10.0, 0, 0, 4, 2, 1.5, 0]])
        for rule in ("exact", "corners", "crossdtr", "devkit"):
            got = dl.boxes_2d(boxes, lidar2img, IMAGE, rule=rule)
            assert got.valid[0].tolist() == [False, False, True], rule

    def test_nan_box_is_invalid(self):
        lidar2img, _, _ = camera_rig(IMAGE, yaws_deg=[0.0])
        boxes = np.array([[10.0, 0, 0, 4, 2, np.nan, 0]])
        assert not dl.boxes_2d(boxes, lidar2img, IMAGE).valid.any()

    def test_filters(self):
        cfg = dl.DepthConfig(classes=("car", "pedestrian"), visibilities=("3", "4"), min_points=2)
        keep = dl.select_boxes(cfg, 4, labels=["car", "truck", "pedestrian", "car"], num_points=np.array([5, 5, 1, 5]),
                               visibility=["4", "4", "4", "1"])
        assert keep.tolist() == [True, False, False, False]
        assert dl.select_boxes(cfg, 2).all()  # no per-box information: nothing to filter on
        with pytest.raises(ConfigError, match="labels"):
            dl.select_boxes(cfg, 2, labels=["car"])


class TestConverters:
    def test_from_annotations_matches_devkit_walk(self):
        rng = np.random.default_rng(8)
        pose = {"translation": [400.0, 1100.0, 0.5], "rotation": list(Quaternion(axis=[0.05, 0.02, 1], angle=1.1).elements)}
        calib = {"translation": [0.94, 0.0, 1.84], "rotation": list(Quaternion(axis=[0.01, 0.02, 1], angle=-1.57).elements)}
        n = 20
        trans = np.c_[rng.uniform(350, 450, n), rng.uniform(1050, 1150, n), rng.uniform(-1, 2, n)]
        size = np.c_[rng.uniform(0.5, 3, n), rng.uniform(0.5, 8, n), rng.uniform(1, 3, n)]
        rots = [Quaternion(axis=[0, 0, 1], radians=a) for a in rng.uniform(-np.pi, np.pi, n)]
        ours = dl.boxes_from_annotations(trans, size, np.array([q.elements for q in rots]), calib, pose)
        for i in range(n):
            # the devkit's NuScenes.get_sample_data: global → ego → sensor
            c = Quaternion(pose["rotation"]).inverse.rotate(trans[i] - pose["translation"])
            c = Quaternion(calib["rotation"]).inverse.rotate(c - np.array(calib["translation"]))
            q = Quaternion(calib["rotation"]).inverse * Quaternion(pose["rotation"]).inverse * rots[i]
            heading = q.rotation_matrix @ [1.0, 0, 0]
            np.testing.assert_allclose(ours[i, :3], c, atol=1e-9)
            np.testing.assert_allclose(ours[i, 3:6], [size[i, 1], size[i, 0], size[i, 2]])
            assert ours[i, 6] == pytest.approx(np.arctan2(heading[1], heading[0]), abs=1e-12)

    def test_from_mmdet3d_drops_velocity(self):
        rows = np.arange(18, dtype=float).reshape(2, 9)
        np.testing.assert_array_equal(dl.boxes_from_mmdet3d(rows), rows[:, :7])
        assert dl.boxes_from_mmdet3d(np.zeros((0, 9))).shape == (0, 7)


def load_demo(demo_dir):
    with open(next(demo_dir.glob("*.pkl")), "rb") as f:
        info = pickle.load(f)["data_list"][0]
    cams = sorted(info["images"])
    lidar2img = np.stack([dl.intrinsics_4x4(np.array(info["images"][c]["cam2img"])) @ np.array(info["images"][c]["lidar2cam"])
                          for c in cams])
    boxes = dl.boxes_from_mmdet3d(np.array([inst["bbox_3d"] for inst in info["instances"]]))
    points = np.fromfile(demo_dir / info["lidar_points"]["lidar_path"], dtype=np.float32).reshape(-1, 5)
    return info, cams, lidar2img, boxes, points


def points_in_box_reference(points, box):
    x, y, z, l, w, h, yaw = box
    d = points[:, :3] - [x, y, z]
    c, s = np.cos(yaw), np.sin(yaw)
    lx, ly = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
    return (np.abs(lx) <= l / 2) & (np.abs(ly) <= w / 2) & (np.abs(d[:, 2]) <= h / 2)


class TestRealSample:
    def test_lidar_points_in_boxes_land_in_exact_2d_boxes(self, mmdet3d_demo_dir):
        info, cams, lidar2img, boxes, points = load_demo(mmdet3d_demo_dir)
        found = dl.boxes_2d(boxes, lidar2img, IMAGE, dl.DepthConfig(depth_filter=False))
        u, v, d = dl.project(lidar2img, points)
        checked, matched_counts = 0, 0
        for n, box in enumerate(boxes):
            inside = points_in_box_reference(points, box)
            matched_counts += abs(inside.sum() - info["instances"][n]["num_lidar_pts"]) <= max(2, 0.1 * inside.sum())
            for m in range(len(cams)):
                hit = inside & (d[m] > 0.1) & (u[m] >= 0) & (u[m] < IMAGE[1]) & (v[m] >= 0) & (v[m] < IMAGE[0])
                if not hit.any():
                    continue
                assert found.valid[m, n], (cams[m], n)
                u1, v1, u2, v2 = found.uv[m, n]
                assert np.all((u[m][hit] >= u1 - 1e-6) & (u[m][hit] <= u2 + 1e-6)), (cams[m], n)
                assert np.all((v[m][hit] >= v1 - 1e-6) & (v[m][hit] <= v2 + 1e-6)), (cams[m], n)
                checked += hit.sum()
        assert checked > 1000
        # z really is the gravity centre: point counts inside match the pkl's num_lidar_pts for most boxes
        assert matched_counts >= 0.8 * len(boxes)
