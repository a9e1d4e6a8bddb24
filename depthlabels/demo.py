"""A built-in scene for ``depthlabels demo`` and tests: a nuScenes-like 6-camera rig, boxes, LiDAR points.

No dataset is needed. Frames as everywhere: LiDAR x forward, y left, z up.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Iterable

import numpy as np

from .geometry import intrinsics_4x4, transform_matrix

__all__ = ["RIG_YAWS_DEG", "camera_rig", "demo_boxes", "surface_points", "run_demo"]

log = logging.getLogger(__name__)

#: Camera yaws (deg, about LiDAR +z) of a nuScenes-like ring, in nuScenes channel order.
RIG_YAWS_DEG = {"CAM_FRONT": 0.0, "CAM_FRONT_RIGHT": -55.0, "CAM_FRONT_LEFT": 55.0,
                "CAM_BACK": 180.0, "CAM_BACK_LEFT": 110.0, "CAM_BACK_RIGHT": -110.0}


def camera_rig(
    image_size: tuple[int, int] = (900, 1600),
    focal: float = 1266.0,
    mount_height: float = 1.5,
    yaws_deg: Iterable[float] = RIG_YAWS_DEG.values(),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A ring of pinhole cameras 0.5 m from the LiDAR axis.

    Returns
    -------
    lidar2img : (M, 4, 4), lidar2cam : (M, 4, 4), K : (3, 3)
        The LiDAR sits 1.8 m above the ground; cameras at ``mount_height`` metres.
    """
    h, w = image_size
    K = np.array([[focal, 0.0, w / 2], [0.0, focal, h / 2], [0.0, 0.0, 1.0]])
    cam_from_lidar_axes = np.array([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]])  # a camera looking along LiDAR +x
    lidar2cam, lidar2img = [], []
    for yaw in yaws_deg:
        a = np.radians(yaw)
        rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        rot = cam_from_lidar_axes @ rz.T
        position = np.array([0.5 * np.cos(a), 0.5 * np.sin(a), mount_height - 1.8])
        l2c = transform_matrix(rot, -rot @ position)
        lidar2cam.append(l2c)
        lidar2img.append(intrinsics_4x4(K) @ l2c)
    return np.stack(lidar2img), np.stack(lidar2cam), K


def demo_boxes(seed: int = 0, n: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """(n, 7) LiDAR-frame boxes on the ground around the ego (cars and pedestrians) and their names.

    One pedestrian stands beside the car, straddling the front-left camera's image plane.
    """
    rng = np.random.default_rng(seed)
    is_ped = rng.random(n) < 0.4
    r = rng.uniform(4.0, 55.0, n)
    a = rng.uniform(-np.pi, np.pi, n)
    size = np.where(is_ped[:, None], [0.7, 0.7, 1.75], [4.5, 1.9, 1.6]) * rng.uniform(0.85, 1.15, (n, 3))
    z = -1.8 + size[:, 2] / 2
    boxes = np.c_[r * np.cos(a), r * np.sin(a), z, size, rng.uniform(-np.pi, np.pi, n)]
    boxes[0] = [0.9, 1.1, -1.8 + 0.875, 0.7, 0.7, 1.75, 0.3]  # beside the car
    names = np.where(is_ped, "pedestrian", "car")
    names[0] = "pedestrian"
    return boxes, names


def surface_points(boxes: np.ndarray, seed: int = 0, per_box: int = 400, ground: int = 20000) -> np.ndarray:
    """Synthetic LiDAR (P, 5) float32 [x, y, z, intensity, ring]: points on box sides + a ground plane."""
    rng = np.random.default_rng(seed)
    pts = []
    for box in boxes:
        local = rng.uniform(-0.5, 0.5, (per_box, 3))
        face = rng.integers(0, 2, per_box)  # snap to an x- or y-face
        local[np.arange(per_box), face] = np.sign(local[np.arange(per_box), face]) * 0.5
        local *= box[3:6]
        c, s = np.cos(box[6]), np.sin(box[6])
        world = np.c_[c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1], local[:, 2]] + box[:3]
        pts.append(world)
    r = np.sqrt(rng.uniform(4.0, 60.0**2, ground))
    a = rng.uniform(-np.pi, np.pi, ground)
    pts.append(np.c_[r * np.cos(a), r * np.sin(a), np.full(ground, -1.8)])
    xyz = np.concatenate(pts)
    return np.c_[xyz, rng.uniform(0, 255, len(xyz)), rng.integers(0, 32, len(xyz))].astype(np.float32)


def _render(sample_targets, images, channels, image_size, depth_max, path) -> Path:
    from .viz import montage, overlay_targets, write_image

    tiles = [overlay_targets(images[m], image_size, sample_targets[0][m], depth_max, sample_targets[1][m], sample_targets[2][m])
             for m in range(len(channels))]
    write_image(path, montage(tiles, list(channels)))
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
                written.append(_render((maps, t.boxes2d, t.valid), images, channels, image_size, config.depth_max, path))
            log.info("%s/%s: %d boxes painted, fg fraction %.3f", label, name, int(t.valid.sum()), float(t.fg.mean()))
    return written
