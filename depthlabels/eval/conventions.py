"""Convention check: would a common mistake in the results explain bad scale or orientation errors?

Users report three silent failures: sizes given as (l, w, h) instead of nuScenes' (w, l, h),
yaw off by ±π/2 or π (mmdet3d < 1.0 boxes use ``yaw_old = -yaw - π/2``), and LiDAR-frame boxes
submitted as global. After matching, the matched pairs (at ``dist_th_tp``) are re-scored as if
each mistake had been made and undone:

* w/l swapped → the mean scale error (1 - IoU) over all matched pairs;
* yaw + π/2, yaw - π/2, yaw + π → the mean orientation error over the pairs of classes with an
  orientation error (each class with its own period);
* LiDAR → global (when the ground truth carries ``lidar2global``): all predictions are moved,
  filtered and matched again, and the number of matches compared (over at most 500 samples,
  evenly spread).

A warning is returned (and logged) when a variant cuts the mean error by more than half (or,
for the frame, more than doubles the matches and reaches 10 % recall). The metrics are never
changed.
"""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np

from ..geometry import yaw_from_quaternion
from ..data.categories import DETECTION_CLASSES
from .driver import EvalResult, match_classes
from .filters import filter_mask
from .matching import pair_errors

__all__ = ["check_conventions", "convention_scores"]

log = logging.getLogger(__name__)

_MIN_PAIRS = 10


def _pairs(result: EvalResult):
    """(pred rows, gt rows, class codes) of all matches at dist_th_tp."""
    t = result.config.dist_ths.index(result.config.dist_th_tp)
    p, g, c = [], [], []
    for name, m in result.matches.items():
        if m.pred_index.size == 0:
            continue
        hit = m.gt_index[t] >= 0
        p.append(m.pred_index[hit])
        g.append(m.gt_index[t][hit])
        c.append(np.full(int(hit.sum()), DETECTION_CLASSES.index(name), np.int64))
    if not p:
        z = np.zeros(0, np.int64)
        return z, z, z
    return np.concatenate(p), np.concatenate(g), np.concatenate(c)


def _class_pairs(result, p, g, codes) -> list[tuple]:
    """Per class with matches (ascending code): (name, the pair rows' fields the errors read), gathered once."""
    preds, gt = result.preds, result.gt
    pred_yaw = yaw_from_quaternion(preds.rotation[p])
    gt_yaw = yaw_from_quaternion(gt.rotation[g])
    order = np.argsort(codes, kind="stable")  # each class's pairs in their order
    bounds = np.searchsorted(codes[order], np.arange(len(DETECTION_CLASSES) + 1))
    out = []
    for code in range(len(DETECTION_CLASSES)):
        k = order[bounds[code]:bounds[code + 1]]
        if k.size:
            pk, gk = p[k], g[k]
            out.append((DETECTION_CLASSES[code], preds.translation[pk, :2], gt.translation[gk, :2],
                        preds.velocity[pk], gt.velocity[gk], preds.size[pk], gt.size[gk], pred_yaw[k], gt_yaw[k]))
    return out


def _mean_errors(result, pairs: list[tuple], wl_swapped: bool, yaw_offset: float):
    """Mean scale and orientation errors of the pairs with the predicted sizes' w and l swapped or
    not and ``yaw_offset`` added to the predicted yaws; and the numbers of pairs averaged."""
    cfg = result.config
    scale_sum = scale_n = 0.0
    orient_sum = orient_n = 0.0
    for name, pred_xy, gt_xy, pred_vel, gt_vel, pred_size, gt_size, pred_yaw, gt_yaw in pairs:
        size = pred_size[:, [1, 0, 2]] if wl_swapped else pred_size
        _, _, scale, orient = pair_errors(pred_xy, gt_xy, pred_vel, gt_vel, size, gt_size, pred_yaw + yaw_offset,
                                          gt_yaw, cfg.period_of(name))
        if not cfg.tp_metric_ignored(name, "scale_err"):
            scale_sum += float(scale.sum())
            scale_n += scale.size
        if not cfg.tp_metric_ignored(name, "orient_err"):
            orient_sum += float(orient.sum())
            orient_n += orient.size
    return (scale_sum / scale_n if scale_n else math.nan, orient_sum / orient_n if orient_n else math.nan,
            int(scale_n), int(orient_n))


def convention_scores(result: EvalResult) -> dict:
    """Mean scale / orientation errors of the matched pairs as given and under each variant.

    Returns
    -------
    dict
        ``{"pairs", "scale_err": {"as_given", "wl_swapped"}, "orient_err": {"as_given",
        "yaw+pi/2", "yaw-pi/2", "yaw+pi"}, "frame": {"matches", "matches_lidar_to_global",
        "num_gt", "samples"} or None}``; the frame counts are over ``samples`` evenly spread
        samples (at most :data:`FRAME_CHECK_SAMPLES`).
    """
    p, g, codes = _pairs(result)
    pairs = _class_pairs(result, p, g, codes)
    base_scale, base_orient, _, _ = _mean_errors(result, pairs, False, 0.0)
    out = {
        "pairs": int(p.size),
        "scale_err": {"as_given": base_scale, "wl_swapped": _mean_errors(result, pairs, True, 0.0)[0]},
        "orient_err": {"as_given": base_orient},
        "frame": None,
    }
    for label, offset in (("yaw+pi/2", math.pi / 2), ("yaw-pi/2", -math.pi / 2), ("yaw+pi", math.pi)):
        out["orient_err"][label] = _mean_errors(result, pairs, False, offset)[1]
    if result.ground_truth.lidar2global is not None and len(result.raw_preds):
        out["frame"] = _frame_check(result)
    return out


#: The frame check re-matches the predictions of at most this many samples (evenly spread): a
#: LiDAR-frame file is wrong in every sample, and the whole val split would cost ~0.3 s.
FRAME_CHECK_SAMPLES = 500


def _frame_check(result: EvalResult) -> dict:
    from ..geometry import quaternion_multiply, rotation_to_quaternion

    n_samples = len(result.ground_truth.sample_tokens)
    chosen = np.zeros(n_samples, dtype=bool)
    chosen[np.unique(np.linspace(0, n_samples - 1, min(n_samples, FRAME_CHECK_SAMPLES)).astype(np.int64))] = True
    t = result.config.dist_ths.index(result.config.dist_th_tp)
    matches_as_given = sum(int(chosen[result.pred_match_sample[m.pred_index[m.gt_index[t] >= 0]]].sum())
                           for m in result.matches.values() if m.pred_index.size)
    gt = result.gt.select(chosen[result.gt.sample])
    rows = np.flatnonzero(chosen[result.raw_pred_sample])
    raw, s = result.raw_preds.select(rows), result.raw_pred_sample[rows]
    l2g = result.ground_truth.lidar2global  # (S, 4, 4)
    T = l2g[s]
    translation = np.einsum("nij,nj->ni", T[:, :3, :3], raw.translation) + T[:, :3, 3]
    q_sample = rotation_to_quaternion(l2g[:, :3, :3])  # one per sample
    rotation = quaternion_multiply(q_sample[s], raw.rotation)
    velocity = np.einsum("nij,nj->ni", T[:, :2, :2], raw.velocity)
    moved = raw.replace(translation=translation, rotation=rotation, velocity=velocity, token_sample=None)
    cfg = dataclasses.replace(result.config, dist_ths=(result.config.dist_th_tp,))
    keep, _ = filter_mask(moved, s, result.ground_truth, cfg)
    _, matches = match_classes(moved.select(keep), s[keep], gt, n_samples, cfg)
    n = int(sum(int((m.gt_index[0] >= 0).sum()) for m in matches.values() if m.pred_index.size))
    return {"matches": matches_as_given, "matches_lidar_to_global": n, "num_gt": len(gt),
            "samples": int(chosen.sum())}


def check_conventions(result: EvalResult) -> list[str]:
    """Warnings naming the likely mistake, or an empty list (see the module docstring)."""
    scores = convention_scores(result)
    warnings = []
    th = result.config.dist_th_tp
    if scores["pairs"] >= _MIN_PAIRS:
        s = scores["scale_err"]
        if s["wl_swapped"] < 0.5 * s["as_given"]:
            warnings.append(
                f"convention check: swapping w and l in the predicted sizes would cut mASE of the matched boxes "
                f"from {s['as_given']:.3f} to {s['wl_swapped']:.3f}: the results probably give size as (l, w, h); "
                "nuScenes expects (w, l, h)")
        o = scores["orient_err"]
        best = min(("yaw+pi/2", "yaw-pi/2", "yaw+pi"), key=lambda k: o[k])
        if o[best] < 0.5 * o["as_given"]:
            what = {"yaw+pi/2": "rotating every predicted yaw by +π/2",
                    "yaw-pi/2": "rotating every predicted yaw by -π/2",
                    "yaw+pi": "turning every predicted yaw by π"}[best]
            cause = ("the headings are probably reversed" if best == "yaw+pi" else
                     "the yaw convention is probably off by π/2 (mmdet3d < 1.0 LiDAR boxes use "
                     "yaw_old = -yaw - π/2 and (w, l) swapped)")
            warnings.append(f"convention check: {what} would cut mAOE of the matched boxes from "
                            f"{o['as_given']:.3f} to {o[best]:.3f}: {cause}")
    f = scores["frame"]
    if f is not None and f["num_gt"] and f["matches_lidar_to_global"] > 2 * f["matches"] \
            and f["matches_lidar_to_global"] >= 0.1 * f["num_gt"]:
        warnings.append(
            f"convention check: moving the predictions from the LiDAR frame to the global frame would raise the "
            f"matches at {th} m from {f['matches']} to {f['matches_lidar_to_global']} (of {f['num_gt']} GT boxes in "
            f"{f['samples']} samples checked): "
            "the results look like LiDAR-frame boxes; nuScenes expects global coordinates")
    for w in warnings:
        log.warning(w)
    return warnings
