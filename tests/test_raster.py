"""Raster kernels against slow, obvious Python references (pixel rules, LiDAR maps, points in boxes)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import depthlabels as dl
from depthlabels.errors import ConfigError, DepthLabelsError
from depthlabels.testing import camera_rig
from depthlabels.raster import (
    lidar_depth_map,
    object_lidar_depth,
    output_geometry,
    points_in_boxes,
    projected_lidar_depth_map,
    rasterize_boxes,
)

RULES = ["center", "overlap", "truncate"]

# (image_size, stride, output_size): non-divisible sizes, stride 1 and 16, explicit outputs
GRIDS = [
    ((900, 1600), 16, None),   # 57 x 100
    ((37, 53), 7, None),       # 6 x 8, last row/column partly padding
    ((30, 44), 1, None),
    ((900, 1600), None, (36, 64)),  # 25 px cells
    ((37, 53), None, (5, 9)),       # non-integer cells 7.4 x 5.89
]


# -- references --------------------------------------------------------------------------------


def ref_cells(lo, hi, s, n, rule):
    """Covered cell indices along one axis, straight from the rule's definition."""
    if rule == "center":
        return [c for c in range(n) if lo <= (c + 0.5) * s < hi]
    if rule == "overlap":
        start, stop = math.floor(lo / s), math.ceil(hi / s)
    else:
        start, stop = int(lo / s), int(hi / s)
    return list(range(max(start, 0), min(stop, n)))


def ref_rasterize(boxes2d, box_depth, valid, out_shape, pixel):
    """z-buffer over boxes in index order: strictly nearer replaces, so ties keep the lower index."""
    h_out, w_out, cell_h, cell_w = out_shape
    m, n = np.shape(box_depth)
    depth = np.zeros((m, h_out, w_out), np.float32)
    owner = np.full((m, h_out, w_out), -1, np.int32)
    for cam in range(m):
        zbuf = np.full((h_out, w_out), np.inf)
        for j in range(n):
            u1, v1, u2, v2 = (float(x) for x in boxes2d[cam][j])
            d = float(box_depth[cam][j])
            if not valid[cam][j] or not all(math.isfinite(x) for x in (u1, v1, u2, v2, d)):
                continue
            rows, cols = np.zeros(h_out, bool), np.zeros(w_out, bool)
            rows[ref_cells(v1, v2, cell_h, h_out, pixel)] = True
            cols[ref_cells(u1, u2, cell_w, w_out, pixel)] = True
            take = rows[:, None] & cols[None, :] & (d < zbuf)
            zbuf[take] = d
            depth[cam][take] = np.float32(d)
            owner[cam][take] = j
    return depth, owner


def ref_project(cam, point):
    """(d, u, v) of a point: d·[u, v, 1] = T·[x, y, z, 1]."""
    x, y, z = (float(a) for a in point[:3])
    row = [cam[i][0] * x + cam[i][1] * y + cam[i][2] * z + cam[i][3] for i in range(3)]
    d = row[2]
    return d, row[0] / d if d != 0 else math.nan, row[1] / d if d != 0 else math.nan


def ref_cell_of_point(cam, point, image_size, out_shape, depth_min, depth_max):
    (h, w), (h_out, w_out, cell_h, cell_w) = image_size, out_shape
    d, u, v = ref_project(cam, point)
    if not (depth_min <= d < depth_max and 0 <= u < w and 0 <= v < h):
        return None
    return d, min(math.floor(v / cell_h), h_out - 1), min(math.floor(u / cell_w), w_out - 1)


def ref_lidar(points, cams, image_size, out_shape, depth_min, depth_max):
    h_out, w_out = out_shape[:2]
    out = np.zeros((len(cams), h_out, w_out), np.float32)
    for m, cam in enumerate(cams):
        for p in points:
            hit = ref_cell_of_point(cam, p, image_size, out_shape, depth_min, depth_max)
            if hit is not None:
                d, r, c = hit
                if out[m, r, c] == 0 or np.float32(d) < out[m, r, c]:
                    out[m, r, c] = np.float32(d)
    return out


def ref_inside(point, box):
    """Rotate the offset into the box frame with an explicit 2x2 rotation matrix."""
    x, y, z, l, w, h, yaw = (float(a) for a in box[:7])
    rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    local = rot.T @ np.array([point[0] - x, point[1] - y])
    return abs(local[0]) <= l / 2 and abs(local[1]) <= w / 2 and abs(point[2] - z) <= h / 2


def ref_points_in_boxes(points, boxes):
    return np.array([next((b for b in range(len(boxes)) if ref_inside(p, boxes[b])), -1) for p in points],
                    dtype=np.int32)


def ref_object_lidar(depth, owner, points, boxes, cams, image_size, out_shape, depth_min, depth_max, box_index):
    out = np.array(depth, np.float32, copy=True)
    hits = np.zeros_like(out)
    for m, cam in enumerate(cams):
        for p in points:
            hit = ref_cell_of_point(cam, p, image_size, out_shape, depth_min, depth_max)
            if hit is None:
                continue
            d, r, c = hit
            j = owner[m, r, c]
            if j >= 0 and ref_inside(p, boxes[box_index[j]]):
                if hits[m, r, c] == 0 or np.float32(d) < hits[m, r, c]:
                    hits[m, r, c] = np.float32(d)
    return np.where(hits != 0, hits, out)


# -- scene helpers -----------------------------------------------------------------------------


def rig(image_size, yaws=(0.0, -60.0, 180.0, 60.0)):
    """(M, 4, 4) lidar2img of ``depthlabels.testing``'s ring with a focal of 0.8 W, looking along ``yaws`` (deg)."""
    return camera_rig(image_size, focal=0.8 * image_size[1], yaws_deg=yaws)[0]


def scene_boxes(rng, n):
    r, a = rng.uniform(3, 50, n), rng.uniform(-np.pi, np.pi, n)
    size = np.c_[rng.uniform(1, 5, n), rng.uniform(0.5, 2.5, n), rng.uniform(1, 3, n)]
    return np.c_[r * np.cos(a), r * np.sin(a), rng.uniform(-1, 1, n), size, rng.uniform(-np.pi, np.pi, n)]


def project_boxes(boxes, cams, image_size):
    """Simple 2D boxes: min/max of the 8 projected corners, all in front, clipped to the canvas."""
    h, w = image_size
    xs = np.array([1, 1, 1, 1, -1, -1, -1, -1]) / 2
    ys = np.array([1, -1, -1, 1, 1, -1, -1, 1]) / 2
    zs = np.array([1, 1, -1, -1, 1, 1, -1, -1]) / 2
    m, n = len(cams), len(boxes)
    uv, valid, depth = np.zeros((m, n, 4)), np.zeros((m, n), bool), np.zeros((m, n))
    for j, (x, y, z, l, wd, ht, yaw) in enumerate(boxes):
        c, s = math.cos(yaw), math.sin(yaw)
        corners = np.c_[x + c * l * xs - s * wd * ys, y + s * l * xs + c * wd * ys, z + ht * zs, np.ones(8)]
        for i, cam in enumerate(cams):
            hom = corners @ cam[:3].T
            depth[i, j] = (cam[:3] @ [x, y, z, 1.0])[2]
            if (hom[:, 2] <= 0.1).any():
                continue
            u, v = hom[:, 0] / hom[:, 2], hom[:, 1] / hom[:, 2]
            box = [max(u.min(), 0), max(v.min(), 0), min(u.max(), w), min(v.max(), h)]
            if box[2] > box[0] and box[3] > box[1]:
                uv[i, j], valid[i, j] = box, True
    return uv, valid, depth


def random_boxes2d(rng, m, n, image_size, ties=True):
    """Adversarial 2D boxes: negative / beyond-image coordinates, zero area, inverted, NaN, ties."""
    h, w = image_size
    u = rng.uniform(-0.2 * w, 1.2 * w, (m, n, 2))
    v = rng.uniform(-0.2 * h, 1.2 * h, (m, n, 2))
    boxes = np.stack([u.min(-1), v.min(-1), u.max(-1), v.max(-1)], axis=-1)
    kind = rng.integers(0, 12, (m, n))
    boxes[kind == 0, 2] = boxes[kind == 0, 0]                       # zero width
    boxes[kind == 1] = boxes[kind == 1][:, [2, 3, 0, 1]]             # inverted
    boxes[kind == 2] = [w + 5.0, 0.0, w + 50.0, h]                   # fully outside (right)
    boxes[kind == 3] = [-50.0, -40.0, -1.0, -2.0]                    # fully outside (negative)
    boxes[kind == 4, 1] = np.nan                                     # non-finite
    boxes[kind == 5] = np.round(boxes[kind == 5] / 8) * 8            # on cell edges / centres
    depth = rng.choice([5.0, 10.0, 20.0], (m, n)) if ties else rng.uniform(1, 60, (m, n))
    depth[kind == 6] = np.inf
    valid = rng.random((m, n)) > 0.1
    return boxes, depth, valid


# -- output_geometry ---------------------------------------------------------------------------


class TestOutputGeometry:
    def test_strides_and_sizes(self):
        assert output_geometry((900, 1600), 16) == (57, 100, 16.0, 16.0)
        assert output_geometry((37, 53), 7) == (6, 8, 7.0, 7.0)
        assert output_geometry((37, 53), 1) == (37, 53, 1.0, 1.0)
        assert output_geometry((900, 1600), output_size=(36, 64)) == (36, 64, 25.0, 25.0)
        h_out, w_out, ch, cw = output_geometry((37, 53), output_size=(5, 9))
        assert (h_out, w_out) == (5, 9) and ch == 37 / 5 and cw == 53 / 9

    def test_config_is_the_source(self):
        cfg = dl.DepthConfig(stride=8)
        assert output_geometry((900, 1600), cfg) == cfg.output_shape((900, 1600)) == (113, 200, 8.0, 8.0)
        cfg = dl.DepthConfig(output_size=(10, 20))
        assert output_geometry((900, 1600), cfg) == (10, 20, 90.0, 80.0)
        cfg = dl.DepthConfig(output_rounding="floor")  # CrossDTR's img_H // down_scale
        assert output_geometry((900, 1600), cfg) == (56, 100, 16.0, 16.0)

    @pytest.mark.parametrize("args,kwargs", [
        (((900, 1600),), {}),
        (((900, 1600), 0), {}),
        (((900, 1600), dl.DepthConfig()), {"output_size": (2, 2)}),
        (((0, 1600), 16), {}),
        (((900, 1600),), {"output_size": (0, 3)}),
    ])
    def test_bad_arguments(self, args, kwargs):
        with pytest.raises(ConfigError):
            output_geometry(*args, **kwargs)


# -- rasterize_boxes ---------------------------------------------------------------------------


class TestRasterizeRules:
    """Hand-derived cell ranges for each rule on a 16 px grid."""

    def cells(self, box, pixel, out=(4, 6, 16.0, 16.0)):
        _, owner = rasterize_boxes(np.array([[box]], float), [[10.0]], [[True]], out, pixel=pixel)
        rows, cols = np.nonzero(owner[0] == 0)
        return sorted(set(rows.tolist())), sorted(set(cols.tolist()))

    def test_center(self):
        # centres at 8, 24, 40, ...: 8 <= centre < 24 → only cell 0 (24 is excluded)
        assert self.cells([8, 8, 24, 24], "center") == ([0], [0])
        assert self.cells([8, 8, 24.001, 40], "center") == ([0, 1], [0, 1])
        assert self.cells([9, 9, 23, 23], "center") == ([], [])  # covers no centre
        assert self.cells([-100, -5, 1000, 1000], "center") == ([0, 1, 2, 3], [0, 1, 2, 3, 4, 5])

    def test_overlap(self):
        # MonoDETR: floor(8/16) = 0 .. ceil(24/16) - 1 = 1
        assert self.cells([8, 8, 24, 24], "overlap") == ([0, 1], [0, 1])
        assert self.cells([16, 16, 32, 32], "overlap") == ([1], [1])
        assert self.cells([20, 20, 20, 20], "overlap") == ([1], [1])  # zero area inside a cell: floor..ceil
        assert self.cells([16, 16, 16, 16], "overlap") == ([], [])  # zero area on a cell edge: nothing
        assert self.cells([-40, -40, 1, 1], "overlap") == ([0], [0])  # clamped at 0

    def test_truncate(self):
        # CrossDTR: int(8/16) = 0 .. int(24/16) - 1 = 0
        assert self.cells([8, 8, 24, 24], "truncate") == ([0], [0])
        assert self.cells([16, 16, 47.9, 64], "truncate") == ([1, 2, 3], [1])
        assert self.cells([-20, -20, 40, 40], "truncate") == ([0, 1], [0, 1])  # int(-1.25) = -1 → clamped
        assert self.cells([0, 0, 15.9, 15.9], "truncate") == ([], [])

    def test_nearest_wins_and_ties_go_to_lower_index(self):
        boxes = np.array([[[0, 0, 64, 64], [0, 0, 32, 32], [0, 0, 64, 64], [32, 32, 64, 64]]], float)
        depth, owner = rasterize_boxes(boxes, [[20.0, 10.0, 20.0, 20.0]], np.ones((1, 4), bool), (4, 4, 16.0, 16.0))
        np.testing.assert_array_equal(owner[0], [[1, 1, 0, 0], [1, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]])
        np.testing.assert_array_equal(depth[0], np.where(owner[0] == 1, 10.0, 20.0))
        # the same boxes listed in another order: the tie now goes to the box listed first
        depth2, owner2 = rasterize_boxes(boxes[:, ::-1], [[20.0, 20.0, 10.0, 20.0]], np.ones((1, 4), bool),
                                         (4, 4, 16.0, 16.0))
        assert owner2[0, 3, 3] == 0 and owner2[0, 0, 3] == 1 and owner2[0, 0, 0] == 2

    def test_invalid_and_nonfinite_boxes_are_skipped(self):
        boxes = np.array([[[0, 0, 64, 64], [0, 0, 64, 64], [0, 0, np.inf, 64], [0, 0, 64, 64]]], float)
        depth, owner = rasterize_boxes(boxes, [[5.0, 30.0, 1.0, np.nan]], [[False, True, True, True]],
                                       (4, 4, 16.0, 16.0))
        assert (owner == 1).all() and (depth == 30.0).all()


@pytest.mark.parametrize("pixel", RULES)
@pytest.mark.parametrize("image_size,stride,output_size", GRIDS)
def test_rasterize_matches_reference(pixel, image_size, stride, output_size):
    out_shape = output_geometry(image_size, stride, output_size)
    rng = np.random.default_rng([RULES.index(pixel), GRIDS.index((image_size, stride, output_size))])
    for ties in (True, False):
        boxes, depth_in, valid = random_boxes2d(rng, 3, 25, image_size, ties=ties)
        depth, owner = rasterize_boxes(boxes, depth_in, valid, out_shape, pixel=pixel)
        ref_depth, ref_owner = ref_rasterize(boxes, depth_in, valid, out_shape, pixel)
        assert depth.shape == owner.shape == (3,) + out_shape[:2]
        assert depth.dtype == np.float32 and owner.dtype == np.int32
        np.testing.assert_array_equal(owner, ref_owner)
        np.testing.assert_array_equal(depth, ref_depth)
        assert (owner >= 0).any() and (owner < 0).any()  # the case is not trivial


@pytest.mark.parametrize("pixel", RULES)
def test_rasterize_projected_scene_and_owner_consistency(pixel):
    image_size = (900, 1600)
    cams = rig(image_size)
    boxes3d = scene_boxes(np.random.default_rng(11), 60)
    uv, valid, box_depth = project_boxes(boxes3d, cams, image_size)
    for stride in (16, 4):
        out_shape = output_geometry(image_size, stride)
        depth, owner = rasterize_boxes(uv, box_depth, valid, out_shape, pixel=pixel)
        ref_depth, ref_owner = ref_rasterize(uv, box_depth, valid, out_shape, pixel)
        np.testing.assert_array_equal(owner, ref_owner)
        np.testing.assert_array_equal(depth, ref_depth)
        fg = owner >= 0
        cam_index = np.broadcast_to(np.arange(len(cams))[:, None, None], owner.shape)
        np.testing.assert_array_equal(depth[fg], box_depth[cam_index[fg], owner[fg]].astype(np.float32))
        assert (depth[~fg] == 0).all()
        assert valid[cam_index[fg], owner[fg]].all()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    data=st.data(),
    pixel=st.sampled_from(RULES),
    grid=st.sampled_from([((37, 53), 7, None), ((20, 24), 1, None), ((37, 53), None, (5, 9)), ((64, 48), 16, None)]),
    n=st.integers(0, 8),
)
def test_rasterize_hypothesis(data, pixel, grid, n):
    image_size, stride, output_size = grid
    out_shape = output_geometry(image_size, stride, output_size)
    coord = st.one_of(st.floats(-20, 80, allow_nan=False), st.sampled_from([0.0, 3.5, 7.0, 7.4, 14.0, 53.0, 37.0]))
    boxes = np.array(data.draw(st.lists(st.lists(coord, min_size=4, max_size=4), min_size=n, max_size=n)),
                     float).reshape(1, n, 4)
    depth_in = np.array(data.draw(st.lists(st.sampled_from([1.0, 2.0, 2.0, 7.5]), min_size=n, max_size=n)),
                        float).reshape(1, n)
    valid = np.ones((1, n), bool)
    depth, owner = rasterize_boxes(boxes, depth_in, valid, out_shape, pixel=pixel)
    ref_depth, ref_owner = ref_rasterize(boxes, depth_in, valid, out_shape, pixel)
    np.testing.assert_array_equal(owner, ref_owner)
    np.testing.assert_array_equal(depth, ref_depth)


def test_rasterize_empty_inputs():
    out = (57, 100, 16.0, 16.0)
    depth, owner = rasterize_boxes(np.zeros((0, 5, 4)), np.zeros((0, 5)), np.zeros((0, 5), bool), out)
    assert depth.shape == owner.shape == (0, 57, 100)
    depth, owner = rasterize_boxes(np.zeros((6, 0, 4)), np.zeros((6, 0)), np.zeros((6, 0), bool), out)
    assert depth.shape == (6, 57, 100) and (depth == 0).all() and (owner == -1).all()


def test_rasterize_validates():
    out = (4, 4, 16.0, 16.0)
    box = np.zeros((1, 1, 4))
    with pytest.raises(ConfigError, match="pixel"):
        rasterize_boxes(box, [[1.0]], [[True]], out, pixel="centre")
    with pytest.raises(DepthLabelsError, match="boxes2d"):
        rasterize_boxes(np.zeros((1, 4)), [[1.0]], [[True]], out)
    with pytest.raises(DepthLabelsError, match="box_depth"):
        rasterize_boxes(box, [1.0], [[True]], out)
    with pytest.raises(DepthLabelsError, match="valid"):
        rasterize_boxes(box, [[1.0]], [[True, False]], out)
    for bad in [(4, 4, 16.0), (4, 0, 16.0, 16.0), (4, 4, -1.0, 16.0), (4.5, 4, 16.0, 16.0), None]:
        with pytest.raises(ConfigError, match="out_shape"):
            rasterize_boxes(box, [[1.0]], [[True]], bad)


# -- LiDAR maps --------------------------------------------------------------------------------


def random_points(rng, n, dtype=np.float64):
    pts = np.c_[rng.uniform(-70, 70, (n, 2)), rng.uniform(-3, 5, n), rng.uniform(0, 1, n)]
    return pts.astype(dtype)


@pytest.mark.parametrize("image_size,stride,output_size", GRIDS)
def test_lidar_depth_map_matches_reference(image_size, stride, output_size):
    out_shape = output_geometry(image_size, stride, output_size)
    cams = rig(image_size)
    rng = np.random.default_rng(21)
    pts = random_points(rng, 3000)
    ours = lidar_depth_map(pts, cams, image_size, out_shape, 1.0, 40.0)
    ref = ref_lidar(pts, cams, image_size, out_shape, 1.0, 40.0)
    assert ours.shape == (4,) + out_shape[:2] and ours.dtype == np.float32
    np.testing.assert_array_equal(ours, ref)
    assert (ours > 0).sum() > 50


def test_lidar_depth_map_boundaries_and_inputs():
    """Exact arithmetic camera (identity K): u = x/z, v = y/z, d = z."""
    cam = np.eye(4)[None]
    image_size, out_shape = (10, 20), (2, 4, 5.0, 5.0)
    pts = np.array([
        [0.0, 0.0, 2.0],      # u = v = 0: kept, cell (0, 0)
        [20.0, 0.0, 1.0],     # u = W: dropped
        [19.5, 9.5, 1.0],     # last pixel: cell (1, 3)
        [1.0, 1.0, 1.0],      # d = depth_min: kept, cell (0, 0), the nearer one
        [150.0, 270.0, 30.0],  # d = depth_max (u = 5, v = 9, an empty cell): dropped
        [348.0, 58.0, 29.0],   # inside the range, u = 12, v = 2: kept, cell (0, 2)
        [4.0, 4.0, -1.0],     # behind the camera: dropped (u = -4)
        [-4.0, -4.0, -1.0],   # behind the camera, u = v = 4 > 0: dropped by the depth test
        [np.nan, 0.0, 3.0],   # NaN: dropped
    ])
    out = lidar_depth_map(pts, cam, image_size, out_shape, 1.0, 30.0)
    expected = np.zeros((1, 2, 4), np.float32)
    expected[0, 0, 0] = 1.0
    expected[0, 1, 3] = 1.0
    expected[0, 0, 2] = 29.0
    np.testing.assert_array_equal(out, expected)
    # float32 points with an intensity column and a 3x4 matrix give the same map
    np.testing.assert_array_equal(
        lidar_depth_map(np.c_[pts, np.ones(len(pts))].astype(np.float32), cam[:, :3], image_size, out_shape, 1.0, 30.0),
        out)


def test_lidar_depth_map_empty_and_validation():
    out_shape = (57, 100, 16.0, 16.0)
    cams = rig((900, 1600))
    assert (lidar_depth_map(np.zeros((0, 3)), cams, (900, 1600), out_shape, 1.0, 60.0) == 0).all()
    assert lidar_depth_map(np.zeros((5, 3)), np.zeros((0, 4, 4)), (900, 1600), out_shape, 1.0, 60.0).shape == (0, 57, 100)
    with pytest.raises(DepthLabelsError, match="points"):
        lidar_depth_map(np.zeros((5, 2)), cams, (900, 1600), out_shape, 1.0, 60.0)
    with pytest.raises(DepthLabelsError, match="lidar2img"):
        lidar_depth_map(np.zeros((5, 3)), np.zeros((2, 2, 4)), (900, 1600), out_shape, 1.0, 60.0)
    with pytest.raises(ConfigError, match="depth"):
        lidar_depth_map(np.zeros((5, 3)), cams, (900, 1600), out_shape, 60.0, 1.0)
    with pytest.raises(ConfigError, match="image_size"):
        lidar_depth_map(np.zeros((5, 3)), cams, (0, 1600), out_shape, 1.0, 60.0)


class TestPointsInBoxes:
    def test_matches_reference(self):
        rng = np.random.default_rng(31)
        boxes = scene_boxes(rng, 40)
        boxes[5] = boxes[4]  # an exact duplicate: points go to the first one
        boxes[7, 0] = np.nan
        inner = boxes[rng.integers(0, 40, 2000), :3] + rng.uniform(-1.5, 1.5, (2000, 3))
        pts = np.concatenate([inner, random_points(rng, 1000)[:, :3]])
        ours = points_in_boxes(pts, boxes)
        assert ours.dtype == np.int32 and ours.shape == (3000,)
        np.testing.assert_array_equal(ours, ref_points_in_boxes(pts, boxes))
        assert (ours >= 0).sum() > 300 and (ours == -1).sum() > 300
        assert 5 not in ours and 7 not in ours

    def test_faces_count_as_inside(self):
        box = np.array([[1.0, 2.0, 3.0, 4.0, 2.0, 1.0, 0.0]])  # x in [-1, 3], y in [1, 3], z in [2.5, 3.5]
        pts = np.array([[3.0, 3.0, 3.5], [-1.0, 1.0, 2.5], [3.0000001, 2, 3], [1, 3.0000001, 3], [1, 2, 3.5000001]])
        np.testing.assert_array_equal(points_in_boxes(pts, box), [0, 0, -1, -1, -1])

    def test_yaw_rotates_the_box(self):
        box = np.array([[0.0, 0.0, 0.0, 4.0, 1.0, 1.0, np.pi / 2]])  # long side along y
        np.testing.assert_array_equal(points_in_boxes([[0, 1.9, 0], [1.9, 0, 0]], box), [0, -1])

    def test_empty(self):
        assert points_in_boxes(np.zeros((0, 3)), np.zeros((3, 7))).shape == (0,)
        np.testing.assert_array_equal(points_in_boxes(np.zeros((4, 5)), np.zeros((0, 9))), [-1] * 4)
        with pytest.raises(DepthLabelsError, match="boxes"):
            points_in_boxes(np.zeros((4, 3)), np.zeros((2, 6)))


class TestObjectLidarDepth:
    image_size = (900, 1600)

    def scene(self, seed, stride=16, n=30):
        rng = np.random.default_rng(seed)
        cams = rig(self.image_size)
        boxes = scene_boxes(rng, n)
        uv, valid, box_depth = project_boxes(boxes, cams, self.image_size)
        out_shape = output_geometry(self.image_size, stride)
        depth, owner = rasterize_boxes(uv, box_depth, valid, out_shape)
        # points on the boxes' surfaces and inside them, plus clutter
        pick = rng.integers(0, n, 8000)
        local = rng.uniform(-0.5, 0.5, (8000, 3)) * boxes[pick, 3:6]
        c, s = np.cos(boxes[pick, 6]), np.sin(boxes[pick, 6])
        inner = boxes[pick, :3] + np.c_[c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1], local[:, 2]]
        pts = np.concatenate([inner, random_points(rng, 4000)[:, :3]])
        return cams, boxes, uv, valid, box_depth, out_shape, depth, owner, pts

    @pytest.mark.parametrize("stride", [16, 8])
    def test_matches_reference(self, stride):
        cams, boxes, _, _, _, out_shape, depth, owner, pts = self.scene(41, stride)
        ours = object_lidar_depth(depth, owner, pts, boxes, cams, self.image_size, out_shape, 1.0, 60.0)
        ref = ref_object_lidar(depth, owner, pts, boxes, cams, self.image_size, out_shape, 1.0, 60.0,
                               np.arange(len(boxes)))
        np.testing.assert_array_equal(ours, ref)
        changed = ours != depth
        assert changed.sum() > 20  # LiDAR really replaced some centre depths
        assert (ours[owner < 0] == 0).all() and (ours[owner >= 0] > 0).all()
        # the replaced cells carry the LiDAR minimum of the object's own points
        lidar = lidar_depth_map(pts, cams, self.image_size, out_shape, 1.0, 60.0)
        assert (ours[changed] >= lidar[changed]).all()

    def test_box_index_maps_a_subset(self):
        cams, boxes, uv, valid, box_depth, out_shape, _, _, pts = self.scene(43)
        keep = np.flatnonzero(np.arange(len(boxes)) % 3 != 1)
        # the full set with the others invalid ...
        masked = valid.copy()
        masked[:, np.setdiff1d(np.arange(len(boxes)), keep)] = False
        depth_full, owner_full = rasterize_boxes(uv, box_depth, masked, out_shape)
        full = object_lidar_depth(depth_full, owner_full, pts, boxes, cams, self.image_size, out_shape, 1.0, 60.0)
        # ... equals the subset rasterized alone, with owner → row of boxes through box_index
        depth_sub, owner_sub = rasterize_boxes(uv[:, keep], box_depth[:, keep], valid[:, keep], out_shape)
        np.testing.assert_array_equal(np.where(owner_sub >= 0, keep[owner_sub], -1), owner_full)
        sub = object_lidar_depth(depth_sub, owner_sub, pts, boxes, cams, self.image_size, out_shape, 1.0, 60.0,
                                 box_index=keep)
        np.testing.assert_array_equal(sub, full)
        assert (full != depth_full).any()

    def test_validation(self):
        cams, boxes, _, _, _, out_shape, depth, owner, pts = self.scene(45, n=10)
        args = (pts, boxes, cams, self.image_size, out_shape, 1.0, 60.0)
        with pytest.raises(DepthLabelsError, match="owner"):
            object_lidar_depth(depth, owner, pts, boxes[:2], *args[2:])
        with pytest.raises(DepthLabelsError, match="box_index"):
            object_lidar_depth(depth, owner, *args, box_index=[0, 99])
        with pytest.raises(DepthLabelsError, match="depth"):
            object_lidar_depth(depth[:, :5], owner, *args)
        assert (object_lidar_depth(depth, owner, np.zeros((0, 3)), *args[1:]) == depth).all()


# -- projected_lidar_depth_map -------------------------------------------------------------------


def _projected(pts, cams):
    """(uv (M·P, 2), d (M·P,), camera (M·P,)) of ``geometry.project``, camera-major."""
    from depthlabels.geometry import project

    u, v, d = project(cams, pts)
    return np.c_[u.ravel(), v.ravel()], d.ravel(), np.repeat(np.arange(len(cams)), pts.shape[0])


def _near_border(x, step, size, tol):
    """x within ``tol`` of a multiple of ``step`` or of ``size`` (a cell border or the image edge)."""
    r = np.mod(x, step)
    return (np.minimum(r, step - r) <= tol) | (np.abs(x - size) <= tol)


@pytest.mark.parametrize("image_size,stride,output_size", GRIDS)
def test_projected_lidar_depth_map_equals_lidar_depth_map(image_size, stride, output_size):
    """float64 (u, v, d) of ``geometry.project``: the same map as from the 3D points, bit for bit."""
    out_shape = output_geometry(image_size, stride, output_size)
    cams = rig(image_size)
    pts = random_points(np.random.default_rng(22), 3000)
    uv, d, camera = _projected(pts, cams)
    ours = projected_lidar_depth_map(uv, d, camera, len(cams), image_size, out_shape, 1.0, 40.0)
    np.testing.assert_array_equal(ours, lidar_depth_map(pts, cams, image_size, out_shape, 1.0, 40.0))
    assert (ours > 0).sum() > 50


def test_projected_lidar_depth_map_of_fixed_point_points():
    """A store's fixed-point points (u, v in 1/32 px, depth in 1/1024 m): every cell agrees with the
    float64 map (depth within half a step) except cells reached by a point that lies within half a
    uv step of a cell border or the image edge, or within half a depth step of the range ends."""
    from depthlabels.store import quantize_points

    image_size, out_shape, lo, hi, uv_scale, depth_scale = (900, 1600), (57, 100, 16.0, 16.0), 1.0, 60.0, 32, 1024
    cams = rig(image_size)
    pts = random_points(np.random.default_rng(23), 40000)
    uv, d, camera = _projected(pts, cams)
    # what precompute stores: points in the image and in [depth_min, depth_max]
    keep = (d >= lo) & (d <= hi) & (uv[:, 0] >= 0) & (uv[:, 0] < 1600) & (uv[:, 1] >= 0) & (uv[:, 1] < 900)
    uv, d, camera = uv[keep], d[keep], camera[keep]
    rows = quantize_points(uv, d, uv_scale, depth_scale)  # read back as TargetStore.lidar_points does:
    uv_q = rows[:, :2].astype(np.float32) / np.float32(uv_scale)
    d_q = rows[:, 2].astype(np.float32) / np.float32(depth_scale)

    exact = projected_lidar_depth_map(uv, d, camera, len(cams), image_size, out_shape, lo, hi)
    fixed = projected_lidar_depth_map(uv_q, d_q, camera, len(cams), image_size, out_shape, lo, hi)
    agree = ((exact == 0) == (fixed == 0)) & (np.abs(exact - fixed) <= 0.5 / depth_scale + 1e-5)
    half = 0.5 / uv_scale + 1e-9
    risky = (_near_border(uv[:, 0], 16.0, 1600, half) | _near_border(uv[:, 1], 16.0, 900, half)
             | (np.abs(d - lo) <= 0.5 / depth_scale) | (np.abs(d - hi) <= 0.5 / depth_scale))
    explained = np.zeros_like(agree)
    for pix in (uv, uv_q):  # a risky point can move a cell's value at its exact and at its rounded place
        r = np.minimum(np.floor(pix[risky, 1] / 16.0), 56).astype(int)
        c = np.minimum(np.floor(pix[risky, 0] / 16.0), 99).astype(int)
        explained[camera[risky], r, c] = True
    assert (exact > 0).sum() > 5000 and risky.sum() > 0
    assert not (~agree & ~explained).any()
    # measured on this draw: 23 of 7,784 occupied cells differ (0.30 %); 72 of 18,121 points are risky
    assert (~agree).sum() <= 2 * risky.sum() and (~agree).sum() <= 0.004 * (exact > 0).sum()


def test_projected_lidar_depth_map_validation():
    grid = (57, 100, 16.0, 16.0)
    assert projected_lidar_depth_map(np.zeros((0, 2)), [], [], 2, (900, 1600), grid, 1.0, 60.0).shape == (2, 57, 100)
    with pytest.raises(ConfigError, match="uv"):
        projected_lidar_depth_map(np.zeros((3, 3)), np.ones(3), [0, 0, 0], 1, (900, 1600), grid, 1.0, 60.0)
    with pytest.raises(ConfigError, match="depth"):
        projected_lidar_depth_map(np.zeros((3, 2)), np.ones(2), [0, 0, 0], 1, (900, 1600), grid, 1.0, 60.0)
    with pytest.raises(ConfigError, match="camera"):
        projected_lidar_depth_map(np.zeros((3, 2)), np.ones(3), [0, 1, 2], 2, (900, 1600), grid, 1.0, 60.0)
