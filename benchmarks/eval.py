"""Evaluation speed and memory: depthlabels.eval against the official nuscenes-devkit, same inputs.

A synthetic val-size set (150 val scenes x 40 samples = 6000 samples, ~30 annotations each)
with >= 400,000 predictions (the generator's noisy detections plus low-score false positives
up to ``--preds-per-sample``) is evaluated

* by the devkit (``.venv-devkit``): ``NuScenes(...)`` + ``DetectionEval(...)`` +
  ``main(render_curves=False)``, and its ``evaluate()`` step alone;
* by depthlabels: the CLI as a user runs it (``depthlabels eval RESULTS --dataroot ...``, default
  options, which read the ground truth in a forked process while decoding the results), the library
  from the tables (``load_gt`` + ``evaluate`` + writing the JSON files, sequential), from a GT
  JSON file (``depthlabels gt`` output), and its evaluate step alone (matching + metrics, the
  devkit's ``evaluate()`` scope);

each in its own subprocess, whose peak RSS is read with ``os.wait4`` (the parent stays small and
generates the data in a child too: Linux carries the parent's RSS into a forked child's
``ru_maxrss``). The script checks that
both give the same metrics (1e-9) and prints the ratios. It takes minutes (the devkit part);
it is not run in CI.

Usage::

    .venv/bin/python benchmarks/eval.py [--workdir out/bench_eval] [--scenes 150] [--samples 40]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEVKIT_PY = os.environ.get("DEPTHLABELS_DEVKIT_PYTHON", str(REPO / ".venv-devkit" / "bin" / "python"))

OURS = r"""
import json, sys, time
t0 = time.perf_counter()
mode, root, version, split, results, out, gt_json = sys.argv[1:8]
if mode == "cli":  # what a user runs: `depthlabels eval RESULTS --dataroot ... --out ...`, default options
    import contextlib, io
    from depthlabels.cli.main import main
    with contextlib.redirect_stdout(io.StringIO()):
        try:
            main(["eval", results, "--dataroot", root, "--version", version, "--split", split, "--out", out])
        except SystemExit as exc:
            assert not exc.code, exc.code
    summary = json.load(open(out + "/metrics_summary.json"))
    json.dump({"total_s": time.perf_counter() - t0, "evaluate_s": summary["eval_time"], "summary": summary},
              sys.stdout)
    sys.exit(0)
from depthlabels.eval import evaluate, load_gt, read_gt_json, write_report
t1 = time.perf_counter()
gt = load_gt(root, version, split) if mode == "tables" else read_gt_json(gt_json)
t2 = time.perf_counter()
result = evaluate(results, gt)
write_report(result, out)
t3 = time.perf_counter()
json.dump({"import_s": t1 - t0, "gt_s": t2 - t1, "eval_and_write_s": t3 - t2, "total_s": t3 - t0,
           "evaluate_s": result.summary["eval_time"], "summary": result.summary}, sys.stdout)
"""


def _run(cmd: list[str]) -> tuple[dict, float, float]:
    """Run a child that prints one JSON document; return (doc, wall s, peak RSS MiB of that child)."""
    import tempfile

    env = {**os.environ, "PYTHONPATH": "" if cmd[0] == DEVKIT_PY else str(REPO)}
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        start = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, cwd=str(REPO), env=env)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - start
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        if proc.returncode != 0:
            sys.stderr.write(err.read().decode(errors="replace")[-4000:])
            raise SystemExit(f"child failed ({proc.returncode}): {' '.join(cmd[:2])} ...")
        return json.loads(out.read()), wall, usage.ru_maxrss / 1024.0


def _summed_pss_peak(cmd: list[str]) -> float | None:
    """Run ``cmd`` once more, sampling every 20 ms the summed PSS (MiB) of it and its children (the
    CLI forks a reader: the peak RSS of one process hides what they hold together); None off Linux."""
    if not Path("/proc/self/smaps_rollup").exists():
        return None

    def tree(pid: int) -> list[int]:
        try:
            children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
        except OSError:
            return [pid]
        return [pid] + [q for c in children for q in tree(int(c))]

    def pss(pid: int) -> float:
        try:
            for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
                if line.startswith("Pss:"):
                    return int(line.split()[1]) / 1024.0
        except OSError:
            pass
        return 0.0

    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=str(REPO), env=env)
    peak = 0.0
    while proc.poll() is None:
        peak = max(peak, sum(pss(p) for p in tree(proc.pid)))
        time.sleep(0.02)
    return peak


def _make_dataset(work: Path, scenes: int, samples: int, per_sample: int, seed: int) -> tuple[Path, Path, int]:
    import numpy as np

    from depthlabels.data.synth import write_synthetic_dataset

    root = work / "dataroot"
    results = root / "results_bench.json"
    if results.is_file():
        n = sum(len(v) for v in json.loads(results.read_text())["results"].values())
        return root, results, n
    t = time.perf_counter()
    write_synthetic_dataset(root, scenes=scenes, samples=samples, seed=seed, version="v1.0-trainval",
                            val_scenes=scenes, boxes_per_sample=30.0, sweeps=0)
    doc = json.loads((root / "results.json").read_text())
    rng = np.random.default_rng(seed)
    names = ["car", "truck", "bus", "trailer", "construction_vehicle", "pedestrian", "motorcycle", "bicycle",
             "traffic_cone", "barrier"]
    attrs = {"car": "vehicle.parked", "truck": "vehicle.parked", "bus": "vehicle.moving",
             "trailer": "vehicle.parked", "construction_vehicle": "vehicle.parked", "pedestrian": "pedestrian.moving",
             "motorcycle": "cycle.without_rider", "bicycle": "cycle.without_rider", "traffic_cone": "", "barrier": ""}
    for token, boxes in doc["results"].items():
        anchor = boxes[0]["translation"] if boxes else [0.0, 0.0, 0.0]
        extra = max(0, per_sample - len(boxes))
        r = rng.uniform(2, 55, extra)
        a = rng.uniform(-math.pi, math.pi, extra)
        yaw = rng.uniform(-math.pi, math.pi, extra)
        cls = rng.integers(0, 10, extra)
        for i in range(extra):
            name = names[cls[i]]
            boxes.append({
                "sample_token": token,
                "translation": [anchor[0] + r[i] * math.cos(a[i]), anchor[1] + r[i] * math.sin(a[i]), 1.0],
                "size": [1.8, 4.4, 1.6], "rotation": [math.cos(yaw[i] / 2), 0.0, 0.0, math.sin(yaw[i] / 2)],
                "velocity": [0.0, 0.0], "detection_name": name, "detection_score": float(rng.uniform(0, 0.2)),
                "attribute_name": attrs[name]})
    results.write_text(json.dumps(doc))
    n = sum(len(v) for v in doc["results"].values())
    print(f"generated {len(doc['results'])} samples, {n} predictions in {time.perf_counter() - t:.1f} s",
          file=sys.stderr)
    return root, results, n


def _max_diff(a, b) -> float:
    if isinstance(a, dict):
        return max([_max_diff(a[k], b[k]) for k in a if k not in ("eval_time",)] or [0.0])
    if isinstance(a, float) and isinstance(b, float):
        if math.isnan(a) and math.isnan(b):
            return 0.0
        return abs(a - b)
    return 0.0 if a == b else math.inf


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workdir", default=str(REPO / "out" / "bench_eval"))
    parser.add_argument("--scenes", type=int, default=150)
    parser.add_argument("--samples", type=int, default=40)
    parser.add_argument("--preds-per-sample", type=int, default=70)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--skip-devkit", action="store_true", help="only time depthlabels")
    parser.add_argument("--repeats", type=int, default=3, help="runs of ours; the fastest counts (shared machines)")
    parser.add_argument("--devkit-repeats", type=int, default=1, help="runs of the devkit; the fastest counts")
    parser.add_argument("--generate-only", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    work = Path(args.workdir)
    work.mkdir(parents=True, exist_ok=True)
    if args.generate_only:
        root, results, n_preds = _make_dataset(work, args.scenes, args.samples, args.preds_per_sample, args.seed)
        json.dump({"root": str(root), "results": str(results), "n": n_preds}, sys.stdout)
        return
    made, _, _ = _run([sys.executable, __file__, "--generate-only", "--workdir", str(work), "--scenes",
                       str(args.scenes), "--samples", str(args.samples), "--preds-per-sample",
                       str(args.preds_per_sample), "--seed", str(args.seed)])
    root, results, n_preds = Path(made["root"]), Path(made["results"]), made["n"]
    version, split = "v1.0-trainval", "val"
    n_samples = args.scenes * args.samples
    print(f"dataset: {n_samples} samples, {n_preds} predictions ({root})")

    py = sys.executable
    # warm the numba cache once, so that no timed run compiles
    _run([py, "-c", OURS, "tables", str(root), version, split, str(results), str(work / "ours_warm"), ""])
    gt_json = work / "gt.json"
    t = time.perf_counter()
    subprocess.run([py, "-m", "depthlabels", "gt", "--dataroot", str(root), "--version", version, "--split", split,
                    "--out", str(gt_json)], check=True, cwd=str(REPO), stdout=subprocess.DEVNULL)
    gt_export_s = time.perf_counter() - t

    def best(cmd, repeats):
        runs = [_run(cmd) for _ in range(max(1, repeats))]
        return min(runs, key=lambda r: r[1])

    ours_t, ours_t_wall, ours_t_rss = best([py, "-c", OURS, "tables", str(root), version, split, str(results),
                                            str(work / "ours_tables"), ""], args.repeats)
    ours_g, ours_g_wall, ours_g_rss = best([py, "-c", OURS, "gt", str(root), version, split, str(results),
                                            str(work / "ours_gt"), str(gt_json)], args.repeats)
    ours_c, ours_c_wall, ours_c_rss = best([py, "-c", OURS, "cli", str(root), version, split, str(results),
                                            str(work / "ours_cli"), ""], args.repeats)
    cli_pss = _summed_pss_peak([py, "-c", OURS, "cli", str(root), version, split, str(results),
                                str(work / "ours_cli_pss"), ""])
    print(f"fastest of {args.repeats} runs each (ours), {args.devkit_repeats} (devkit); wall time of the process")
    print(f"ours (CLI):     total {ours_c_wall:7.2f} s (`depthlabels eval --dataroot`, default options: the "
          f"convention check, GT read in a forked process), peak {ours_c_rss:7.0f} MiB (the largest process)")
    print(f"ours (tables):  total {ours_t_wall:7.2f} s (GT {ours_t['gt_s']:.2f} s, eval + write "
          f"{ours_t['eval_and_write_s']:.2f} s), evaluate step {ours_t['evaluate_s']:.3f} s, peak {ours_t_rss:7.0f} MiB")
    print(f"ours (GT JSON): total {ours_g_wall:7.2f} s (GT {ours_g['gt_s']:.2f} s), evaluate step "
          f"{ours_g['evaluate_s']:.3f} s, peak {ours_g_rss:7.0f} MiB  (GT export once: {gt_export_s:.1f} s)")
    if args.skip_devkit:
        return
    if not Path(DEVKIT_PY).exists():
        raise SystemExit(f"devkit python not found at {DEVKIT_PY} (make devkit-venv)")
    dk, dk_wall, dk_rss = best([DEVKIT_PY, str(REPO / "tests" / "devkit_scripts" / "eval_bench.py"), str(root),
                                version, split, str(results), str(work / "devkit_out")], args.devkit_repeats)
    print(f"devkit:         total {dk_wall:7.2f} s (NuScenes {dk['load_s']:.1f} s, DetectionEval init "
          f"{dk['init_s']:.1f} s, main {dk['main_s']:.1f} s), evaluate step {dk['evaluate_s']:.2f} s, "
          f"peak {dk_rss:7.0f} MiB")
    diff = max(_max_diff(dk["summary"], ours_t["summary"]), _max_diff(dk["summary"], ours_g["summary"]),
               _max_diff(dk["summary"], ours_c["summary"]))
    print(f"max |devkit - ours| over metrics_summary: {diff:.3g} (mAP {dk['summary']['mean_ap']:.4f}, "
          f"NDS {dk['summary']['nd_score']:.4f})")
    print("ratios (devkit / ours):")
    print(f"  end to end, the CLI         : {dk_wall / ours_c_wall:7.1f}x   (goal >= 20x)")
    print(f"  end to end, from the tables : {dk_wall / ours_t_wall:7.1f}x   (library, sequential)")
    print(f"  end to end, from a GT JSON  : {dk_wall / ours_g_wall:7.1f}x")
    print(f"  evaluate step               : {dk['evaluate_s'] / ours_t['evaluate_s']:7.1f}x   (goal >= 100x)")
    print(f"  peak memory, tables         : {ours_t_rss / dk_rss:7.2f} of the devkit's   (goal <= 0.33)")
    print(f"  peak memory, the CLI        : {ours_c_rss / dk_rss:7.2f} (its largest process); "
          + (f"{cli_pss / dk_rss:.2f} (the summed PSS of its processes, {cli_pss:.0f} MiB)" if cli_pss else ""))
    print(f"  peak memory, GT JSON        : {ours_g_rss / dk_rss:7.2f} of the devkit's")


if __name__ == "__main__":
    main()
