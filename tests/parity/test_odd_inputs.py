"""Odd results files: where the devkit evaluates one, we do too (same numbers, one warning per
kind, an error with ``strict``); where the devkit fails, we refuse it (a ResultsError naming the
sample, box and field). Each case's devkit behaviour is checked here by running the devkit: this
is the table of docs/eval.md.
"""

from __future__ import annotations

import copy
import json
import math
import warnings

import pytest

from depthlabels.data.synth import synthetic_results, synthetic_tables, write_tables
from depthlabels.errors import ResultsError
from depthlabels.eval import evaluate, load_gt
from depthlabels.eval.oddities import ODDITY_KINDS, EvalInputWarning
from tests._devkit import run_devkit
from tests.parity.test_eval_parity import _diff

pytestmark = pytest.mark.devkit


def _first(doc):
    return next(iter(doc["results"].values()))[0]


def _set(field, value):
    return lambda doc, tokens: _first(doc).__setitem__(field, value)


def _scale_rotation(factor):
    return lambda doc, tokens: _first(doc).__setitem__("rotation", [x * factor for x in _first(doc)["rotation"]])


def _all_rotations_off(doc, tokens):
    for boxes in doc["results"].values():
        for i, b in enumerate(boxes):
            b["rotation"] = [x * (1.0 + 0.04 * ((i % 3) - 1)) for x in b["rotation"]]


def _listed_under_another(doc, tokens):
    _first(doc)["sample_token"] = tokens[1]


# (name, mutation, devkit evaluates?, the oddity kind of our warning, or the field of our error)
CASES = [
    ("quaternion_off_unit", _scale_rotation(1.05), True, "rotation_norm"),
    ("quaternion_tripled", _scale_rotation(3.0), True, "rotation_norm"),
    ("all_quaternions_off", _all_rotations_off, True, "rotation_norm"),
    ("quaternion_zero", _set("rotation", [0.0, 0.0, 0.0, 0.0]), True, "rotation_zero"),
    ("quaternion_inf", _set("rotation", [math.inf, 0.0, 0.0, 0.0]), True, "rotation_inf"),
    ("score_above_one", _set("detection_score", 1.5), True, "score_range"),
    ("score_inf", _set("detection_score", math.inf), True, "score_range"),
    ("score_as_text", _set("detection_score", "0.25"), True, "score_type"),
    ("score_bool", _set("detection_score", True), True, "score_type"),
    ("listed_under_another_sample", _listed_under_another, True, "sample_token"),
    ("sample_token_unknown", _set("sample_token", "no-such-sample"), True, "sample_token"),
    ("translation_inf", _set("translation", [math.inf, 0.0, 0.0]), True, "translation_inf"),
    ("size_inf", _set("size", [math.inf, 1.0, 1.0]), True, "size_inf"),
    ("velocity_inf", _set("velocity", [math.inf, 0.0]), True, "velocity_inf"),
    ("attribute_of_another_class", _set("attribute_name", "pedestrian.moving"), True, "attribute_class"),
    ("num_pts_float", _set("num_pts", 3.7), True, "num_pts_type"),
    ("num_pts_text", _set("num_pts", "3"), True, "num_pts_type"),
    ("boxes_empty_object", lambda doc, tokens: doc["results"].__setitem__(tokens[0], {}), True, "boxes_object"),
    ("meta_list", lambda doc, tokens: doc.__setitem__("meta", [1]), True, "meta_list"),
    # refused by the devkit: an assertion or an exception (some only on some paths: refused always)
    ("score_negative", _set("detection_score", -0.5), False, "detection_score"),
    ("score_nan", _set("detection_score", math.nan), False, "detection_score"),
    ("score_missing", lambda doc, tokens: _first(doc).pop("detection_score"), False, "detection_score"),
    ("quaternion_nan", _set("rotation", [math.nan, 0.0, 0.0, 0.0]), False, "rotation"),
    ("translation_nan", _set("translation", [math.nan, 0.0, 0.0]), False, "translation"),
    ("translation_text", _set("translation", ["1", "2", "3"]), False, "translation"),
    ("size_zero", _set("size", [0.0, 1.0, 1.0]), False, "size"),
    ("size_negative", _set("size", [-1.0, 1.0, 1.0]), False, "size"),
    ("velocity_null", _set("velocity", [None, None]), False, "velocity"),
    ("velocity_three", _set("velocity", [0.0, 0.0, 0.0]), False, "velocity"),
    ("attribute_unknown", _set("attribute_name", "nope"), False, "attribute_name"),
    ("class_unknown", _set("detection_name", "nope"), False, "detection_name"),
    ("sample_token_missing", lambda doc, tokens: _first(doc).pop("sample_token"), False, "sample_token"),
    ("meta_text", lambda doc, tokens: doc.__setitem__("meta", "x"), False, "meta"),
    ("box_not_object", lambda doc, tokens: doc["results"][tokens[0]].append(3), False, "box object"),
    ("sample_missing", lambda doc, tokens: doc["results"].pop(tokens[-1]), False, "results"),
]


@pytest.fixture(scope="module")
def odd(tmp_path_factory):
    root = tmp_path_factory.mktemp("odd_inputs")
    ds = synthetic_tables(3, 4, 11, "v1.0-mini", boxes_per_sample=12, sweeps=0)
    write_tables(root / "data", ds)
    base = synthetic_results(ds, seed=2)
    tokens = list(base["results"])
    entries, files = [], {}
    for name, mutate, _, _ in CASES:
        doc = copy.deepcopy(base)
        mutate(doc, tokens)
        files[name] = root / f"{name}.json"
        files[name].write_text(json.dumps(doc))  # NaN / Infinity literals, as Python's json writes them
        entries.append({"name": name, "dataroot": str(root / "data"), "version": ds.version,
                        "eval_set": ds.eval_set, "results": str(files[name]), "out": str(root / "out" / name)})
    listing = root / "cases.json"
    listing.write_text(json.dumps(entries))
    devkit = {e["name"]: e for e in run_devkit("eval_parity.py", str(listing))}
    gt = load_gt(root / "data", ds.version, ds.eval_set)
    return devkit, files, gt


@pytest.mark.parametrize("name,mutate,evaluates,what", CASES, ids=[c[0] for c in CASES])
def test_as_the_devkit(odd, name, mutate, evaluates, what):
    devkit, files, gt = odd
    entry = devkit[name]
    assert ("error" not in entry) == evaluates, entry.get("error")  # the docs table's devkit column
    path = files[name]
    if not evaluates:
        with pytest.raises(ResultsError) as info:
            evaluate(path, gt)
        assert str(path) in str(info.value) and what in str(info.value)
        return
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = evaluate(path, gt)
    messages = [str(w.message) for w in caught]
    assert len(messages) == 1 and issubclass(caught[0].category, EvalInputWarning), messages
    assert ODDITY_KINDS[what] in messages[0] and str(path) in messages[0]
    ours = result.summary
    expected = {k: v for k, v in entry["summary"].items() if k not in ("eval_time", "cfg")}
    got = json.loads(json.dumps({k: v for k, v in ours.items() if k not in ("eval_time", "cfg")}))
    diffs = _diff(expected, got) + _diff(entry["details"], json.loads(json.dumps(result.details())))
    assert not diffs, "\n".join(diffs[:20])
    with pytest.raises(ResultsError, match="strict"):
        evaluate(path, gt, strict=True)


def test_split_scenes_absent_from_the_tables(tmp_path):
    """A partial copy (mini_val names a scene the tables lack): the devkit evaluates the scenes
    present; so do we, with one warning naming the counts; strict refuses."""
    from depthlabels.errors import DatasetError

    ds = synthetic_tables(2, 4, 5, "v1.0-mini", boxes_per_sample=12, sweeps=0)
    write_tables(tmp_path / "data", ds)
    path = tmp_path / "results.json"
    path.write_text(json.dumps(synthetic_results(ds, seed=3)))
    listing = tmp_path / "cases.json"
    listing.write_text(json.dumps([{"name": "partial", "dataroot": str(tmp_path / "data"), "version": ds.version,
                                    "eval_set": "mini_val", "results": str(path), "out": str(tmp_path / "dk")}]))
    (devkit,) = run_devkit("eval_parity.py", str(listing))
    assert "error" not in devkit, devkit.get("traceback")
    with pytest.warns(EvalInputWarning, match="absent") as caught:
        gt = load_gt(tmp_path / "data", ds.version, "mini_val")
    assert len(caught) == 1 and "1 of 2" in str(caught[0].message)
    result = evaluate(path, gt)
    expected = {k: v for k, v in devkit["summary"].items() if k not in ("eval_time", "cfg")}
    got = json.loads(json.dumps({k: v for k, v in result.summary.items() if k not in ("eval_time", "cfg")}))
    assert not _diff(expected, got) and 0 < got["mean_ap"] < 1
    with pytest.raises(DatasetError, match="strict"):
        load_gt(tmp_path / "data", ds.version, "mini_val", strict=True)
