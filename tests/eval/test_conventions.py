"""The convention check warns about swapped w/l, yaw offsets and LiDAR-frame results, and never
changes the metrics."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from depthlabels.eval import check_conventions, evaluate
from depthlabels.eval.conventions import convention_scores
from tests.eval._builders import boxes, ground_truth

N = 40


def _scene(rng):
    rows = []
    for i in range(N):
        r, a = rng.uniform(5, 40), rng.uniform(-math.pi, math.pi)
        rows.append({"s": i % 4, "t": (100 + r * math.cos(a), 200 + r * math.sin(a), 1.0),
                     "size": (rng.uniform(1.6, 2.2), rng.uniform(4.0, 5.5), 1.6), "yaw": rng.uniform(-3, 3),
                     "name": "car", "attr": "vehicle.parked"})
    rows.sort(key=lambda r: r["s"])
    return rows


def _setup(seed=0):
    rng = np.random.default_rng(seed)
    rows = _scene(rng)
    tokens = [f"s{i}" for i in range(4)]
    yaw = rng.uniform(-math.pi, math.pi, 4)
    l2g = np.zeros((4, 4, 4))
    for s in range(4):
        c, sn = math.cos(yaw[s]), math.sin(yaw[s])
        l2g[s] = [[c, -sn, 0, 100.0 + s], [sn, c, 0, 200.0 - s], [0, 0, 1, 1.8], [0, 0, 0, 1]]
    gt = ground_truth(tokens, rows, ego=[[100.0, 200.0, 0.0]] * 4, lidar2global=l2g)
    return rng, tokens, rows, gt


def _preds(tokens, rows, rng, **change):
    out = []
    for r in rows:
        p = dict(r, score=float(rng.uniform(0.3, 1.0)))
        p["t"] = (r["t"][0] + rng.normal(0, 0.2), r["t"][1] + rng.normal(0, 0.2), 1.0)
        p["yaw"] = r["yaw"] + rng.normal(0, 0.05)
        if change.get("swap"):
            p["size"] = (r["size"][1], r["size"][0], r["size"][2])
        p["yaw"] += change.get("yaw", 0.0)
        out.append(p)
    return boxes(tokens, out)


def test_clean_results_give_no_warning():
    rng, tokens, rows, gt = _setup()
    assert check_conventions(evaluate(_preds(tokens, rows, rng), gt)) == []


def test_swapped_width_and_length():
    rng, tokens, rows, gt = _setup()
    warnings = check_conventions(evaluate(_preds(tokens, rows, rng, swap=True), gt))
    assert len(warnings) == 1 and "swapping w and l" in warnings[0] and "(w, l, h)" in warnings[0]


@pytest.mark.parametrize("offset,needle", [(math.pi / 2, "-π/2"), (-math.pi / 2, "+π/2"), (math.pi, "by π")])
def test_yaw_offsets(offset, needle):
    rng, tokens, rows, gt = _setup()
    warnings = check_conventions(evaluate(_preds(tokens, rows, rng, yaw=offset), gt))
    assert len(warnings) == 1 and needle in warnings[0] and "mAOE" in warnings[0]


def test_lidar_frame_results():
    rng, tokens, rows, gt = _setup()
    preds = _preds(tokens, rows, rng)
    inv = np.linalg.inv(gt.lidar2global[preds.sample])
    local = np.einsum("nij,nj->ni", inv[:, :3, :3], preds.translation) + inv[:, :3, 3]
    moved = preds.replace(translation=local)
    result = evaluate(moved, gt)
    assert result.summary["mean_ap"] < 0.05
    warnings = check_conventions(result)
    assert any("LiDAR frame" in w and "global" in w for w in warnings)
    assert convention_scores(result)["frame"]["matches_lidar_to_global"] >= 0.8 * N


def test_lidar_frame_check_on_spread_samples(monkeypatch):
    """On a large split the frame check re-matches only some samples (evenly spread), and still sees it."""
    from depthlabels.eval import conventions

    rng, tokens, rows, gt = _setup()
    preds = _preds(tokens, rows, rng)
    inv = np.linalg.inv(gt.lidar2global[preds.sample])
    local = np.einsum("nij,nj->ni", inv[:, :3, :3], preds.translation) + inv[:, :3, 3]
    result = evaluate(preds.replace(translation=local), gt)
    monkeypatch.setattr(conventions, "FRAME_CHECK_SAMPLES", 2)
    frame = convention_scores(result)["frame"]
    in_chosen = int(np.isin(result.gt.sample, [0, 3]).sum())  # samples 0 and 3 of 4
    assert frame["samples"] == 2 and frame["num_gt"] == in_chosen < len(result.gt)
    assert 0.8 * in_chosen <= frame["matches_lidar_to_global"] <= in_chosen
    assert any("LiDAR frame" in w for w in check_conventions(result))


def test_check_never_changes_the_metrics():
    rng, tokens, rows, gt = _setup()
    result = evaluate(_preds(tokens, rows, rng, swap=True), gt)
    before = json.dumps(result.summary, sort_keys=True)
    check_conventions(result)
    assert json.dumps(result.summary, sort_keys=True) == before
