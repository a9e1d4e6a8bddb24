"""Synthetic store records (no dataset): a spec and random samples with known contents."""

from __future__ import annotations

import numpy as np

from depthlabels import DepthConfig
from depthlabels.store import SampleRecord, StoreSpec, box_fields, box_rows, quantize_points

CAMERAS = ("CAM_A", "CAM_B", "CAM_C")
NAMES = ("car", "pedestrian", "barrier")


def make_spec(config: DepthConfig | None = None, targets=("objects", "lidar"), shard_size: int = 2,
              maps: bool = True, **changes) -> StoreSpec:
    config = config or DepthConfig(stride=8)
    out_h, out_w, _, _ = config.output_shape((40, 64))
    fields = dict(config=config, cameras=CAMERAS, image_size=(40, 64), output_shape=(out_h, out_w), targets=targets,
                  box_names=NAMES, shard_size=shard_size, box_rows_per_shard=256, maps=maps,
                  dataset={"version": "v-test", "split": "val", "dataroot": "/nowhere"},
                  points_box="lidar" in targets or "object-lidar" in targets)
    fields.update(changes)
    return StoreSpec(**fields)


def fake_record(rng: np.random.Generator, spec: StoreSpec, n_boxes: int = 4) -> SampleRecord:
    c, (h, w) = len(spec.cameras), spec.output_shape
    depth = np.where(rng.random((c, h, w)) < 0.3, rng.uniform(1, 60, (c, h, w)), 0).astype(np.float32)
    maps = {"depth": depth, "bins": rng.integers(0, spec.config.num_bins + 1, (c, h, w)).astype(np.uint8)}
    if "lidar" in spec.targets:
        maps["lidar_depth"] = np.where(rng.random((c, h, w)) < 0.1, rng.uniform(1, 60, (c, h, w)), 0).astype(np.float32)
    labels = rng.integers(-1, len(NAMES), n_boxes)
    boxes3d = np.c_[rng.normal(0, 20, (n_boxes, 3)), rng.uniform(0.5, 5, (n_boxes, 3)), rng.uniform(-3, 3, n_boxes),
                    rng.normal(0, 2, (n_boxes, 2))]
    fields = box_fields(labels, rng.integers(-1, 100, n_boxes), rng.integers(-1, 9, n_boxes),
                        rng.choice(["", "1", "2", "3", "4"], n_boxes))
    valid = rng.random((c, n_boxes)) < 0.5
    rows = box_rows(rng.uniform(0, 64, (c, n_boxes, 4)), valid, rng.uniform(1, 60, (c, n_boxes)), labels)
    points = counts = point_boxes = None
    if spec.has_points:
        counts = rng.integers(0, 50, c)
        p = int(counts.sum())
        points = quantize_points(rng.uniform(0, 60, (p, 2)), rng.uniform(1, 60, p), spec.points_uv_scale,
                                 spec.points_depth_scale)
        point_boxes = np.arange(p) % (n_boxes + 1) - 1 if spec.points_box else None  # (no draw: same stream)
    lidar2cam = np.tile(np.eye(4), (c, 1, 1))
    lidar2cam[:, :3, 3] = rng.normal(0, 1, (c, 3))
    k = np.array([[500.0, 0, 32], [0, 500, 20], [0, 0, 1]])
    lidar2img = np.tile(np.eye(4), (c, 1, 1))
    lidar2img[:, :3, :3] = k
    lidar2img = lidar2img @ lidar2cam
    return SampleRecord(
        maps={name: maps[name] for name in spec.image_arrays}, lidar2img=lidar2img, lidar2cam=lidar2cam,
        camera_size=np.tile([40, 64], (c, 1)), lidar_pose=np.stack([np.eye(4), np.eye(4) * 2]),
        timestamp=int(rng.integers(1, 2**50)), boxes3d=boxes3d, box_fields=fields, boxes2d=rows,
        points=points, point_counts=counts, point_boxes=point_boxes,
    )
