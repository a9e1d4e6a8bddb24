"""Online targets in a training loop: samples/s of a torch DataLoader, and the share of time on targets.

A synthetic dataroot (default 2 scenes x 40 samples, 6 cameras, 1600x900 JPEGs, ~30 boxes a
sample) read once into a ``DatasetSource``; ``OnlineTargets`` with PETR's image policy and BEVDet's
BEV policy (random resize / crop / flip, rotation / scale / flip), object targets at stride 16
(``DepthConfig(stride=16)``, 320x800 input: 20x50 cells per camera). Measured, in this order:

* anchor: format 1's dense-map read, ``open_targets(store)[i]`` of a store ``precompute`` made
  for the same samples (targets of one fixed frame, no augmentation);
* ``OnlineTargetsDataset(images=False)`` through a ``DataLoader`` (``--batch-size``, default 8), ``num_workers`` 0 and 2,
  over one epoch of ``--items`` samples (the source's samples repeated; worker start-up is outside
  the timing): samples/s in all and per worker process (goal: >= 5,000 samples/s per process);
* with images (JPEG decoding + the warp, ``num_workers=0``): samples/s, and the share of the time
  spent on targets (goal: under 5 %).

Prints ratios against the anchor. On a shared machine other processes compete for the cores:
compare numbers of one run only, and say the machine was loaded.

    .venv/bin/python benchmarks/training.py
    .venv/bin/python benchmarks/training.py --scenes 4 --samples 40 --items 4000
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _dataset(out: Path, scenes: int, samples: int) -> Path:
    from depthlabels.data.synth import write_synthetic_dataset

    root = out / f"synth-training-{scenes}x{samples}"
    if not (root / "v1.0-mini" / "sample.json").exists():
        t0 = time.perf_counter()
        write_synthetic_dataset(root, scenes=scenes, samples=samples, seed=0, images=True, sweeps=0, results=False)
        print(f"wrote {root} in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return root


def _loader_rate(data, items: int, workers: int, batch_size: int) -> tuple[float, float]:
    """Samples/s of a DataLoader over ``data`` for ``items`` samples (epochs as needed, set_epoch each):
    per wall-clock second, and per CPU second of this process (the latter only means something
    with ``workers=0``, where this process does all the work; it is less disturbed by other load)."""
    import torch

    from depthlabels.model import collate_targets

    loader = torch.utils.data.DataLoader(data, batch_size=batch_size, shuffle=True, num_workers=workers,
                                         collate_fn=collate_targets, generator=torch.Generator().manual_seed(0))
    next(iter(loader))  # workers started, caches warm: outside the timing
    seen, epoch = 0, 0
    start, cpu = time.perf_counter(), time.process_time()
    while seen < items:
        data.set_epoch(epoch)
        for batch in loader:
            seen += len(batch["token"])
            if seen >= items:
                break
        epoch += 1
    return seen / (time.perf_counter() - start), seen / max(time.process_time() - cpu, 1e-9)


def _store_rate(store_path: Path, count: int) -> float:
    import numpy as np

    from depthlabels.store import open_targets

    store = open_targets(store_path)
    order = np.random.default_rng(0).permutation(len(store))
    store[int(order[0])]
    start, n = time.perf_counter(), 0
    while n < count:
        store[int(order[n % len(order)])]
        n += 1
    return n / (time.perf_counter() - start)


def _targets_share(data, count: int) -> tuple[float, float]:
    """(samples/s with images, share of the per-sample time spent in OnlineTargets)."""
    online = data.targets
    spent = [0.0]

    def timed(sample, index, epoch=0, points=None):
        t0 = time.perf_counter()
        out = type(online).__call__(online, sample, index, epoch, points)
        spent[0] += time.perf_counter() - t0
        return out

    data.targets = type("Timed", (), {"__call__": staticmethod(timed), "needs_points": online.needs_points})()
    try:
        data[0]
        spent[0] = 0.0
        start = time.perf_counter()
        for i in range(count):
            data[i % len(data)]
        total = time.perf_counter() - start
    finally:
        data.targets = online
    return count / total, spent[0] / total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "out" / "bench")
    parser.add_argument("--scenes", type=int, default=2)
    parser.add_argument("--samples", type=int, default=40)
    parser.add_argument("--items", type=int, default=3000, help="samples per DataLoader measurement")
    parser.add_argument("--image-items", type=int, default=60, help="samples of the with-images measurement")
    parser.add_argument("--batch-size", type=int, default=8)
    args = parser.parse_args()

    import torch

    from depthlabels import DepthConfig
    from depthlabels.augment import BEVAugConfig, ImageAugConfig
    from depthlabels.model import OnlineTargetsDataset
    from depthlabels.precompute import precompute
    from depthlabels.training import DatasetSource, OnlineTargets

    torch.set_num_threads(1)
    root = _dataset(args.out, args.scenes, args.samples)
    config = DepthConfig(stride=16)
    image_aug = ImageAugConfig.preset("petr")
    store = args.out / f"training-anchor-{args.scenes}x{args.samples}.zarr"
    precompute(root, "v1.0-mini", store, config=config, image_size=image_aug.final_dim, overwrite=True)
    t0 = time.perf_counter()
    source = DatasetSource.from_tables(root, "v1.0-mini")
    print(f"source: {len(source)} samples read in {time.perf_counter() - t0:.2f} s "
          f"({sum(len(s.gt) for s in source.samples) / len(source):.1f} boxes a sample)")
    online = OnlineTargets(config, image_aug, BEVAugConfig.preset("bevdet"), seed=0)

    anchor = _store_rate(store, min(args.items, 1000))
    print(f"anchor: format-1 store read (fixed frame)         {anchor:9.0f} samples/s")
    # an epoch as long as the measurement (nuScenes' is 28,130 samples): workers start once per epoch
    epoch_source = DatasetSource(source.samples * -(-args.items // len(source)), where=source.where)
    data = OnlineTargetsDataset(epoch_source, online, images=False)
    for workers in (0, 2):
        rate, cpu_rate = _loader_rate(data, args.items, workers, args.batch_size)
        per_process = rate / max(workers, 1)
        cpu = f"; {cpu_rate:.0f} per CPU second" if workers == 0 else ""
        print(f"online targets, random aug, num_workers={workers}, batch {args.batch_size} {rate:9.0f} samples/s "
              f"({per_process:.0f} per process{cpu}; x{rate / anchor:.1f} the store read; goal >= 5000 per process)")
    with_images = OnlineTargetsDataset(source, online, images=True)
    rate, share = _targets_share(with_images, args.image_items)
    print(f"with JPEG decoding + warp, num_workers=0          {rate:9.1f} samples/s; "
          f"targets {100 * share:.1f} % of the time (goal < 5 %)")


if __name__ == "__main__":
    main()
