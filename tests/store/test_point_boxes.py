"""Projected LiDAR points with their 3D boxes (``points_box``): object-lidar targets made from a store."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import depthlabels as dl
from depthlabels.augment import BEVAugConfig, ImageAugConfig
from depthlabels.errors import ConfigError, DatasetError, StoreError
from depthlabels.precompute import projected_point_rows
from depthlabels.raster import object_lidar_depth, point_box_pairs, projected_object_lidar_depth
from depthlabels.store import MAX_POINT_BOX, ShardWriter, create_store, open_targets
from depthlabels.training import DatasetSource, OnlineTargets, StoreSource

from ._fake import fake_record, make_spec

POLICY = ImageAugConfig(final_dim=(320, 800), resize_lim=(0.45, 0.65), bot_pct_lim=(0.0, 0.1),
                        rot_lim=(-10.0, 10.0), rand_flip=True, per_camera=True)


def _pairs_by_hand(points: np.ndarray, boxes: np.ndarray) -> list[tuple[int, int]]:
    """The slow obvious reference: rotate each point into each box's frame, compare with the half sizes."""
    out = []
    for p, (x, y, z) in enumerate(points[:, :3]):
        hits = []
        for b, (cx, cy, cz, l, w, h, yaw) in enumerate(boxes[:, :7]):
            dx, dy = x - cx, y - cy
            lx, ly = np.cos(yaw) * dx + np.sin(yaw) * dy, -np.sin(yaw) * dx + np.cos(yaw) * dy
            if abs(lx) <= l / 2 and abs(ly) <= w / 2 and abs(z - cz) <= h / 2:
                hits.append(b)
        out += [(p, b) for b in hits] or [(p, -1)]
    return out


def test_point_box_pairs_equal_the_reference_with_overlaps_and_faces():
    rng = np.random.default_rng(0)
    boxes = np.c_[rng.uniform(-4, 4, (6, 2)), rng.uniform(-1, 1, 6), rng.uniform(1, 4, (6, 3)),
                  rng.uniform(-3, 3, 6)]
    boxes[1] = boxes[0] + [0.5, 0, 0, 0, 0, 0, 0]  # overlapping pair
    points = np.r_[rng.uniform(-6, 6, (3000, 3)), [[boxes[2, 0], boxes[2, 1], boxes[2, 2] + boxes[2, 5] / 2]]]
    point, box = point_box_pairs(points, boxes)
    assert list(zip(point.tolist(), box.tolist())) == _pairs_by_hand(points, boxes)
    assert (np.bincount(point) >= 2).any()  # some point is in two boxes and keeps both
    assert box[point == len(points) - 1].tolist() == [2]  # on the top face: inside (faces included)
    assert point_box_pairs(np.zeros((0, 3)), boxes)[0].shape == (0,)
    assert point_box_pairs(points[:3], np.zeros((0, 7)))[1].tolist() == [-1, -1, -1]


def test_projected_object_lidar_equals_object_lidar_depth_on_exact_projections():
    """On geometry.project's float64 (u, v, d) of the same points, the projected path equals the 3D path,
    overlapping boxes included (each box's mask gets the points of that box)."""
    rng = np.random.default_rng(1)
    K = np.array([[400.0, 0, 320], [0, 400, 180], [0, 0, 1]])
    lidar_to_cam = np.array([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]])

    def camera(yaw: float) -> np.ndarray:  # looking along LiDAR yaw
        rz = np.array([[np.cos(yaw), np.sin(yaw), 0], [-np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        return dl.intrinsics_4x4(K) @ dl.transform_matrix(lidar_to_cam @ rz, [0, 0, 0])

    cams = np.stack([camera(0.0), camera(0.4)])
    boxes = np.c_[rng.uniform(6, 25, 12), rng.uniform(-6, 6, 12), rng.uniform(-1, 1, 12), rng.uniform(1, 5, (12, 3)),
                  rng.uniform(-3, 3, 12)]
    boxes[1, :3] = boxes[0, :3] + [0.3, 0.2, 0]  # overlap: a point may belong to both
    points = np.r_[rng.uniform([4, -8, -2], [28, 8, 2], (20000, 3)),
                   boxes[np.repeat(np.arange(12), 300), :3] + rng.uniform(-0.6, 0.6, (3600, 3))]
    size, config = (360, 640), dl.DepthConfig(stride=8)
    t = dl.object_depth_targets(boxes, cams, size, config, points=points, targets=("objects", "object-lidar"))
    grid = config.output_shape(size)
    uv, depth, box, counts = projected_point_rows(points, cams, np.tile(size, (2, 1)), boxes, config.depth_min,
                                                  config.depth_max)
    camera = np.repeat(np.arange(2), counts)
    ours = projected_object_lidar_depth(t.depth, t.owner, uv, depth, camera, box, size, grid, config.depth_min,
                                        config.depth_max)
    np.testing.assert_array_equal(ours, t.object_lidar_depth)
    assert (t.object_lidar_depth != t.depth).sum() > 50  # the LiDAR filled some object cells
    ref = object_lidar_depth(t.depth, t.owner, points, boxes, cams, size, grid, config.depth_min, config.depth_max)
    np.testing.assert_array_equal(ours, ref)


def test_rows_of_a_point_in_two_boxes_and_the_int16_bound():
    """A point inside two overlapping boxes keeps a row for each (same uv and depth); more boxes than
    int16 rows can name is a clear error naming the sample."""
    lidar2img = dl.intrinsics_4x4(np.array([[100.0, 0, 50], [0, 100, 50], [0, 0, 1]]))[None] @ dl.transform_matrix(
        np.array([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]]), [0, 0, 0])
    boxes = np.array([[10.0, 0, 0, 2, 2, 2, 0], [10.5, 0, 0, 2, 2, 2, 0], [30.0, 0, 0, 1, 1, 1, 0]])
    points = np.array([[10.2, 0.1, 0.1], [9.2, 0.0, 0.0], [20.0, 0.0, 0.0]])  # both, first only, none
    uv, depth, box, counts = projected_point_rows(points, lidar2img, np.array([[100, 100]]), boxes, 1.0, 60.0)
    assert box.tolist() == [0, 1, 0, -1] and counts.tolist() == [4]
    np.testing.assert_array_equal(uv[0], uv[1])
    assert depth[0] == depth[1] == pytest.approx(10.2)
    many = np.tile(boxes[:1], (MAX_POINT_BOX + 2, 1))
    with pytest.raises(DatasetError, match="sample 'tok-x'.*int16"):
        projected_point_rows(points, lidar2img, np.array([[100, 100]]), many, 1.0, 60.0, token="tok-x")


def test_point_boxes_round_trip_and_writer_checks(tmp_path):
    """The stored rows come back row for row with the points; the writer refuses rows that cannot be right."""
    spec = make_spec(targets=("objects", "lidar"), shard_size=2)
    rng = np.random.default_rng(3)
    create_store(tmp_path / "s.zarr", spec, ["a", "b"])
    records = [fake_record(rng, spec, n_boxes=5) for _ in range(2)]
    writer = ShardWriter(tmp_path / "s.zarr", spec, 2, 0)
    for i, rec in enumerate(records):
        writer.add(i, rec)
    writer.commit()
    store = open_targets(tmp_path / "s.zarr")
    for i, rec in enumerate(records):
        got = store.lidar_points(i)
        assert got["box"].tolist() == rec.point_boxes.tolist() and len(got["box"]) == len(got["depth"])
    bad = ShardWriter(tmp_path / "s.zarr", spec, 2, 0)
    try:
        with pytest.raises(StoreError, match="point box rows must be -1 or a box row"):
            bad.add(0, dataclasses.replace(records[0], point_boxes=np.full(len(records[0].points), 5)))
        with pytest.raises(StoreError, match="box of each projected point"):
            bad.add(0, dataclasses.replace(records[0], point_boxes=None))
    finally:
        bad.abort()


def test_object_lidar_from_a_store_made_before_point_boxes_is_refused(tmp_path):
    """A store whose points have no boxes (the attribute absent, as before the array) opens and gives the
    lidar target; object-lidar says how to rebuild."""
    spec = make_spec(targets=("objects", "lidar"), shard_size=1, points_box=False)
    assert "points_box" not in spec.compared()  # the spec_hash of such a store is the one it was made with
    rng = np.random.default_rng(4)
    create_store(tmp_path / "old.zarr", spec, ["a"])
    writer = ShardWriter(tmp_path / "old.zarr", spec, 1, 0)
    writer.add(0, fake_record(rng, spec))
    writer.commit()
    source = StoreSource(tmp_path / "old.zarr")
    assert "box" not in source.points(0)
    online = OnlineTargets(source.store.config, image_size=source.store.image_size, targets=("objects", "object-lidar"))
    with pytest.raises(ConfigError, match="rebuild the store with precompute --targets objects,object-lidar"):
        online(source[0], 0, points=source.points(0))
    lidar = OnlineTargets(source.store.config, image_size=source.store.image_size, targets=("objects", "lidar"))
    assert lidar(source[0], 0, points=source.points(0)).targets.lidar_depth is not None


@pytest.fixture(scope="module")
def object_lidar_store(tmp_path_factory):
    """A synthetic dataset with LiDAR and a store made with --targets objects,object-lidar."""
    from depthlabels.data.synth import write_synthetic_dataset
    from depthlabels.precompute import precompute

    base = tmp_path_factory.mktemp("object_lidar_store")
    root = write_synthetic_dataset(base / "root", scenes=1, samples=2, seed=4, sweeps=0, results=False, lidar=True)
    precompute(root, "v1.0-mini", base / "s.zarr", config=dl.DepthConfig(stride=16), image_size=(90, 176),
               split="all", targets="objects,object-lidar", workers=1)
    return root, base / "s.zarr"


def test_store_object_lidar_equals_the_tables_path(object_lidar_store):
    """object-lidar from the store's points under random resize / crop / flip / rotation and BEV augmentation
    equals the tables path (raw 3D points, each camera given the points the store keeps for it) within the
    stored depth's half step, except cells that a point within the fixed-point rounding of a cell border,
    the source image edge or the depth range reaches."""
    from depthlabels.geometry import apply_image_aug, project

    root, path = object_lidar_store
    store = open_targets(path)
    source, tables = StoreSource(store), DatasetSource.from_tables(root, "v1.0-mini", min_points=None)
    config = store.config
    kinds = ("objects", "object-lidar")
    online = OnlineTargets(config, POLICY, BEVAugConfig.preset("bevdet"), targets=kinds, seed=9)
    uv_half, depth_half = 0.5 / store.spec.points_uv_scale, 0.5 / store.spec.points_depth_scale
    filled = differ = 0
    for i in range(len(source)):
        for epoch in range(3):
            got = online(source[i], i, epoch, points=source.points(i)).targets
            raw = tables.points(i)
            # the 3D path on the points the store keeps (those seen in a source image), so that regions
            # no source pixel reaches (rotations, crops past the edge) do not count as differences
            su, sv, sd = project(source[i].lidar2img, raw)
            (h0, w0), = set(map(tuple, source[i].image_sizes))
            seen = (su >= 0) & (su < w0) & (sv >= 0) & (sv < h0)  # (M, P)
            ref = np.stack([online(tables[i], i, epoch, points=raw[seen[m]]).targets.object_lidar_depth[m]
                            for m in range(len(seen))])
            expect = online(tables[i], i, epoch, points=raw).targets
            np.testing.assert_array_equal(got.owner, expect.owner)
            agree = got.object_lidar_depth == ref
            frames = online.augmentation(source[i], i, epoch).frames
            cams = apply_image_aug(source[i].lidar2img, np.stack([f.matrix for f in frames]))  # BEV: same pixels
            u, v, d = project(cams, raw)
            _, _, ch, cw = config.output_shape(frames[0].size)
            tol = uv_half * np.sqrt(2) * np.array([f.resize for f in frames])[:, None] + 1e-9
            near = lambda x, step: np.minimum(np.mod(x, step), step - np.mod(x, step)) <= tol
            risky = seen & (near(u, cw) | near(v, ch) | (np.abs(su - w0) <= uv_half) | (np.abs(sv - h0) <= uv_half)
                            | (np.abs(d - config.depth_min) <= depth_half) | (np.abs(d - config.depth_max) <= depth_half))
            explained = np.zeros_like(agree)
            m, p = np.nonzero(risky & (d > 0))
            for du in (-1, 0, 1):
                for dv in (-1, 0, 1):
                    r = np.clip(np.floor(v[m, p] / ch).astype(int) + dv, 0, agree.shape[1] - 1)
                    c = np.clip(np.floor(u[m, p] / cw).astype(int) + du, 0, agree.shape[2] - 1)
                    explained[m, r, c] = True
            # a stored depth is within half a step of the float value (then rounded to float32 by both paths)
            close = agree | (np.abs(got.object_lidar_depth.astype(np.float64) - ref) <= depth_half + 2e-6)
            assert not (~close & ~explained).any()
            filled += int((ref != expect.depth).sum())
            differ += int((~close).sum())
    assert filled > 100  # LiDAR depth did replace centre depth in many object cells
    assert differ <= 0.02 * filled  # measured: 3 of 2,361 LiDAR-filled cells (2 samples x 3 draws)


def test_real_sample_stored_points_land_in_their_augmented_2d_boxes(tmp_path, mmdet3d_demo_dir):
    """On the real sample (info pkl), under flips and rotations: every stored point with a box, moved by its
    camera's augmented frame, lies in that box's augmented 2D box."""
    from depthlabels.precompute import precompute

    pkl = next(mmdet3d_demo_dir.glob("*.pkl"))
    config = dl.DepthConfig(stride=16, depth_filter=False)
    precompute(mmdet3d_demo_dir, None, tmp_path / "real.zarr", info=pkl, config=config,
               targets="objects,object-lidar", workers=1)
    source = StoreSource(tmp_path / "real.zarr")
    online = OnlineTargets(config, POLICY, BEVAugConfig.preset("bevdet"), targets=("objects", "object-lidar"), seed=0)
    pts = source.points(0)
    flips = rotations = checked = 0
    for index in range(12):
        got = online(source[0], index, points=pts)
        h, w = got.image_size
        for m, frame in enumerate(got.augmentation.frames):
            flips += frame.flip
            rotations += abs(frame.rotate_deg) > 1.0
            mine = (pts["camera"] == m) & (pts["box"] >= 0)
            hom = frame.matrix @ np.c_[pts["uv"][mine], np.ones(mine.sum())].T
            u, v = hom[0] / hom[2], hom[1] / hom[2]
            seen = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            tol = 1.0 / source.store.spec.points_uv_scale  # a stored pixel is within half a step of the exact one
            for n in np.unique(pts["box"][mine][seen]):
                hit = seen & (pts["box"][mine] == n)
                assert got.targets.valid[m, n], (index, m, n)
                u1, v1, u2, v2 = got.targets.boxes2d[m, n]
                assert np.all((u[hit] >= u1 - tol) & (u[hit] <= u2 + tol)), (index, m, n, frame)
                assert np.all((v[hit] >= v1 - tol) & (v[hit] <= v2 + tol)), (index, m, n, frame)
                checked += int(hit.sum())
    assert flips > 10 and rotations > 20 and checked > 5000
