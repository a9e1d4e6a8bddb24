"""Store format 2 against format 1, measured in the same run on the same synthetic dataset.

Format 1 (one file per sample per array, no checksums) is the code of the last commit before
format 2, extracted with ``git archive`` into a temporary directory and run in subprocesses
with ``PYTHONPATH`` pointing at it. Measured, in this order:

* compute only: opening the tables, then load + targets of a sample in this process, nothing
  written, over ``--anchor-samples`` samples spread over the dataset (the anchor: over the
  dataset, the tables' opening + N samples at its rate);
* precompute with 2 workers into a format-1 and a format-2 store (wall time), then format 2
  with 1 worker (throughput against the anchor);
* files and bytes on disk of both stores (apparent bytes = bytes written; ``du`` = blocks);
* random-access reads of the dense maps (``depth``, ``bins``) + the 2D-box rows, one sample
  per read, every read verified in format 2; the share of the checksum in a format-2 read;
* training delivery: ``geometry(i)`` + object targets made online for a random PETR-style
  resize / crop / flip (6 cameras, 256x704, stride 16, no images), over two shuffled epochs of
  every sample: the first decodes the geometry shards into the reader's cache as it meets them,
  the second reads them from it; against format 1's dense read;
* the parent's RSS during precompute beyond the tables, for a quarter of the scenes and all.

It prints every number and the ratios the issue asks for::

    .venv/bin/python benchmarks/store.py --scenes 50            # 2,000 samples (development)
    .venv/bin/python benchmarks/store.py --scenes 850           # trainval size: 34,000 samples

Not run in CI. On a shared machine other processes compete for the cores: compare the
ratios of one run only, and say that the machine was shared.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _format1 import format1_code, run_format1  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
VERSION = "v1.0-trainval"
STRIDE = 16

# the parent's RSS during a format-2 precompute (psutil sampling thread)
_RSS = r"""
import json, sys, threading, time
import psutil
from depthlabels import DepthConfig
from depthlabels.data import NuScenesTables
from depthlabels.precompute import precompute
root, version, out, scenes, workers = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5])
me = psutil.Process()
tables = NuScenesTables(root, version)
names = tables.scene_names()[:scenes]
base = me.memory_info().rss
peak = [base]
stop = threading.Event()
def sample():
    while not stop.is_set():
        peak[0] = max(peak[0], me.memory_info().rss)
        time.sleep(0.02)
threading.Thread(target=sample, daemon=True).start()
s = precompute(root, version, out, split=names, config=DepthConfig(stride=16), workers=workers)
stop.set()
print(json.dumps({"samples": s.total, "base": base, "peak": peak[0]}))
"""


def _dataset(out: Path, scenes: int, samples: int) -> Path:
    root = out / f"synth-store-{scenes}x{samples}"
    if (root / VERSION / "sample.json").exists():
        return root
    code = ("import sys; from depthlabels.data.synth import write_synthetic_dataset as w; "
            "w(sys.argv[1], scenes=int(sys.argv[2]), samples=int(sys.argv[3]), seed=0, version=sys.argv[4], "
            "results=False, sweeps=0, boxes_per_sample=35.0)")
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code, str(root), str(scenes), str(samples), VERSION], check=True, cwd=REPO)
    print(f"wrote {root} in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return root


def _disk(path: Path) -> tuple[int, int, int]:
    """(files, apparent bytes, bytes of allocated blocks) of a directory tree."""
    files = apparent = blocks = 0
    for f in path.rglob("*"):
        if f.is_file():
            st = f.stat()
            files += 1
            apparent += st.st_size
            blocks += st.st_blocks * 512
    return files, apparent, blocks


def _anchor(root: Path, config, count: int) -> tuple[float, float]:
    """Compute only, in this process (nothing written): (seconds to open the tables, samples/s of load +
    targets over ``count`` samples spread evenly over the dataset, as precompute meets them all)."""
    from depthlabels.data import DETECTION_CLASSES, NuScenesTables, load_sample
    from depthlabels.precompute import sample_targets

    t0 = time.perf_counter()
    tables = NuScenesTables(root, VERSION)
    opening = time.perf_counter() - t0
    every = tables.sample_tokens()
    tokens = every[:: max(1, len(every) // count)][:count]
    sample_targets(load_sample(tables, tokens[0], classes=DETECTION_CLASSES, min_points=None), config)
    t0 = time.perf_counter()
    for token in tokens:
        sample_targets(load_sample(tables, token, classes=DETECTION_CLASSES, min_points=None), config)
    return opening, len(tokens) / (time.perf_counter() - t0)


def _precompute2(root: Path, out: Path, config, workers: int) -> float:
    from depthlabels.precompute import precompute

    t0 = time.perf_counter()
    precompute(root, VERSION, out, config=config, workers=workers)
    return time.perf_counter() - t0


def _reads2(path: Path, count: int) -> tuple[float, float]:
    """Format-2 random dense reads per second, and the share of the crc32c in them."""
    from depthlabels.store import _reader, _shards, open_targets

    store = open_targets(path)
    picks = np.random.default_rng(0).integers(0, len(store), count)
    store[int(picks[0])]
    t0 = time.perf_counter()
    for i in picks:
        store[int(i)]
        store.boxes(int(i))
    seconds = time.perf_counter() - t0
    # the same reads again, collecting the stored chunks the checksum runs over
    seen: list[bytes] = []
    original = _reader.read_inner

    def keep(fd, index, k):
        data = original(fd, index, k)
        seen.append(data)
        return data

    _reader.read_inner = keep
    try:
        for i in picks:
            store[int(i)]
            store.boxes(int(i))
    finally:
        _reader.read_inner = original
    t0 = time.perf_counter()
    for data in seen:
        _shards.crc32c(data[:-4])
    crc_seconds = time.perf_counter() - t0
    return count / seconds, crc_seconds / seconds


def _delivery(path: Path, epochs: int = 2, geometry_cache: int | None = None) -> list[float]:
    """Samples/s of geometry(i) + online object targets with a random PETR-style resize / crop / flip, per
    shuffled epoch over every sample (a fresh reader: the first epoch fills its geometry cache)."""
    import depthlabels as dl
    from depthlabels.store import open_targets

    store = open_targets(path) if geometry_cache is None else open_targets(path, geometry_cache=geometry_cache)
    config = dl.DepthConfig(stride=STRIDE)
    size = (256, 704)
    rng = np.random.default_rng(0)

    def one(store, i: int) -> None:
        g = store.geometry(i)
        h0, w0 = g.image_sizes[0].tolist()
        r = rng.uniform(0.386, 0.55)
        new_h, new_w = int(h0 * r), int(w0 * r)
        x0 = rng.uniform(0, max(new_w - size[1], 0))
        y0 = max(new_h - size[0], 0)  # keep the bottom rows, as PETR does
        aug = dl.image_aug_matrix(resize=r, crop=(x0, y0), flip_width=size[1] if rng.random() < 0.5 else None)
        dl.object_depth_targets(g.boxes, dl.apply_image_aug(g.lidar2img, aug), size, config, labels=g.names,
                                num_points=g.num_points, visibility=g.visibility)

    one(open_targets(path), 0)  # load the kernels (another reader: the timed one starts with an empty cache)
    rates = []
    for _ in range(epochs):
        picks = rng.permutation(len(store)).tolist()
        t0 = time.perf_counter()
        for i in picks:
            one(store, i)
        rates.append(len(picks) / (time.perf_counter() - t0))
    return rates


def _sweep_shards(root: Path, out: Path, config, sizes: list[int], scenes: int) -> list[tuple]:
    """Per shard size: (size, files per sample, du / written, 1-worker samples/s, verified dense reads/s)."""
    from depthlabels.data import NuScenesTables
    from depthlabels.precompute import precompute

    names = NuScenesTables(root, VERSION).scene_names()[:scenes]
    rows = []
    for size in sizes:
        path = out / f"sweep-{size}.zarr"
        if path.exists():
            shutil.rmtree(path)
        t0 = time.perf_counter()
        summary = precompute(root, VERSION, path, split=names, config=config, workers=1, shard_size=size)
        write = summary.total / (time.perf_counter() - t0)
        files, apparent, blocks = _disk(path)
        reads, _ = _reads2(path, 1000)
        rows.append((size, files / summary.total, blocks / apparent, write, reads))
        shutil.rmtree(path)
    return rows


def _rss(root: Path, out: Path, scenes: int, workers: int) -> dict:
    proc = subprocess.run([sys.executable, "-c", _RSS, str(root), VERSION, str(out), str(scenes), str(workers)],
                          cwd=REPO, capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f"RSS run failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=50, help="scenes (trainval: 850)")
    parser.add_argument("--samples", type=int, default=40, help="samples per scene")
    parser.add_argument("--anchor-samples", type=int, default=1000, help="samples timed for the compute-only anchor")
    parser.add_argument("--reads", type=int, default=2000, help="random reads to time")
    parser.add_argument("--format1-rev", default=None, help="git revision of the format-1 code [the commit before "
                                                            "format 2]")
    parser.add_argument("--out", type=Path, default=REPO / "out" / "bench-store")
    parser.add_argument("--skip-rss", action="store_true", help="skip the parent-RSS runs")
    parser.add_argument("--reuse-stores", action="store_true",
                        help="reuse the stores of an earlier run (no precompute timings: nan)")
    parser.add_argument("--sweep-shards", default=None, metavar="S1,S2,...",
                        help="only compare shard sizes (files, du, 1-worker write and read speed) on --sweep-scenes")
    parser.add_argument("--sweep-scenes", type=int, default=50)
    args = parser.parse_args()

    from depthlabels import DepthConfig

    config = DepthConfig(stride=STRIDE)
    args.out.mkdir(parents=True, exist_ok=True)
    root = _dataset(args.out, args.scenes, args.samples)
    if args.sweep_shards:
        sizes = [int(v) for v in args.sweep_shards.split(",")]
        print(f"shard size sweep on {min(args.sweep_scenes, args.scenes) * args.samples} samples (1 worker):")
        print(f"{'shard':>6s}{'files/sample':>14s}{'du/written':>12s}{'write/s':>10s}{'reads/s':>10s}")
        for size, files, du, write, reads in _sweep_shards(root, args.out, config, sizes,
                                                          min(args.sweep_scenes, args.scenes)):
            print(f"{size:6d}{files:14.4f}{du:12.2f}{write:10.1f}{reads:10.0f}")
        return
    n = args.scenes * args.samples
    old_code = Path(tempfile.mkdtemp(prefix="format1-", dir=args.out))
    rev = format1_code(old_code, args.format1_rev)
    stores = {name: args.out / f"{name}.zarr" for name in ("f1-w2", "f2-w2", "f2-w1")}
    reuse = args.reuse_stores and all(p.exists() for p in stores.values())
    if not reuse:
        for path in stores.values():
            if path.exists():
                shutil.rmtree(path)
        for p in args.out.glob("*.lock"):
            p.unlink()

    run_format1(old_code, "warm", str(root), VERSION)
    opening, anchor = _anchor(root, config, min(args.anchor_samples, n))
    if reuse:
        f1_w2 = f2_w2 = f2_w1 = float("nan")
    else:
        f1_w2 = run_format1(old_code, "precompute", str(root), VERSION, str(stores["f1-w2"]), str(STRIDE),
                            "2")["seconds"]
        f2_w2 = _precompute2(root, stores["f2-w2"], config, 2)
        f2_w1 = _precompute2(root, stores["f2-w1"], config, 1)
    disk1, disk2 = _disk(stores["f1-w2"]), _disk(stores["f2-w2"])
    gc.collect()  # the tables of the runs above: not the reads' garbage to collect
    read1 = run_format1(old_code, "read", str(stores["f1-w2"]), str(args.reads))["dense"]
    read2, crc_share = _reads2(stores["f2-w2"], args.reads)
    deliver = _delivery(stores["f2-w2"])
    rss = []
    if not args.skip_rss:
        for scenes in (max(1, args.scenes // 4), args.scenes):
            out = args.out / f"rss-{scenes}.zarr"
            if out.exists():
                shutil.rmtree(out)
            rss.append(_rss(root, out, scenes, 2))
            shutil.rmtree(out)
    shutil.rmtree(old_code, ignore_errors=True)

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"dataset {root}: {n} samples x 6 cameras, 1600x900, stride {STRIDE}; {cores} cores; format 1 = {rev}")
    print(f"compute only (load + targets, {min(args.anchor_samples, n)} samples): {anchor:.1f} samples/s; opening the "
          f"tables: {opening:.1f} s")
    print(f"precompute --workers 2: format 1 {f1_w2:.1f} s, format 2 {f2_w2:.1f} s -> format 2 / format 1 wall "
          f"time {f2_w2 / f1_w2:.2f} (want <= 1)")
    # compute only over the whole dataset = opening the tables + n samples at the anchor's rate: precompute
    # cannot load a sample without the tables, so the anchor's work includes opening them once
    compute_only = opening + n / anchor
    print(f"precompute --workers 1, format 2: {f2_w1:.1f} s = {n / f2_w1:.1f} samples/s; compute only over the "
          f"{n} samples: {compute_only:.1f} s (tables {opening:.1f} s + {n / anchor:.1f} s) -> "
          f"{compute_only / f2_w1:.2f} of compute only (want >= 0.6; against the samples alone, without the "
          f"tables: {n / f2_w1 / anchor:.2f})")
    for name, (files, apparent, blocks) in (("format 1", disk1), ("format 2", disk2)):
        print(f"{name}: {files} files ({files / n:.4f} per sample, want <= 0.02), {apparent / 1e6:.1f} MB written, "
              f"{blocks / 1e6:.1f} MB on disk (du / written {blocks / max(apparent, 1):.2f}, want <= 1.25)")
    print(f"random dense reads + box rows: format 1 {read1:.0f} samples/s, format 2 (verified) {read2:.0f} "
          f"samples/s -> {read2 / read1:.2f}x (want >= 2); checksums take {100 * crc_share:.1f}% of a format-2 "
          "read (want <= 10%)")
    for epoch, rate in zip(("first epoch, geometry cache filling", "second epoch, from the cache"), deliver):
        print(f"training delivery (geometry + online targets, PETR aug, 6 cams, 256x704, stride {STRIDE}), {epoch}: "
              f"{rate:.0f} samples/s (want >= 5000) -> {rate / read1:.1f}x format 1's dense read (want >= 6)")
    for r in rss:
        print(f"parent RSS beyond the tables, {r['samples']} samples: {(r['peak'] - r['base']) / 1e6:.1f} MB "
              f"(base {r['base'] / 1e6:.0f} MB)")
    if len(rss) == 2:
        a, b = ((r["peak"] - r["base"]) for r in rss)
        print(f"parent RSS growth x{rss[1]['samples'] / rss[0]['samples']:.0f} samples: {b / max(a, 1):.2f}x "
              "(flat: ~1)")


if __name__ == "__main__":
    main()
