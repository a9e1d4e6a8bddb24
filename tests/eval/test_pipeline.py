"""run_evaluation (what `depthlabels eval` runs): the results are decoded and the ground truth read
in two forked processes; the outcome equals the sequential run, errors and warnings included."""

from __future__ import annotations

import json
import warnings

import pytest

from depthlabels.errors import DatasetError, ResultsError
from depthlabels.eval import evaluate, pipeline, write_gt_json
from depthlabels.eval.oddities import EvalInputWarning


def _strip(summary):
    return json.dumps({k: v for k, v in summary.items() if k != "eval_time"})


@pytest.mark.parametrize("forked", [True, False])
def test_same_numbers_forked_or_not(synth_root, synth_gt, tmp_path, monkeypatch, forked):
    if not forked:
        monkeypatch.setattr(pipeline, "_can_fork", lambda: False)
    elif not pipeline._can_fork():
        pytest.skip("needs fork and two cores")
    results = synth_root / "results.json"
    run = pipeline.run_evaluation(results, tmp_path / "a", dataroot=synth_root, version="v1.0-mini", split="mini_val")
    expected = evaluate(results, synth_gt).summary
    assert _strip(run.result.summary) == _strip(expected)
    gt_file = write_gt_json(synth_gt, tmp_path / "gt.json")
    run = pipeline.run_evaluation(results, tmp_path / "b", gt_json=gt_file)
    assert _strip(run.result.summary) == _strip(expected)


def test_errors_come_in_the_sequential_order(synth_root, tmp_path):
    bad_results = tmp_path / "bad.json"
    bad_results.write_text("{")
    with pytest.raises(DatasetError):  # the tables' error first, as the sequential run gives it
        pipeline.run_evaluation(bad_results, tmp_path / "o", dataroot=tmp_path, version="v1.0-mini", split="mini_val")
    with pytest.raises(ResultsError, match="not valid JSON"):
        pipeline.run_evaluation(bad_results, tmp_path / "o", dataroot=synth_root, version="v1.0-mini",
                                split="mini_val")


def test_warnings_of_both_processes_arrive(synth_root, tmp_path):
    doc = json.loads((synth_root / "results.json").read_text())
    first = next(b for boxes in doc["results"].values() for b in boxes)
    first["detection_score"] = 2.0
    path = tmp_path / "odd.json"
    path.write_text(json.dumps(doc))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pipeline.run_evaluation(path, tmp_path / "o", dataroot=synth_root, version="v1.0-mini", split="mini_val",
                                convention_check=False)
    odd = [str(w.message) for w in caught if issubclass(w.category, EvalInputWarning)]
    assert len(odd) == 1 and "detection_score above 1" in odd[0]
    with pytest.raises(ResultsError, match="strict"):
        pipeline.run_evaluation(path, tmp_path / "o", dataroot=synth_root, version="v1.0-mini", split="mini_val",
                                strict=True)


@pytest.mark.parametrize("forked", [True, False])
def test_warnings_come_in_the_sequential_order(tmp_path, monkeypatch, forked):
    # the ground truth's (read in the child) before the results' (decoded here), as a sequential run
    from depthlabels.data.synth import synthetic_results, synthetic_tables, write_results_document, write_tables

    if not forked:
        monkeypatch.setattr(pipeline, "_can_fork", lambda: False)
    elif not pipeline._can_fork():
        pytest.skip("needs fork and two cores")
    ds = synthetic_tables(2, 3, 4, "v1.0-mini", boxes_per_sample=8, sweeps=0)  # mini_val names 2 scenes: 1 absent
    write_tables(tmp_path / "d", ds)
    doc = synthetic_results(ds, seed=1)
    first = next(boxes for boxes in doc["results"].values() if boxes)[0]
    first["detection_score"] = 2.0
    results = write_results_document(tmp_path / "r.json", doc)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pipeline.run_evaluation(results, tmp_path / "o", dataroot=tmp_path / "d", version="v1.0-mini",
                                split="mini_val", convention_check=False, subset=True)
    odd = [str(w.message) for w in caught if issubclass(w.category, EvalInputWarning)]
    assert len(odd) == 2 and "absent" in odd[0] and "detection_score above 1" in odd[1], odd
