"""Online targets in a training loop: samples/s of a torch DataLoader, and the share of time on targets.

A synthetic dataroot (default 2 scenes x 40 samples, 6 cameras, 1600x900 JPEGs, ~25 boxes a
sample) read once into a ``DatasetSource``; ``OnlineTargets`` with PETR's image policy and BEVDet's
BEV policy (random resize / crop / flip, rotation / scale / flip), object targets at stride 16
(``DepthConfig(stride=16)``, 320x800 input: 20x50 cells per camera). Measured, in this order:

* anchor: format 1's dense-map read — a format-1 store (the code of the last commit before
  format 2, extracted with ``git archive`` and run in a subprocess: benchmarks/_format1.py) made
  for the same samples at the same stride and camera frame (one fixed frame, no augmentation),
  random ``store[i]`` + ``store.boxes(i)``;
* ``OnlineTargetsDataset(images=False)`` through a ``DataLoader`` (``--batch-size``, default 8;
  ``collate_targets``; batches fetched whole, ``__getitems__``), ``num_workers`` 0 and 2, over
  ``--items`` samples of one epoch. Worker start-up is outside the timing: the timed samples are
  the ones after every worker has delivered batches. Printed: samples/s in all and per worker
  process (goal: >= 5,000 samples/s per process), and samples per CPU second of the processes
  doing the work (this process with ``num_workers=0``, the workers' with 2; read from
  /proc/PID/stat), which other load on the machine disturbs less than the wall clock;
* ``num_workers=1`` with this process and its worker allowed every core, then confined to one
  (``os.sched_setaffinity``): a faster one-core run means the two processes cost each other more
  when they run at once on two cores than sharing one does (so on the 2-vCPU development
  machine: docs/training.md);
* with images (JPEG decoding + the warp, batches made as the DataLoader makes them, in this
  process): samples/s, and the share of the time spent making the targets (goal: under 5 %).

Prints ratios against the anchor. On a shared machine other processes compete for the cores:
compare numbers of one run only, and say the machine was loaded.

    .venv/bin/python benchmarks/training.py
    .venv/bin/python benchmarks/training.py --scenes 4 --samples 40 --items 6000
"""

from __future__ import annotations

import argparse
import functools
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _format1 import format1_code, run_format1  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
VERSION = "v1.0-mini"
STRIDE = 16


def _dataset(out: Path, scenes: int, samples: int) -> Path:
    from depthlabels.data.synth import write_synthetic_dataset

    root = out / f"synth-training-{scenes}x{samples}"
    if not (root / VERSION / "sample.json").exists():
        t0 = time.perf_counter()
        write_synthetic_dataset(root, scenes=scenes, samples=samples, seed=0, images=True, sweeps=0, results=False)
        print(f"wrote {root} in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return root


def _anchor(out: Path, root: Path, image_size: tuple[int, int], reads: int) -> tuple[float, str]:
    """Format 1's random dense reads per second of a store of ``root``'s samples, and the revision used."""
    code = Path(tempfile.mkdtemp(prefix="format1-", dir=out))
    store = out / f"training-anchor-format1-{root.name}.zarr"
    try:
        rev = format1_code(code, None)
        if store.exists():
            shutil.rmtree(store)
        run_format1(code, "precompute", str(root), VERSION, str(store), str(STRIDE), "1",
                    f"{image_size[0]}x{image_size[1]}")
        return run_format1(code, "read", str(store), str(reads))["dense"], rev
    finally:
        shutil.rmtree(code, ignore_errors=True)


def _cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a process so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _record_pid(pids, worker_id: int) -> None:
    pids[worker_id] = os.getpid()


def _loader_rate(data, items: int, workers: int, batch_size: int) -> tuple[float, float]:
    """(samples/s per wall-clock second, samples per CPU second of the working processes) of a
    DataLoader over ``data`` for ``items`` samples, after a warm-up in which every worker delivers
    two batches (start-up, first-batch caches: outside the timing)."""
    import torch

    from depthlabels.model import collate_targets

    pids = torch.zeros(max(workers, 1), dtype=torch.int64).share_memory_()
    loader = torch.utils.data.DataLoader(data, batch_size=batch_size, shuffle=True, num_workers=workers,
                                         collate_fn=collate_targets, generator=torch.Generator().manual_seed(0),
                                         worker_init_fn=functools.partial(_record_pid, pids))
    batches = iter(loader)
    for _ in range(2 * max(workers, 1)):
        next(batches)
    working = [int(p) for p in pids] if workers else [os.getpid()]
    cpu = sum(_cpu_seconds(p) for p in working)
    seen, start = 0, time.perf_counter()
    while seen < items:
        seen += len(next(batches)["token"])
    wall = time.perf_counter() - start
    cpu = sum(_cpu_seconds(p) for p in working) - cpu
    del batches  # workers stop, outside the timing
    return seen / wall, seen / max(cpu, 1e-9)


def _targets_share(data, count: int, batch_size: int) -> tuple[float, float]:
    """(samples/s with images, share of the time spent in OnlineTargets.batch), batches as a DataLoader
    fetches them (``__getitems__``), in this process."""
    online = data.targets
    spent = [0.0]
    batch = online.batch

    def timed(*args, **kwargs):
        t0 = time.perf_counter()
        out = batch(*args, **kwargs)
        spent[0] += time.perf_counter() - t0
        return out

    online.batch = timed  # the instance's attribute, over the method
    try:
        data.__getitems__(list(range(batch_size)))
        spent[0] = 0.0
        start, done = time.perf_counter(), 0
        while done < count:
            data.__getitems__([(done + k) % len(data) for k in range(batch_size)])
            done += batch_size
        total = time.perf_counter() - start
    finally:
        del online.batch
    return done / total, spent[0] / total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "out" / "bench")
    parser.add_argument("--scenes", type=int, default=2)
    parser.add_argument("--samples", type=int, default=40)
    parser.add_argument("--items", type=int, default=20000,
                        help="samples per DataLoader measurement (~1-2 s: shorter windows swing with the machine)")
    parser.add_argument("--image-items", type=int, default=64, help="samples of the with-images measurement")
    parser.add_argument("--batch-size", type=int, default=8)
    args = parser.parse_args()

    import torch

    from depthlabels import DepthConfig
    from depthlabels.augment import BEVAugConfig, ImageAugConfig
    from depthlabels.model import OnlineTargetsDataset
    from depthlabels.training import DatasetSource, OnlineTargets

    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    root = _dataset(args.out, args.scenes, args.samples)
    config = DepthConfig(stride=STRIDE)
    image_aug = ImageAugConfig.preset("petr")
    anchor, rev = _anchor(args.out, root, image_aug.final_dim, min(args.items, 2000))
    t0 = time.perf_counter()
    source = DatasetSource.from_tables(root, VERSION)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"source: {len(source)} samples read in {time.perf_counter() - t0:.2f} s "
          f"({sum(len(s.gt) for s in source.samples) / len(source):.1f} boxes a sample); {cores} cores; "
          f"load average {os.getloadavg()[0]:.1f}")
    online = OnlineTargets(config, image_aug, BEVAugConfig.preset("bevdet"), seed=0)

    print(f"anchor: format-1 dense read (store[i] + boxes(i), fixed frame; format 1 = {rev}) "
          f"{anchor:9.0f} samples/s")
    # one epoch longer than warm-up + measurement (nuScenes' is 28,130 samples)
    need = args.items + 4 * args.batch_size
    epoch_source = DatasetSource(source.samples * -(-need // len(source)), where=source.where)
    data = OnlineTargetsDataset(epoch_source, online, images=False)
    for workers in (0, 2):
        rate, cpu_rate = _loader_rate(data, args.items, workers, args.batch_size)
        per_process = rate / max(workers, 1)
        print(f"online targets, random aug, num_workers={workers}, batch {args.batch_size}: {rate:9.0f} samples/s "
              f"({per_process:.0f} per process; {cpu_rate:.0f} per CPU second of the "
              f"{'workers' if workers else 'process'}; x{per_process / anchor:.1f} the format-1 read per process; "
              "goal >= 5000 per process)")
    if hasattr(os, "sched_setaffinity") and len(os.sched_getaffinity(0)) > 1:
        cpus = os.sched_getaffinity(0)
        rates = {}
        for label, allowed in (("both cores", cpus), ("one core", {min(cpus)})):
            os.sched_setaffinity(0, allowed)  # the worker, forked, inherits it
            try:
                rates[label] = _loader_rate(data, args.items, 1, args.batch_size)[0]
            finally:
                os.sched_setaffinity(0, cpus)
        print(f"num_workers=1 (a worker and this process), batch {args.batch_size}: {rates['both cores']:.0f} samples/s "
              f"on {len(cpus)} cores, {rates['one core']:.0f} on one core (one core / {len(cpus)}: "
              f"x{rates['one core'] / rates['both cores']:.2f})")
    with_images = OnlineTargetsDataset(source, online, images=True)
    rate, share = _targets_share(with_images, args.image_items, args.batch_size)
    print(f"with JPEG decoding + warp, num_workers=0, batch {args.batch_size}: {rate:9.1f} samples/s; "
          f"targets {100 * share:.1f} % of the time (goal < 5 %)")


if __name__ == "__main__":
    main()
