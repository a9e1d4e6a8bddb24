"""Table loading: depthlabels' NuScenesTables vs the official nuscenes.NuScenes (the anchor).

Writes (or reuses) a synthetic val-size dataroot with depthlabels.data.synth, then loads it in
fresh subprocesses, alternating ours and the devkit's, and prints the load time and the peak
memory (``ru_maxrss``) of each, and their ratios::

    .venv/bin/python benchmarks/load_tables.py                      # 150 scenes x 40 samples
    .venv/bin/python benchmarks/load_tables.py --scenes 20 --repeat 1
    .venv/bin/python benchmarks/load_tables.py --scenes 850 --repeat 1   # trainval size: 34,000 samples
    .venv/bin/python benchmarks/load_tables.py --dataroot DIR --repeat 1  # an existing dataroot (DIR/v1.0-trainval)

Time is the constructor only (imports excluded), wall and CPU (the CPU time is the fairer
number on a shared machine). Peak memory is reported as the process's whole peak and as the
increase over the peak after imports.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
VERSION = "v1.0-trainval"

_CHILD = r"""
import json, resource, sys, time
root, version, which = sys.argv[1:4]
if which == "ours":
    from depthlabels.data.nuscenes import NuScenesTables as load
    kwargs = {}
else:
    from nuscenes.nuscenes import NuScenes as load
    kwargs = {"verbose": False}
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0, c0 = time.perf_counter(), time.process_time()
tables = load(dataroot=root, version=version, **kwargs)
seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"seconds": seconds, "cpu": cpu, "peak_kib": after, "import_peak_kib": before}))
"""


def _python(which: str) -> str:
    if which == "ours":
        return sys.executable
    devkit = os.environ.get("DEPTHLABELS_DEVKIT_PYTHON") or str(REPO / ".venv-devkit" / "bin" / "python")
    if not Path(devkit).exists():
        sys.exit(f"nuscenes-devkit venv not found at {devkit} (run `make devkit-venv`)")
    return devkit


def _run(which: str, root: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(REPO) if which == "ours" else ""}
    proc = subprocess.run([_python(which), "-c", _CHILD, str(root), VERSION, which],
                          capture_output=True, text=True, env=env, cwd=str(REPO))
    if proc.returncode != 0:
        sys.exit(f"{which} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout)


def _dataset(out: Path, scenes: int, samples: int, sweeps: int, boxes: float) -> Path:
    root = out / f"synth-{scenes}x{samples}-sw{sweeps}-b{boxes:g}"
    if (root / VERSION / "sample_data.json").exists():
        return root
    # in a subprocess: Linux carries a parent's peak RSS over into the ru_maxrss of the children
    # it starts afterwards, so this process must stay small
    code = ("import sys; from depthlabels.data.synth import write_synthetic_dataset as w; "
            "w(sys.argv[1], scenes=int(sys.argv[2]), samples=int(sys.argv[3]), seed=0, version=sys.argv[4], "
            "results=False, sweeps=int(sys.argv[5]), boxes_per_sample=float(sys.argv[6]))")
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code, str(root), str(scenes), str(samples), VERSION, str(sweeps), str(boxes)],
                   check=True, cwd=str(REPO))
    print(f"wrote {root} in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return root


def _count_records(path: Path) -> int:
    """Records of a table, counted without loading it (streamed in 16 MiB chunks)."""
    count, tail = 0, b""
    with open(path, "rb") as f:
        while chunk := f.read(1 << 24):
            data = tail + chunk
            count += data.count(b'"token"')
            tail = data[-8:]
            count -= tail.count(b'"token"')
    return count + tail.count(b'"token"')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=150)
    parser.add_argument("--samples", type=int, default=40)
    parser.add_argument("--sweeps", type=int, default=8,
                        help="non-keyframes per sensor between keyframes; 8 gives ~75 sample_data per sample, "
                             "as trainval (2.6M / 34k)")
    parser.add_argument("--boxes", type=float, default=35.0, help="annotations per sample (trainval: ~35)")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", type=Path, default=REPO / "out" / "bench")
    parser.add_argument("--dataroot", type=Path, default=None,
                        help=f"load this dataroot (its {VERSION}/ tables) instead of writing one; "
                             "--scenes, --samples, --sweeps, --boxes and --out are then unused")
    args = parser.parse_args()

    if args.dataroot is not None:
        root = args.dataroot
        if not (root / VERSION / "sample_data.json").is_file():
            sys.exit(f"{root}: no {VERSION}/sample_data.json: not a {VERSION} dataroot")
    else:
        root = _dataset(args.out, args.scenes, args.samples, args.sweeps, args.boxes)
    sizes = {p.name: p.stat().st_size for p in (root / VERSION).glob("*.json")}
    counts = {name: _count_records(root / VERSION / f"{name}.json")
              for name in ("sample", "sample_data", "sample_annotation", "ego_pose")}
    print(f"dataroot {root}: {sum(sizes.values()) / 2**20:.0f} MiB of tables; "
          + ", ".join(f"{v} {k}" for k, v in counts.items()))

    results: dict[str, list[dict]] = {"ours": [], "devkit": []}
    for _ in range(args.repeat):
        for which in ("devkit", "ours"):
            results[which].append(_run(which, root))

    def summary(which: str) -> tuple[float, float, float, float]:
        runs = results[which]
        seconds = statistics.median(r["seconds"] for r in runs)
        cpu = statistics.median(r["cpu"] for r in runs)
        peak = statistics.median(r["peak_kib"] for r in runs) / 1024
        grown = statistics.median(r["peak_kib"] - r["import_peak_kib"] for r in runs) / 1024
        return seconds, cpu, peak, grown

    s_ours, c_ours, m_ours, g_ours = summary("ours")
    s_dev, c_dev, m_dev, g_dev = summary("devkit")
    print(f"{'':22s}{'load s':>10s}{'cpu s':>10s}{'peak MiB':>12s}{'peak - imports MiB':>20s}")
    print(f"{'nuscenes.NuScenes':22s}{s_dev:10.2f}{c_dev:10.2f}{m_dev:12.0f}{g_dev:20.0f}")
    print(f"{'NuScenesTables':22s}{s_ours:10.2f}{c_ours:10.2f}{m_ours:12.0f}{g_ours:20.0f}")
    print(f"ratio devkit / ours: wall time {s_dev / s_ours:.2f}x, cpu time {c_dev / c_ours:.2f}x, "
          f"peak memory {m_dev / m_ours:.2f}x, peak memory above imports {g_dev / g_ours:.2f}x "
          f"(median of {args.repeat})")
    # the targets of issue 11: faster than the devkit, at most half its memory
    print(f"time:   devkit / ours = {s_dev / s_ours:.2f}x wall, {c_dev / c_ours:.2f}x cpu (target > 1)")
    print(f"memory: ours / devkit = {m_ours / m_dev:.2f} of its peak (target <= 0.5)")


if __name__ == "__main__":
    main()
