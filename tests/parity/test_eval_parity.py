"""Our evaluation against the official nuscenes-devkit 1.2.0 ``DetectionEval``, number by number.

All cases (tests/parity/_cases.py: randomized synthetic sets with the edge cases) are written
once, evaluated by the devkit in one subprocess (tests/devkit_scripts/eval_parity.py) and by
us; every value of metrics_summary.json (except ``eval_time``) and every curve of
metrics_details.json must agree to 1e-9, with the same keys in the same order.
"""

from __future__ import annotations

import json
import math

import pytest

from depthlabels.eval import evaluate, load_gt
from depthlabels.eval.config import load_config
from tests._devkit import run_devkit
from tests.parity._cases import BUILDERS, build_cases

pytestmark = pytest.mark.devkit

TOL = 1e-9


@pytest.fixture(scope="module")
def parity(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval_parity")
    cases = build_cases(root / "cases")
    listing = root / "cases.json"
    listing.write_text(json.dumps([c.devkit_entry(root / "devkit_out") for c in cases]))
    devkit = {entry["name"]: entry for entry in run_devkit("eval_parity.py", str(listing))}
    ours = {}
    for case in cases:
        gt = load_gt(case.dataroot, case.version, case.eval_set)
        config = load_config(case.config) if case.config else None
        result = evaluate(case.results, gt, config)
        ours[case.name] = {"summary": json.loads(json.dumps(result.summary)),
                           "details": json.loads(json.dumps(result.details())),
                           "counts": result.filter_counts}
    return devkit, ours


def _diff(a, b, path="") -> list[str]:
    if isinstance(a, dict):
        if list(a) != list(b):
            return [f"{path}: keys {list(a)} != {list(b)}"]
        return [d for k in a for d in _diff(a[k], b[k], f"{path}/{k}")]
    if isinstance(a, list):
        if len(a) != len(b):
            return [f"{path}: length {len(a)} != {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _diff(x, y, f"{path}[{i}]")]
    if isinstance(a, float) or isinstance(b, float):
        if isinstance(a, bool) or isinstance(b, bool) or a is None or b is None:
            return [f"{path}: {a!r} != {b!r}"]
        if (math.isnan(a) and math.isnan(b)) or a == b:  # (a == b: also equal infinities)
            return []
        return [] if abs(a - b) <= TOL else [f"{path}: devkit {a!r} != ours {b!r}"]
    return [] if a == b else [f"{path}: devkit {a!r} != ours {b!r}"]


def test_enough_cases():
    assert len(BUILDERS) >= 20


@pytest.mark.parametrize("name", [name for name, _ in BUILDERS])
def test_summary_identical(parity, name):
    devkit, ours = parity
    entry = devkit[name]
    assert "error" not in entry, entry.get("traceback")
    expected = {k: v for k, v in entry["summary"].items() if k != "eval_time"}
    got = {k: v for k, v in ours[name]["summary"].items() if k != "eval_time"}
    assert list(entry["summary"]) == list(ours[name]["summary"])
    # our cfg is the devkit's eight keys, then the class rules (so that it loads back whole)
    rules = {k: got["cfg"].pop(k) for k in list(got["cfg"])[len(expected["cfg"]):]}
    assert set(rules) == {"ignored_tp_metrics", "yaw_period"}
    diffs = _diff(expected, got)
    assert not diffs, "\n".join(diffs[:20])


@pytest.mark.parametrize("name", [name for name, _ in BUILDERS])
def test_details_identical(parity, name):
    devkit, ours = parity
    diffs = _diff(devkit[name]["details"], ours[name]["details"])
    assert not diffs, "\n".join(diffs[:20])


def test_cases_are_not_trivial(parity):
    """The edge cases must exercise what they claim: nonzero and imperfect scores, NaN TP errors."""
    devkit, _ = parity
    s = {name: devkit[name]["summary"] for name in devkit}
    perfect = s["perfect"]["mean_dist_aps"].values()
    assert all(ap > 0.9 or ap == 0.0 for ap in perfect) and sum(ap > 0.999 for ap in perfect) >= 5
    assert 0.05 < s["random_a"]["mean_ap"] < 0.95
    assert s["lidar_frame"]["mean_ap"] < 0.05
    assert s["empty_class_predictions"]["mean_dist_aps"]["truck"] == 0.0
    assert s["class_without_gt"]["mean_dist_aps"]["bus"] == 0.0
    assert math.isnan(s["random_b"]["label_tp_errors"]["traffic_cone"]["orient_err"])
    aps = s["match_threshold"]["label_aps"]["car"]
    assert aps["0.5"] < aps["4.0"]
    _, ours = parity
    racks = ours["bike_racks"]["counts"]
    assert racks["pred"].after_bike_racks < racks["pred"].after_points  # the rack filter did remove boxes
    assert racks["gt"].after_bike_racks < racks["gt"].after_points
    zero = ours["random_a"]["counts"]["gt"]
    assert zero.after_points < zero.after_distance  # zero-point GT boxes exist and are dropped
    assert ours["num_pts_field"]["counts"]["pred"].after_points < ours["num_pts_field"]["counts"]["pred"].after_distance
