"""Format 1's code for the benchmarks' anchors: the target store of the last commit before format 2.

Format 1 (one file per sample per array, no checksums) is gone from the package. Its code is the
``depthlabels/`` of the commit before the one that removed ``depthlabels/_store_layout.py``,
extracted with ``git archive`` into a directory (:func:`format1_code`) and run in a subprocess
with ``PYTHONPATH`` pointing at it (:func:`run_format1`), one operation of :data:`FORMAT1_OPS` a
call, each printing one JSON line:

* ``warm ROOT VERSION``: load a sample and make its targets (the old kernels compile and cache);
* ``precompute ROOT VERSION OUT STRIDE WORKERS [HxW]``: fill a format-1 store (``seconds``, ``written``);
  ``HxW`` is the camera frame (``image_size``), default the source images;
* ``read STORE COUNT``: random dense reads, ``store[i]`` + ``store.boxes(i)`` (``dense`` samples/s).

Used by benchmarks/store.py and benchmarks/training.py.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

__all__ = ["FORMAT1_OPS", "format1_code", "run_format1"]

REPO = Path(__file__).resolve().parents[1]

# format-1 operations, run with PYTHONPATH=<the old code>: warm, precompute, read
FORMAT1_OPS = r"""
import json, sys, time
import numpy as np
from depthlabels import DepthConfig
op = sys.argv[1]
if op == "warm":  # compile (and cache) the old code's kernels outside the timings
    from depthlabels.data import NuScenesTables, load_sample
    from depthlabels.precompute import sample_targets
    tables = NuScenesTables(sys.argv[2], sys.argv[3])
    sample_targets(load_sample(tables, tables.sample_tokens()[0], min_points=None), DepthConfig(stride=16))
    print("{}")
elif op == "precompute":
    from depthlabels.precompute import precompute
    image_size = tuple(int(v) for v in sys.argv[7].split("x")) if len(sys.argv) > 7 else None
    t0 = time.perf_counter()
    s = precompute(sys.argv[2], sys.argv[3], sys.argv[4], config=DepthConfig(stride=int(sys.argv[5])),
                   workers=int(sys.argv[6]), image_size=image_size)
    print(json.dumps({"seconds": time.perf_counter() - t0, "written": s.written}))
elif op == "read":
    from depthlabels.store import open_targets
    store = open_targets(sys.argv[2])
    picks = np.random.default_rng(0).integers(0, len(store), int(sys.argv[3]))
    store[int(picks[0])]
    t0 = time.perf_counter()
    for i in picks:
        store[int(i)]
        store.boxes(int(i))
    dense = len(picks) / (time.perf_counter() - t0)
    print(json.dumps({"dense": dense}))
"""


def format1_code(into: Path, rev: str | None) -> str:
    """Extract the last format-1 package (depthlabels/ of the commit before format 2) into ``into``;
    the revision used (``rev``, default the commit before the removal of ``_store_layout.py``)."""
    if rev is None:
        gone = subprocess.run(["git", "rev-list", "-1", "HEAD", "--", "depthlabels/_store_layout.py"], cwd=REPO,
                              capture_output=True, text=True, check=True).stdout.strip()
        rev = f"{gone}^"
    archive = subprocess.run(["git", "archive", rev, "depthlabels"], cwd=REPO, capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return rev


def run_format1(code_dir: Path, *args: str) -> dict:
    """Run one operation of :data:`FORMAT1_OPS` with the format-1 code of ``code_dir``; its JSON result."""
    env = {**os.environ, "PYTHONPATH": str(code_dir)}
    proc = subprocess.run([sys.executable, "-c", FORMAT1_OPS, *args], cwd=code_dir, env=env, capture_output=True,
                          text=True)
    if proc.returncode:
        raise SystemExit(f"format-1 {args[0]} failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])
