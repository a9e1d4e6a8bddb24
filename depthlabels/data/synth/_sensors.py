"""Sensor files for synthetic tables: LiDAR ``.pcd.bin`` sweeps and camera JPEGs.

Both are made from the tables alone (so edited tables give matching files): the boxes seen by
a sample_data record are its sample's annotations -- interpolated between the previous and the
current sample for a non-keyframe, as the devkit's ``NuScenes.get_boxes`` does.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._constants import (
    LIDAR_AZIMUTHS,
    LIDAR_BEAMS,
    LIDAR_ELEVATIONS_DEG,
    LIDAR_MAX_RANGE,
)
from ..._kernels.constants import BOX_EDGES, CORNER_SIGNS
from ...geometry import quaternion_to_rotation, yaw_from_quaternion
from ._geometry import quat_from_yaw

__all__ = ["TableIndex", "lidar_points", "box_corners_wlh", "write_lidar", "write_images"]



class TableIndex:
    """Token lookups over nuScenes tables (table name -> list of records) used to make sensor files."""

    def __init__(self, tables: dict[str, list[dict]]):
        self.tables = tables
        self.by_token = {name: {r["token"]: r for r in records} for name, records in tables.items()
                         if records and "token" in records[0]}
        sensors = self.by_token["sensor"]
        self.calib = self.by_token["calibrated_sensor"]
        self.channel = {t: sensors[c["sensor_token"]]["channel"] for t, c in self.calib.items()}
        self.modality = {t: sensors[c["sensor_token"]]["modality"] for t, c in self.calib.items()}
        self.anns_of_sample: dict[str, list[dict]] = {s["token"]: [] for s in tables["sample"]}
        for ann in tables["sample_annotation"]:
            self.anns_of_sample[ann["sample_token"]].append(ann)
        category = {c["token"]: c["name"] for c in tables["category"]}
        self.category_of_instance = {i["token"]: category[i["category_token"]] for i in tables["instance"]}

    def pose_matrix(self, record: dict) -> np.ndarray:
        """4x4 transform of a record with 'rotation' (w, x, y, z) and 'translation'."""
        m = np.eye(4)
        m[:3, :3] = quaternion_to_rotation(np.asarray(record["rotation"], dtype=np.float64))
        m[:3, 3] = record["translation"]
        return m

    def global_from_sensor(self, sd: dict) -> np.ndarray:
        """4x4 sensor -> global transform of a sample_data record (at its own ego pose)."""
        ego = self.by_token["ego_pose"][sd["ego_pose_token"]]
        return self.pose_matrix(ego) @ self.pose_matrix(self.calib[sd["calibrated_sensor_token"]])

    def boxes(self, sd: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[str]]:
        """Boxes at a sample_data's time (devkit ``get_boxes`` semantics).

        Returns
        -------
        center : ndarray of shape (N, 3)
            Global box centres (m).
        size : ndarray of shape (N, 3)
            ``[w, l, h]`` (m).
        rotation : ndarray of shape (N, 3, 3)
            Box -> global rotations.
        num_lidar : ndarray of shape (N,), int64
        categories : list of str
        """
        sample = self.by_token["sample"][sd["sample_token"]]
        current = self.anns_of_sample[sample["token"]]
        n = len(current)
        center = np.array([a["translation"] for a in current], dtype=np.float64).reshape(n, 3)
        size = np.array([a["size"] for a in current], dtype=np.float64).reshape(n, 3)
        quat = np.array([a["rotation"] for a in current], dtype=np.float64).reshape(n, 4)
        rotation = quaternion_to_rotation(quat) if n else np.zeros((0, 3, 3))
        if not sd["is_key_frame"] and sample["prev"]:
            prev_sample = self.by_token["sample"][sample["prev"]]
            t0, t1 = prev_sample["timestamp"], sample["timestamp"]
            frac = (min(max(sd["timestamp"], t0), t1) - t0) / (t1 - t0)
            prev = {a["instance_token"]: a for a in self.anns_of_sample[prev_sample["token"]]}
            for i, a in enumerate(current):
                p = prev.get(a["instance_token"])
                if p is None:
                    continue
                center[i] = np.asarray(p["translation"]) + frac * (center[i] - np.asarray(p["translation"]))
                yaw0 = yaw_from_quaternion(np.asarray(p["rotation"], dtype=np.float64))
                yaw1 = yaw_from_quaternion(quat[i])
                yaw = yaw0 + frac * np.angle(np.exp(1j * (yaw1 - yaw0)))
                rotation[i] = quaternion_to_rotation(quat_from_yaw(yaw))
        num_lidar = np.array([a["num_lidar_pts"] for a in current], dtype=np.int64)
        categories = [self.category_of_instance[a["instance_token"]] for a in current]
        return center, size, rotation, num_lidar, categories


def box_corners_wlh(center: np.ndarray, size: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Corners (N, 8, 3) of boxes given centre (N, 3), size [w, l, h] (N, 3), rotation (N, 3, 3), devkit order."""
    half = np.stack([size[:, 1], size[:, 0], size[:, 2]], axis=1)[:, None, :] / 2  # (N, 1, 3) l, w, h
    local = CORNER_SIGNS[None] * half
    return np.einsum("nij,nkj->nki", rotation, local) + center[:, None, :]


def lidar_points(index: TableIndex, sd: dict, rng: np.random.Generator) -> np.ndarray:
    """Synthetic LiDAR sweep of one LIDAR_TOP sample_data record.

    A ground plane (global z = 0) scanned by ``LIDAR_BEAMS`` beams x ``LIDAR_AZIMUTHS`` azimuths up
    to ``LIDAR_MAX_RANGE`` m, without the points that fall in a box footprint, plus ``num_lidar_pts``
    points per box, just inside the faces that look at the sensor.

    Returns
    -------
    ndarray of shape (N, 5), float32
        ``x, y, z`` in the LiDAR frame (m), intensity (0-255), ring index (0 = lowest beam).
    """
    g_from_l = index.global_from_sensor(sd)
    l_from_g = np.linalg.inv(g_from_l)
    origin = g_from_l[:3, 3]
    center, size, rotation, num_lidar, _ = index.boxes(sd)

    elev = np.deg2rad(np.linspace(LIDAR_ELEVATIONS_DEG[0], LIDAR_ELEVATIONS_DEG[1], LIDAR_BEAMS))
    azim = np.arange(LIDAR_AZIMUTHS) * (2 * np.pi / LIDAR_AZIMUTHS)
    ee, aa = np.meshgrid(elev, azim, indexing="ij")
    ring = np.broadcast_to(np.arange(LIDAR_BEAMS)[:, None], ee.shape).ravel()
    d_lidar = np.stack([np.cos(ee) * np.cos(aa), np.cos(ee) * np.sin(aa), np.sin(ee)], -1).reshape(-1, 3)
    d_global = d_lidar @ g_from_l[:3, :3].T
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -origin[2] / d_global[:, 2]
    hit = (d_global[:, 2] < -1e-6) & (t > 0) & (t * np.hypot(d_global[:, 0], d_global[:, 1]) < LIDAR_MAX_RANGE)
    hit &= t * np.hypot(d_global[:, 0], d_global[:, 1]) > 2.5  # the ego's own body
    t = t + rng.normal(0.0, 0.02, t.shape)
    ground_g = origin + d_global * t[:, None]
    if len(center):
        local = np.einsum("nji,mnj->mni", rotation, ground_g[:, None, :] - center[None])  # (M, N, 3) box frame
        inside = ((np.abs(local[..., 0]) <= size[None, :, 1] / 2 + 0.1)
                  & (np.abs(local[..., 1]) <= size[None, :, 0] / 2 + 0.1))
        hit &= ~inside.any(axis=1)
    ground = d_lidar[hit] * t[hit, None]
    ground_ring = ring[hit].astype(np.float64)
    ground_int = rng.uniform(1.0, 20.0, len(ground))

    parts = [np.column_stack([ground, ground_int, ground_ring])]
    sensor_in_g = origin
    e_lo, e_hi = np.deg2rad(LIDAR_ELEVATIONS_DEG[0]), np.deg2rad(LIDAR_ELEVATIONS_DEG[1])
    for i in np.flatnonzero(num_lidar > 0):
        pts_box = _face_points(rng, rotation[i].T @ (sensor_in_g - center[i]), size[i], int(num_lidar[i]))
        pts_g = pts_box @ rotation[i].T + center[i]
        pts_l = pts_g @ l_from_g[:3, :3].T + l_from_g[:3, 3]
        e = np.arctan2(pts_l[:, 2], np.hypot(pts_l[:, 0], pts_l[:, 1]))
        r = np.clip(np.round((e - e_lo) / (e_hi - e_lo) * (LIDAR_BEAMS - 1)), 0, LIDAR_BEAMS - 1)
        parts.append(np.column_stack([pts_l, rng.uniform(5.0, 100.0, len(pts_l)), r]))
    return np.concatenate(parts).astype(np.float32)


def _face_points(rng: np.random.Generator, sensor_box: np.ndarray, size_wlh: np.ndarray, n: int) -> np.ndarray:
    """``n`` points (n, 3) in the box frame on the faces seen from ``sensor_box``, 1 % inside the box."""
    half = np.array([size_wlh[1], size_wlh[0], size_wlh[2]]) / 2
    faces, areas = [], []
    for axis in range(3):
        other = [a for a in range(3) if a != axis]
        area = 4 * half[other[0]] * half[other[1]]
        for sign in (1.0, -1.0):
            if sign * sensor_box[axis] > half[axis]:
                faces.append((axis, sign))
                areas.append(area)
    if not faces:  # sensor inside the box: any face
        faces = [(a, s) for a in range(3) for s in (1.0, -1.0)]
        areas = [1.0] * 6
    p = np.asarray(areas) / np.sum(areas)
    which = rng.choice(len(faces), size=n, p=p)
    pts = rng.uniform(-0.99, 0.99, (n, 3)) * half
    for k, (axis, sign) in enumerate(faces):
        pts[which == k, axis] = sign * 0.99 * half[axis]
    return pts


def write_lidar(out: Path, tables: dict[str, list[dict]], seed: int) -> list[Path]:
    """Write the ``.pcd.bin`` file of every LiDAR sample_data record under ``out``; returns the paths."""
    index = TableIndex(tables)
    written = []
    for i, sd in enumerate(tables["sample_data"]):
        if index.modality[sd["calibrated_sensor_token"]] != "lidar":
            continue
        points = lidar_points(index, sd, np.random.default_rng([seed, 11, i]))
        path = out / sd["filename"]
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(np.ascontiguousarray(points, dtype="<f4").tobytes())
        written.append(path)
    return written


def _background(height: int, width: int) -> np.ndarray:
    """A gray gradient (H, W, 3) uint8: bright sky above the horizon, darker road below."""
    v = np.linspace(0.0, 1.0, height)[:, None]
    u = np.linspace(0.0, 1.0, width)[None, :]
    gray = np.where(v < 0.5, 200 - 60 * v, 110 - 60 * (v - 0.5)) + 20 * u
    return np.repeat(np.clip(gray, 0, 255).astype(np.uint8)[..., None], 3, axis=2)


def _color(category: str) -> tuple[int, int, int]:
    if category.startswith("vehicle"):
        return (255, 158, 0)[::-1]
    if category.startswith("human"):
        return (0, 0, 230)[::-1]
    if category.startswith("movable_object"):
        return (0, 0, 0)
    return (200, 0, 200)


def draw_boxes(image: np.ndarray, k: np.ndarray, cam_from_global: np.ndarray, corners_g: np.ndarray,
               categories: list[str], z_near: float = 0.1) -> None:
    """Draw box edges (clipped at the near plane ``z_near`` m) into ``image`` (H, W, 3) uint8, in place."""
    import cv2

    if not len(corners_g):
        return
    cam = corners_g @ cam_from_global[:3, :3].T + cam_from_global[:3, 3]  # (N, 8, 3)
    for box, cat in zip(cam, categories):
        color = _color(cat)
        for a, b in BOX_EDGES.tolist():
            p, q = box[a].copy(), box[b].copy()
            if p[2] < z_near and q[2] < z_near:
                continue
            if p[2] < z_near or q[2] < z_near:
                s = (z_near - p[2]) / (q[2] - p[2])
                cut = p + s * (q - p)
                if p[2] < z_near:
                    p = cut
                else:
                    q = cut
            uv = np.array([p, q]) @ k.T
            uv = uv[:, :2] / uv[:, 2:3]
            (u0, v0), (u1, v1) = np.clip(uv, -1e5, 1e5).round().astype(int)
            cv2.line(image, (int(u0), int(v0)), (int(u1), int(v1)), color, 2, cv2.LINE_AA)


def write_images(out: Path, tables: dict[str, list[dict]], quality: int = 85) -> list[Path]:
    """Write the JPEG of every camera sample_data record under ``out``; returns the paths."""
    import cv2

    index = TableIndex(tables)
    written = []
    backgrounds: dict[tuple[int, int], np.ndarray] = {}
    for sd in tables["sample_data"]:
        calib_token = sd["calibrated_sensor_token"]
        if index.modality[calib_token] != "camera":
            continue
        shape = (sd["height"], sd["width"])
        if shape not in backgrounds:
            backgrounds[shape] = _background(*shape)
        image = backgrounds[shape].copy()
        center, size, rotation, _, categories = index.boxes(sd)
        cam_from_global = np.linalg.inv(index.global_from_sensor(sd))
        k = np.asarray(index.calib[calib_token]["camera_intrinsic"], dtype=np.float64)
        draw_boxes(image, k, cam_from_global, box_corners_wlh(center, size, rotation), categories)
        ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
        assert ok
        path = out / sd["filename"]
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data.tobytes())
        written.append(path)
    return written
