"""Object-wise depth targets per sample: depthlabels vs CrossDTR's generator ported to numpy, and the floor.

Six 900x1600 cameras on a nuScenes-like ring, 20 / 60 / 200 GT boxes around the ego, the
``crossdtr`` preset (CrossDTR's 2D rule, ``truncate`` cells, floor output size) at stride 16 and 1.

Columns (milliseconds per sample, the fastest of interleaved calls):

* ``raster``    — ``rasterize_boxes`` on the library's 2D boxes (depth + owner maps);
* ``targets``   — ``object_depth_targets`` end to end (3D boxes → 2D boxes → raster → LID bins);
* ``painter``   — CrossDTR's painting loop alone (sort far → near, one slice per box in Python)
  on the same 2D boxes, depth map only (benchmarks/_crossdtr_port.py);
* ``generator`` — CrossDTR's whole ``get_depth_map_and_gt_bboxes_2d`` ported to numpy
  (projection, visibility, per-camera loop, painting, LID bins);
* ``floor``     — allocate depth + owner and slice-assign the same cells, no depth test.

Before timing, the painter's maps are asserted equal to ``rasterize_boxes``, the generator's
depth maps and bins to ``object_depth_targets``, and the floor's cells to our foreground.
Goals: ``generator / targets >= 20`` at stride 16 with 60 boxes, ``raster / floor <= 2`` at stride 1.

Run: ``.venv/bin/python benchmarks/targets.py`` (``make bench``); well under two minutes.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import depthlabels as dl  # noqa: E402
import depthlabels.testing  # noqa: E402,F401
from _crossdtr_port import crossdtr_depth_maps, crossdtr_targets, write_floor  # noqa: E402

IMAGE = (900, 1600)
CAMERA_YAWS = (0.0, -55.0, -110.0, 180.0, 110.0, 55.0)  # deg about LiDAR +z, CAM_FRONT first
BOX_COUNTS = (20, 60, 200)
STRIDES = (16, 1)


def camera_rig(image_size=IMAGE):
    """(6, 4, 4) lidar2img of the nuScenes-like ring (``depthlabels.testing``) in this benchmark's camera order."""
    return dl.testing.camera_rig(image_size, yaws_deg=CAMERA_YAWS)[0]


def scene_boxes(rng, n):
    """(n, 7) LiDAR-frame boxes 2-70 m around the ego, pedestrian to bus sizes."""
    r, a = rng.uniform(2.0, 70.0, n), rng.uniform(-np.pi, np.pi, n)
    size = np.c_[rng.uniform(0.5, 8.0, n), rng.uniform(0.5, 2.8, n), rng.uniform(0.8, 3.5, n)]
    return np.c_[r * np.cos(a), r * np.sin(a), rng.uniform(-1.5, 1.0, n), size, rng.uniform(-np.pi, np.pi, n)]


def fastest_calls(fns: dict, budget: float, min_rounds: int = 7) -> dict:
    """Fastest single call (s) of each function, calling them in interleaved rounds.

    Interleaving exposes every candidate to the same background load, and the minimum is the
    call least disturbed by other processes (on a shared machine the mean measures the neighbours).
    """
    for fn in fns.values():
        fn()  # warm caches
    best = {name: math.inf for name in fns}
    spent, rounds = 0.0, 0
    while rounds < min_rounds or spent < budget:
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            dt = time.perf_counter() - t0
            best[name] = min(best[name], dt)
            spent += dt
        rounds += 1
    return best


def main() -> int:
    cams = camera_rig()
    rng = np.random.default_rng(2024)
    t0 = time.perf_counter()
    warm = dl.object_depth_targets(scene_boxes(rng, 5), cams, IMAGE, dl.DepthConfig.preset("crossdtr"))
    compile_s = time.perf_counter() - t0
    assert warm.depth.shape[0] == len(CAMERA_YAWS)

    rows = []
    for stride in STRIDES:
        config = dl.DepthConfig.preset("crossdtr", stride=stride)
        h_out, w_out, cell_h, cell_w = out_shape = config.output_shape(IMAGE)
        bins_args = (config.depth_min, config.depth_max, config.num_bins)
        for n in BOX_COUNTS:
            boxes = scene_boxes(rng, n)
            found = dl.boxes_2d(boxes, cams, IMAGE, config)
            args = (found.uv, found.depth, found.valid)

            # the same maps first: painter == raster, generator == object_depth_targets, floor == our fg
            depth, owner = dl.rasterize_boxes(*args, out_shape, pixel=config.pixel)
            ours = dl.object_depth_targets(boxes, cams, IMAGE, config)
            port_depth, port_bins = crossdtr_targets(boxes, cams, IMAGE, stride, *bins_args)
            np.testing.assert_array_equal(crossdtr_depth_maps(*args, (h_out, w_out), cell_w), depth)
            np.testing.assert_array_equal(ours.depth, depth)
            np.testing.assert_array_equal(port_depth, ours.depth)
            np.testing.assert_array_equal(port_bins, ours.bins)
            np.testing.assert_array_equal(write_floor(*args, (h_out, w_out), cell_w)[1] >= 0, owner >= 0)

            t = fastest_calls({
                "raster": lambda: dl.rasterize_boxes(*args, out_shape, pixel=config.pixel),
                "targets": lambda: dl.object_depth_targets(boxes, cams, IMAGE, config),
                "painter": lambda: crossdtr_depth_maps(*args, (h_out, w_out), cell_w),
                "generator": lambda: crossdtr_targets(boxes, cams, IMAGE, stride, *bins_args),
                "floor": lambda: write_floor(*args, (h_out, w_out), cell_w),
            }, budget=1.0 if stride > 1 else 4.0)
            rows.append(dict(stride=stride, n=n, painted=int(found.valid.sum()), fg=float((owner >= 0).mean()), **t))

    print(f"depthlabels targets benchmark: {len(CAMERA_YAWS)} cameras {IMAGE[0]}x{IMAGE[1]}, preset crossdtr, "
          f"numba threads {_threads()}, first call (compile / cache load) {compile_s:.2f} s")
    print("ms per sample (fastest of interleaved calls); a ratio > 1 means depthlabels is faster")
    head = (f"{'stride':>6} {'boxes':>5} {'painted':>7} {'fg':>4} | {'raster':>7} {'targets':>7} {'painter':>7} "
            f"{'generator':>9} {'floor':>7} | {'painter/raster':>14} {'generator/targets':>17} {'raster/floor':>12}")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['stride']:>6} {r['n']:>5} {r['painted']:>7} {r['fg']:>4.2f} | {r['raster'] * 1e3:>7.3f} "
              f"{r['targets'] * 1e3:>7.3f} {r['painter'] * 1e3:>7.3f} {r['generator'] * 1e3:>9.3f} "
              f"{r['floor'] * 1e3:>7.3f} | {r['painter'] / r['raster']:>13.1f}x "
              f"{r['generator'] / r['targets']:>16.1f}x {r['raster'] / r['floor']:>11.2f}x")
    at60 = next(r for r in rows if r["stride"] == 16 and r["n"] == 60)
    worst = max(r["raster"] / r["floor"] for r in rows if r["stride"] == 1)
    for label, value, ok in [
        ("generator/targets, stride 16, 60 boxes (goal >= 20x)", at60["generator"] / at60["targets"],
         at60["generator"] / at60["targets"] >= 20),
        ("painter/raster,    stride 16, 60 boxes (goal >= 20x)", at60["painter"] / at60["raster"],
         at60["painter"] / at60["raster"] >= 20),
        ("worst raster/floor at stride 1         (goal <= 2x) ", worst, worst <= 2),
    ]:
        print(f"{label}: {value:.2f}x {'met' if ok else 'NOT met'}")
    return 0


def _threads() -> int:
    import numba

    return numba.get_num_threads()


if __name__ == "__main__":
    sys.exit(main())
