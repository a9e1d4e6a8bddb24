"""``depthlabels demo``: targets for a small synthetic nuScenes dataset (and the real sample), drawn as PNGs.

No dataset is needed; the scenes come from the synthetic generator (``depthlabels.data.synth``).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

__all__ = ["run_demo"]

log = logging.getLogger(__name__)


def _render(maps, targets, images, channels, image_size, config, path) -> Path:
    """Write one montage: ``maps`` (M, H_out, W_out) metres over the camera images, ``targets``' 2D boxes."""
    from .viz import montage, overlay_targets, write_image

    tiles = [overlay_targets(images[m], image_size, maps[m], config, targets.boxes2d[m], targets.valid[m])
             for m in range(len(channels))]
    write_image(path, montage(tiles, list(channels), depth_max=config.depth_max))
    return path


def run_demo(out_dir: str | Path, seed: int = 0, real_sample: str | Path | None = None) -> list[Path]:
    """The demo: targets for a small synthetic nuScenes dataset, written as montage PNGs.

    Writes a 1-scene synthetic dataroot (tables, LiDAR, JPEGs) under ``out_dir/dataroot``, makes the
    object, LiDAR and object-LiDAR targets of its first sample with the default and the ``crossdtr``
    presets, and draws them over the camera images. With ``real_sample`` (the folder of the real
    mmdet3d demo sample: an info pkl, 6 JPEGs and the LiDAR file) it also draws that sample.

    Returns the PNG paths.
    """
    from .config import DepthConfig
    from .data.images import load_image
    from .data.mmdet3d import load_info_pkl
    from .data.nuscenes import NuScenesTables
    from .data.points import load_points
    from .data.samples import load_sample
    from .data.synth import write_synthetic_dataset
    from .targets import object_depth_targets

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dataroot = write_synthetic_dataset(out / "dataroot", scenes=1, samples=2, seed=seed, lidar=True, images=True,
                                       results=False)
    tables = NuScenesTables(dataroot, "v1.0-mini")
    sample = load_sample(tables, tables.sample_tokens()[0])
    written = []
    cases = [("synthetic", sample)]
    if real_sample is not None:
        pkl = sorted(Path(real_sample).glob("*.pkl"))
        if pkl:
            cases.append(("real", load_info_pkl(pkl[0], data_root=Path(real_sample))[0]))
    for label, info in cases:
        image_size = info.cameras[0].image_size
        lidar2img = np.stack([c.lidar2img for c in info.cameras])
        images = [load_image(c.filename) if c.filename else None for c in info.cameras]
        points = load_points(info.lidar.filename)
        channels = [c.channel for c in info.cameras]
        for name, config in (("default", DepthConfig(stride=8)), ("crossdtr", DepthConfig.preset("crossdtr"))):
            t = object_depth_targets(info.gt.boxes, lidar2img, image_size, config, labels=info.gt.detection_name,
                                     points=points, targets=("objects", "lidar", "object-lidar"))
            for kind, maps in (("objects", t.depth), ("object-lidar", t.object_lidar_depth), ("lidar", t.lidar_depth)):
                path = out / f"{label}_{name}_{kind}.png"
                written.append(_render(maps, t, images, channels, image_size, config, path))
            log.info("%s/%s: %d boxes painted, fg fraction %.3f", label, name, int(t.valid.sum()), float(t.fg.mean()))
    return written
