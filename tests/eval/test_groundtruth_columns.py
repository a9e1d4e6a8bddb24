"""The column-wise ground truth (``load_gt``) against the reader's records, and its table decoding."""

from __future__ import annotations

import json
import math
from pathlib import Path

import msgspec
import numpy as np
import pytest

from depthlabels.data import _tables
from depthlabels.data.categories import ATTRIBUTE_NAMES, CATEGORY_TO_DETECTION, DETECTION_CLASSES
from depthlabels.data.nuscenes import TABLE_NAMES, NuScenesTables
from depthlabels.errors import DatasetError
from depthlabels.eval import gt_from_tables, load_gt

#: Every table but sample_annotation.
_LEAN_TABLES = tuple(name for name in TABLE_NAMES if name != "sample_annotation")

_FIELDS = ("ego_translation", "rack_sample", "rack_translation", "rack_size", "rack_rotation", "lidar2global",
           "camera_sample", "camera_centre")
_BOX_FIELDS = ("sample", "translation", "size", "rotation", "velocity", "label", "attribute", "score", "num_pts")


def _assert_same_gt(a, b):
    assert a.sample_tokens == b.sample_tokens
    for field in _BOX_FIELDS:
        x, y = getattr(a.boxes, field), getattr(b.boxes, field)
        assert x.dtype == y.dtype and x.shape == y.shape, field
        np.testing.assert_array_equal(x, y, err_msg=field)  # NaN == NaN here; values bit-equal otherwise
    for field in _FIELDS:
        x, y = getattr(a, field), getattr(b, field)
        assert x.shape == y.shape, field
        np.testing.assert_array_equal(x, y, err_msg=field)


def _reference_boxes(tables, split) -> dict[str, np.ndarray]:
    """The evaluated GT boxes record by record, as the devkit's ``load_gt`` loops over them."""
    rows = []
    tokens = tables.sample_tokens(split)
    for s, token in enumerate(tokens):
        for ann in tables.sample_annotations(token):
            category = tables.get("category", tables.get("instance", ann["instance_token"])["category_token"])["name"]
            if category not in CATEGORY_TO_DETECTION:
                continue
            names = [tables.get("attribute", a)["name"] for a in ann["attribute_tokens"]]
            rows.append((s, ann["translation"], ann["size"], ann["rotation"], tables.box_velocity(ann["token"])[:2],
                         DETECTION_CLASSES.index(CATEGORY_TO_DETECTION[category]),
                         ATTRIBUTE_NAMES.index(names[0]) if names and names[0] in ATTRIBUTE_NAMES else -1,
                         ann["num_lidar_pts"] + ann["num_radar_pts"]))
    fields = ("sample", "translation", "size", "rotation", "velocity", "label", "attribute", "num_pts")
    return {field: np.array([r[i] for r in rows]) for i, field in enumerate(fields)}


def _assert_matches_reference(gt, tables, split):
    reference = _reference_boxes(tables, split)
    assert gt.sample_tokens == tuple(tables.sample_tokens(split))
    for field, expected in reference.items():
        np.testing.assert_array_equal(getattr(gt.boxes, field), expected.reshape(getattr(gt.boxes, field).shape),
                                      err_msg=field)  # NaN == NaN here; values bit-equal otherwise


def test_load_gt_equals_a_record_by_record_reference(synth_root):
    tables = NuScenesTables(synth_root, "v1.0-mini")
    gt = load_gt(synth_root, "v1.0-mini", "mini_val")
    _assert_matches_reference(gt, tables, "mini_val")
    _assert_same_gt(gt, gt_from_tables(tables, "mini_val"))
    assert len(gt.boxes) > 20 and np.isnan(gt.boxes.velocity).any() and np.isfinite(gt.boxes.velocity).any()


def test_load_gt_equals_a_record_by_record_reference_on_real_lyft_tables(fixtures_dir):
    # real tables with prev / next links to annotations absent from the table (chain ends)
    root = fixtures_dir / "lyft-real" / "v1.01-train"
    _assert_matches_reference(load_gt(root, "v1.01-train", None), NuScenesTables(root, "v1.01-train"), None)


def test_velocity_of_the_columns_is_box_velocity(synth_root):
    tables = NuScenesTables(synth_root, "v1.0-mini")
    gt = load_gt(synth_root, "v1.0-mini", "mini_val")
    tokens = gt.sample_tokens
    expected = []
    for token in tokens:
        for ann in tables.sample_annotations(token):
            if any(np.array_equal(ann["translation"], t) for t in gt.boxes.translation[gt.boxes.sample ==
                                                                                         tokens.index(token)]):
                expected.append(tables.box_velocity(ann["token"])[:2])
    np.testing.assert_array_equal(np.array(expected), gt.boxes.velocity)


def _write_sa(tmp_path: Path, records: list[dict], **dump) -> Path:
    path = tmp_path / "sample_annotation.json"
    path.write_text(json.dumps(records, **dump))
    return path


class _Rec(msgspec.Struct):
    token: str
    name: str = ""
    value: float = 0.0


def _records(n: int) -> list[dict]:
    return [{"token": f"t{i}", "name": f"n{i}", "value": i * 0.1} for i in range(n)]


def _decoded(path: Path) -> list[tuple]:
    return [(r.token, r.name, r.value) for chunk in _tables.decode_chunks(path, "sample_annotation", _Rec, chunk=7)
            for r in chunk]


def _spy_exact(monkeypatch) -> list[int]:
    """Record the ``skip`` of each call of the parsing path."""
    calls: list[int] = []
    exact = _tables._decode_chunks_exact

    def spy(*args):
        calls.append(args[-1])
        return exact(*args)

    monkeypatch.setattr(_tables, "_decode_chunks_exact", spy)
    return calls


@pytest.mark.parametrize("dump, pieces", [({}, 20), ({"separators": (",", ":")}, 15), ({"indent": 2}, 1)])
def test_decode_chunks_yields_every_record_once_in_order(tmp_path, monkeypatch, dump, pieces):
    monkeypatch.setattr(_tables, "_PIECE_BYTES", 100)  # many pieces
    calls = _spy_exact(monkeypatch)
    records = _records(50)
    path = _write_sa(tmp_path, records, **dump)
    chunks = list(_tables.decode_chunks(path, "sample_annotation", _Rec))
    assert [(r.token, r.name, r.value) for c in chunks for r in c] == [(r["token"], r["name"], r["value"])
                                                                       for r in records]
    assert not calls and len(chunks) >= pieces  # cut without parsing (one piece: no separator found)


def test_decode_chunks_separator_inside_a_string(tmp_path, monkeypatch):
    # a cut inside a string leaves an invalid piece: the records from there on come from parsing
    monkeypatch.setattr(_tables, "_PIECE_BYTES", 60)
    calls = _spy_exact(monkeypatch)
    records = _records(30)
    for r in records[5::4]:
        r["name"] = 'x}, {"token": "fake", "name": "y'
    out = _decoded(_write_sa(tmp_path, records))
    assert out == [(r["token"], r["name"], r["value"]) for r in records]
    assert len(calls) == 1 and 0 < calls[0] <= 6  # the pieces before the bad cut were kept, not decoded twice


def test_decode_chunks_nan_and_errors(tmp_path, monkeypatch):
    monkeypatch.setattr(_tables, "_PIECE_BYTES", 60)
    records = _records(20)
    records[13]["value"] = math.nan  # not strict JSON: Python's json reads it
    out = _decoded(_write_sa(tmp_path, records))
    assert [o[0] for o in out] == [r["token"] for r in records] and math.isnan(out[13][2])
    records[13]["value"] = "big"
    with pytest.raises(DatasetError, match=r"sample_annotation\.json: record 't13': field 'value'"):
        _decoded(_write_sa(tmp_path, records))
    (tmp_path / "sample_annotation.json").write_text('{"token": "a"}')
    with pytest.raises(DatasetError, match="Expected `array`"):
        _decoded(tmp_path / "sample_annotation.json")
    (tmp_path / "sample_annotation.json").write_text('[{"token": "a"}, {"tok')
    with pytest.raises(DatasetError, match="malformed JSON"):
        _decoded(tmp_path / "sample_annotation.json")


def _synth(tmp_path: Path):
    from depthlabels.data.synth import synthetic_tables

    return synthetic_tables(3, 2, 1, boxes_per_sample=6, sweeps=0)


@pytest.mark.parametrize("field, value, what", [
    ("sample_token", "sample-x", "points to sample 'sample-x'"),
    ("instance_token", "inst-x", "points to instance 'inst-x'"),
    ("attribute_tokens", ["attr-x"], "points to attribute 'attr-x'"),
    ("translation", "north", "Expected `array`"),
    ("num_lidar_pts", 1.5, "Expected `int`"),
])
def test_load_gt_names_file_token_and_field_of_a_bad_annotation(tmp_path, field, value, what):
    from depthlabels.data.synth import write_tables

    ds = _synth(tmp_path)
    ann = ds.tables["sample_annotation"][7]
    ann[field] = value
    write_tables(tmp_path, ds)
    with pytest.raises(DatasetError) as info:
        load_gt(tmp_path, "v1.0-mini", "mini_val")
    message = str(info.value)
    assert "sample_annotation.json" in message and repr(ann["token"]) in message and repr(field) in message, message
    assert what in message, message


def _evaluated_and_not(root: Path) -> tuple[str, str]:
    """Tokens of an annotation the evaluation reads (mini_val, a detection class) and of one it does
    not (mini_train)."""
    tables = NuScenesTables(root, "v1.0-mini")

    def detection(ann) -> bool:
        category = tables.record("category", tables.record("instance", ann.instance_token).category_token)
        return category.name in CATEGORY_TO_DETECTION

    evaluated = next(a.token for t in tables.sample_tokens("mini_val") for a in tables.annotation_records(t)
                     if detection(a))
    other = next(a.token for t in tables.sample_tokens("mini_train") for a in tables.annotation_records(t))
    return evaluated, other


def test_load_gt_refuses_a_box_field_of_another_length_only_where_it_is_read(tmp_path):
    # the devkit builds boxes of the evaluated annotations only: a bad one fails it, another is never read
    from depthlabels.data.synth import write_tables

    ds = _synth(tmp_path)
    write_tables(tmp_path, ds)
    by_token = {a["token"]: a for a in ds.tables["sample_annotation"]}
    evaluated, other = (by_token[t] for t in _evaluated_and_not(tmp_path))
    other["size"] = [1.0, 2.0]
    write_tables(tmp_path, ds)
    assert len(load_gt(tmp_path, "v1.0-mini", "mini_val").boxes) > 0
    for field, value in (("size", [1.0, 2.0]), ("rotation", [1.0, 0.0, 0.0])):
        good = evaluated[field]
        evaluated[field] = value
        write_tables(tmp_path, ds)
        with pytest.raises(DatasetError, match=rf"sample_annotation\.json: record {evaluated['token']!r}: "
                                               rf"field {field!r}: expected an array of length"):
            load_gt(tmp_path, "v1.0-mini", "mini_val")
        evaluated[field] = good


def test_load_gt_duplicate_annotation_token(tmp_path):
    from depthlabels.data.synth import write_tables

    ds = _synth(tmp_path)
    anns = ds.tables["sample_annotation"]
    anns[9]["token"] = anns[2]["token"]
    write_tables(tmp_path, ds)
    with pytest.raises(DatasetError, match=rf"record {anns[2]['token']!r}: field 'token': duplicate token"):
        load_gt(tmp_path, "v1.0-mini", "mini_val")


def test_load_gt_still_validates_the_other_tables(tmp_path):
    from depthlabels.data.synth import write_tables

    ds = _synth(tmp_path)
    sd = ds.tables["sample_data"][3]
    sd["ego_pose_token"] = "pose-x"
    write_tables(tmp_path, ds)
    with pytest.raises(DatasetError, match=rf"sample_data\.json: record {sd['token']!r}: field 'ego_pose_token'"):
        load_gt(tmp_path, "v1.0-mini", "mini_val")


def test_reader_subset_and_copy_free_accessors(synth_root):
    full = NuScenesTables(synth_root, "v1.0-mini")
    lean = NuScenesTables(synth_root, "v1.0-mini", tables=_LEAN_TABLES)
    assert "sample_annotation" not in lean.loaded_tables() and len(full.loaded_tables()) == 13
    token = lean.sample_tokens("mini_val")[0]
    with pytest.raises(DatasetError, match="table 'sample_annotation' was not loaded"):
        lean.sample_annotations(token)
    with pytest.raises(DatasetError, match="table 'sample_annotation' was not loaded"):
        lean.table("sample_annotation")
    from depthlabels.data import load_sample

    with pytest.raises(DatasetError, match="table 'sample_annotation' was not loaded"):
        load_sample(lean, token)
    with pytest.raises(DatasetError, match="unknown table"):
        NuScenesTables(synth_root, "v1.0-mini", tables=["samples"])
    with_annotations = NuScenesTables(synth_root, "v1.0-mini", tables=["sample_annotation"])
    assert set(with_annotations.loaded_tables()) == set(full.loaded_tables()) - {"log", "map"}
    assert with_annotations.sample_annotations(token) == full.sample_annotations(token)
    for name in ("sample", "instance", "ego_pose"):
        assert [dict(zip(r.__struct_fields__, msgspec.structs.astuple(r))) for r in lean.records(name)] == \
            full.table(name)
    keyframes = lean.keyframe_records(token)
    assert sorted(keyframes) == sorted(lean.sample_channels(token))
    for channel, record in keyframes.items():
        assert record.token == lean.sample_data(token, channel)["token"]
