"""A4: NuScenesTables' public record API, and the readers use nothing else of it."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from depthlabels.data.nuscenes import NuScenesTables
from depthlabels.data.splits import resolve_split
from depthlabels.errors import DatasetError
from tests.data._tiny_dataroot import VERSION as TINY_VERSION
from tests.data._tiny_dataroot import write_tiny_dataroot

PACKAGE = Path(__file__).resolve().parents[2] / "depthlabels"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> NuScenesTables:
    return NuScenesTables(write_tiny_dataroot(tmp_path_factory.mktemp("api") / "root"), TINY_VERSION)


def test_record_by_token_and_row(tiny):
    samples = list(tiny.records("sample"))
    rows = tiny.rows("sample")
    assert len(rows) == len(samples) == len(tiny)
    for i, s in enumerate(samples):
        assert rows[s.token] == i and tiny.record("sample", s.token) is s
    assert tiny.rows("sample") is rows  # built once
    with pytest.raises(TypeError):
        rows["x"] = 0  # read-only
    assert tiny.has_record("sample", samples[0].token) and not tiny.has_record("sample", "nope")
    with pytest.raises(DatasetError, match=r"sample\.json: no record with token 'nope'"):
        tiny.record("sample", "nope")
    with pytest.raises(DatasetError, match="unknown table 'samples'"):
        tiny.record("samples", samples[0].token)
    assert tiny.table_path("ego_pose") == tiny.table_root / "ego_pose.json"


def test_keyframes_and_annotations(tiny):
    token = tiny.sample_tokens()[0]
    frames = tiny.keyframe_records(token)
    assert set(frames) == set(tiny.sample_channels(token))
    assert tiny.keyframe(token, "CAM_FRONT") is frames["CAM_FRONT"]
    assert tiny.sample_data(token, "CAM_FRONT")["token"] == frames["CAM_FRONT"].token
    with pytest.raises(TypeError):
        frames["CAM_FRONT"] = None
    with pytest.raises(DatasetError, match="has no keyframe for channel 'CAM_NOPE'"):
        tiny.keyframe(token, "CAM_NOPE")
    anns = tiny.annotation_records(token)
    assert [a.token for a in anns] == [a["token"] for a in tiny.sample_annotations(token)]
    assert all(a.sample_token == token for a in anns) and anns
    np.testing.assert_array_equal(tiny.annotation_velocities(anns), tiny.box_velocities([a.token for a in anns]))


def test_decode_chunks_reads_the_table_file(tiny):
    import msgspec

    class Token(msgspec.Struct):
        token: str

    chunks = list(tiny.decode_chunks("sample_annotation", Token, chunk=3))
    assert [t.token for c in chunks for t in c] == [a.token for a in tiny.records("sample_annotation")]


def test_resolve_split_works_on_plain_data():
    scenes, samples = resolve_split(["scene-a", "s1"], ["scene-a", "scene-b"], {"s1", "s2"}, version="v1.0-x")
    assert scenes == {"scene-a"} and samples == {"s1"}
    warnings = []
    scenes, _ = resolve_split("mini_val", ["scene-0103"], set(), version="v1.0-mini", warn=warnings.append)
    assert scenes == {"scene-0103"}
    assert len(warnings) == 1 and "1 of 2 scenes absent" in warnings[0] and "scene-0916" in warnings[0]
    with pytest.raises(DatasetError, match=r"split 'mini_val': 1 of 2 scenes absent .*scene-0916.*\(strict\)"):
        resolve_split("mini_val", ["scene-0103"], set(), version="v1.0-mini", strict=True)


def _private_uses(path: Path) -> list[str]:
    """``tables._x`` / ``nusc._x`` attribute reads of a NuScenesTables in a module."""
    tree = ast.parse(path.read_text())
    return [f"{path.name}:{node.lineno}: {node.value.id}.{node.attr}" for node in ast.walk(tree)
            if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")
            and isinstance(node.value, ast.Name) and node.value.id in ("tables", "nusc", "reader")]


def test_no_reader_uses_a_private_of_the_tables():
    offenders = [use for path in sorted(PACKAGE.rglob("*.py")) if path.name != "nuscenes.py"
                 for use in _private_uses(path)]
    assert offenders == []


def test_annotation_columns_rebuild_the_decoded_records(tmp_path):
    from depthlabels.data._tables import decode_table
    from tests.data._tiny_dataroot import tiny_tables, write_tables

    tables = tiny_tables()
    anns = tables["sample_annotation"]
    anns[0]["attribute_tokens"] = ["attr-0", "attr-1"]  # kept beside the columns
    anns[1]["size"] = [1.0, 2.0]  # a wrong length, reported when the sample is loaded
    anns[2]["next"] = "ann-gone"  # a link to an absent annotation
    anns[3]["visibility_token"] = ""
    root = write_tables(tmp_path, tables)
    reader = NuScenesTables(root, TINY_VERSION)
    decoded = decode_table(reader.table_path("sample_annotation"), "sample_annotation")
    rebuilt = list(reader.records("sample_annotation"))
    assert rebuilt == decoded  # every field, in file order
    assert reader.record("sample_annotation", decoded[2].token).next == "ann-gone"
    columns = reader.annotation_columns()
    assert columns.next[2] == -1 and columns.translation.shape == (len(decoded), 3)
    rows = reader.rows("sample_annotation")
    assert len(rows) == len(decoded) and rows[decoded[5].token] == 5 and "ann-gone" not in rows
    for token in reader.sample_tokens():
        assert reader.annotation_records(token) == [a for a in decoded if a.sample_token == token]


def test_annotation_lookup_survives_hash_collisions(tmp_path, monkeypatch):
    import depthlabels.data._annotations as annotations

    root = write_tiny_dataroot(tmp_path / "root")
    honest = NuScenesTables(root, TINY_VERSION)
    records = list(honest.records("sample_annotation"))
    tokens = [a.token for a in records]
    velocities = honest.box_velocities(tokens)
    monkeypatch.setattr(annotations, "hash", lambda text: len(text) % 2, raising=False)  # everything collides
    colliding = NuScenesTables(root, TINY_VERSION)
    assert list(colliding.records("sample_annotation")) == records
    assert colliding.annotation_columns().find(tokens + ["absent"]).tolist() == list(range(len(tokens))) + [-1]
    np.testing.assert_array_equal(colliding.box_velocities(tokens), velocities)


def test_duplicate_and_dangling_annotations_are_refused(tmp_path):
    from tests.data._tiny_dataroot import tiny_tables, write_tables

    tables = tiny_tables()
    tables["sample_annotation"][3]["token"] = tables["sample_annotation"][1]["token"]
    with pytest.raises(DatasetError, match=r"sample_annotation\.json: record 'ann-1': field 'token': duplicate"):
        NuScenesTables(write_tables(tmp_path / "a", tables), TINY_VERSION)
    tables = tiny_tables()
    tables["sample_annotation"][2]["instance_token"] = "inst-x"
    with pytest.raises(DatasetError, match=r"record 'ann-2': field 'instance_token': points to instance 'inst-x'"):
        NuScenesTables(write_tables(tmp_path / "b", tables), TINY_VERSION)
