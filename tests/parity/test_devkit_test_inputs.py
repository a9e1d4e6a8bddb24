"""The devkit's own detection unit-test inputs, made at test time by its own generators
(tests/devkit_scripts/devkit_test_inputs.py imports them from .venv-devkit), evaluated by both."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from depthlabels.data.categories import ATTRIBUTE_NAMES, DETECTION_CLASSES
from depthlabels.eval import evaluate, load_gt
from depthlabels.eval.config import DetectionConfig, load_config
from depthlabels.eval.containers import EvalBoxes
from depthlabels.eval.driver import match_classes
from depthlabels._kernels.matching import heading_kernel
from depthlabels.eval.matching import quaternion_yaw
from depthlabels.eval.metrics import summarize
from depthlabels.eval.oddities import EvalInputWarning
from tests._devkit import run_devkit
from tests.parity.test_eval_parity import _diff

pytestmark = pytest.mark.devkit


def _boxes(serialized: dict) -> EvalBoxes:
    """``EvalBoxes.serialize()`` of the devkit (sample -> box dicts) as our arrays, order kept."""
    tokens = list(serialized)
    rows = [(s, box) for s, token in enumerate(tokens) for box in serialized[token]]
    n = len(rows)

    def floats(key, width):
        return np.array([box[key] for _, box in rows], dtype=np.float64).reshape(n, width)

    return EvalBoxes(
        sample_tokens=tuple(tokens), sample=np.array([s for s, _ in rows], dtype=np.int64),
        translation=floats("translation", 3), size=floats("size", 3), rotation=floats("rotation", 4),
        velocity=floats("velocity", 2),
        label=np.array([DETECTION_CLASSES.index(b["detection_name"]) for _, b in rows], dtype=np.int16),
        attribute=np.array([ATTRIBUTE_NAMES.index(b["attribute_name"]) if b["attribute_name"] else -1
                            for _, b in rows], dtype=np.int8),
        score=np.array([b["detection_score"] for _, b in rows], dtype=np.float64),
        num_pts=np.array([b["num_pts"] for _, b in rows], dtype=np.int64))


def test_nd_score_of_test_algo_is_the_stated_value_exactly():
    """test_algo.TestAlgo.test_nd_score: random non-unit quaternions, all thresholds matched at 2 m."""
    doc = run_devkit("devkit_test_inputs.py", "nd_score")
    assert doc["nd_score"] == doc["stated"] == 0.08606662159639042
    cfg = load_config()
    at_2m = DetectionConfig.from_dict({**cfg.to_dict(), "dist_ths": [2.0], "dist_th_tp": 2.0})
    metric_data = {}
    for name, inputs in doc["classes"].items():
        gt, pred = _boxes(inputs["gt"]), _boxes(inputs["pred"])
        assert pred.sample_tokens == gt.sample_tokens and np.abs(np.linalg.norm(pred.rotation, axis=1) - 1).max() > 0.1
        md, _ = match_classes(pred, pred.sample, gt, len(gt.sample_tokens), at_2m)
        metric_data.update({(name, th): md[(name, 2.0)] for th in cfg.dist_ths})
    assert summarize(metric_data, cfg)["nd_score"] == doc["stated"]


def test_quaternion_axis_rounds_as_the_devkit():
    """The rotated +x axis, bit for bit (the arctan2 after it is numpy's, whose build may differ)."""
    doc = run_devkit("devkit_test_inputs.py", "headings", "7", "3000")
    q = np.array(doc["q"])
    axis = np.array(doc["axis"])
    ours = heading_kernel(np.ascontiguousarray(q))
    assert np.array_equal(ours, axis[:, :2])
    assert quaternion_yaw(q[[-3]])[0] == 0.0  # a zero quaternion: yaw 0, as the devkit computes
    np.testing.assert_allclose(quaternion_yaw(q), doc["yaw"], rtol=0, atol=1e-15)


def test_mock_submission_of_test_evaluate(tmp_path):
    """test_evaluate.TestMain._mock_submission on a synthetic mini set: quaternions off unit norm by
    up to 5 %, 10 % of the classes changed, NaN velocities; both evaluations, the same numbers."""
    from depthlabels.data.synth import write_synthetic_dataset

    root = tmp_path / "data"
    write_synthetic_dataset(root, scenes=3, samples=5, seed=9, boxes_per_sample=12, sweeps=0)
    results = tmp_path / "mock.json"
    made = run_devkit("devkit_test_inputs.py", "mock_submission", str(root), "v1.0-mini", "mini_val", str(results))
    assert made["boxes"] > 50
    listing = tmp_path / "cases.json"
    listing.write_text(json.dumps([{"name": "mock", "dataroot": str(root), "version": "v1.0-mini",
                                    "eval_set": "mini_val", "results": str(results), "out": str(tmp_path / "dk")}]))
    (devkit,) = run_devkit("eval_parity.py", str(listing))
    assert "error" not in devkit, devkit.get("traceback")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = evaluate(results, load_gt(root, "v1.0-mini", "mini_val"))
    assert [w.category for w in caught] == [EvalInputWarning] and "non-unit quaternion" in str(caught[0].message)
    expected = {k: v for k, v in devkit["summary"].items() if k not in ("eval_time", "cfg")}
    got = json.loads(json.dumps({k: v for k, v in result.summary.items() if k not in ("eval_time", "cfg")}))
    diffs = _diff(expected, got) + _diff(devkit["details"], json.loads(json.dumps(result.details())))
    assert not diffs, "\n".join(diffs[:20])
    assert 0 < got["mean_ap"] < 1
