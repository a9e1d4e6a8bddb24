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
