"""object_depth_targets: the one call per sample (boxes → 2D → raster → bins)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

import depthlabels as dl
from depthlabels.errors import ConfigError
from depthlabels.testing import camera_rig, random_boxes
from tests.test_boxes import load_demo

IMAGE = (900, 1600)


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(11)
    boxes = random_boxes(rng, 60, radius=(1.0, 60.0))
    lidar2img, _, _ = camera_rig(IMAGE)
    return boxes, lidar2img


def _with_ties(boxes):
    """``boxes`` plus boxes whose centre depth equals an earlier box's in every camera (same centre).

    Rows 0-9 get a larger twin (dims x 1.3) at the end: where both cover a cell, the earlier,
    smaller box must win the tie; rows 10-19 a smaller twin (dims x 0.7) that must never win.
    """
    larger = boxes[:10].copy()
    larger[:, 3:6] *= 1.3
    smaller = boxes[10:20].copy()
    smaller[:, 3:6] *= 0.7
    return np.vstack([boxes, larger, smaller])


def _reference_boxes_2d(boxes, lidar2img, config):
    """Slow reference of the ``exact`` rule, from its definition (docs/conventions.md), box by box.

    Corners from the sign patterns of (l, w, h) / 2, rotated by yaw about +z; the 12 edges are the
    corner pairs whose signs differ in one axis; an edge crossing d = z_near contributes its point
    at d = z_near; min/max of the projections ∩ the canvas [0, W] x [0, H]; valid when the area is
    positive, the box finite, and (``depth_filter``) the centre depth in [depth_min, depth_max].
    """
    height, width = IMAGE
    signs = np.array(list(itertools.product((1.0, -1.0), repeat=3)))  # (8, 3), any corner order
    edges = [(i, j) for i in range(8) for j in range(i + 1, 8) if np.sum(signs[i] != signs[j]) == 1]
    assert len(edges) == 12
    m_count, n_count = len(lidar2img), len(boxes)
    uv, valid, depth = np.zeros((m_count, n_count, 4)), np.zeros((m_count, n_count), bool), np.zeros((m_count, n_count))
    for n, (x, y, z, length, width_m, height_m, yaw) in enumerate(boxes):
        rot = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
        corners = np.array([x, y, z]) + (signs * [length / 2, width_m / 2, height_m / 2]) @ rot.T
        for m, cam in enumerate(lidar2img):
            hom = corners @ cam[:3, :3].T + cam[:3, 3]  # (8, 3): d·u, d·v, d
            depth[m, n] = (cam[:3, :3] @ [x, y, z] + cam[:3, 3])[2]
            near = config.z_near
            points = [hom[k, :2] / hom[k, 2] for k in range(8) if hom[k, 2] >= near]
            for i, j in edges:
                if (hom[i, 2] >= near) != (hom[j, 2] >= near):
                    t = (hom[i, 2] - near) / (hom[i, 2] - hom[j, 2])
                    p = hom[i] + t * (hom[j] - hom[i])
                    points.append(p[:2] / p[2])
            if not points or not np.all(np.isfinite(boxes[n])):
                continue
            points = np.array(points)
            u1, v1 = max(points[:, 0].min(), 0.0), max(points[:, 1].min(), 0.0)
            u2, v2 = min(points[:, 0].max(), width), min(points[:, 1].max(), height)
            uv[m, n] = u1, v1, u2, v2
            in_range = not config.depth_filter or config.depth_min <= depth[m, n] <= config.depth_max
            valid[m, n] = u2 > u1 and v2 > v1 and in_range
    return uv, valid, depth


def _reference_targets(boxes, lidar2img, config):
    """Slow reference: its own 2D boxes, then per camera, per cell, scan the valid boxes in order
    (centre rule) and keep the strictly nearest, so an exact tie stays with the lower index."""
    uv, valid, box_depth = _reference_boxes_2d(boxes, lidar2img, config)
    out_h, out_w, sy, sx = config.output_shape(IMAGE)
    nearest = np.full((len(lidar2img), out_h, out_w), np.inf)  # float64 depth of the owner so far
    owner = np.full(nearest.shape, -1, np.int32)
    for m in range(len(lidar2img)):
        for n in range(len(boxes)):
            if not valid[m, n]:
                continue
            u1, v1, u2, v2 = uv[m, n]
            cols = [c for c in range(out_w) if u1 <= (c + 0.5) * sx < u2]
            rows = [r for r in range(out_h) if v1 <= (r + 0.5) * sy < v2]
            for r in rows:
                for c in cols:
                    if box_depth[m, n] < nearest[m, r, c]:
                        nearest[m, r, c], owner[m, r, c] = box_depth[m, n], n
    depth = np.where(owner >= 0, nearest, 0.0).astype(np.float32)
    return depth, owner, uv, valid


class TestObjectDepthTargets:
    def test_shapes_and_dtypes(self, scene):
        boxes, lidar2img = scene
        t = dl.object_depth_targets(boxes, lidar2img, IMAGE)
        assert t.depth.shape == t.bins.shape == t.owner.shape == t.fg.shape == (6, 57, 100)
        assert (t.depth.dtype, t.bins.dtype, t.owner.dtype, t.fg.dtype) == (np.float32, np.uint8, np.int32, bool)
        assert t.boxes2d.shape == (6, 60, 4) and t.valid.shape == t.box_depth.shape == (6, 60)
        assert 0.01 < t.fg.mean() < 0.9

    def test_against_slow_reference(self, scene):
        boxes, lidar2img = scene
        boxes = _with_ties(boxes)
        boxes[3, 5] = np.nan  # a non-finite box is never painted
        for config in (dl.DepthConfig(), dl.DepthConfig(stride=7), dl.DepthConfig(output_size=(45, 64))):
            t = dl.object_depth_targets(boxes, lidar2img, IMAGE, config)
            depth, owner, uv, valid = _reference_targets(boxes, lidar2img, config)
            np.testing.assert_array_equal(t.valid, valid)
            np.testing.assert_allclose(t.boxes2d[valid], uv[valid], rtol=0, atol=1e-6)
            np.testing.assert_array_equal(t.owner, owner)
            np.testing.assert_array_equal(t.depth, depth)
        self._check_ties(t.owner, len(scene[0]))

    @staticmethod
    def _check_ties(owner, n_base):
        """The ties of ``_with_ties`` really occur, and the earlier box won each of them."""
        painted = set(np.unique(owner).tolist())
        assert set(range(n_base + 10, n_base + 20)).isdisjoint(painted)  # smaller twins: always lose the tie
        assert painted & set(range(10, 20))  # ... to their earlier, larger originals, which are painted
        assert painted & set(range(n_base, n_base + 10))  # larger twins show around their originals

    @pytest.mark.parametrize("rule", ["exact", "corners", "crossdtr"])
    @pytest.mark.parametrize("pixel, mode", [("center", "lid"), ("overlap", "ud"), ("truncate", "sid")])
    def test_fused_kernel_equals_the_composed_functions(self, scene, rule, pixel, mode):
        boxes, lidar2img = scene
        boxes = np.vstack([_with_ties(boxes), [[np.nan, 0, 0, 1, 1, 1, 0]]])  # a non-finite box is never painted
        config = dl.DepthConfig(rule=rule, pixel=pixel, mode=mode, depth_min=0.0, stride=8, num_bins=80)
        keep = np.arange(len(boxes)) % 5 != 0
        labels = np.where(keep, "car", "barrier")
        t = dl.object_depth_targets(boxes, lidar2img, IMAGE, config.replace(classes=("car",)), labels=labels)
        found = dl.boxes_2d(boxes, lidar2img, IMAGE, config)
        valid = found.valid & keep
        depth, owner = dl.rasterize_boxes(found.uv, found.depth, valid, config.output_shape(IMAGE), pixel=pixel)
        bins = dl.discretize(depth, mode, 0.0, config.depth_max, 80)
        bins[owner < 0] = 80  # with depth_min = 0, depth 0 alone would fall in bin 0
        np.testing.assert_array_equal(t.valid, valid)
        np.testing.assert_array_equal(t.boxes2d[valid], found.uv[valid])
        np.testing.assert_array_equal(t.box_depth, found.depth)
        np.testing.assert_array_equal(t.owner, owner)
        np.testing.assert_array_equal(t.depth, depth)
        np.testing.assert_array_equal(t.bins, bins)
        assert t.fg.any() and np.all(t.bins[~t.fg] == 80)
        if rule != "crossdtr":  # crossdtr clamps rather than intersects: a twin may cover exactly its original
            self._check_ties(t.owner, len(scene[0]))

    def test_consistency_of_depth_owner_bins(self, scene):
        boxes, lidar2img = scene
        t = dl.object_depth_targets(boxes, lidar2img, IMAGE, dl.DepthConfig.preset("crossdtr"))
        m, r, c = np.nonzero(t.fg)
        np.testing.assert_array_equal(t.depth[m, r, c], t.box_depth[m, t.owner[m, r, c]].astype(np.float32))
        assert np.all(t.depth[~t.fg] == 0) and np.all(t.owner[~t.fg] == -1)
        cfg = t.config
        np.testing.assert_array_equal(t.bins, dl.discretize(t.depth, cfg.mode, cfg.depth_min, cfg.depth_max, cfg.num_bins))
        assert np.all(t.bins[~t.fg] == cfg.num_bins)
        # crossdtr keeps far boxes: painted, but in the background bin
        t = dl.object_depth_targets(np.array([[75.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0]]), lidar2img, IMAGE, cfg)
        far = t.fg & (t.depth > cfg.depth_max)
        assert far.sum() == t.fg.sum() > 0 and np.all(t.bins[far] == cfg.num_bins)

    def test_results_dict_form(self, scene):
        boxes, lidar2img = scene
        results = {"gt_bboxes_3d": boxes, "lidar2img": list(lidar2img), "img_shape": [(900, 1600, 3)] * 6}
        a = dl.object_depth_targets(results, box_convention="depthlabels")
        b = dl.object_depth_targets(boxes, lidar2img, IMAGE)
        np.testing.assert_array_equal(a.depth, b.depth)
        with pytest.raises(ConfigError, match="box layout cannot be told"):  # a plain array: say its layout
            dl.object_depth_targets(results)
        with pytest.raises(ConfigError, match="img_shape"):
            dl.object_depth_targets({"gt_bboxes_3d": boxes, "lidar2img": list(lidar2img)}, box_convention="depthlabels")

    def test_class_filter(self, scene):
        boxes, lidar2img = scene
        labels = np.where(np.arange(60) % 2 == 0, "car", "pedestrian")
        t = dl.object_depth_targets(boxes, lidar2img, IMAGE, dl.DepthConfig(classes=("car",)), labels=labels)
        assert t.fg.any() and np.all(t.owner[t.fg] % 2 == 0)

    def test_targets_follow_resize_and_flip(self, scene):
        """Halving the image and the stride gives the same cells; a flip mirrors the maps."""
        boxes, lidar2img = scene
        base = dl.object_depth_targets(boxes, lidar2img, IMAGE, dl.DepthConfig(stride=16))
        half = dl.apply_image_aug(lidar2img, dl.aug_resize(0.5))
        small = dl.object_depth_targets(boxes, half, (450, 800), dl.DepthConfig(stride=8))
        np.testing.assert_array_equal(small.owner, base.owner)
        flipped = dl.apply_image_aug(lidar2img, dl.aug_hflip(IMAGE[1]))
        flip = dl.object_depth_targets(boxes, flipped, IMAGE, dl.DepthConfig(stride=16))
        np.testing.assert_array_equal(flip.owner, base.owner[:, :, ::-1])

    def test_empty_and_lidar_without_points(self, scene):
        _, lidar2img = scene
        t = dl.object_depth_targets(np.zeros((0, 7)), lidar2img, IMAGE)
        assert not t.fg.any() and np.all(t.bins == 64)
        with pytest.raises(ConfigError, match="points"):
            dl.object_depth_targets(np.zeros((0, 7)), lidar2img, IMAGE, targets=("lidar",))
        with pytest.raises(ConfigError, match="unknown kind"):
            dl.object_depth_targets(np.zeros((0, 7)), lidar2img, IMAGE, targets=("radar",))


class TestRealSample:
    def test_depth_maps_look_right(self, mmdet3d_demo_dir, tmp_path):
        import cv2

        info, cams, lidar2img, boxes, points = load_demo(mmdet3d_demo_dir)
        t = dl.object_depth_targets(boxes, lidar2img, IMAGE, dl.DepthConfig(stride=8), points=points,
                                    targets=("objects", "lidar", "object-lidar"))
        front = cams.index("CAM_FRONT")
        assert t.fg[front].mean() > 0.01
        # LiDAR returns from an object agree with its centre depth to within the object's half-diagonal
        half_diag = 0.5 * np.linalg.norm(boxes[:, 3:6], axis=1)
        hit = t.fg & (t.object_lidar_depth != t.depth)
        assert hit.sum() > 50
        err = np.abs(t.object_lidar_depth[hit] - t.depth[hit])
        assert np.all(err <= half_diag[t.owner[hit]] + 0.5)
        # where LiDAR points inside a box project into its cells, the LiDAR map agrees with object-lidar
        both = hit & (t.lidar_depth > 0)
        assert np.mean(np.abs(t.lidar_depth[both] - t.object_lidar_depth[both]) < 0.5) > 0.8
        # an overlay PNG for a person to look at
        from depthlabels.viz import montage, overlay_targets

        tiles = []
        for m, cam in enumerate(cams):
            image = cv2.imread(str(mmdet3d_demo_dir / info["images"][cam]["img_path"]))
            assert image is not None and image.shape[:2] == IMAGE
            tiles.append(overlay_targets(image, IMAGE, t.depth[m], dl.DepthConfig(stride=8), t.boxes2d[m], t.valid[m]))
        path = tmp_path / "real_sample.png"
        assert cv2.imwrite(str(path), montage(tiles, cams)) and path.stat().st_size > 10_000
