"""Small in-memory ground truth and predictions for unit tests."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from depthlabels.data.categories import ATTRIBUTE_NAMES, DETECTION_CLASSES
from depthlabels.eval.containers import EvalBoxes, GroundTruth


def quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def boxes(tokens: Sequence[str], rows: Sequence[dict], *, gt: bool = False) -> EvalBoxes:
    """rows: dicts with s (sample index), t (x, y[, z]), and optional size (w, l, h), yaw, v, name,
    attr, score, pts. Rows must be grouped by sample."""
    n = len(rows)
    t = np.array([list(r["t"]) + [1.0] * (3 - len(r["t"])) for r in rows], float).reshape(n, 3)
    return EvalBoxes(
        sample_tokens=tuple(tokens),
        sample=np.array([r["s"] for r in rows], np.int64),
        translation=t,
        size=np.array([r.get("size", (2.0, 4.5, 1.6)) for r in rows], float).reshape(n, 3),
        rotation=np.array([quat(r.get("yaw", 0.0)) for r in rows], float).reshape(n, 4),
        velocity=np.array([r.get("v", (0.0, 0.0)) for r in rows], float).reshape(n, 2),
        label=np.array([DETECTION_CLASSES.index(r.get("name", "car")) for r in rows], np.int16),
        attribute=np.array([ATTRIBUTE_NAMES.index(r["attr"]) if r.get("attr") else -1 for r in rows], np.int8),
        score=np.array([r.get("score", -1.0 if gt else 0.5) for r in rows], float),
        num_pts=np.array([r.get("pts", 10 if gt else -1) for r in rows], np.int64),
    )


def ground_truth(tokens: Sequence[str], rows: Sequence[dict], *, ego=None, racks: Sequence[dict] = (),
                 lidar2global=None, cameras=None) -> GroundTruth:
    s = len(tokens)
    ego = np.zeros((s, 3)) if ego is None else np.asarray(ego, float).reshape(s, 3)
    r = len(racks)
    cam_sample = cam_centre = None
    if cameras is not None:
        cam_sample = np.array([c[0] for c in cameras], np.int64)
        cam_centre = np.array([c[1] for c in cameras], float).reshape(-1, 3)
    return GroundTruth(
        boxes=boxes(tokens, rows, gt=True),
        ego_translation=ego,
        rack_sample=np.array([k["s"] for k in racks], np.int64),
        rack_translation=np.array([k["t"] for k in racks], float).reshape(r, 3),
        rack_size=np.array([k.get("size", (1.0, 3.0, 1.2)) for k in racks], float).reshape(r, 3),
        rack_rotation=np.array([quat(k.get("yaw", 0.0)) for k in racks], float).reshape(r, 4),
        lidar2global=None if lidar2global is None else np.asarray(lidar2global, float),
        camera_sample=cam_sample,
        camera_centre=cam_centre,
    )


def results_doc(tokens: Sequence[str], rows: Sequence[dict]) -> dict:
    """A results document (submission format) from the same row dicts."""
    out = {t: [] for t in tokens}
    for r in rows:
        t = list(r["t"]) + [1.0] * (3 - len(r["t"]))
        out[tokens[r["s"]]].append({
            "sample_token": tokens[r["s"]], "translation": t, "size": list(r.get("size", (2.0, 4.5, 1.6))),
            "rotation": quat(r.get("yaw", 0.0)), "velocity": list(r.get("v", (0.0, 0.0))),
            "detection_name": r.get("name", "car"), "detection_score": r.get("score", 0.5),
            "attribute_name": r.get("attr", ""),
        })
    return {"meta": {"use_camera": True}, "results": out}
