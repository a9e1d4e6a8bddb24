"""`depthlabels eval` and `depthlabels gt` in-process (CliRunner)."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from depthlabels.cli.main import cli, main
from depthlabels.eval import evaluate


def _run(*args):
    return CliRunner().invoke(cli, list(map(str, args)), catch_exceptions=False)


def test_help_lists_the_options():
    result = _run("eval", "--help")
    assert result.exit_code == 0
    for option in ("--dataroot", "--gt", "--plots", "--ray-analysis", "--distance-bins", "--subset", "--config"):
        assert option in result.output
    assert _run("gt", "--help").exit_code == 0


def test_eval_from_dataroot_then_from_gt_file(tmp_path, synth_root, synth_gt):
    results = synth_root / "results.json"
    out = tmp_path / "a"
    r = _run("eval", results, "--dataroot", synth_root, "--version", "v1.0-mini", "--split", "mini_val", "--out", out,
             "--distance-bins", "0,20,50", "--ray-analysis", "--plots")
    assert r.exit_code == 0, r.output
    assert "pedestrian AP @ 0.5 / 1.0 / 4.0 m: " in r.output and "NDS:" in r.output
    assert "Per-class results:" in r.output and "Depth-ray false positives" in r.output
    summary = json.loads((out / "metrics_summary.json").read_text())
    expected = evaluate(results, synth_gt).summary
    assert summary["nd_score"] == expected["nd_score"] and summary["label_aps"] == expected["label_aps"]
    assert json.loads((out / "metrics_details.json").read_text()).keys() >= {"car:0.5", "barrier:4.0"}
    assert set(json.loads((out / "metrics_distance.json").read_text())) == {"0-20", "20-50"}
    assert json.loads((out / "ray_analysis.json").read_text())["origin"] == "camera"
    assert (out / "plots" / "pedestrian_pr_0.5_1_4.png").is_file()
    ped = summary["label_aps"]["pedestrian"]
    assert f"{ped['0.5']:.4f} / {ped['1.0']:.4f} / {ped['4.0']:.4f}" in r.output
    # the closing line names every file written, and only those
    written = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert len(written) > 10 and "ray_analysis.json" in written and "plots/pedestrian_pr_0.5_1_4.png" in written
    last = r.output.strip().splitlines()[-1]
    assert last.startswith(f"wrote {len(written)} files into {out}: ")
    assert sorted(last.split(": ", 1)[1].split(", ")) == written

    gt_file = tmp_path / "gt.json"
    r = _run("gt", "--dataroot", synth_root, "--version", "v1.0-mini", "--split", "mini_val", "--out", gt_file)
    assert r.exit_code == 0 and gt_file.is_file()
    r = _run("eval", results, "--gt", gt_file, "--out", tmp_path / "b")
    assert r.exit_code == 0, r.output
    again = json.loads((tmp_path / "b" / "metrics_summary.json").read_text())
    strip = lambda d: json.dumps({k: v for k, v in d.items() if k != "eval_time"})  # noqa: E731 (NaN-safe)
    assert strip(again) == strip(summary)


@pytest.mark.parametrize("args,needle", [
    (["--gt", "GT", "--dataroot", "D"], "either --gt or --dataroot"),
    ([], "ground truth is missing"),
    (["--gt", "GT", "--distance-bins", "5,1"], "distance bins"),
    (["--gt", "GT", "--config", "nope"], "unknown configuration"),
])
def test_usage_errors_exit_2(tmp_path, args, needle):
    results = tmp_path / "r.json"
    results.write_text(json.dumps({"meta": {}, "results": {}}))
    gt = tmp_path / "gt.json"
    gt.write_text(json.dumps({"format": "depthlabels-gt", "format_version": 1, "samples": []}))
    args = [str(gt) if a == "GT" else str(tmp_path) if a == "D" else a for a in args]
    r = _run("eval", results, "--out", tmp_path / "o", *args)
    assert r.exit_code == 2 and needle in r.output + r.stderr
    assert "Traceback" not in r.output


def test_main_maps_library_errors_to_exit_2(tmp_path, capsys):
    bad = tmp_path / "r.json"
    bad.write_text("{")
    gt = tmp_path / "gt.json"
    gt.write_text(json.dumps({"format": "depthlabels-gt", "format_version": 1, "samples": []}))
    with pytest.raises(SystemExit) as info:
        main(["eval", str(bad), "--gt", str(gt), "--out", str(tmp_path / "o")])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "not valid JSON" in err and "Traceback" not in err


def test_gt_command_bad_dataroot_exit_2(tmp_path):
    r = _run("gt", "--dataroot", tmp_path, "--version", "v1.0-mini", "--split", "mini_val", "--out", tmp_path / "g.json")
    assert r.exit_code == 2 and "error:" in r.stderr


def test_absent_split_scenes_warn_once_and_strict_refuses(tmp_path):
    """A partial copy of a split: `gt` and `eval` warn in one line and go on; --strict exits 2."""
    from depthlabels.data.synth import synthetic_results, synthetic_tables, write_results_document, write_tables

    ds = synthetic_tables(2, 3, 4, "v1.0-mini", boxes_per_sample=8, sweeps=0)  # mini_val names 2 scenes
    write_tables(tmp_path / "d", ds)
    results = write_results_document(tmp_path / "r.json", synthetic_results(ds, seed=1))
    args = ["--dataroot", tmp_path / "d", "--version", "v1.0-mini", "--split", "mini_val"]
    for command in (["gt", *args, "--out", tmp_path / "gt.json"], ["eval", results, *args, "--out", tmp_path / "o"]):
        r = _run(*command)
        assert r.exit_code == 0, r.output
        lines = [line for line in r.stderr.splitlines() if line.startswith("warning: ")]
        assert len(lines) == 1 and "absent" in lines[0] and "1 of 2" in lines[0], r.stderr
        r = _run(*command, "--strict")
        assert r.exit_code == 2 and r.stderr.startswith("error: ") and "strict" in r.stderr
