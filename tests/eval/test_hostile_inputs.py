"""Hostile or odd inputs of `eval` and `gt`: one error line (exit 2) or one warning line per kind,
never a traceback, a hang or unbounded reading."""

from __future__ import annotations

import json
import math
import os
import shutil
import threading

import pytest
from click.testing import CliRunner

from depthlabels.errors import DatasetError, ResultsError
from depthlabels.eval import gt_json, load_gt, load_results, loaders, read_gt_json, write_gt_json
from tests.eval._builders import ground_truth, results_doc

TOKENS = ["a" * 32, "b" * 32]
ROWS = [{"s": 0, "t": (10.0, 0.0), "name": "car", "attr": "vehicle.parked", "score": 0.9},
        {"s": 1, "t": (5.0, 5.0), "name": "barrier", "score": 0.7}]


def _cli(*args):
    from depthlabels.cli.main import cli

    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def _one_error_line(result) -> str:
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in result.output, result.output
    return lines[0]


@pytest.fixture()
def files(tmp_path):
    gt = ground_truth(TOKENS, [{"s": 0, "t": (10.0, 0.0)}, {"s": 1, "t": (5.0, 5.0), "name": "barrier"}])
    gt_path = write_gt_json(gt, tmp_path / "gt.json")
    doc = results_doc(TOKENS, ROWS)
    results = tmp_path / "results.json"
    results.write_text(json.dumps(doc))
    return tmp_path, results, gt_path, doc


# -- what is not a regular file, or too large ------------------------------------------------------
@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_device_is_refused_before_reading(files):
    tmp, results, gt_path, _ = files
    with pytest.raises(ResultsError, match="/dev/zero: not a regular file"):
        load_results("/dev/zero")
    with pytest.raises(DatasetError, match="/dev/zero: not a regular file"):
        read_gt_json("/dev/zero")
    assert "not a regular file" in _one_error_line(_cli("eval", "/dev/zero", "--gt", gt_path, "--out", tmp / "o"))
    assert "not a regular file" in _one_error_line(_cli("eval", results, "--gt", "/dev/zero", "--out", tmp / "o"))


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_fifo_is_refused_without_blocking(files):
    tmp, results, gt_path, _ = files
    fifo = tmp / "fifo.json"
    os.mkfifo(fifo)
    writer = threading.Thread(target=lambda: open(fifo, "wb").close(), daemon=True)
    writer.start()  # so that opening the FIFO for reading cannot block the test
    with pytest.raises(ResultsError, match="not a regular file"):
        load_results(fifo)
    writer.join(timeout=5)


def test_size_limits(files, monkeypatch):
    tmp, results, gt_path, _ = files
    monkeypatch.setattr(loaders, "MAX_RESULTS_BYTES", results.stat().st_size - 1)
    with pytest.raises(ResultsError, match="more than the"):
        load_results(results)
    monkeypatch.setattr(gt_json, "MAX_GT_BYTES", 10)
    with pytest.raises(DatasetError, match="more than the 10 bytes a GT file may have"):
        read_gt_json(gt_path)


# -- deep nesting and integers beyond int64 ----------------------------------------------------------
def test_deep_nesting_in_a_gt_file(files):
    tmp, results, _, _ = files
    deep = tmp / "deep_gt.json"
    deep.write_text('{"format": "depthlabels-gt", "format_version": 1, "samples": ' + "[" * 100000
                    + "]" * 100000 + "}")
    with pytest.raises(DatasetError, match="sample #0"):  # a typed field: refused at the first level
        read_gt_json(deep)
    deep.write_text('{"format": "depthlabels-gt", "format_version": 1, "samples": [], "source": {"x": '
                    + "[" * 100000 + "]" * 100000 + "}}")
    with pytest.raises(DatasetError, match="nested too deep"):
        read_gt_json(deep)
    assert "nested too deep" in _one_error_line(_cli("eval", results, "--gt", deep, "--out", tmp / "o"))


def test_integers_beyond_int64(files):
    tmp, results, gt_path, doc = files
    gt_doc = json.loads(gt_path.read_text())
    gt_doc["samples"][0]["boxes"][0]["num_pts"] = 2**70
    big = tmp / "big_gt.json"
    big.write_text(json.dumps(gt_doc))
    with pytest.raises(DatasetError, match="num_pts"):
        read_gt_json(big)
    doc["results"][TOKENS[0]][0]["num_pts"] = 2**70  # only "!= 0" matters: read, as the devkit does
    doc["results"][TOKENS[1]][0]["num_pts"] = -(2**70)
    path = tmp / "big.json"
    path.write_text(json.dumps(doc))
    boxes, _ = load_results(path)
    assert boxes.num_pts.tolist() == [2**63 - 1, -(2**63 - 1)]
    doc["results"][TOKENS[1]][0]["translation"] = [10**400, 0, 0]
    path.write_text(json.dumps(doc))
    assert "float64 range" in _one_error_line(_cli("eval", path, "--gt", gt_path, "--out", tmp / "o"))


# -- NaN in the tables: the same refusal in every command ----------------------------------------------
def test_nan_annotation_is_refused_by_eval_and_gt_alike(tmp_path, synth_root):
    root = tmp_path / "data"
    shutil.copytree(synth_root, root)
    gt = load_gt(root, "v1.0-mini", "mini_val")
    table = root / "v1.0-mini" / "sample_annotation.json"
    anns = json.loads(table.read_text())
    evaluated = {tuple(t) for t in gt.boxes.translation.tolist()}
    ann = next(a for a in anns if tuple(a["translation"]) in evaluated)
    ann["translation"][1] = math.nan
    table.write_text(json.dumps(anns))  # a NaN literal, as Python's json writes it
    with pytest.raises(DatasetError, match=f"record '{ann['token']}': field 'translation': not finite"):
        load_gt(root, "v1.0-mini", "mini_val")
    out = tmp_path / "gt.json"
    line = _one_error_line(_cli("gt", "--dataroot", root, "--version", "v1.0-mini", "--split", "mini_val",
                                "--out", out))
    assert ann["token"] in line and not out.exists()
    line = _one_error_line(_cli("eval", synth_root / "results.json", "--dataroot", root, "--version", "v1.0-mini",
                                "--split", "mini_val", "--out", tmp_path / "o"))
    assert ann["token"] in line


# -- odd but accepted: one warning line per kind; --strict refuses -------------------------------------
def test_cli_warns_once_per_kind_and_strict_refuses(files):
    tmp, results, gt_path, doc = files
    for boxes in doc["results"].values():
        for b in boxes:
            b["rotation"] = [2 * r for r in b["rotation"]]  # every box: one line, count 2
    doc["results"][TOKENS[1]][0]["detection_score"] = 1.5
    results.write_text(json.dumps(doc))
    r = _cli("eval", results, "--gt", gt_path, "--out", tmp / "o")
    assert r.exit_code == 0, r.output
    warnings = [line for line in r.stderr.splitlines() if line.startswith("warning: ")]
    assert len(warnings) == 2, r.stderr
    assert any("2 x a non-unit quaternion" in w and f"sample '{TOKENS[0]}', box 0" in w for w in warnings)
    assert any("1 x a detection_score above 1" in w and f"sample '{TOKENS[1]}', box 0" in w for w in warnings)
    line = _one_error_line(_cli("eval", results, "--gt", gt_path, "--out", tmp / "o2", "--strict"))
    assert f"sample '{TOKENS[0]}', box 0, field 'rotation'" in line and "--strict" in line
