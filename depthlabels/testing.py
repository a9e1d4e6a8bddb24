"""The one camera rig and the demo scenes, for tests, benchmarks and ``depthlabels demo``.

No dataset is needed. Frames as everywhere: LiDAR x forward, y left, z up; camera x right, y down,
z forward. The LiDAR sits 1.8 m above the ground (z = -1.8 is the road).
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

from .geometry import intrinsics_4x4, transform_matrix

__all__ = ["RIG_YAWS_DEG", "camera_rig", "demo_boxes", "random_boxes", "surface_points"]

#: Camera yaws (deg, about LiDAR +z) of a nuScenes-like ring, in nuScenes channel order.
RIG_YAWS_DEG = {"CAM_FRONT": 0.0, "CAM_FRONT_RIGHT": -55.0, "CAM_FRONT_LEFT": 55.0,
                "CAM_BACK": 180.0, "CAM_BACK_LEFT": 110.0, "CAM_BACK_RIGHT": -110.0}


def camera_rig(
    image_size: Sequence[int] = (900, 1600),
    focal: float = 1266.0,
    mount_height: float = 1.5,
    yaws_deg: Iterable[float] = RIG_YAWS_DEG.values(),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A ring of pinhole cameras 0.5 m from the LiDAR axis, principal point at the image centre.

    Parameters
    ----------
    image_size : (H, W)
        Pixels.
    focal : float
        Focal length in pixels (both axes).
    mount_height : float
        Camera height above the ground (m).
    yaws_deg : iterable of float
        Viewing direction of each camera (deg about LiDAR +z; 0 looks along +x). Default: the
        nuScenes-like ring :data:`RIG_YAWS_DEG`.

    Returns
    -------
    lidar2img : ndarray of shape (M, 4, 4)
    lidar2cam : ndarray of shape (M, 4, 4)
    K : ndarray of shape (3, 3)
    """
    h, w = (int(v) for v in image_size)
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


def random_boxes(rng: np.random.Generator, n: int, radius: tuple[float, float] = (2.0, 70.0)) -> np.ndarray:
    """(n, 7) boxes scattered ``radius`` metres around the ego, car-to-pedestrian sizes, any yaw."""
    r = rng.uniform(*radius, n)
    a = rng.uniform(-np.pi, np.pi, n)
    size = np.c_[rng.uniform(0.5, 6.0, n), rng.uniform(0.5, 2.5, n), rng.uniform(0.8, 3.0, n)]
    return np.c_[r * np.cos(a), r * np.sin(a), rng.uniform(-1.5, 1.0, n), size, rng.uniform(-np.pi, np.pi, n)]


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
