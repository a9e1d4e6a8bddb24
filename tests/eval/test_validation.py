"""The library's array path validates like the file loaders: evaluate() with EvalBoxes or a results
dict, and the public metric / matching functions (ConfigError for a bad argument)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from depthlabels.errors import ConfigError, ResultsError
from depthlabels.eval import evaluate
from depthlabels.eval.config import load_config
from depthlabels.eval.matching import distance_xy, pair_errors, quaternion_yaw, sort_order
from depthlabels.eval.metrics import MetricData, accumulate, calc_ap, calc_tp, cummean, summarize
from depthlabels.eval.oddities import EvalInputWarning
from tests.eval._builders import boxes, ground_truth, results_doc

TOKENS = ["s0", "s1"]
ROWS = [{"s": 0, "t": (10.0, 0.0), "score": 0.9}, {"s": 1, "t": (5.0, 5.0), "name": "barrier", "score": 0.7}]


@pytest.fixture()
def gt():
    return ground_truth(TOKENS, [{"s": 0, "t": (10.2, 0.0)}, {"s": 1, "t": (5.0, 5.0), "name": "barrier"}])


def _preds(**arrays):
    return boxes(TOKENS, ROWS).replace(**arrays)


# -- evaluate() with arrays -----------------------------------------------------------------------
@pytest.mark.parametrize("field,value,needle", [
    ("translation", np.array([[math.nan, 0, 1], [5, 5, 1.0]]), "'translation': NaN"),
    ("size", np.array([[2, 4.5, 1.6], [0.0, 1, 1]]), "'size': expected positive"),
    ("size", np.array([[2, 4.5, 1.6], [math.nan, 1, 1]]), "'size'"),
    ("rotation", np.array([[1.0, 0, 0, 0], [math.nan, 0, 0, 0]]), "'rotation': NaN"),
    ("score", np.array([0.9, -0.1]), "'detection_score'"),
    ("score", np.array([math.nan, 0.5]), "'detection_score'"),
    ("label", np.array([0, 10], np.int16), "'detection_name'"),
    ("attribute", np.array([-1, 8], np.int8), "'attribute_name'"),
])
def test_arrays_are_refused_where_a_file_would_be(gt, field, value, needle):
    with pytest.raises(ResultsError, match=needle) as info:
        evaluate(_preds(**{field: value}), gt)
    s = "s0" if "'translation'" in needle or (field == "score" and np.isnan(value[0])) else "s1"
    assert f"sample '{s}', box 0" in str(info.value)


def test_zero_quaternion_in_arrays_warns_and_scores_yaw_zero(gt):
    zero = np.array([[0.0, 0, 0, 0], [1, 0, 0, 0]])
    with pytest.warns(EvalInputWarning, match=r"sample 's0', box 0, field 'rotation': 1 x a zero quaternion"):
        result = evaluate(_preds(rotation=zero), gt)
    identity = evaluate(_preds(rotation=np.array([[1.0, 0, 0, 0], [1, 0, 0, 0]])), gt)
    assert result.summary["label_tp_errors"]["car"]["orient_err"] == \
        identity.summary["label_tp_errors"]["car"]["orient_err"] == 0.0
    with pytest.raises(ResultsError, match="strict"):
        evaluate(_preds(rotation=zero), gt, strict=True)


def test_sample_indices_must_name_the_samples(gt):
    with pytest.raises(ResultsError, match=r"field 'sample': indices must lie in \[0, 2\)"):
        evaluate(_preds(sample=np.array([0, 2])), gt)


def test_results_dict_in_memory_equals_the_file(gt, tmp_path):
    import json

    doc = results_doc(TOKENS, ROWS)
    path = tmp_path / "r.json"
    path.write_text(json.dumps(doc))
    from_dict = evaluate(doc, gt).summary
    from_file = evaluate(path, gt).summary
    assert json.dumps({k: v for k, v in from_dict.items() if k != "eval_time"}) == \
        json.dumps({k: v for k, v in from_file.items() if k != "eval_time"})  # (NaN-safe)
    assert 0 < from_dict["mean_ap"] <= 1


@pytest.mark.parametrize("results", [[1, 2], 3.5, None])
def test_other_results_types_are_config_errors(gt, results):
    with pytest.raises(ConfigError, match="results: expected a results file path, a results dict or EvalBoxes"):
        evaluate(results, gt)


def test_ground_truth_type_is_checked():
    with pytest.raises(ConfigError, match="ground_truth: expected a GroundTruth"):
        evaluate(_preds(), {"s0": []})


def test_a_clean_array_evaluation_warns_nothing(gt):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert evaluate(_preds(), gt).summary["mean_ap"] > 0


# -- the public functions ------------------------------------------------------------------------
def _md() -> MetricData:
    return accumulate(np.array([0.9, 0.5]), np.array([True, False]), 2,
                      {k: np.array([0.1]) for k in ("trans_err", "vel_err", "scale_err", "orient_err", "attr_err")})


@pytest.mark.parametrize("call,needle", [
    (lambda md: calc_ap(md, -0.1, 0.1), "min_recall"),
    (lambda md: calc_ap(md, 1.5, 0.1), "min_recall"),
    (lambda md: calc_ap(md, 0.1, 1.0), "min_precision"),
    (lambda md: calc_ap(md, 0.1, -0.5), "min_precision"),
    (lambda md: calc_ap("md", 0.1, 0.1), "MetricData"),
    (lambda md: calc_tp(md, 1.2, "trans_err"), "min_recall"),
    (lambda md: calc_tp(md, 0.1, "speed_err"), "metric_name"),
    (lambda md: calc_tp(None, 0.1, "trans_err"), "MetricData"),
    (lambda md: cummean(np.zeros((2, 2))), "1-D"),
    (lambda md: accumulate(np.array([0.9, 0.5]), np.array([True]), 1, {}), "one length"),
    (lambda md: accumulate(np.array([0.5, 0.9]), np.array([True, False]), 1,
                           {k: np.zeros(1) for k in ("trans_err", "vel_err", "scale_err", "orient_err", "attr_err")}),
     "non-increasing"),
    (lambda md: accumulate(np.array([0.9]), np.array([True]), 1, {"trans_err": np.zeros(1)}), "errors"),
    (lambda md: accumulate(np.array([0.9, 0.8]), np.array([True, True]), 1, {}), "npos"),
    (lambda md: MetricData.from_dict({"recall": [0.0]}), "missing key"),
    (lambda md: MetricData(*([np.zeros(5)] * 8)), r"expected shape \(101,\)"),
    (lambda md: summarize({}, load_config()), "no MetricData"),
    (lambda md: summarize({}, {"dist_ths": [1]}), "DetectionConfig"),
    (lambda md: pair_errors(np.zeros((2, 2)), np.zeros((3, 2)), np.zeros((2, 2)), np.zeros((2, 2)),
                            np.ones((2, 3)), np.ones((2, 3)), np.zeros(2), np.zeros(2), math.pi), "gt_xy"),
    (lambda md: pair_errors(*([np.zeros((1, 2))] * 4), np.ones((1, 3)), np.ones((1, 3)), np.zeros(1), np.zeros(1),
                            0.0), "period"),
    (lambda md: sort_order(np.zeros((2, 2))), "score"),
    (lambda md: distance_xy(np.zeros((2, 2)), np.zeros((3, 2))), "distance_xy"),
    (lambda md: quaternion_yaw(np.zeros((2, 3))), "quaternion_yaw"),
])
def test_public_functions_check_their_arguments(call, needle):
    with pytest.raises(ConfigError, match=needle):
        call(_md())


def test_valid_calls_still_compute():
    md = _md()
    assert calc_ap(md, 0.0, 0.0) > 0 and calc_tp(md, 0.1, "trans_err") == pytest.approx(0.1)
    assert quaternion_yaw(np.array([[math.cos(0.3), 0, 0, math.sin(0.3)]]))[0] == pytest.approx(0.6)
