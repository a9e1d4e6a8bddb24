"""Depth-ray false positives: detections on a GT box's viewing ray, at the wrong depth.

The failure mode of camera detectors that the seed paper (CrossDTR) targets: several queries
fire along the ray through an object, one near the right depth and the others in front of or
behind it. The devkit counts them as ordinary false positives; here they are counted apart.

A false positive (at the threshold ``threshold``, default the TP threshold 2 m) is a *ray
false positive* of a ground-truth box of the same class and sample when

* the angle between the rays from the origin to the GT centre and to the prediction's centre
  is at most ``angle_tol_deg`` (default 1°), and
* its range along the ray differs from the GT's by at least ``threshold``.

The origin is the optical centre of the camera nearest to the GT box when the ground truth
carries camera centres (full 3D rays), otherwise the sample's ego position, with rays and
ranges in the xy plane (the ego pose lies on the ground, so a 3D angle from it would mix in
height). Each ray false positive is assigned to the GT box with the smallest angle.
"""

from __future__ import annotations

import math

import numpy as np

from .._kernels.rays import ray_kernel
from ..errors import ConfigError
from ..data.categories import DETECTION_CLASSES
from .driver import EvalResult

__all__ = ["ray_analysis", "ray_false_positives"]


def _gt_origins(result: EvalResult, gt_rows: np.ndarray) -> tuple[np.ndarray, bool]:
    """Per GT row: the nearest camera centre (3D rays) or the ego translation (xy rays)."""
    gt_all = result.ground_truth
    samples = result.gt.sample[gt_rows]
    centres = result.gt.translation[gt_rows]
    if gt_all.camera_sample is None or gt_all.camera_sample.size == 0:
        return gt_all.ego_translation[samples].copy(), False
    n_samples = len(gt_all.sample_tokens)
    counts = np.bincount(gt_all.camera_sample, minlength=n_samples)
    order = np.argsort(gt_all.camera_sample, kind="stable")
    slot = np.arange(order.size) - np.repeat(np.cumsum(counts) - counts, counts)
    padded = np.full((n_samples, int(counts.max()), 3), np.inf)
    padded[gt_all.camera_sample[order], slot] = gt_all.camera_centre[order]
    cams = padded[samples]  # (G, Cmax, 3)
    d = np.where(np.isfinite(cams[..., 0]), ((cams - centres[:, None, :]) ** 2).sum(axis=2), np.inf)
    nearest = np.argmin(d, axis=1)
    has = counts[samples] > 0
    origins = gt_all.ego_translation[samples].copy()
    origins[has] = cams[np.flatnonzero(has), nearest[has]]
    use_3d = bool(has.all())
    return origins, use_3d


def ray_false_positives(result: EvalResult, class_name: str, *, angle_tol_deg: float = 1.0,
                        threshold: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The false positives of one class and the GT box each lies on the ray of.

    Returns
    -------
    fp_rows : ndarray of shape (F,), int64
        Rows of ``result.preds`` that are false positives at ``threshold``.
    ray_gt : ndarray of shape (F,), int64
        Row of ``result.gt`` whose ray each false positive lies on, or -1.
    angle_rad : ndarray of shape (F,), float64
        The angle to that ray (inf when none).
    """
    config = result.config
    threshold = config.dist_th_tp if threshold is None else float(threshold)
    if threshold not in config.dist_ths:
        raise ConfigError(f"ray analysis: threshold {threshold} is not one of the evaluated dist_ths "
                          f"{list(config.dist_ths)}")
    if not 0 < angle_tol_deg < 90:
        raise ConfigError(f"ray analysis: angle tolerance must be in (0, 90) degrees, got {angle_tol_deg}")
    t = config.dist_ths.index(threshold)
    m = result.matches[class_name]
    fp_rows = m.pred_index[m.gt_index[t] < 0] if m.pred_index.size else np.zeros(0, np.int64)
    code = DETECTION_CLASSES.index(class_name)
    gi = np.flatnonzero(result.gt.label == code)
    if fp_rows.size == 0 or gi.size == 0:
        return fp_rows, np.full(fp_rows.size, -1, np.int64), np.full(fp_rows.size, np.inf)
    n_samples = len(result.ground_truth.sample_tokens)
    ptr = np.searchsorted(result.gt.sample[gi], np.arange(n_samples + 1), side="left").astype(np.int64)
    origins, use_3d = _gt_origins(result, gi)
    local, angle = ray_kernel(
        np.ascontiguousarray(result.preds.translation[fp_rows]), np.ascontiguousarray(result.pred_sample[fp_rows]),
        ptr, np.ascontiguousarray(result.gt.translation[gi]), np.ascontiguousarray(origins), use_3d,
        math.cos(math.radians(angle_tol_deg)), threshold)
    return fp_rows, np.where(local >= 0, gi[np.maximum(local, 0)], -1), angle


def ray_analysis(result: EvalResult, *, angle_tol_deg: float = 1.0, threshold: float | None = None) -> dict:
    """Per class: how many false positives lie on a GT box's viewing ray at the wrong depth.

    Parameters
    ----------
    result : EvalResult
    angle_tol_deg : float
        Largest angle (degrees) between the GT ray and the prediction's ray.
    threshold : float, optional
        Matching threshold (m) whose false positives are examined, and the smallest range
        difference that counts as "off in depth"; default ``config.dist_th_tp``.

    Returns
    -------
    dict
        ``{"angle_tol_deg", "threshold", "origin": "camera" | "ego", "classes": {name:
        {"false_positives", "ray_false_positives", "rate", "gt_with_ray_fp",
        "ray_fp_per_gt_hit" (mean duplicates per GT box that has any), "max_per_gt",
        "ray_fp_per_gt" (over all GT boxes of the class)}}}``.
    """
    config = result.config
    th = config.dist_th_tp if threshold is None else float(threshold)
    classes = {}
    has_cams = result.ground_truth.camera_sample is not None and result.ground_truth.camera_sample.size > 0
    for name in config.class_names:
        fp_rows, ray_gt, _ = ray_false_positives(result, name, angle_tol_deg=angle_tol_deg, threshold=th)
        hits = ray_gt[ray_gt >= 0]
        per_gt = np.unique(hits, return_counts=True)[1] if hits.size else np.zeros(0, np.int64)
        npos = result.matches[name].npos
        classes[name] = {
            "false_positives": int(fp_rows.size),
            "ray_false_positives": int(hits.size),
            "rate": float(hits.size / fp_rows.size) if fp_rows.size else 0.0,
            "gt_with_ray_fp": int(per_gt.size),
            "ray_fp_per_gt_hit": float(per_gt.mean()) if per_gt.size else 0.0,
            "max_per_gt": int(per_gt.max()) if per_gt.size else 0,
            "ray_fp_per_gt": float(hits.size / npos) if npos else 0.0,
        }
    return {"angle_tol_deg": float(angle_tol_deg), "threshold": th, "origin": "camera" if has_cams else "ego",
            "classes": classes}
