"""Per-distance-bin metrics."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from depthlabels.errors import ConfigError
from depthlabels.eval import evaluate, evaluate_by_distance
from depthlabels.eval.distance import parse_bins


@pytest.fixture(scope="module")
def result(synth_root, synth_gt):
    return evaluate(synth_root / "results.json", synth_gt)


def test_one_bin_covering_everything_equals_the_overall_metrics(result):
    (only,) = evaluate_by_distance(result, [0, 1000]).values()
    for key in ("label_aps", "mean_ap", "label_tp_errors", "nd_score"):
        assert only[key] == result.summary[key] or repr(only[key]) == repr(result.summary[key])
    assert only["num_gt"] == len(result.gt) and only["num_pred"] == len(result.preds)


def test_bins_partition_the_boxes(result):
    bins = evaluate_by_distance(result, "0,20,30,40,50")
    assert list(bins) == ["0-20", "20-30", "30-40", "40-50"]
    assert sum(b["num_gt"] for b in bins.values()) == len(result.gt)
    assert sum(b["num_pred"] for b in bins.values()) == len(result.preds)
    assert all(0 <= b["mean_ap"] <= 1 for b in bins.values())


def _xy_distance(boxes, ego_translation):
    d = boxes.translation[:, :2] - ego_translation[boxes.sample, :2]
    return np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])


def test_each_bin_equals_evaluate_on_that_bins_boxes_alone(result):
    """A bin is its own dataset: its predictions scored against its ground truth only."""
    edges = (0, 15, 30, 50)
    bins = evaluate_by_distance(result, edges)
    ego = result.ground_truth.ego_translation
    gt_dist = _xy_distance(result.gt, ego)
    pred_dist = np.sqrt(((result.preds.translation[:, :2] - ego[result.pred_sample, :2]) ** 2).sum(axis=1))
    scored = 0
    for (lo, hi), got in zip(zip(edges, edges[1:]), bins.values()):
        gt_bin = dataclasses.replace(result.ground_truth, boxes=result.gt.select((gt_dist >= lo) & (gt_dist < hi)))
        preds_bin = result.preds.select((pred_dist >= lo) & (pred_dist < hi))
        alone = evaluate(preds_bin, gt_bin).summary
        assert got["num_gt"] == len(gt_bin.boxes) and got["num_pred"] == len(preds_bin)
        for key in ("label_aps", "mean_ap", "label_tp_errors", "tp_errors", "nd_score"):
            assert repr(got[key]) == repr(alone[key]), (lo, hi, key)
        scored += alone["mean_ap"] > 0
    assert scored >= 2  # bins with matches, where scoring against all GT would lower the AP


@pytest.mark.parametrize("text", ["0", "20,10", "a,b", "-1,5", ""])
def test_bad_bins(text):
    with pytest.raises(ConfigError, match="distance bins"):
        parse_bins(text)
