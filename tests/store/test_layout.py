"""The format-2 layout, writer and reader on synthetic records (no dataset)."""

from __future__ import annotations

import json
import multiprocessing
import pickle
from pathlib import Path

import numpy as np
import pytest

from depthlabels import ConfigError, DepthConfig, StoreError, open_targets
from depthlabels.store import (BOX_COLUMNS, FORMAT_VERSION, ShardWriter, StoreSpec, box_rows, create_store,
                               summarize_store)
from tests.store._fake import CAMERAS, NAMES, fake_record, make_spec

N = 5


def write_shards(path: Path, spec: StoreSpec, shards, seed: int = 0) -> dict:
    """Write whole shards of fake records; returns {index: record}."""
    rng = np.random.default_rng(seed)
    written = {}
    for shard in shards:
        writer = ShardWriter(path, spec, N, shard)
        for i in range(writer.lo, writer.hi):
            written[i] = fake_record(rng, spec, n_boxes=int(rng.integers(0, 7)))
            writer.add(i, written[i])
        writer.commit()
    return written


@pytest.fixture()
def filled(tmp_path: Path):
    """A 5-sample store, shards of 2: shards 0 and 2 written (samples 0, 1, 4), shard 1 not."""
    spec = make_spec()
    tokens = [f"tok{i}" for i in range(N)]
    path = tmp_path / "t.zarr"
    state = create_store(path, spec, tokens)
    assert not state.resumed and not state.done.any() and state.todo_shards.tolist() == [0, 1, 2]
    return path, spec, tokens, write_shards(path, spec, (0, 2))


def test_box_rows_matches_a_loop():
    rng = np.random.default_rng(1)
    for n in (0, 1, 7):
        uv, valid = rng.uniform(0, 64, (3, n, 4)), rng.random((3, n)) < 0.5
        depth, labels = rng.uniform(1, 60, (3, n)), rng.integers(0, 3, n)
        expect = [[c, b, labels[b], *uv[c, b], depth[c, b]] for c in range(3) for b in range(n) if valid[c, b]]
        assert np.array_equal(box_rows(uv, valid, depth, labels),
                              np.array(expect, dtype=np.float32).reshape(-1, len(BOX_COLUMNS)))


def test_round_trip(filled):
    path, spec, tokens, written = filled
    store = open_targets(path)
    assert store.sample_tokens == tuple(tokens) and len(store) == N
    assert store.cameras == CAMERAS and store.config == spec.config and store.targets == ("objects", "lidar")
    assert store.done.tolist() == [True, True, False, False, True]
    for i, rec in written.items():
        got = store[tokens[i]]
        assert sorted(got) == ["bins", "depth", "lidar_depth"]
        assert got["depth"].dtype == np.float32 and got["bins"].dtype == np.uint8
        for name in ("depth", "lidar_depth"):  # float16 storage: exactly the float16 rounding
            assert np.array_equal(got[name], rec.maps[name].astype(np.float16).astype(np.float32))
        assert np.array_equal(got["bins"], rec.maps["bins"])
        rows = store.boxes(i)
        assert np.array_equal(rows["camera"], rec.boxes2d[:, 0].astype(int))
        assert np.array_equal(rows["uv"], rec.boxes2d[:, 3:7]) and np.array_equal(rows["depth"], rec.boxes2d[:, 7])
        labels = rec.box_fields[:, 0]
        assert rows["name"].tolist() == [NAMES[int(k)] if k >= 0 else "" for k in rec.boxes2d[:, 2]]
        g = store.geometry(i)
        assert g.token == tokens[i] and g.timestamp == rec.timestamp
        assert np.array_equal(g.boxes, rec.boxes3d[:, :7]) and np.array_equal(g.velocity, rec.boxes3d[:, 7:])
        assert np.array_equal(g.labels, labels) and g.names.tolist() == [NAMES[k] if k >= 0 else "" for k in labels]
        assert np.array_equal(g.num_lidar_pts, rec.box_fields[:, 1]) and np.array_equal(g.num_radar_pts, rec.box_fields[:, 2])
        assert g.visibility.tolist() == ["" if v == 0 else str(v) for v in rec.box_fields[:, 3]]
        assert np.array_equal(g.lidar2img, rec.lidar2img) and np.array_equal(g.lidar2cam, rec.lidar2cam)
        assert np.allclose(g.intrinsic, rec.lidar2img[:, :3, :3] @ np.linalg.inv(rec.lidar2cam[:, :3, :3]))
        assert np.array_equal(g.ego2global, rec.lidar_pose[1]) and np.array_equal(g.store_aug, np.tile(np.eye(3), (3, 1, 1)))
        pts = store.lidar_points(i)
        assert np.array_equal(pts["counts"], rec.point_counts)
        assert np.array_equal(pts["uv"], rec.points[:, :2] / np.float32(spec.points_uv_scale))
        assert np.array_equal(pts["depth"], rec.points[:, 2] / np.float32(spec.points_depth_scale))
        assert np.array_equal(pts["camera"], np.repeat(np.arange(3), rec.point_counts))
    flat = store.box_table()
    assert len(flat["sample"]) == sum(len(r.boxes2d) for r in written.values())
    assert store.verify() == {}


def test_zarr_reads_what_we_write(filled):
    """The files are plain zarr v3 sharded arrays: zarr-python decodes the same values."""
    import zarr

    path, spec, tokens, written = filled
    group = zarr.open_group(str(path), mode="r")
    assert group["sample_token"][:].tolist() == tokens
    assert group["done"][:].tolist() == [True, True, False, False, True]
    for i, rec in written.items():
        assert np.array_equal(group["depth"][i], rec.maps["depth"].astype(np.float16))
        info = group["sample_info"][i]
        columns = json.loads((path / "zarr.json").read_text())["attributes"]["info_columns"]
        at = {name: info[k] for k, name in enumerate(columns)}
        assert at["timestamp"] == rec.timestamp and (at["height_1"], at["width_1"]) == tuple(rec.camera_size[1])
        s3, s2, sp = at["boxes3d_start"], at["boxes2d_start"], at["points_start"]
        expect3d = np.c_[rec.boxes3d, rec.box_fields]
        assert np.array_equal(group["boxes3d"][s3:s3 + at["boxes3d_count"]], expect3d, equal_nan=True)
        assert np.array_equal(group["boxes2d"][s2:s2 + at["boxes2d_count"]], rec.boxes2d)
        counts = [at[f"points_count_{c}"] for c in range(len(CAMERAS))]
        assert counts == rec.point_counts.tolist()
        assert np.array_equal(group["points"][sp:sp + sum(counts)], rec.points)
        assert np.array_equal(group["points_box"][sp:sp + sum(counts)], rec.point_boxes)  # aligned with points
        assert np.array_equal(group["cameras"][i], np.stack([rec.lidar2img, rec.lidar2cam], axis=1))


def test_one_file_per_shard_and_array(filled):
    path, spec, _, _ = filled
    meta = json.loads((path / "depth" / "zarr.json").read_text())
    c, (h, w) = len(CAMERAS), spec.output_shape
    assert meta["shape"] == [N, c, h, w] and meta["chunk_grid"]["configuration"]["chunk_shape"] == [2, c, h, w]
    shard = meta["codecs"][0]
    assert shard["name"] == "sharding_indexed" and shard["configuration"]["chunk_shape"] == [1, c, h, w]
    assert [codec["name"] for codec in shard["configuration"]["codecs"]] == ["bytes", "blosc", "crc32c"]
    assert [codec["name"] for codec in shard["configuration"]["index_codecs"]] == ["bytes", "crc32c"]
    attrs = json.loads((path / "zarr.json").read_text())["attributes"]
    assert attrs["format_version"] == FORMAT_VERSION == 2 and attrs["shard_size"] == 2 and attrs["num_samples"] == N
    assert attrs["config"] == spec.config.to_dict() and attrs["box_columns"] == list(BOX_COLUMNS)
    for array in ("depth", "bins", "lidar_depth", "boxes3d", "boxes2d", "points", "points_box", "cameras", "lidar_pose",
                  "sample_info", "done"):
        files = sorted(p.relative_to(path / array / "c").parts[0] for p in (path / array / "c").rglob("*") if p.is_file())
        assert files == ["0", "2"], array  # one file per written shard, none for the unwritten one
    assert not list(path.rglob("*.partial"))


def test_not_done_and_unknown_samples(filled):
    store = open_targets(filled[0])
    with pytest.raises(StoreError, match=r"'tok2' \(index 2\) is not done"):
        store["tok2"]
    with pytest.raises(StoreError, match="tok3"):
        store.geometry(3)
    with pytest.raises(StoreError, match="no sample with token 'nope'"):
        store["nope"]
    with pytest.raises(IndexError, match="out of range"):
        store[5]
    assert store.index(-1) == 4


def test_writer_rejects_bad_input(filled):
    path, spec, _, _ = filled
    rng = np.random.default_rng(3)
    writer = ShardWriter(path, spec, N, 1)
    rec = fake_record(rng, spec)
    with pytest.raises(StoreError, match="sample 3 given, sample 2 expected"):
        writer.add(3, rec)
    with pytest.raises(StoreError, match="missing target array"):
        writer.add(2, fake_record(rng, make_spec(targets=("objects",))))
    import dataclasses

    with pytest.raises(StoreError, match="shape"):
        writer.add(2, dataclasses.replace(rec, maps={**rec.maps, "depth": rec.maps["depth"][:, :-1]}))
    with pytest.raises(StoreError, match="needs more than the shard's 256 rows"):
        writer.add(2, dataclasses.replace(rec, boxes3d=np.zeros((257, 9)), box_fields=np.zeros((257, 4), int)))
    writer.abort()
    assert not open_targets(path).done[2:4].any() and not list(path.rglob("*.partial"))


def test_int16_bins_with_many_bins(tmp_path):
    spec = make_spec(DepthConfig(stride=8, num_bins=300), targets=("objects",), shard_size=1)
    create_store(tmp_path / "s.zarr", spec, ["a"])
    rec = fake_record(np.random.default_rng(2), spec)
    writer = ShardWriter(tmp_path / "s.zarr", spec, 1, 0)
    import dataclasses

    writer.add(0, dataclasses.replace(rec, maps={**rec.maps, "bins": np.full(rec.maps["depth"].shape, 299, np.int16)}))
    writer.commit()
    got = open_targets(tmp_path / "s.zarr")["a"]["bins"]
    assert got.dtype == np.int16 and (got == 299).all()


def test_no_maps_store_holds_geometry_only(tmp_path):
    spec = make_spec(maps=False, shard_size=5)
    path = tmp_path / "g.zarr"
    create_store(path, spec, [f"t{i}" for i in range(N)])
    written = write_shards(path, spec, (0,))
    assert not (path / "depth").exists() and not (path / "bins").exists()
    store = open_targets(path)
    with pytest.raises(StoreError, match="--no-maps"):
        store[0]
    assert np.array_equal(store.geometry(3).boxes, written[3].boxes3d[:, :7])


def test_resume_keeps_done_and_removes_leftovers(filled):
    path, spec, tokens, _ = filled
    orphan = path / "depth" / "c" / "1" / "0" / "0" / "0.deadbeef.partial"
    orphan.parent.mkdir(parents=True, exist_ok=True)
    orphan.write_bytes(b"half a shard")
    deleting = path.with_name(path.name + ".deleting-0123abcd")
    creating = path.with_name(path.name + ".creating-0123abcd")
    for leftover in (deleting, creating):
        (leftover / "x").mkdir(parents=True)
    state = create_store(path, spec, tokens)
    assert state.resumed and state.done.tolist() == [True, True, False, False, True]
    assert state.todo_shards.tolist() == [1] and state.damaged == {}
    assert not orphan.exists() and not deleting.exists() and not creating.exists()


def test_other_config_is_refused_naming_the_fields(filled):
    path, spec, tokens, _ = filled
    other = make_spec(DepthConfig(stride=4, num_bins=80))
    with pytest.raises(StoreError) as err:
        create_store(path, other, tokens)
    msg = str(err.value)
    assert str(path) in msg and "--overwrite" in msg
    assert "config.stride: 8 in the store, 4 requested" in msg and "config.num_bins: 64 in the store, 80 requested" in msg
    assert "output_shape" in msg and "config.mode" not in msg
    with pytest.raises(StoreError, match="shard_size: 2 in the store, 3 requested"):
        create_store(path, make_spec(shard_size=3), tokens)
    assert open_targets(path).done.sum() == 3  # untouched
    state = create_store(path, other, tokens, overwrite=True)
    assert not state.resumed and open_targets(path).config.stride == 4 and not open_targets(path).done.any()
    assert not list(path.parent.glob("*.deleting-*"))


def test_other_samples_are_refused(filled):
    path, spec, tokens, _ = filled
    with pytest.raises(StoreError, match=r"sample_token\[1\]: 'tok1' in the store, 'other' requested"):
        create_store(path, spec, ["tok0", "other", "tok2", "tok3", "tok4"])
    with pytest.raises(StoreError, match="5 samples in the store, 2 requested"):
        create_store(path, spec, tokens[:2])
    import dataclasses

    moved = dataclasses.replace(spec, dataset={"version": "v-test", "split": "val", "dataroot": "/elsewhere"})
    assert create_store(path, moved, tokens).resumed  # the dataroot is informative only


def test_foreign_paths_are_never_deleted(tmp_path):
    spec = make_spec()
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "keep.txt").write_text("mine")
    with pytest.raises(StoreError, match="not a zarr store"):
        create_store(tmp_path / "notes", spec, ["a"], overwrite=True)
    assert (tmp_path / "notes" / "keep.txt").read_text() == "mine"
    (tmp_path / "file.zarr").write_text("x")
    with pytest.raises(StoreError, match="not a directory"):
        create_store(tmp_path / "file.zarr", spec, ["a"], overwrite=True)
    import zarr

    zarr.open_group(str(tmp_path / "other.zarr"), mode="w").attrs["x"] = 1
    with pytest.raises(StoreError, match="not a depthlabels target store"):
        create_store(tmp_path / "other.zarr", spec, ["a"], overwrite=True)
    with pytest.raises(StoreError, match="not a depthlabels target store"):
        open_targets(tmp_path / "other.zarr")
    with pytest.raises(StoreError, match="no such target store"):
        open_targets(tmp_path / "missing.zarr")
    with pytest.raises(StoreError, match="duplicate sample tokens"):
        create_store(tmp_path / "dup.zarr", spec, ["a", "a"])
    (tmp_path / "empty").mkdir()
    assert not create_store(tmp_path / "empty", spec, ["a"]).resumed  # an empty folder is fine


def _edit_attrs(path: Path, **changes) -> None:
    meta = json.loads((path / "zarr.json").read_text())
    meta["attributes"].update(changes)
    (path / "zarr.json").write_text(json.dumps(meta))


def test_format_1_and_newer_formats_are_refused(filled):
    path, spec, tokens, _ = filled
    _edit_attrs(path, format_version=1)
    with pytest.raises(StoreError, match="format-1 target store.*rebuild it with `depthlabels precompute`.*--overwrite"):
        open_targets(path)
    with pytest.raises(StoreError, match="format_version: 1 in the store, 2 requested"):
        create_store(path, spec, tokens)
    _edit_attrs(path, format_version=FORMAT_VERSION + 1)
    with pytest.raises(StoreError, match="newer than this depthlabels"):
        open_targets(path)
    _edit_attrs(path, format_version=1)
    assert not create_store(path, spec, tokens, overwrite=True).resumed  # --overwrite rebuilds it


@pytest.mark.parametrize(("attribute", "value"), [
    ("config", {**DepthConfig(stride=8).to_dict(), "depth_max": 50.0}),
    ("cameras", ["CAM_A", "CAM_C", "CAM_B"]),
    ("output_shape", [6, 9]),
    ("shard_size", 3),
    ("box_names", ["car", "truck", "barrier"]),
    ("image", {"size": [40, 64], "resize": 2.0}),
])
def test_edited_attributes_are_refused_by_name(filled, attribute, value):
    path, spec, tokens, _ = filled
    _edit_attrs(path, **{attribute: value})
    with pytest.raises(StoreError, match=rf"attribute\(s\) \['{attribute}'\] no longer match"):
        open_targets(path)
    with pytest.raises(StoreError):  # never resumed either
        create_store(path, make_spec(), tokens)


def test_array_metadata_must_agree_with_the_attributes(filled):
    path = filled[0]
    meta = json.loads((path / "bins" / "zarr.json").read_text())
    meta["shape"][0] = 4
    (path / "bins" / "zarr.json").write_text(json.dumps(meta))
    with pytest.raises(StoreError, match=r"array 'bins' has shape \[4, "):
        open_targets(path)


def test_expect_config(filled):
    path, spec, _, _ = filled
    assert open_targets(path, expect_config=spec.config).config == spec.config
    assert open_targets(path, expect_config=spec.config.to_dict()).config == spec.config
    assert open_targets(path, expect_config=spec.config.hash()).config == spec.config
    with pytest.raises(StoreError, match="config.depth_max: 61.2 in the store, 60.0 expected"):
        open_targets(path, expect_config=spec.config.replace(depth_max=60.0))
    with pytest.raises(StoreError, match="config_hash"):
        open_targets(path, expect_config="0123456789abcdef")


def _read_in_child(store):
    return {t: store[t] for t in ("tok0", "tok4")}, store.geometry("tok1").boxes


@pytest.mark.filterwarnings("ignore:This process .* is multi-threaded:DeprecationWarning")  # fork on 3.12+
@pytest.mark.parametrize("method", ["spawn", "fork"])
def test_reader_is_safe_in_worker_processes(filled, method):
    store = open_targets(filled[0])
    expect = {t: store[t] for t in ("tok0", "tok4")}  # the parent has files open already
    clone = pickle.loads(pickle.dumps(store))
    assert clone.sample_tokens == store.sample_tokens
    with multiprocessing.get_context(method).Pool(2) as pool:
        results = pool.map(_read_in_child, [store, store])
    for maps, boxes in results:
        for token in expect:
            for key in expect[token]:
                assert np.array_equal(maps[token][key], expect[token][key])
        assert np.array_equal(boxes, store.geometry("tok1").boxes)


def test_summary(filled):
    path, spec, _, written = filled
    s = summarize_store(path)
    assert (s.done, s.total) == (3, 5)
    depth = np.stack([written[i].maps["depth"] for i in (0, 1, 4)]).astype(np.float16)
    assert [s.fg_fraction[c] for c in CAMERAS] == pytest.approx((depth > 0).mean(axis=(0, 2, 3)).tolist())
    assert s.bytes["total"] == sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
    assert s.files == sum(1 for f in path.rglob("*") if f.is_file())


def test_spec_validation():
    with pytest.raises(ConfigError, match="targets"):
        make_spec(targets=("lidar",))
    with pytest.raises(ConfigError, match="float16"):
        make_spec(DepthConfig(depth_max=1e5))
    with pytest.raises(ConfigError, match="shard_size"):
        make_spec(shard_size=0)


def test_store_arrays_cover_exactly_the_target_kinds():
    """The store's per-target arrays and object_depth_targets' kinds are one list, kept in two modules."""
    from depthlabels.store import TARGET_ARRAYS
    from depthlabels.targets import TARGET_KINDS

    assert tuple(TARGET_ARRAYS) == TARGET_KINDS
