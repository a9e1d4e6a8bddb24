"""DetectionMetric: update() / compute() from a training loop gives `depthlabels eval`'s numbers."""

from __future__ import annotations

import json

import pytest

from depthlabels.errors import ConfigError, ResultsError
from depthlabels.eval import DetectionMetric, evaluate, load_results


def _strip(summary: dict) -> str:
    return json.dumps({k: v for k, v in summary.items() if k not in ("eval_time", "meta")})  # NaN-safe


@pytest.fixture(scope="module")
def cli_summary(synth_root, tmp_path_factory):
    from click.testing import CliRunner

    from depthlabels.cli.main import cli

    out = tmp_path_factory.mktemp("metric_cli")
    r = CliRunner().invoke(cli, ["eval", str(synth_root / "results.json"), "--dataroot", str(synth_root),
                                 "--version", "v1.0-mini", "--split", "mini_val", "--out", str(out)],
                           catch_exceptions=False)
    assert r.exit_code == 0, r.output
    return json.loads((out / "metrics_summary.json").read_text())


def test_batches_give_the_numbers_of_depthlabels_eval(synth_root, synth_gt, cli_summary):
    results = json.loads((synth_root / "results.json").read_text())["results"]
    tokens = list(results)
    metric = DetectionMetric(synth_gt)
    for start in range(0, len(tokens), 3):  # batches of three samples, in the file's order
        metric.update({t: results[t] for t in tokens[start:start + 3]})
    assert len(metric) == len(tokens) and metric.num_boxes() == sum(map(len, results.values())) > 20
    summary = metric.compute()
    assert 0 < summary["mean_ap"] < 1 and _strip(summary) == _strip(cli_summary)
    assert metric.result.summary is summary


def test_arrays_and_a_whole_document_give_the_same(synth_root, synth_gt, cli_summary):
    boxes, meta = load_results(synth_root / "results.json")
    metric = DetectionMetric(synth_gt, meta=meta)
    metric.update(boxes)
    assert _strip(metric.compute()) == _strip(cli_summary)
    metric.reset()
    assert len(metric) == 0
    metric.update(json.loads((synth_root / "results.json").read_text()))
    assert _strip(metric.compute()) == _strip(cli_summary)


def test_partial_pass_needs_subset(synth_root, synth_gt):
    results = json.loads((synth_root / "results.json").read_text())["results"]
    part = dict(list(results.items())[:4])
    metric = DetectionMetric(synth_gt)
    metric.update(part)
    with pytest.raises(ResultsError, match="missing from the results"):
        metric.compute()
    quick = DetectionMetric(synth_gt, subset=True)
    quick.update(part)
    expected = evaluate({"meta": {}, "results": part}, synth_gt, subset=True).summary
    assert _strip(quick.compute()) == _strip(expected)
    assert len(quick.result.ground_truth.sample_tokens) == 4


def test_bad_updates(synth_root, synth_gt):
    results = json.loads((synth_root / "results.json").read_text())["results"]
    token = next(iter(results))
    metric = DetectionMetric(synth_gt)
    metric.update({token: results[token]})
    with pytest.raises(ResultsError, match=f"sample '{token}'.*earlier update"):
        metric.update({token: []})
    with pytest.raises(ConfigError, match="predictions: expected"):
        metric.update([1, 2])
    with pytest.raises(ConfigError, match="ground_truth: expected a GroundTruth"):
        DetectionMetric(results)
