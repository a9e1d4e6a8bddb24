"""precompute on a synthetic dataroot: the store holds every sample's targets; processes and Dask agree."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import depthlabels as dl
from depthlabels.data import DETECTION_CLASSES, NuScenesTables, load_sample
from depthlabels.data.points import load_points
from depthlabels.precompute import parse_targets, precompute
from tests.store.conftest import (CONFIG, IMAGE_SIZE, SHARD_SIZE, TARGETS, VERSION, assert_same_arrays,
                                  store_arrays)

ALL_TARGETS = ("objects", "lidar", "object-lidar")
# 900x1600 → 90x176: resize = max(90/900, 176/1600) = 0.11 → 99x176, keep the bottom 90 rows: crop (0, 9)
RESIZE, CROP = 0.11, (0, 9)


def reference_rows(targets, labels):
    rows = []
    for cam in range(targets.valid.shape[0]):
        for box in range(targets.valid.shape[1]):
            if targets.valid[cam, box]:
                rows.append([cam, box, labels[box], *targets.boxes2d[cam, box], targets.box_depth[cam, box]])
    return np.array(rows, dtype=np.float32).reshape(-1, 8)


def test_parse_targets():
    assert parse_targets("lidar") == ("objects", "lidar")
    assert parse_targets("object-lidar,objects, lidar") == ALL_TARGETS
    with pytest.raises(dl.ConfigError, match="unknown kind"):
        parse_targets("objects,depth")


def test_store_holds_every_samples_targets(serial_store, synth_root):
    """Each sample, rebuilt here from the reader, the augmentation matrix and object_depth_targets."""
    tables = NuScenesTables(synth_root, VERSION)
    store = dl.open_targets(serial_store, expect_config=CONFIG)
    tokens = tables.sample_tokens()
    assert store.sample_tokens == tuple(tokens) and store.done.all()
    assert store.cameras == tables.channels() and store.image_size == IMAGE_SIZE
    assert store.output_shape == (12, 22) and store.targets == ALL_TARGETS
    assert store.attrs["image"]["cameras"]["CAM_FRONT"]["crop"] == list(CROP)
    aug = dl.compose_aug(dl.aug_resize(RESIZE), dl.aug_crop(*CROP))
    painted = 0
    for i, token in enumerate(tokens):
        sample = load_sample(tables, token, min_points=None)
        gt = sample.gt
        t = dl.object_depth_targets(
            gt.boxes, dl.apply_image_aug(sample.lidar2img, aug), IMAGE_SIZE, CONFIG,
            labels=gt.detection_name, num_points=gt.num_lidar_pts + gt.num_radar_pts, visibility=gt.visibility,
            points=load_points(sample.lidar.filename), targets=ALL_TARGETS,
        )
        got = store[token]
        for name in ("depth", "lidar_depth", "object_lidar_depth"):
            assert np.array_equal(got[name], getattr(t, name).astype(np.float16).astype(np.float32)), (token, name)
        assert np.array_equal(got["bins"], t.bins)
        labels = [DETECTION_CLASSES.index(n) for n in gt.detection_name]
        ref = reference_rows(t, labels)
        table = store.boxes(i)
        assert np.array_equal(np.c_[table["camera"], table["box_index"]], ref[:, :2].astype(int))
        assert table["name"].tolist() == [str(gt.detection_name[int(b)]) for b in ref[:, 1]]
        assert np.array_equal(table["uv"], ref[:, 3:7]) and np.array_equal(table["depth"], ref[:, 7])
        painted += len(ref)
        assert (got["depth"] > 0).any() and (got["lidar_depth"] > 0).any()
    assert painted > 10 * len(tokens)


def test_image_size_moves_boxes_as_the_pixels_move(serial_store, synth_root):
    """Boxes inside both canvases: stored uv = 0.11 * (source-frame uv) - crop (no aug matrix involved)."""
    tables = NuScenesTables(synth_root, VERSION)
    store = dl.open_targets(serial_store)
    h, w = IMAGE_SIZE
    compared = 0
    for i, token in enumerate(store.sample_tokens):
        sample = load_sample(tables, token, min_points=None)
        source = dl.boxes_2d(sample.gt.boxes, sample.lidar2img, (900, 1600), CONFIG)
        table = store.boxes(i)
        for cam, box, uv in zip(table["camera"], table["box_index"], table["uv"]):
            src = source.uv[cam, box]
            mapped = src * RESIZE - np.array([CROP[0], CROP[1], CROP[0], CROP[1]])
            inside_source = src[0] > 0 and src[1] > 0 and src[2] < 1600 and src[3] < 900
            inside_target = mapped[0] > 0 and mapped[1] > 0 and mapped[2] < w and mapped[3] < h
            if inside_source and inside_target:
                assert np.allclose(uv, mapped, atol=1e-3), (token, cam, box)
                compared += 1
    assert compared >= 5


def test_progress_and_summary(synth_root, tmp_path):
    calls = []
    summary = precompute(synth_root, VERSION, tmp_path / "p.zarr", split="val", config=CONFIG,
                         image_size=IMAGE_SIZE, shard_size=1, workers=1, progress=lambda done, todo: calls.append((done, todo)))
    n = len(NuScenesTables(synth_root, VERSION).sample_tokens("val"))
    assert 0 < n < 6
    assert calls == [(k, n) for k in range(n + 1)]
    assert (summary.total, summary.written, summary.skipped, summary.resumed) == (n, n, 0, False)
    assert summary.bytes_total == sum(f.stat().st_size for f in (tmp_path / "p.zarr").rglob("*") if f.is_file())
    assert 0 < summary.bytes_per_sample < summary.bytes_total
    again = precompute(synth_root, VERSION, tmp_path / "p.zarr", split="val", config=CONFIG,
                       image_size=IMAGE_SIZE)
    assert (again.written, again.skipped, again.resumed) == (0, n, True)
    assert dl.open_targets(tmp_path / "p.zarr").attrs["dataset"]["split"] == "val"


def test_two_worker_processes_equal_serial(serial_store, synth_root, tmp_path):
    out = tmp_path / "pool.zarr"
    summary = precompute(synth_root, VERSION, out, config=CONFIG, image_size=IMAGE_SIZE, targets=TARGETS,
                         workers=2, shard_size=SHARD_SIZE)
    assert summary.written == 6
    assert_same_arrays(serial_store, out)


def test_dask_local_cluster_equals_serial(serial_store, synth_root, tmp_path):
    import distributed  # the test extra has it: never skipped
    out = tmp_path / "dask.zarr"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        summary = precompute(synth_root, VERSION, out, config=CONFIG, image_size=IMAGE_SIZE, targets=TARGETS,
                             dask_scheduler=cluster.scheduler_address, shard_size=SHARD_SIZE)
    assert summary.written == 6
    assert_same_arrays(serial_store, out)


def test_lidar_targets_need_the_lidar_files(tmp_path):
    from depthlabels.data.synth import write_synthetic_dataset

    root = write_synthetic_dataset(tmp_path / "nolidar", scenes=1, samples=2, seed=2, results=False, sweeps=0)
    with pytest.raises(dl.DatasetError, match=r"sample '[0-9a-f]+'.*LIDAR_TOP.*\.pcd\.bin: LiDAR file not found"):
        precompute(root, VERSION, tmp_path / "s.zarr", config=CONFIG, image_size=IMAGE_SIZE, targets="lidar")
    with pytest.raises(dl.DatasetError, match=r"LIDAR_TOP.*LiDAR file not found"):  # raised in a worker process
        precompute(root, VERSION, tmp_path / "w.zarr", config=CONFIG, image_size=IMAGE_SIZE, targets="lidar",
                   workers=2, shard_size=1)
    assert not dl.open_targets(tmp_path / "w.zarr").done.any()
    summary = precompute(root, VERSION, tmp_path / "o.zarr", config=CONFIG, image_size=IMAGE_SIZE)
    assert summary.written == 2  # object targets need no sensor file


def test_cameras_of_different_sizes_need_an_image_size(tmp_path):
    from depthlabels.data.synth import synthetic_tables, write_tables

    data = synthetic_tables(scenes=1, samples=2, seed=4)
    back = {s["token"] for s in data.tables["sensor"] if s["channel"] == "CAM_BACK"}
    calib = {c["token"] for c in data.tables["calibrated_sensor"] if c["sensor_token"] in back}
    for record in data.tables["sample_data"]:
        if record["calibrated_sensor_token"] in calib:
            record["width"], record["height"] = 1920, 1080
    root = tmp_path / "mixed"
    write_tables(root, data)
    with pytest.raises(dl.DatasetError, match="cameras of different sizes.*--image-size"):
        precompute(root, VERSION, tmp_path / "a.zarr", config=CONFIG)
    precompute(root, VERSION, tmp_path / "b.zarr", config=CONFIG, image_size=IMAGE_SIZE)
    store = dl.open_targets(tmp_path / "b.zarr")
    cams = store.attrs["image"]["cameras"]
    assert cams["CAM_BACK"]["source_size"] == [1080, 1920] and cams["CAM_FRONT"]["source_size"] == [900, 1600]
    assert cams["CAM_BACK"]["resize"] == pytest.approx(max(90 / 1080, 176 / 1920))
    assert store.done.all()


def test_bad_arguments(synth_root, tmp_path):
    with pytest.raises(dl.ConfigError, match="workers"):
        precompute(synth_root, VERSION, tmp_path / "x.zarr", workers=0)
    with pytest.raises(dl.ConfigError, match="one of them"):
        precompute(synth_root, VERSION, tmp_path / "x.zarr", workers=2, dask_scheduler="tcp://127.0.0.1:1")
    with pytest.raises(dl.DatasetError, match="v9.9"):
        precompute(synth_root, "v9.9", tmp_path / "x.zarr")
    assert not (tmp_path / "x.zarr").exists()


def test_store_arrays_helper_sees_every_array(serial_store):
    names = sorted(store_arrays(serial_store))
    assert names == ["bins", "boxes2d", "boxes3d", "cameras", "depth", "done", "lidar_depth", "lidar_pose",
                     "object_lidar_depth", "points", "points_box", "sample_info", "sample_token"]
    attrs = json.loads((Path(serial_store) / "zarr.json").read_text())["attributes"]
    assert attrs["targets"] == list(ALL_TARGETS)


def test_geometry_is_the_readers_sample(serial_store, synth_root):
    """Training code gets the tables' cameras, poses and boxes from the store alone."""
    tables = NuScenesTables(synth_root, VERSION)
    store = dl.open_targets(serial_store)
    for i, token in enumerate(store.sample_tokens):
        sample = load_sample(tables, token, min_points=None)
        g = store.geometry(token)
        gt = sample.gt
        assert g.index == i and g.timestamp == sample.timestamp
        assert np.array_equal(g.lidar2img, sample.lidar2img)
        assert np.array_equal(g.lidar2cam, np.stack([c.lidar2cam for c in sample.cameras]))
        assert np.allclose(g.intrinsic, np.stack([c.intrinsic for c in sample.cameras]), atol=1e-9)
        assert np.array_equal(g.image_sizes, sample.image_sizes)
        assert np.array_equal(g.lidar2ego, sample.lidar.lidar2ego) and np.array_equal(g.ego2global, sample.lidar.ego2global)
        assert np.array_equal(g.boxes, gt.boxes) and np.array_equal(g.velocity, gt.velocity, equal_nan=True)
        assert g.names.tolist() == gt.detection_name.tolist() and g.visibility.tolist() == gt.visibility.tolist()
        assert np.array_equal(g.num_lidar_pts, gt.num_lidar_pts) and np.array_equal(g.num_radar_pts, gt.num_radar_pts)
        assert np.array_equal(g.labels, [DETECTION_CLASSES.index(n) for n in gt.detection_name])


def test_online_targets_from_the_geometry_equal_the_stored_maps(serial_store):
    """geometry(i) + the store's own frame reproduces precompute's maps and box rows exactly."""
    store = dl.open_targets(serial_store)
    for i in range(len(store)):
        g = store.geometry(i)
        t = dl.object_depth_targets(g.boxes, dl.apply_image_aug(g.lidar2img, g.store_aug), store.image_size,
                                    store.config, labels=g.names, num_points=g.num_points, visibility=g.visibility)
        stored = store[i]
        assert np.array_equal(stored["depth"], t.depth.astype(np.float16).astype(np.float32))
        assert np.array_equal(stored["bins"], t.bins)
        cam, box = np.nonzero(t.valid)
        rows = store.boxes(i)
        assert np.array_equal(rows["camera"], cam) and np.array_equal(rows["box_index"], box)


def test_projected_points_reproduce_the_lidar_maps(serial_store):
    """The uint16 points (1/32 px, 1/1024 m) give the stored lidar_depth maps for the store's frame."""
    store = dl.open_targets(serial_store)
    h_out, w_out, cell_h, cell_w = store.config.output_shape(store.image_size)
    agree = total = 0
    for i in range(len(store)):
        pts, aug = store.lidar_points(i), store.geometry(i).store_aug
        expect = store[i]["lidar_depth"]
        got = np.zeros_like(expect)
        for c in range(len(store.cameras)):
            sel = pts["camera"] == c
            uv = np.c_[pts["uv"][sel], np.ones(sel.sum())] @ aug[c].T
            d = pts["depth"][sel]
            ok = (uv[:, 0] >= 0) & (uv[:, 0] < store.image_size[1]) & (uv[:, 1] >= 0) & (uv[:, 1] < store.image_size[0])
            ok &= d < store.config.depth_max
            rows = np.minimum((uv[ok, 1] // cell_h).astype(int), h_out - 1)
            cols = np.minimum((uv[ok, 0] // cell_w).astype(int), w_out - 1)
            cell = np.full((h_out, w_out), np.inf, np.float32)
            np.minimum.at(cell, (rows, cols), d[ok])
            got[c] = np.where(np.isfinite(cell), cell, 0)
        seen = (expect > 0) | (got > 0)
        close = np.abs(got.astype(np.float16).astype(np.float32) - expect) <= 0.05
        agree += int((close & seen).sum())
        total += int(seen.sum())
    assert total > 100 and agree / total > 0.98, (agree, total)


def test_a_rerun_recomputes_exactly_the_unfinished_and_damaged_shards(synth_root, tmp_path, monkeypatch):
    import depthlabels.precompute as pre

    out = tmp_path / "r.zarr"
    computed: list[int] = []
    monkeypatch.setattr(pre, "_ON_COMPUTE", computed.append)
    args = dict(config=CONFIG, image_size=IMAGE_SIZE, targets="objects", shard_size=SHARD_SIZE, workers=1)
    precompute(synth_root, VERSION, out, **args)
    assert computed == [0, 1, 2, 3, 4, 5]
    computed.clear()
    again = precompute(synth_root, VERSION, out, **args)
    assert computed == [] and (again.written, again.skipped) == (0, 6)
    (out / "done" / "c" / "1").unlink()  # shard 1 (samples 2, 3) unfinished
    depth = out / "depth" / "c" / "2" / "0" / "0" / "0"  # shard 2 (samples 4, 5) damaged
    data = bytearray(depth.read_bytes())
    data[4] ^= 1
    depth.write_bytes(bytes(data))
    repaired = precompute(synth_root, VERSION, out, **args)
    assert computed == [2, 3, 4, 5] and repaired.repaired == 1 and (repaired.written, repaired.skipped) == (4, 2)
    assert dl.open_targets(out).verify() == {}


def test_workers_are_capped_by_cores_and_work_units(synth_root, tmp_path, caplog):
    from depthlabels._workers import available_cores, resolve_workers

    cores = available_cores()
    assert resolve_workers("auto", 3) == (min(cores, 3), None)
    count, note = resolve_workers(100000, 3)
    assert count == min(cores, 3) and "100000 requested" in note and f"using {count}" in note
    assert resolve_workers(1, 3) == (1, None)
    with caplog.at_level("WARNING"):
        summary = precompute(synth_root, VERSION, tmp_path / "c.zarr", config=CONFIG, image_size=IMAGE_SIZE,
                             workers=100000)  # 6 samples, one shard: one work unit
    assert summary.workers == 1 and "workers: 100000 requested, using 1" in caplog.text


def test_no_maps_keeps_the_geometry_and_box_rows(serial_store, synth_root, tmp_path):
    out = tmp_path / "g.zarr"
    precompute(synth_root, VERSION, out, config=CONFIG, image_size=IMAGE_SIZE, targets=TARGETS, maps=False,
               shard_size=SHARD_SIZE, workers=1)
    names = sorted(store_arrays(out))
    assert not {"depth", "bins", "lidar_depth", "object_lidar_depth"} & set(names)
    full, lean = dl.open_targets(serial_store), dl.open_targets(out)
    with pytest.raises(dl.StoreError, match="--no-maps"):
        lean[0]
    for i in range(len(full)):
        assert np.array_equal(full.geometry(i).boxes, lean.geometry(i).boxes)
        assert np.array_equal(full.boxes(i)["uv"], lean.boxes(i)["uv"])
        assert np.array_equal(full.lidar_points(i)["uv"], lean.lidar_points(i)["uv"])
    on_disk = {p.name: sum(f.stat().st_size for f in p.rglob("*") if f.is_file()) for p in (serial_store, out)}
    assert on_disk[out.name] < on_disk[serial_store.name]


def test_an_info_pkl_gives_the_tables_store(tmp_path):
    """precompute --info: the samples of a pkl (its order) hold what the tables' store holds."""
    from depthlabels.data.synth import info_pkl_path, write_synthetic_dataset

    root = write_synthetic_dataset(tmp_path / "root", scenes=2, samples=3, seed=5, lidar=True, results=False,
                                   sweeps=0, infos=True)
    args = dict(config=CONFIG, image_size=IMAGE_SIZE, targets="objects,lidar", workers=1)
    precompute(root, VERSION, tmp_path / "tables.zarr", split="val", **args)
    pkl = info_pkl_path(root, "val", "v2")
    summary = precompute(root, None, tmp_path / "info.zarr", info=pkl, **args)
    tables, info = dl.open_targets(tmp_path / "tables.zarr"), dl.open_targets(tmp_path / "info.zarr")
    assert summary.written == len(info) == len(tables) > 0 and info.attrs["dataset"]["info"] == str(pkl.resolve())
    assert sorted(info.sample_tokens) == sorted(tables.sample_tokens) and info.cameras == tables.cameras
    for token in info.sample_tokens:
        a, b = tables[token], info[token]
        assert all(np.array_equal(a[k], b[k]) for k in a), token
        ga, gb = tables.geometry(token), info.geometry(token)
        assert np.allclose(ga.boxes, gb.boxes) and ga.names.tolist() == gb.names.tolist()
        assert np.allclose(ga.lidar2img, gb.lidar2img)
        assert np.array_equal(tables.boxes(token)["box_index"], info.boxes(token)["box_index"])
    with pytest.raises(dl.ConfigError, match="split"):
        precompute(root, None, tmp_path / "x.zarr", info=pkl, split="val", **args)
