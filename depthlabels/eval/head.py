"""Reference decoding of a DETR-style 3D detection head into a nuScenes results file (numpy only).

A query-based head (DETR3D, PETR, CrossDTR) outputs, per image set, class logits ``(Q, C)`` and a
box regression ``(Q, 10)`` in the normalized layout of their ``NMSFreeCoder``::

    cx, cy, log d0, log d1, cz, log h, sin(yaw), cos(yaw), vx, vy

(LiDAR frame, metres, m/s; ``cz`` the gravity centre). :func:`decode_outputs` is the NMS-free
coder: sigmoid, the top ``max_num`` (query, class) pairs over all classes, an optional score
threshold (strict ``>``) and the post-centre range. Two box conventions are supported:

* ``"mmdet3d"`` (mmdet3d >= 1.0, this package's): ``(d0, d1) = (l, w)`` (x-size, y-size of the
  box at yaw 0) and ``yaw`` the heading about +z from +x;
* ``"mmdet3d-v0"`` (the original DETR3D / PETR code on mmdet3d 0.17): ``(d0, d1) = (w, l)`` and
  ``yaw_old = -yaw - π/2``.

:func:`to_results` moves the decoded LiDAR-frame boxes to the global frame as mmdet3d's
``lidar_nusc_box_to_global`` does (rotate + translate by ``lidar2ego``, optionally drop boxes
beyond the class range in the ego frame, then ``ego2global``; the velocity is rotated along),
assigns the attribute mmdet3d assigns (from the speed, else the class default) and returns
submission boxes; :func:`results_document` / :func:`write_results` make the file.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..data.categories import CAMERA_ONLY_META, DETECTION_CLASSES, PETR_CLASS_NAMES
from .._parse import parse_boxes
from ..errors import ConfigError
from ..geometry import quaternion_multiply, rotation_to_quaternion

__all__ = [
    "PETR_CLASS_NAMES",
    "DEFAULT_ATTRIBUTE",
    "Detections",
    "decode_outputs",
    "encode_boxes",
    "default_attributes",
    "to_results",
    "results_document",
    "write_results",
]


#: mmdet3d's default attribute per class (used when the speed rule does not decide).
DEFAULT_ATTRIBUTE: dict[str, str] = {
    "car": "vehicle.parked", "pedestrian": "pedestrian.moving", "trailer": "vehicle.parked",
    "truck": "vehicle.parked", "bus": "vehicle.moving", "motorcycle": "cycle.without_rider",
    "construction_vehicle": "vehicle.parked", "bicycle": "cycle.without_rider",
    "barrier": "", "traffic_cone": "",
}

_VEHICLES = frozenset({"car", "construction_vehicle", "bus", "truck", "trailer"})
_CYCLES = frozenset({"bicycle", "motorcycle"})
_CONVENTIONS = ("mmdet3d", "mmdet3d-v0")


@dataclasses.dataclass(frozen=True, eq=False)
class Detections:
    """Decoded detections of one sample, LiDAR frame.

    Attributes
    ----------
    boxes : ndarray of shape (K, 7), float64
        ``[x, y, z, l, w, h, yaw]`` (m, rad), z at the gravity centre.
    velocity : ndarray of shape (K, 2), float64
        ``(vx, vy)`` in m/s, LiDAR frame.
    scores : ndarray of shape (K,), float64
        Sigmoid scores, descending.
    labels : ndarray of shape (K,), int64
        Index into ``class_names``.
    class_names : tuple of str
    """

    boxes: np.ndarray
    velocity: np.ndarray
    scores: np.ndarray
    labels: np.ndarray
    class_names: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.scores.shape[0])


def _sigmoid(x: np.ndarray) -> np.ndarray:
    out = np.empty_like(x)
    pos = x >= 0
    out[pos] = 1.0 / (1.0 + np.exp(-x[pos]))
    e = np.exp(x[~pos])
    out[~pos] = e / (1.0 + e)
    return out


def _check_convention(convention: str) -> None:
    if convention not in _CONVENTIONS:
        raise ConfigError(f"box_convention: expected one of {_CONVENTIONS}, got {convention!r}")


def decode_outputs(
    cls_logits: np.ndarray,
    bbox_reg: np.ndarray,
    *,
    class_names: Sequence[str] = PETR_CLASS_NAMES,
    max_num: int = 300,
    score_threshold: float | None = None,
    post_center_range: Sequence[float] | None = (-61.2, -61.2, -10.0, 61.2, 61.2, 10.0),
    box_convention: str = "mmdet3d",
) -> Detections:
    """The NMS-free coder: raw head outputs of one sample → boxes, scores, labels.

    Parameters
    ----------
    cls_logits : ndarray of shape (Q, C)
        Class logits (before the sigmoid), C = ``len(class_names)``.
    bbox_reg : ndarray of shape (Q, 10) or (Q, 8)
        ``cx, cy, log d0, log d1, cz, log h, sin, cos[, vx, vy]``, LiDAR frame (m, m/s).
    class_names : sequence of str
        Detection name of each logit column (default: mmdet3d's order).
    max_num : int
        Detections kept: the ``max_num`` best (query, class) pairs over all classes.
    score_threshold : float, optional
        Keep scores strictly above.
    post_center_range : sequence of 6 float, optional
        ``(x_min, y_min, z_min, x_max, y_max, z_max)`` (m, LiDAR frame) the centre must lie
        in (inclusive).
    box_convention : {"mmdet3d", "mmdet3d-v0"}
        How ``d0, d1`` and the yaw are meant (module docstring).

    Returns
    -------
    Detections
        Sorted by descending score (ties: lower flat index first).
    """
    _check_convention(box_convention)
    logits = np.asarray(cls_logits, dtype=np.float64)
    reg = np.asarray(bbox_reg, dtype=np.float64)
    names = tuple(class_names)
    if logits.ndim != 2 or logits.shape[1] != len(names):
        raise ConfigError(f"cls_logits: expected shape (Q, {len(names)}), got {logits.shape}")
    if reg.ndim != 2 or reg.shape[0] != logits.shape[0] or reg.shape[1] not in (8, 10):
        raise ConfigError(f"bbox_reg: expected shape ({logits.shape[0]}, 10) or ({logits.shape[0]}, 8), got {reg.shape}")
    if not np.isfinite(logits).all() or not np.isfinite(reg).all():
        raise ConfigError("cls_logits / bbox_reg: NaN or inf in the head outputs")
    if isinstance(max_num, bool) or not isinstance(max_num, int) or max_num < 1:
        raise ConfigError(f"max_num: expected a positive integer, got {max_num!r}")
    n_cls = len(names)
    scores = _sigmoid(logits).reshape(-1)
    k = min(max_num, scores.size)
    flat = np.argsort(-scores, kind="stable")[:k]
    scores = scores[flat]
    labels = (flat % n_cls).astype(np.int64)
    reg = reg[flat // n_cls]

    d0, d1, h = np.exp(reg[:, 2]), np.exp(reg[:, 3]), np.exp(reg[:, 5])
    yaw = np.arctan2(reg[:, 6], reg[:, 7])
    if box_convention == "mmdet3d":
        length, width = d0, d1
    else:
        width, length = d0, d1
        yaw = -yaw - math.pi / 2
        yaw = np.arctan2(np.sin(yaw), np.cos(yaw))
    boxes = np.stack([reg[:, 0], reg[:, 1], reg[:, 4], length, width, h, yaw], axis=1)
    velocity = reg[:, 8:10] if reg.shape[1] == 10 else np.zeros((k, 2))

    keep = np.ones(k, dtype=bool)
    if score_threshold is not None:
        keep &= scores > score_threshold
    if post_center_range is not None:
        rng = np.asarray(post_center_range, dtype=np.float64)
        if rng.shape != (6,):
            raise ConfigError(f"post_center_range: expected 6 numbers, got {post_center_range!r}")
        keep &= (boxes[:, :3] >= rng[:3]).all(axis=1) & (boxes[:, :3] <= rng[3:]).all(axis=1)
    return Detections(boxes[keep], np.ascontiguousarray(velocity[keep]), scores[keep], labels[keep], names)


def encode_boxes(boxes: np.ndarray, velocity: np.ndarray | None = None, *,
                 box_convention: str = "mmdet3d") -> np.ndarray:
    """The regression targets of boxes (the inverse of the decoding).

    Parameters
    ----------
    boxes : ndarray of shape (N, 7)
        ``[x, y, z, l, w, h, yaw]``, LiDAR frame.
    velocity : ndarray of shape (N, 2), optional
        m/s, LiDAR frame (zeros if omitted).
    box_convention : {"mmdet3d", "mmdet3d-v0"}

    Returns
    -------
    ndarray of shape (N, 10), float64
    """
    _check_convention(box_convention)
    b = parse_boxes(boxes, "boxes")
    v = np.zeros((b.shape[0], 2)) if velocity is None else np.asarray(velocity, dtype=np.float64)
    if v.shape != (b.shape[0], 2):
        raise ConfigError(f"velocity: expected shape ({b.shape[0]}, 2) (m/s, LiDAR frame), got {v.shape}")
    if box_convention == "mmdet3d":
        d0, d1, yaw = b[:, 3], b[:, 4], b[:, 6]
    else:
        d0, d1, yaw = b[:, 4], b[:, 3], -b[:, 6] - math.pi / 2
    return np.stack([b[:, 0], b[:, 1], np.log(d0), np.log(d1), b[:, 2], np.log(b[:, 5]),
                     np.sin(yaw), np.cos(yaw), v[:, 0], v[:, 1]], axis=1)


def default_attributes(names: Sequence[str], velocity_global: np.ndarray) -> list[str]:
    """mmdet3d's attribute rule: moving (speed > 0.2 m/s) vehicles / cycles, standing
    pedestrians and stopped buses when slow, else the class default.

    Parameters
    ----------
    names : sequence of str, length N
        Detection names.
    velocity_global : ndarray of shape (N, 2)
        m/s, global frame.
    """
    v = np.asarray(velocity_global, dtype=np.float64).reshape(-1, 2)
    speed = np.sqrt(v[:, 0] ** 2 + v[:, 1] ** 2)
    out = []
    for name, s in zip(names, speed):
        if s > 0.2:
            attr = ("vehicle.moving" if name in _VEHICLES else "cycle.with_rider" if name in _CYCLES
                    else DEFAULT_ATTRIBUTE[name])
        else:
            attr = ("pedestrian.standing" if name == "pedestrian" else "vehicle.stopped" if name == "bus"
                    else DEFAULT_ATTRIBUTE[name])
        out.append(attr)
    return out


def to_results(
    detections: Detections,
    sample_token: str,
    lidar2ego: np.ndarray,
    ego2global: np.ndarray,
    *,
    ego_range: Mapping[str, float] | None = None,
    attributes: Sequence[str] | None = None,
) -> list[dict]:
    """Submission boxes (global frame) of one sample's detections.

    Parameters
    ----------
    detections : Detections
        LiDAR-frame detections (:func:`decode_outputs`).
    sample_token : str
    lidar2ego, ego2global : ndarray of shape (4, 4)
        Rigid transforms (the sample's LiDAR calibration and its ego pose).
    ego_range : dict of str to float, optional
        Per class, drop boxes whose ego-frame xy distance exceeds it (mmdet3d passes the
        evaluation ``class_range``); None keeps all.
    attributes : sequence of str, optional
        Attribute per detection (e.g. from an attribute head); default :func:`default_attributes`.

    Returns
    -------
    list of dict
        ``sample_token, translation, size (w, l, h), rotation (w, x, y, z), velocity,
        detection_name, detection_score, attribute_name`` per box, in score order.
    """
    l2e = np.asarray(lidar2ego, dtype=np.float64)
    e2g = np.asarray(ego2global, dtype=np.float64)
    if l2e.shape != (4, 4) or e2g.shape != (4, 4):
        raise ConfigError(f"lidar2ego / ego2global: expected 4x4 matrices, got {l2e.shape} and {e2g.shape}")
    names = [detections.class_names[i] for i in detections.labels]
    unknown = sorted(set(names) - set(DETECTION_CLASSES))
    if unknown:
        raise ConfigError(f"class_names: {unknown} are not nuScenes detection names {list(DETECTION_CLASSES)}")
    b = detections.boxes
    centre_ego = b[:, :3] @ l2e[:3, :3].T + l2e[:3, 3]
    keep = np.ones(len(detections), dtype=bool)
    if ego_range is not None:
        radius = np.sqrt(centre_ego[:, 0] ** 2 + centre_ego[:, 1] ** 2)
        keep = radius <= np.array([ego_range[n] for n in names], dtype=np.float64)
    centre = centre_ego @ e2g[:3, :3].T + e2g[:3, 3]
    rig = e2g[:3, :3] @ l2e[:3, :3]
    vel3 = np.concatenate([detections.velocity, np.zeros((len(detections), 1))], axis=1) @ rig.T
    q_rig = rotation_to_quaternion(rig)
    half = b[:, 6] / 2
    q_yaw = np.stack([np.cos(half), np.zeros_like(half), np.zeros_like(half), np.sin(half)], axis=1)
    quat = quaternion_multiply(np.broadcast_to(q_rig, q_yaw.shape), q_yaw)
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    attrs = default_attributes(names, vel3[:, :2]) if attributes is None else list(attributes)
    if len(attrs) != len(detections):
        raise ConfigError(f"attributes: expected {len(detections)} names, got {len(attrs)}")
    out = []
    for i in np.flatnonzero(keep):
        out.append({
            "sample_token": sample_token,
            "translation": centre[i].tolist(),
            "size": [float(b[i, 4]), float(b[i, 3]), float(b[i, 5])],
            "rotation": quat[i].tolist(),
            "velocity": vel3[i, :2].tolist(),
            "detection_name": names[i],
            "detection_score": float(detections.scores[i]),
            "attribute_name": attrs[i],
        })
    return out


def results_document(results: Mapping[str, list[dict]], meta: Mapping | None = None) -> dict:
    """``{"meta": meta, "results": results}`` (meta defaults to a camera-only submission)."""
    return {"meta": dict(CAMERA_ONLY_META if meta is None else meta), "results": {k: list(v) for k, v in results.items()}}


def write_results(path: str | Path, results: Mapping[str, list[dict]], meta: Mapping | None = None) -> Path:
    """Write a results JSON file that :func:`depthlabels.eval.load_results` (and the devkit) accept."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results_document(results, meta)))
    return path
