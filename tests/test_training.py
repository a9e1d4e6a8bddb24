"""training: online targets of the augmented frame are exact; the mmdet3d-style transform agrees and registers itself."""

from __future__ import annotations

import dataclasses
import sys
import types

import numpy as np
import pytest

import depthlabels as dl
from depthlabels.augment import BEVAugConfig, BEVTransform, ImageAugConfig
from depthlabels.frame import CameraFrame
from depthlabels.geometry import apply_image_aug, aug_crop, aug_hflip, aug_resize, aug_rotate, compose_aug
from depthlabels.raster import points_in_boxes
from depthlabels.training import DatasetSource, DepthTargetsTransform, OnlineTargets

KINDS = ("objects", "lidar", "object-lidar")
#: BEVDet's image policy with PETR-like sizes and wider rotations, every camera its own draw
POLICY = ImageAugConfig(final_dim=(320, 800), resize_lim=(0.45, 0.65), bot_pct_lim=(0.0, 0.1),
                        rot_lim=(-10.0, 10.0), rand_flip=True, per_camera=True)


@pytest.fixture(scope="module")
def real(mmdet3d_demo_dir):
    pkl = next(mmdet3d_demo_dir.glob("*.pkl"))
    source = DatasetSource.from_info(pkl, data_root=mmdet3d_demo_dir)
    return source, source.points(0)


def _by_hand(frame: CameraFrame) -> np.ndarray:
    """The frame's pixel map from its parameters, step by step (not through CameraFrame.matrix)."""
    h, w = frame.size
    steps = [aug_resize(frame.resize), aug_crop(*frame.crop)]
    if frame.flip:
        steps.append(aug_hflip(w))
    if frame.rotate_deg:
        steps.append(aug_rotate(frame.rotate_deg, (w / 2, h / 2)))
    return compose_aug(*steps)


def test_online_targets_equal_object_depth_targets_of_the_augmented_frame(real):
    source, points = real
    config = dl.DepthConfig(stride=16)
    online = OnlineTargets(config, POLICY, BEVAugConfig.preset("bevdet"), targets=KINDS, seed=3)
    sample = source[0]
    for index in range(4):  # the stream of (seed, epoch, index): flips and rotations among the draws
        got = online(sample, index, epoch=1, points=points)
        aug = got.augmentation
        bev = aug.bev.matrix
        inverse = np.eye(4)
        inverse[:3, :3] = np.linalg.inv(bev)
        cams = np.stack([apply_image_aug(c.lidar2img, _by_hand(f)) for c, f in zip(sample.cameras, aug.frames)])
        cams = cams @ inverse
        moved = points.astype(np.float64).copy()
        moved[:, :3] = moved[:, :3] @ bev.T
        expect = dl.object_depth_targets(aug.bev.apply_boxes(sample.gt.boxes), cams, (320, 800), config,
                                         labels=sample.gt.detection_name, num_points=sample.gt.num_points,
                                         visibility=sample.gt.visibility, points=moved, targets=KINDS)
        np.testing.assert_allclose(got.lidar2img, cams, atol=1e-9)
        for name in ("depth", "bins", "owner", "valid", "lidar_depth", "object_lidar_depth"):
            np.testing.assert_array_equal(getattr(got.targets, name), getattr(expect, name), err_msg=name)
        assert got.targets.fg.any()


def test_lidar_points_in_boxes_land_in_their_augmented_2d_boxes(real):
    """On the real sample, through flips, rotations and BEV augmentation: a LiDAR point inside a GT box
    projects (with the augmented lidar2img, in the augmented LiDAR frame) into that box's 2D box."""
    source, points = real
    config = dl.DepthConfig(stride=16, depth_filter=False)
    online = OnlineTargets(config, POLICY, BEVAugConfig.preset("bevdet"), seed=0)
    sample = source[0]
    flips = rotations = checked = 0
    for index in range(12):
        got = online(sample, index)
        moved = got.augmentation.bev.apply_points(points)
        inside = points_in_boxes(moved, got.boxes)  # (P,) owner box or -1
        u, v, d = dl.project(got.lidar2img, moved)
        h, w = got.image_size
        for m, frame in enumerate(got.augmentation.frames):
            flips += frame.flip
            rotations += abs(frame.rotate_deg) > 1.0
            seen = (d[m] > 0.1) & (u[m] >= 0) & (u[m] < w) & (v[m] >= 0) & (v[m] < h)
            for n in np.unique(inside[(inside >= 0) & seen]):
                hit = seen & (inside == n)
                assert got.targets.valid[m, n], (index, m, n)
                u1, v1, u2, v2 = got.targets.boxes2d[m, n]
                assert np.all((u[m][hit] >= u1 - 1e-6) & (u[m][hit] <= u2 + 1e-6)), (index, m, n, frame)
                assert np.all((v[m][hit] >= v1 - 1e-6) & (v[m][hit] <= v2 + 1e-6)), (index, m, n, frame)
                checked += int(hit.sum())
    assert flips > 10 and rotations > 20 and checked > 5000


def test_augmentation_is_reproducible_per_sample_and_epoch(real):
    source, _ = real
    online = OnlineTargets(dl.DepthConfig(stride=16), ImageAugConfig.preset("petr"), BEVAugConfig.preset("bevdet"))
    sample = source[0]
    a, b = online(sample, 5, epoch=2), online(sample, 5, epoch=2)
    assert a.augmentation == b.augmentation
    np.testing.assert_array_equal(a.targets.bins, b.targets.bins)
    assert online.augmentation(sample, 5, epoch=3) != a.augmentation
    assert len(set(a.augmentation.frames)) == 1  # PETR: one draw for the six cameras


def test_test_mode_and_no_policy(real):
    source, _ = real
    sample = source[0]
    test = OnlineTargets(dl.DepthConfig(stride=16), ImageAugConfig.preset("petr"), BEVAugConfig.preset("bevdet"),
                         train=False).augmentation(sample, 0)
    assert test.bev == BEVTransform() and all(f == CameraFrame.fit((900, 1600), (320, 800)) for f in test.frames)
    fixed = OnlineTargets(dl.DepthConfig(stride=16), image_size=(256, 704))(sample, 0)
    expect = dl.object_depth_targets(sample.gt.boxes, apply_image_aug(sample.lidar2img,
                                     CameraFrame.fit((900, 1600), (256, 704)).matrix), (256, 704),
                                     dl.DepthConfig(stride=16), labels=sample.gt.detection_name,
                                     num_points=sample.gt.num_points, visibility=sample.gt.visibility)
    np.testing.assert_array_equal(fixed.targets.bins, expect.bins)
    with pytest.raises(dl.ConfigError, match="points"):
        OnlineTargets(targets=KINDS)(sample, 0)
    with pytest.raises(dl.ConfigError, match="final_dim"):
        OnlineTargets(image_aug=ImageAugConfig.preset("petr"), image_size=(256, 704))


def test_transform_on_a_results_dict_matches_online_targets(real):
    """A results dict as an mmdet3d pipeline holds it after ResizeCropFlipImage (and a BEV step)."""
    source, points = real
    config = dl.DepthConfig(stride=16)
    online = OnlineTargets(config, POLICY, BEVAugConfig.preset("bevdet"), targets=KINDS, seed=1)
    sample = source[0]
    got = online(sample, 0, points=points)
    classes = sorted(set(sample.gt.detection_name))
    results = {"gt_bboxes_3d": got.boxes, "lidar2img": list(got.lidar2img), "img_shape": [(320, 800, 3)] * 6,
               "gt_labels_3d": np.array([classes.index(n) for n in sample.gt.detection_name]),
               "class_names": classes, "points": got.points}
    out = DepthTargetsTransform(config.to_dict(), targets=KINDS, box_convention="depthlabels")(dict(results))
    # the same boxes as an mmdet3d >= 1.0 tensor (bottom centre) give the same targets
    bottom = got.boxes.copy()
    bottom[:, 2] -= bottom[:, 5] / 2
    mmdet3d = DepthTargetsTransform(config.to_dict(), targets=KINDS, box_convention="mmdet3d")(
        {**results, "gt_bboxes_3d": bottom})
    np.testing.assert_array_equal(mmdet3d["gt_depth_bins"], out["gt_depth_bins"])
    with pytest.raises(dl.ConfigError, match="box_convention"):
        DepthTargetsTransform(config)(dict(results))  # a plain tensor's layout cannot be told
    with pytest.raises(dl.ConfigError, match="box_convention"):
        DepthTargetsTransform(config, box_convention="lidar")
    np.testing.assert_array_equal(out["gt_depth"], got.targets.depth)
    np.testing.assert_array_equal(out["gt_depth_bins"], got.targets.bins)
    np.testing.assert_array_equal(out["gt_depth_fg"], got.targets.fg)
    np.testing.assert_array_equal(out["gt_lidar_depth"], got.targets.lidar_depth)
    np.testing.assert_array_equal(out["gt_object_lidar_depth"], got.targets.object_lidar_depth)
    crossdtr = DepthTargetsTransform({"preset": "crossdtr"})
    assert crossdtr.config == dl.DepthConfig.preset("crossdtr")
    with pytest.raises(dl.ConfigError, match="points"):
        DepthTargetsTransform(targets=("lidar",), box_convention="depthlabels")(
            {k: v for k, v in results.items() if k != "points"})


def test_transform_registers_with_an_importable_registry(monkeypatch):
    """With an mmengine-like registry importable, the module's import-time hook registers the transform;
    with none importable it does nothing (mmdet3d is never required)."""
    from depthlabels import training

    registered = {}

    class Registry:
        def register_module(self, module=None, force=False):
            registered[module.__name__] = module

    for name in ("mmdet3d.registry", "mmengine.registry", "mmdet.datasets.builder"):
        monkeypatch.setitem(sys.modules, name, None)  # import of these now fails
    training._register_with_mmdet3d()
    assert registered == {}
    fake = types.ModuleType("mmengine.registry")
    fake.TRANSFORMS = Registry()
    monkeypatch.setitem(sys.modules, "mmengine", types.ModuleType("mmengine"))
    monkeypatch.setitem(sys.modules, "mmengine.registry", fake)
    training._register_with_mmdet3d()
    assert registered == {"DepthTargetsTransform": DepthTargetsTransform}


@pytest.fixture(scope="module")
def synthetic_store(tmp_path_factory):
    from depthlabels.data.synth import write_synthetic_dataset
    from depthlabels.precompute import precompute

    base = tmp_path_factory.mktemp("online_store")
    root = write_synthetic_dataset(base / "root", scenes=1, samples=3, seed=2, sweeps=0, results=False)
    precompute(root, "v1.0-mini", base / "s.zarr", config=dl.DepthConfig(stride=16), image_size=(90, 176),
               split="all")
    return root, base / "s.zarr"


def test_store_source_gives_the_readers_targets(synthetic_store):
    """A store's geometry stands in for the tables: without augmentation it remakes the stored maps,
    with random augmentation it gives what the tables source gives."""
    from depthlabels.store import open_targets
    from depthlabels.training import StoreSource

    root, path = synthetic_store
    store = open_targets(path)
    source = StoreSource(store)
    tables = DatasetSource.from_tables(root, "v1.0-mini", min_points=None)
    assert len(source) == len(tables) == 3
    fixed = OnlineTargets(store.config, image_size=store.image_size)
    online = OnlineTargets(store.config, POLICY, BEVAugConfig.preset("bevdet"), seed=5)
    for i in range(3):
        assert source[i].token == tables[i].token
        np.testing.assert_array_equal(fixed(source[i], i).targets.bins, store[i]["bins"])
        np.testing.assert_array_equal(online(source[i], i).targets.bins, online(tables[i], i).targets.bins)
    with pytest.raises(dl.ConfigError, match="no LiDAR points"):
        source.points(0)


@pytest.fixture(scope="module")
def lidar_store(tmp_path_factory):
    """A store made with --targets objects,lidar (projected points kept) and its dataroot."""
    from depthlabels.data.synth import write_synthetic_dataset
    from depthlabels.precompute import precompute

    base = tmp_path_factory.mktemp("online_lidar_store")
    root = write_synthetic_dataset(base / "root", scenes=1, samples=2, seed=4, sweeps=0, results=False, lidar=True)
    precompute(root, "v1.0-mini", base / "s.zarr", config=dl.DepthConfig(stride=16), image_size=(90, 176),
               split="all", targets="objects,lidar")
    return root, base / "s.zarr"


def test_store_source_lidar_targets_from_the_stored_points(lidar_store):
    """Online LiDAR targets from the store's fixed-point points under random resize / crop / flip /
    rotation (and BEV augmentation) equal lidar_depth_map of the raw points with the augmented
    lidar2img in >= 99 % of cells; every differing cell is reached by a point within half a uv step
    (scaled by the frame's resize) of a cell border or the image edge, or by the depth range ends."""
    from depthlabels.geometry import project
    from depthlabels.raster import lidar_depth_map
    from depthlabels.store import open_targets
    from depthlabels.training import StoreSource

    root, path = lidar_store
    store = open_targets(path)
    source, tables = StoreSource(store), DatasetSource.from_tables(root, "v1.0-mini", min_points=None)
    config = store.config
    online = OnlineTargets(config, POLICY, BEVAugConfig.preset("bevdet"), targets=("objects", "lidar"), seed=9)
    uv_half, depth_half = 0.5 / store.spec.points_uv_scale, 0.5 / store.spec.points_depth_scale
    cells = differ = 0
    for i in range(len(source)):
        got = online(source[i], i, points=source.points(i))
        size, out_shape = got.image_size, config.output_shape(got.image_size)
        frames = got.augmentation.frames
        cams = apply_image_aug(source[i].lidar2img, np.stack([f.matrix for f in frames]))  # no BEV: same pixels
        raw = tables.points(i)
        # the store keeps the points seen in the source images; a rotation or a crop past the edge
        # shows image regions no source pixel reaches, where the 3D-point path finds points too
        su, sv, sd = project(source[i].lidar2img, raw)
        (h0, w0), = set(map(tuple, source[i].image_sizes))
        seen = (su >= 0) & (su < w0) & (sv >= 0) & (sv < h0)  # (M, P)
        ref = np.concatenate([lidar_depth_map(raw[seen[m]], cams[m:m + 1], size, out_shape, config.depth_min,
                                              config.depth_max) for m in range(len(cams))])
        ours = got.targets.lidar_depth
        assert ours.shape == ref.shape and (ref > 0).sum() > 200
        # the object targets are those of the 3D-point path
        np.testing.assert_array_equal(got.targets.bins, online(tables[i], i, points=raw).targets.bins)
        agree = ((ours == 0) == (ref == 0)) & (np.abs(ours - ref) <= depth_half + 1e-5)
        u, v, d = project(cams, raw)  # (M, P) exact augmented pixels
        tol = uv_half * np.sqrt(2) * np.array([f.resize for f in frames])[:, None] + 1e-9  # rotated steps
        ch, cw = out_shape[2], out_shape[3]
        near = lambda x, step, edge: (np.minimum(np.mod(x, step), step - np.mod(x, step)) <= tol) | (np.abs(x - edge) <= tol)
        at_source_edge = (np.abs(su - w0) <= uv_half) | (np.abs(sv - h0) <= uv_half)  # may round out of the store
        risky = seen & ((near(u, cw, size[1]) | at_source_edge | near(v, ch, size[0]) | (np.abs(d - config.depth_min) <= depth_half)
                         | (np.abs(d - config.depth_max) <= depth_half)) & (d > 0))
        explained = np.zeros_like(agree)
        m, p = np.nonzero(risky)
        for du in (-1, 0, 1):  # the rounded point may sit in the neighbouring cell
            for dv in (-1, 0, 1):
                r = np.clip(np.floor(v[m, p] / ch).astype(int) + dv, 0, out_shape[0] - 1)
                c = np.clip(np.floor(u[m, p] / cw).astype(int) + du, 0, out_shape[1] - 1)
                explained[m, r, c] = True
        assert not (~agree & ~explained).any()
        cells += agree.size
        differ += int((~agree).sum())
    assert differ <= 0.01 * cells  # measured: 12 of 12,000 cells (2 samples x 6 cameras x 20x50)


def test_store_lidar_targets_through_the_torch_dataset_and_refusals(lidar_store):
    """OnlineTargetsDataset over a StoreSource reads the stored points; bad points and object-lidar from points
    without boxes refuse."""
    from depthlabels.model import OnlineTargetsDataset
    from depthlabels.store import open_targets
    from depthlabels.training import StoreSource

    source = StoreSource(open_targets(lidar_store[1]))
    online = OnlineTargets(source.store.config, POLICY, targets=("objects", "lidar"), seed=1)
    item = OnlineTargetsDataset(source, online, images=False)[1]
    np.testing.assert_array_equal(item["lidar_depth"], online(source[1], 1, points=source.points(1)).targets.lidar_depth)
    assert (item["lidar_depth"] > 0).sum() > 200
    with pytest.raises(dl.ConfigError, match="missing \\['camera'\\]"):
        online(source[0], 0, points={"uv": np.zeros((1, 2)), "depth": np.ones(1)})
    both = OnlineTargets(source.store.config, POLICY, targets=("objects", "object-lidar"))
    assert both(source[0], 0, points=source.points(0)).targets.object_lidar_depth is not None
    boxless = {k: v for k, v in source.points(0).items() if k != "box"}  # as a store made before points_box
    with pytest.raises(dl.ConfigError, match="rebuild the store"):
        both(source[0], 0, points=boxless)


# -- batches: OnlineTargets.batch equals one call per sample ------------------------------------------
@pytest.fixture(scope="module")
def lidar_source(tmp_path_factory):
    """Five synthetic samples with LiDAR files, through the tables."""
    from depthlabels.data.synth import write_synthetic_dataset

    root = write_synthetic_dataset(tmp_path_factory.mktemp("online_batch") / "root", scenes=1, samples=5, seed=6,
                                   lidar=True, sweeps=0, results=False)
    source = DatasetSource.from_tables(root, "v1.0-mini", min_points=None)
    return source, [source.points(i) for i in range(len(source))]


def _assert_same_sample(a, b, where):
    assert a.token == b.token and a.augmentation == b.augmentation, where
    for name in ("lidar2img", "boxes", "points"):
        if getattr(a, name) is None:
            assert getattr(b, name) is None, (where, name)
        else:
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=f"{where} {name}")
    for name in ("depth", "bins", "owner", "boxes2d", "valid", "box_depth", "lidar_depth", "object_lidar_depth"):
        x, y = getattr(a.targets, name), getattr(b.targets, name)
        assert (x is None) == (y is None), (where, name)
        if x is not None:
            assert x.dtype == y.dtype, (where, name)
            np.testing.assert_array_equal(x, y, err_msg=f"{where} {name}")


@pytest.mark.parametrize("rule", ["exact", "devkit"])
def test_a_batch_equals_one_call_per_sample_whatever_its_composition(lidar_source, rule):
    """Bit for bit, the LiDAR kinds included: a sample's targets do not depend on what else is in its
    batch, nor on its place in it (the fused kernel's path and devkit's per-sample path)."""
    source, points = lidar_source
    online = OnlineTargets(dl.DepthConfig(stride=16, rule=rule), POLICY, BEVAugConfig.preset("bevdet"),
                           targets=KINDS, seed=11)
    singles = {i: online(source[i], i, epoch=2, points=points[i]) for i in range(len(source))}
    for order in ([0, 1, 2, 3, 4], [4, 2, 0], [3], [1, 1, 4]):
        got = online.batch([source[i] for i in order], order, epoch=2, points=[points[i] for i in order])
        assert len(got) == len(order) and got.depth.shape[0] == len(order)
        for b, i in enumerate(order):
            _assert_same_sample(got[b], singles[i], (rule, order, b))
        np.testing.assert_array_equal(got.fg, got.owner >= 0)
    assert sum(s.targets.fg.sum() for s in singles.values()) > 100 and any(s.targets.lidar_depth.any()
                                                                         for s in singles.values())


def test_online_targets_are_object_depth_targets_of_their_own_arrays(lidar_source):
    """The exactness the training path promises: each sample's targets are object_depth_targets of the
    boxes and lidar2img it returns (bit for bit), and those are the augmentation's (the kernel's
    composition against the numpy formulas), drawn from the sample's own stream."""
    from depthlabels.augment import sample_rng

    source, points = lidar_source
    config = dl.DepthConfig(stride=16)
    online = OnlineTargets(config, POLICY, BEVAugConfig.preset("bevdet"), targets=KINDS, seed=2)
    got = online.batch(list(source.samples), range(len(source)), epoch=1, points=points)
    moved_any = False
    for i, sample in enumerate(source.samples):
        one = got[i]
        rng = sample_rng(2, i, 1)  # the stream of (seed, epoch, index): image draws first, then the BEV's
        frames = POLICY.sample_cameras([c.image_size for c in sample.cameras], rng)
        assert one.augmentation == online.augmentation(sample, i, epoch=1)
        assert one.augmentation.frames == tuple(frames) and one.augmentation.bev == BEVAugConfig.preset("bevdet").sample(rng)
        bev = one.augmentation.bev
        moved_any |= bev != BEVTransform()
        cams = bev.apply_lidar2img(np.stack([apply_image_aug(c.lidar2img, f.matrix) for c, f in zip(sample.cameras, frames)]))
        np.testing.assert_allclose(one.lidar2img, cams, rtol=1e-12, atol=1e-9)
        np.testing.assert_array_equal(one.lidar2img, one.augmentation.lidar2img(sample.lidar2img))
        np.testing.assert_allclose(one.boxes, bev.apply_boxes(sample.gt.boxes), rtol=1e-12, atol=1e-12)
        expect = dl.object_depth_targets(one.boxes, one.lidar2img, one.image_size, config,
                                         labels=sample.gt.detection_name, num_points=sample.gt.num_points,
                                         visibility=sample.gt.visibility, points=one.points, targets=KINDS)
        for name in ("depth", "bins", "owner", "boxes2d", "valid", "box_depth", "lidar_depth", "object_lidar_depth"):
            np.testing.assert_array_equal(getattr(one.targets, name), getattr(expect, name), err_msg=f"{i} {name}")
    assert moved_any


def test_batch_refusals(lidar_source):
    source, points = lidar_source
    online = OnlineTargets(dl.DepthConfig(stride=16), POLICY)
    with pytest.raises(dl.ConfigError, match="one index per sample"):
        online.batch([source[0], source[1]], [0])
    with pytest.raises(dl.ConfigError, match="at least one sample"):
        online.batch([], [])
    with pytest.raises(dl.ConfigError, match="points"):
        OnlineTargets(dl.DepthConfig(stride=16), POLICY, targets=KINDS).batch([source[0]], [0])
    fixed = OnlineTargets(dl.DepthConfig(stride=16))  # no policy: every sample keeps its own image size
    small = dataclasses.replace(source[1], cameras=tuple(dataclasses.replace(c, width=800, height=450)
                                                         for c in source[1].cameras))
    with pytest.raises(dl.DatasetError, match="different sizes"):
        fixed.batch([source[0], small], [0, 1])


def test_the_kernel_makes_the_frames_matrices_bit_for_bit():
    """augment_kernel makes each camera frame's and BEV transform's matrix from their parameters:
    the same bits as CameraFrame.matrix / BEVTransform.matrix (which the image warp and apply_* use),
    over random frames with flips, rotations and fractional crops, and random BEV transforms."""
    from depthlabels._kernels.online import bev_matrix, image_matrix
    from depthlabels.augment import BEVTransform, sample_rng
    from depthlabels.training import _frame_row

    policies = [ImageAugConfig.preset("bevdet"), ImageAugConfig.preset("petr"),
                ImageAugConfig(final_dim=(64, 176), resize_lim=(0.1, 0.13), rot_lim=(-8.0, 8.0), rand_flip=True)]
    out = np.empty((3, 3))
    seen_flip = seen_rotation = 0
    for i in range(300):
        rng = sample_rng(11, i)
        frame = policies[i % 3].sample((900, 1600), rng)
        fields = {f.name: getattr(frame, f.name) for f in dataclasses.fields(frame)}
        checked = CameraFrame(**fields)  # through __post_init__: the policy's frame is already normal
        assert checked == frame and all(type(getattr(checked, k)) is type(v) for k, v in fields.items()), frame
        if i % 7 == 0:
            frame = frame.rescaled((frame.size[0] // 2, frame.size[1] // 2))  # fractional crops
        seen_flip += frame.flip
        seen_rotation += frame.rotate_deg != 0
        image_matrix(np.array(_frame_row(frame)), out)
        np.testing.assert_array_equal(out, frame.matrix, err_msg=str(frame))
        bev = BEVTransform(rng.uniform(-22.5, 22.5), rng.uniform(0.95, 1.05), rng.random() < 0.5, rng.random() < 0.5)
        bev_matrix(np.array([bev.rotate_deg, bev.scale, bev.flip_dx, bev.flip_dy], np.float64), out)
        np.testing.assert_array_equal(out, bev.matrix, err_msg=str(bev))
    assert seen_flip > 50 and seen_rotation > 50


@pytest.mark.parametrize("policy", ["petr", "bevdet", "streampetr", "per-camera-cut"])
@pytest.mark.parametrize("bev_policy", [None, "bevdet", "petr"])
def test_the_kernel_draws_the_policies_numbers_bit_for_bit(policy, bev_policy):
    """draw_kernel (the batch path's draws) gives each sample the frames' and BEV transform's
    parameters that the Python policies draw from sample_rng(seed, index, epoch): equal rows, over
    seeds, epochs and indices at the ends of their ranges and cameras of two source sizes."""
    from depthlabels._kernels.online import draw_kernel
    from depthlabels.training import _frame_row, _policy_arrays

    image_aug = POLICY if policy == "per-camera-cut" else ImageAugConfig.preset(policy)
    bev_aug = None if bev_policy is None else BEVAugConfig.preset(bev_policy)
    sizes = [((900, 1600),) * 5 + ((600, 1200),), ((1200, 1920),) * 6]
    image, bev = _policy_arrays(image_aug, bev_aug)
    flips = moved = 0
    for seed in (0, 7, 2**64 - 1):
        online = OnlineTargets(image_aug=image_aug, bev_aug=bev_aug, seed=seed)
        for epoch in (0, 5, 2**32 - 1):
            indices = [0, 1, 2**32 - 1] + [int(i) for i in np.random.default_rng(seed % 97 + epoch % 89).integers(
                0, 2**32, 9)]
            count = len(indices)
            size_of = [sizes[b % 2] for b in range(count)]
            rows, frame_of = np.empty((count * 6, 7)), np.empty((count, 6), np.int64)
            transforms, ok = np.empty((count, 4)), np.empty(count, np.bool_)
            used = draw_kernel(np.uint64(seed), np.uint64(epoch), np.array(indices, np.uint64),
                               np.array(size_of, np.int64), image, bev, rows, frame_of, transforms, ok)
            assert ok.all() and used == (count * 6 if image_aug.per_camera else count)
            for b, index in enumerate(indices):
                aug = online._draw(size_of[b], index, epoch)
                np.testing.assert_array_equal(rows[frame_of[b]], [_frame_row(f) for f in aug.frames],
                                              err_msg=f"seed {seed} epoch {epoch} index {index}")
                t = aug.bev
                np.testing.assert_array_equal(transforms[b], [t.rotate_deg, t.scale, t.flip_dx, t.flip_dy])
                flips += sum(f.flip for f in aug.frames)
                moved += t != BEVTransform()
    assert flips > 20 and (moved > 20 or bev_aug is None)


def test_a_batch_drawn_in_the_kernel_equals_one_drawn_in_python(lidar_source, monkeypatch):
    """The batch path with its draws in draw_kernel and the one with Python's draws give the same
    bits, and its augmentations (made when asked for) are the Python ones; int64 bins are the
    config's bins widened; a resize that leaves no pixels and an index sample_rng refuses still
    raise, from the Python draw."""
    source, _ = lidar_source
    config = dl.DepthConfig(stride=8)
    online = OnlineTargets(config, POLICY, BEVAugConfig.preset("bevdet"), seed=5)
    samples, order = list(source.samples), list(range(len(source)))[::-1]
    fast = online.batch([samples[i] for i in order], order, epoch=3, bins_dtype=np.int64)
    with monkeypatch.context() as m:
        m.setattr(OnlineTargets, "_draw_in_kernel", lambda *a: None)
        slow = online.batch([samples[i] for i in order], order, epoch=3)
    assert isinstance(slow._augmentations, tuple) and not isinstance(fast._augmentations, tuple)  # drawn when read
    online.seed, online.bev_aug = 99, None  # changed after the batch: its augmentations are still its own
    assert type(fast.augmentations) is tuple and fast.augmentations == slow.augmentations
    online.seed, online.bev_aug = 5, BEVAugConfig.preset("bevdet")
    for name in ("lidar2img", "boxes", "bev", "depth", "owner"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name), err_msg=name)
    assert fast.bins.dtype == np.int64 and slow.bins.dtype == config.bins_dtype
    np.testing.assert_array_equal(fast.bins, slow.bins.astype(np.int64))
    assert fast.fg.sum() > 50
    for image_aug, bev_aug in ((ImageAugConfig.preset("petr"), None), (POLICY, BEVAugConfig.preset("petr"))):
        online.image_aug, online.bev_aug = image_aug, bev_aug  # policies set after a batch: the next uses them
        fast = online.batch(samples[:3], [0, 1, 2], epoch=1)
        with monkeypatch.context() as m:
            m.setattr(OnlineTargets, "_draw_in_kernel", lambda *a: None)
            slow = online.batch(samples[:3], [0, 1, 2], epoch=1)
        assert fast.image_size == image_aug.final_dim
        for name in ("lidar2img", "boxes", "bev", "depth", "bins"):
            np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name), err_msg=f"{image_aug} {name}")
    empty = OnlineTargets(config, ImageAugConfig(final_dim=(4, 4), resize_lim=(1e-6, 1e-6)))
    with pytest.raises(dl.ConfigError, match="leaves no pixels"):
        empty.batch(samples[:2], [0, 1])
    tiny_camera = dataclasses.replace(samples[0], cameras=(samples[0].cameras[0], dataclasses.replace(
        samples[0].cameras[1], width=1, height=1)) + samples[0].cameras[2:])
    shared = OnlineTargets(config, ImageAugConfig.preset("petr"))  # one draw for every camera
    with pytest.raises(dl.ConfigError, match="resized_size"):  # the first camera's resize leaves it none
        shared.batch([tiny_camera], [0])
    no_cameras = dataclasses.replace(samples[0], cameras=())
    with monkeypatch.context() as m:
        m.setattr(OnlineTargets, "_draw_in_kernel", lambda *a: None)
        expect = shared.batch([no_cameras], [0])
    assert shared.batch([no_cameras], [0]).image_size == expect.image_size
    with pytest.raises(dl.ConfigError, match="index < 2\\*\\*32"):
        online.batch(samples[:1], [2**32])
