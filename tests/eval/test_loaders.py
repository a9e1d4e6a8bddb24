"""Results loading: every malformed file is a ResultsError naming the sample, the box and the field;
the CLI turns each into exit code 2 and one line on stderr."""

from __future__ import annotations

import copy
import json
import math
import os

import numpy as np
import pytest
from click.testing import CliRunner

from depthlabels.errors import ResultsError
from depthlabels.eval import evaluate, load_results, parse_results, write_gt_json
from tests.eval._builders import ground_truth, results_doc

TOKENS = ["a" * 32, "b" * 32]
ROWS = [
    {"s": 0, "t": (10.0, 0.0), "name": "car", "attr": "vehicle.parked", "score": 0.9},
    {"s": 0, "t": (0.0, 12.0), "name": "pedestrian", "attr": "pedestrian.moving", "score": 0.4},
    {"s": 1, "t": (5.0, 5.0), "name": "barrier", "score": 0.7},
]
T0, T1 = TOKENS


def _doc() -> dict:
    return results_doc(TOKENS, ROWS)


def _box(doc, token=T1, i=0):
    return doc["results"][token][i]


def _set(field, value, token=T1, i=0):
    def mutate(doc):
        _box(doc, token, i)[field] = value
    return mutate


def _del(field):
    def mutate(doc):
        del _box(doc)[field]
    return mutate


def _too_many(doc):
    box = _box(doc)
    doc["results"][T1] = [copy.deepcopy(box) for _ in range(501)]


def _rename(doc):
    _box(doc, T0, 1)["sample_token"] = T1


# (case id, mutation or raw text, substrings the message must contain)
BAD = [
    ("not_json", "{not json", ["not valid JSON"]),
    ("not_object", "[1, 2]", ["expected a JSON object"]),
    ("no_results", lambda d: d.pop("results"), ["no 'results' field"]),
    ("no_meta", lambda d: d.pop("meta"), ["no 'meta' field"]),
    ("results_not_object", lambda d: d.update(results=[]), ["field 'results'"]),
    ("sample_not_list", lambda d: d["results"].update({T1: {"x": 1}}), [T1, "list of boxes"]),
    ("box_not_object", lambda d: d["results"][T1].__setitem__(0, 5), [T1, "box 0", "box object"]),
    *[(f"missing_{k}", _del(k), [T1, "box 0", k, "missing key"]) for k in (
        "sample_token", "translation", "size", "rotation", "velocity", "detection_name", "detection_score",
        "attribute_name")],
    ("translation_length", _set("translation", [1.0, 2.0]), [T1, "box 0", "'translation'", "expected 3"]),
    ("rotation_length", _set("rotation", [1.0, 0.0, 0.0]), [T1, "box 0", "'rotation'", "expected 4"]),
    ("velocity_length", _set("velocity", [0.0]), [T1, "box 0", "'velocity'", "expected 2"]),
    ("size_length", _set("size", [1.0, 2.0, 3.0, 4.0]), [T1, "box 0", "'size'", "expected 3"]),
    ("translation_nan", _set("translation", [math.nan, 0.0, 0.0]), [T1, "box 0", "'translation'", "NaN"]),
    ("translation_text", _set("translation", ["1", 0.0, 0.0]), [T1, "box 0", "'translation'", "numbers"]),
    ("size_nan", _set("size", [math.nan, 1.0, 1.0]), [T1, "box 0", "'size'", "NaN"]),
    ("rotation_nan", _set("rotation", [math.nan, 0.0, 0.0, 0.0]), [T1, "box 0", "'rotation'", "NaN"]),
    ("score_nan", _set("detection_score", math.nan), [T1, "box 0", "'detection_score'", ">= 0"]),
    ("score_not_a_number", _set("detection_score", "high"), [T1, "box 0", "'detection_score'", "expected a number"]),
    ("score_text_nan", _set("detection_score", "nan"), [T1, "box 0", "'detection_score'", ">= 0"]),
    ("velocity_null", _set("velocity", [None, 0.0]), [T1, "box 0", "'velocity'", "numbers"]),
    ("translation_beyond_float", _set("translation", [10**400, 0.0, 0.0]), [T1, "box 0", "'translation'", "float64"]),
    ("score_beyond_float", _set("detection_score", 10**400), [T1, "box 0", "'detection_score'", "float64"]),
    ("sample_token_not_text", _set("sample_token", 7), [T1, "box 0", "'sample_token'", "string"]),
    ("num_pts_not_a_number", _set("num_pts", "many"), [T1, "box 0", "'num_pts'", "integer"]),
    ("num_pts_nan", _set("num_pts", math.nan), [T1, "box 0", "'num_pts'", "integer"]),
    ("meta_not_object", lambda d: d.update(meta="camera"), ["field 'meta'", "expected an object"]),
    ("nested_too_deep", '{"meta": {}, "results": {"x": ' + "[" * 100000 + "]" * 100000 + "}}", ["nested too deep"]),
    ("size_zero", _set("size", [0.0, 1.0, 1.0]), [T1, "box 0", "'size'", "positive"]),
    ("size_negative", _set("size", [1.0, -2.0, 1.0]), [T1, "box 0", "'size'", "positive"]),
    ("unknown_class", _set("detection_name", "vehicle"), [T1, "box 0", "'detection_name'", "unknown class"]),
    ("unknown_attribute", _set("attribute_name", "vehicle.flying"),
     [T1, "box 0", "'attribute_name'", "unknown attribute"]),
    ("score_below_zero", _set("detection_score", -0.1), [T1, "box 0", "'detection_score'", "[0, 1]"]),
    ("more_than_500_boxes", _too_many, [T1, "box 500", "max_boxes_per_sample"]),
]


def _write(tmp_path, case) -> str:
    path = tmp_path / "results.json"
    if isinstance(case, str):
        path.write_text(case)
    else:
        doc = _doc()
        case(doc)
        path.write_text(json.dumps(doc))
    return str(path)


@pytest.mark.parametrize("name,case,needles", BAD, ids=[b[0] for b in BAD])
def test_bad_results_name_sample_box_and_field(tmp_path, name, case, needles):
    path = _write(tmp_path, case)
    with pytest.raises(ResultsError) as info:
        load_results(path)
    message = str(info.value)
    assert path in message
    for needle in needles:
        assert needle in message, (needle, message)


@pytest.fixture()
def gt_file(tmp_path):
    gt = ground_truth(TOKENS, [{"s": 0, "t": (10.0, 0.0)}, {"s": 1, "t": (5.0, 5.0), "name": "barrier"}])
    return str(write_gt_json(gt, tmp_path / "gt.json"))


def _cli(args):
    from depthlabels.cli.main import cli

    return CliRunner().invoke(cli, args, catch_exceptions=False)


@pytest.mark.parametrize("name,case,needles", BAD, ids=[b[0] for b in BAD])
def test_cli_exit_code_2_for_each_bad_file(tmp_path, gt_file, name, case, needles):
    path = _write(tmp_path, case)
    result = _cli(["eval", path, "--gt", gt_file, "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and needles[-1] in lines[0]


def test_missing_and_foreign_samples(tmp_path, gt_file):
    gt = ground_truth(TOKENS, [{"s": 0, "t": (10.0, 0.0)}])
    doc = _doc()
    del doc["results"][T1]
    path = tmp_path / "missing.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ResultsError, match=f"sample '{T1}', field 'results': missing from the results"):
        evaluate(path, gt)
    assert evaluate(path, gt, subset=True).ground_truth.sample_tokens == (T0,)
    result = _cli(["eval", str(path), "--gt", gt_file, "--out", str(tmp_path / "o")])
    assert result.exit_code == 2 and "--subset" in result.stderr
    assert _cli(["eval", str(path), "--gt", gt_file, "--out", str(tmp_path / "o"), "--subset"]).exit_code == 0

    doc = _doc()
    doc["results"]["c" * 32] = []
    path = tmp_path / "foreign.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ResultsError, match=f"sample '{'c' * 32}', field 'results': not a sample of"):
        evaluate(path, gt, subset=True)
    result = _cli(["eval", str(path), "--gt", gt_file, "--out", str(tmp_path / "o")])
    assert result.exit_code == 2 and "c" * 32 in result.stderr


def test_fast_and_plain_paths_agree(tmp_path):
    doc = _doc()
    path = tmp_path / "r.json"
    path.write_text(json.dumps(doc))
    fast, meta = load_results(path)
    plain, meta2 = parse_results(json.loads(path.read_text()))
    assert meta == meta2 == {"use_camera": True}
    for field in ("sample", "translation", "size", "rotation", "velocity", "label", "attribute", "score", "num_pts"):
        assert np.array_equal(getattr(fast, field), getattr(plain, field)), field
    assert fast.sample_tokens == tuple(TOKENS)
    assert fast.attribute_names() == ["vehicle.parked", "pedestrian.moving", ""]


def test_nan_velocities_are_accepted_as_unknown(tmp_path):
    doc = _doc()
    _box(doc, T0, 0)["velocity"] = [math.nan, math.nan]
    path = tmp_path / "r.json"
    path.write_text(json.dumps(doc))
    boxes, _ = load_results(path)
    assert np.isnan(boxes.velocity[0]).all() and not np.isnan(boxes.velocity[1:]).any()


def test_missing_file_is_a_results_error(tmp_path):
    with pytest.raises(ResultsError, match="cannot read"):
        load_results(tmp_path / "nope.json")


def test_num_pts_and_int_scores_are_read(tmp_path):
    doc = _doc()
    _box(doc, T0, 0)["num_pts"] = 0
    _box(doc, T0, 1)["detection_score"] = 1
    path = tmp_path / "r.json"
    path.write_text(json.dumps(doc))
    boxes, _ = load_results(path)
    assert boxes.num_pts.tolist() == [0, -1, -1] and boxes.score[1] == 1.0


def test_eval_boxes_checks_shapes_and_grouping():
    import numpy as np
    import pytest

    from depthlabels.errors import ConfigError
    from depthlabels.eval.containers import EvalBoxes

    ok = EvalBoxes.empty(("a", "b"))
    two = dict(sample=np.array([1, 0]), translation=np.zeros((2, 3)), size=np.ones((2, 3)),
               rotation=np.tile([1.0, 0, 0, 0], (2, 1)), velocity=np.zeros((2, 2)), label=np.zeros(2, np.int16),
               attribute=np.zeros(2, np.int8), score=np.zeros(2), num_pts=np.zeros(2, np.int64))
    with pytest.raises(ConfigError, match="grouped by sample"):
        ok.replace(**two)
    with pytest.raises(ConfigError, match=r"EvalBoxes.size: expected shape \(2, 3\)"):
        ok.replace(**{**two, "sample": np.array([0, 1]), "size": np.ones((2, 2))})
    assert len(ok.replace(**{**two, "sample": np.array([0, 1])})) == 2


def _many_samples_doc(n_samples: int = 150) -> dict:
    """Several 64-sample decoding chunks, varied classes, attributes, scores and num_pts."""
    rng = np.random.default_rng(3)
    tokens = [f"{i:032x}" for i in range(n_samples)]
    names = [("car", "vehicle.moving"), ("pedestrian", "pedestrian.standing"), ("barrier", ""),
             ("bicycle", "cycle.with_rider"), ("truck", "")]
    rows = []
    for s in range(n_samples):
        for _ in range(int(rng.integers(0, 6))):
            name, attr = names[int(rng.integers(0, len(names)))]
            rows.append({"s": s, "t": tuple(rng.normal(0, 30, 3)), "yaw": float(rng.uniform(-3, 3)),
                         "size": tuple(rng.uniform(0.3, 5, 3)), "v": tuple(rng.normal(0, 3, 2)),
                         "name": name, "attr": attr, "score": float(rng.uniform(0, 1))})
    doc = results_doc(tokens, rows)
    later = [t for t in tokens[64:] if doc["results"][t]]
    doc["results"][later[0]][0]["num_pts"] = 0
    doc["results"][later[1]][-1]["num_pts"] = 7
    return doc


def test_fast_and_plain_paths_agree_over_several_chunks(tmp_path):
    doc = _many_samples_doc()
    path = tmp_path / "r.json"
    path.write_text(json.dumps(doc))
    fast, _ = load_results(path)
    plain, _ = parse_results(json.loads(path.read_text()))
    assert len(fast.score) > 200 and fast.sample_tokens == plain.sample_tokens
    assert sorted(set(fast.num_pts.tolist())) == [-1, 0, 7]
    for field in ("sample", "translation", "size", "rotation", "velocity", "label", "attribute", "score", "num_pts"):
        a, b = getattr(fast, field), getattr(plain, field)
        assert a.dtype == b.dtype and np.array_equal(a, b), field


def test_bad_box_in_a_later_chunk_is_named(tmp_path):
    doc = _many_samples_doc()
    token = next(t for t in list(doc["results"])[130:] if len(doc["results"][t]) >= 2)
    doc["results"][token][1]["size"][2] = -1.0
    path = tmp_path / "r.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ResultsError, match=f"{path}: sample '{token}', box 1, field 'size': expected positive"):
        load_results(path)


def test_empty_file_and_directory_are_results_errors(tmp_path):
    empty = tmp_path / "empty.json"
    empty.write_bytes(b"")
    with pytest.raises(ResultsError, match=f"{empty}: not valid JSON"):
        load_results(empty)
    with pytest.raises(ResultsError, match="cannot read the results file"):
        load_results(tmp_path)


def _mapped(path) -> bool:
    with open("/proc/self/maps") as f:
        return any(line.rstrip().endswith(str(path)) for line in f)


@pytest.mark.skipif(not os.path.exists("/proc/self/maps"), reason="needs Linux /proc/self/maps")
def test_results_file_is_not_left_mapped(tmp_path):
    path = tmp_path / "r.json"
    path.write_text(json.dumps(_doc()))
    boxes, _ = load_results(path)
    assert len(boxes.score) == 3 and not _mapped(path)
    doc = _doc()
    _box(doc)["size"] = [1.0, 0.0, 1.0]
    path.write_text(json.dumps(doc))
    with pytest.raises(ResultsError, match="field 'size'") as caught:
        load_results(path)
    assert caught.value is not None and not _mapped(path)  # even while the error is held
