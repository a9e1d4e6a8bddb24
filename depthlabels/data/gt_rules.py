"""The ground-truth rules every reader applies: which boxes are kept, and their velocities.

One definition each, shared by the nuScenes tables reader (:mod:`.samples`), the info-pkl
reader (:mod:`.mmdet3d`), the synthetic generator and the evaluation's ground truth:

* :func:`keep_boxes`: mmdet3d's converter filter (detection classes, ``valid_flag`` =
  at least one LiDAR or radar point);
* :func:`box_velocities`: the devkit's ``NuScenes.box_velocity`` of many annotations at once;
* :func:`velocity_to_lidar`: a global velocity into the LiDAR frame, as mmdet3d's converter.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["keep_boxes", "box_velocities", "velocity_to_lidar"]


def keep_boxes(
    detection_names: Sequence[str],
    num_points: np.ndarray | None,
    valid: np.ndarray | None,
    classes: Sequence[str] | None,
    min_points: int | None,
) -> np.ndarray:
    """Which boxes a reader keeps: (N,) bool.

    Parameters
    ----------
    detection_names : sequence of str, length N
        Detection class of each box ('' when its category has none).
    num_points : ndarray of shape (N,), int, or None
        ``num_lidar_pts + num_radar_pts``; None when the source has no counts.
    valid : ndarray of shape (N,), bool, or None
        The source's own validity flag (mmdet3d's ``valid_flag`` / ``bbox_3d_isvalid``), used
        when there are no counts and ``min_points >= 1``.
    classes : sequence of str or None
        Detection names to keep; None keeps every class (and boxes without one).
    min_points : int or None
        Keep boxes with ``num_points >= min_points`` (1 = mmdet3d's ``valid_flag``); None keeps all.
    """
    keep = np.ones(len(detection_names), dtype=bool)
    if classes is not None:
        wanted = set(classes)
        keep &= np.fromiter((d in wanted for d in detection_names), dtype=bool, count=len(detection_names))
    if min_points is not None:
        if num_points is not None:
            keep &= np.asarray(num_points) >= min_points
        elif valid is not None and min_points >= 1:
            keep &= np.asarray(valid, dtype=bool)
    return keep


def box_velocities(prev: np.ndarray, nxt: np.ndarray, timestamp_us: np.ndarray, translation: np.ndarray,
                   max_time_diff: float = 1.5) -> np.ndarray:
    """The devkit's ``NuScenes.box_velocity`` of every row at once: (N, 3) float64 m/s, global frame.

    Parameters
    ----------
    prev, nxt : ndarray of shape (N,), int64
        Row of the previous / next annotation of the same instance; -1 when there is none (or
        it is absent from the table: then the link counts as absent).
    timestamp_us : ndarray of shape (N,), int64 (or float64)
        Timestamp of each row's sample (microseconds).
    translation : ndarray of shape (N, 3), float64
        Box centres, global frame (m).
    max_time_diff : float
        Largest time difference (s) of a one-sided difference; doubled for a centred one.

    Returns
    -------
    ndarray of shape (N, 3), float64
        The centred difference of the previous and next annotation (one side when only one
        exists); NaN rows when neither exists or the time difference is too large (or NaN).
        IEEE-identical to the devkit (float64 arithmetic, ``1e-6 * timestamp`` seconds).
    """
    prev = np.asarray(prev, dtype=np.int64)
    nxt = np.asarray(nxt, dtype=np.int64)
    translation = np.asarray(translation, dtype=np.float64).reshape(-1, 3)
    n = prev.size
    if n == 0:
        return np.zeros((0, 3))
    stamp = np.asarray(timestamp_us)
    if stamp.dtype.kind not in "iuf":
        stamp = stamp.astype(np.float64)
    seconds = 1e-6 * stamp  # as the devkit: 1e-6 * timestamp, in float64
    has_prev, has_next = prev >= 0, nxt >= 0
    rows = np.arange(n)
    first = np.where(has_prev, prev, rows)
    last = np.where(has_next, nxt, rows)
    time_diff = seconds[last] - seconds[first]
    limit = np.where(has_prev & has_next, max_time_diff * 2, max_time_diff)
    with np.errstate(divide="ignore", invalid="ignore"):
        velocity = (translation[last] - translation[first]) / time_diff[:, None]
    velocity[~(has_prev | has_next) | (time_diff > limit) | np.isnan(time_diff)] = np.nan
    return velocity


def velocity_to_lidar(velocity_global: np.ndarray, lidar2ego: np.ndarray, ego2global: np.ndarray) -> np.ndarray:
    """Global box velocities in the LiDAR frame, as mmdet3d's nuScenes converter: (N, 2) m/s.

    The vertical component is dropped first (``[vx, vy, 0]``), then the vector is rotated by
    ``R_l2e^T R_e2g^T`` (mmdet3d: ``v @ inv(e2g_r).T @ inv(l2e_r).T``). NaN stays NaN.

    Parameters
    ----------
    velocity_global : ndarray of shape (N, 3), float64
        m/s, global frame.
    lidar2ego, ego2global : ndarray of shape (4, 4), float64
        The sample's LiDAR → ego and ego → global transforms.
    """
    v = np.array(velocity_global, dtype=np.float64).reshape(-1, 3)
    v[:, 2] = 0.0
    with np.errstate(invalid="ignore"):
        return (v @ np.asarray(ego2global)[:3, :3] @ np.asarray(lidar2ego)[:3, :3])[:, :2]
