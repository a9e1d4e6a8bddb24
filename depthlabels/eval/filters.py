"""The devkit's box filters, as masks: class range, zero points, bicycle racks.

Applied to predictions and ground truth alike, in the devkit's order (it only matters for the
counts that are logged): an ego distance (xy, from the sample's LIDAR_TOP ego pose) strictly
below the class range, then ``num_pts != 0`` (predictions carry -1), then bicycles and
motorcycles whose centre lies inside a ``static_object.bicycle_rack`` box of the same sample
are dropped.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from ..geometry import quaternion_to_rotation
from ..data.categories import DETECTION_CLASSES
from .config import DetectionConfig
from .containers import EvalBoxes, GroundTruth

__all__ = ["ego_distance", "in_bike_rack", "filter_mask", "FilterCounts"]

log = logging.getLogger(__name__)

_CYCLES = np.array([DETECTION_CLASSES.index("bicycle"), DETECTION_CLASSES.index("motorcycle")], dtype=np.int16)


@dataclasses.dataclass(frozen=True)
class FilterCounts:
    """How many boxes were left after each filter (the devkit's verbose counts)."""

    total: int
    after_distance: int
    after_points: int
    after_bike_racks: int


def ego_distance(translation: np.ndarray, ego_translation: np.ndarray) -> np.ndarray:
    """xy distance (m) from the ego, as the devkit's ``EvalBox.ego_dist``.

    Parameters
    ----------
    translation : ndarray of shape (N, 3), float64
        Box centres, global frame (m).
    ego_translation : ndarray of shape (N, 3), float64
        The ego translation of each box's sample (global, m).

    Returns
    -------
    ndarray of shape (N,), float64
        ``sqrt(dx² + dy²)`` with the devkit's rounding (square, then sum left to right).
    """
    dx = translation[:, 0] - ego_translation[:, 0]
    dy = translation[:, 1] - ego_translation[:, 1]
    return np.sqrt(dx * dx + dy * dy)


def in_bike_rack(translation: np.ndarray, sample: np.ndarray, rack_translation: np.ndarray,
                 rack_size: np.ndarray, rack_rotation: np.ndarray, rack_sample: np.ndarray) -> np.ndarray:
    """Whether each point lies inside (faces included) a rack box of its own sample.

    The devkit's ``points_in_box`` test: project the point onto the box's three edge vectors
    from corner 0 and require ``0 <= proj <= |edge|²`` on each.

    Parameters
    ----------
    translation : ndarray of shape (N, 3), float64
        Points (box centres), global frame (m).
    sample : ndarray of shape (N,), int64
        Sample index of each point.
    rack_translation, rack_size, rack_rotation : ndarray of shape (R, 3), (R, 3), (R, 4)
        Rack boxes: centre (m), ``(w, l, h)`` (m), quaternion ``(w, x, y, z)``.
    rack_sample : ndarray of shape (R,), int64
        Sample index of each rack.

    Returns
    -------
    ndarray of shape (N,), bool
    """
    n = translation.shape[0]
    inside = np.zeros(n, dtype=bool)
    if n == 0 or rack_sample.size == 0:
        return inside
    order = np.argsort(rack_sample, kind="stable")
    r_sample = rack_sample[order]
    n_samples = int(max(sample.max(), r_sample.max())) + 1
    start = np.searchsorted(r_sample, np.arange(n_samples), side="left")
    stop = np.searchsorted(r_sample, np.arange(n_samples), side="right")
    per_point = stop[sample] - start[sample]
    if per_point.sum() == 0:
        return inside
    point_idx = np.repeat(np.arange(n), per_point)
    offsets = np.arange(point_idx.size) - np.repeat(np.cumsum(per_point) - per_point, per_point)
    rack_idx = order[start[sample][point_idx] + offsets]

    rot = quaternion_to_rotation(rack_rotation)  # (R, 3, 3), normalised as pyquaternion does
    w, l, h = rack_size[:, 0], rack_size[:, 1], rack_size[:, 2]
    # corners 0 (+l/2, +w/2, +h/2), 4 (-l/2, +w/2, +h/2), 1 (+l/2, -w/2, +h/2), 3 (+l/2, +w/2, -h/2)
    local = {
        0: np.stack([l / 2, w / 2, h / 2], axis=1),
        4: np.stack([-l / 2, w / 2, h / 2], axis=1),
        1: np.stack([l / 2, -w / 2, h / 2], axis=1),
        3: np.stack([l / 2, w / 2, -h / 2], axis=1),
    }
    corner = {k: np.einsum("rij,rj->ri", rot, v) + rack_translation for k, v in local.items()}
    p1 = corner[0][rack_idx]
    v = translation[point_idx] - p1
    hit = np.ones(point_idx.size, dtype=bool)
    for other in (4, 1, 3):
        edge = corner[other][rack_idx] - p1
        proj = (edge * v).sum(axis=1)
        hit &= (proj >= 0) & (proj <= (edge * edge).sum(axis=1))
    np.logical_or.at(inside, point_idx[hit], True)
    return inside


def filter_mask(boxes: EvalBoxes, gt_sample: np.ndarray, gt: GroundTruth,
                config: DetectionConfig) -> tuple[np.ndarray, FilterCounts]:
    """The boxes the devkit keeps.

    Parameters
    ----------
    boxes : EvalBoxes
        Predictions or ground truth.
    gt_sample : ndarray of shape (N,), int64
        For each box, the index of its sample in ``gt.sample_tokens`` (whose ego pose and
        racks apply).
    gt : GroundTruth
        Supplies ego translations and bicycle racks.
    config : DetectionConfig
        Supplies the class ranges.

    Returns
    -------
    keep : ndarray of shape (N,), bool
    counts : FilterCounts
    """
    ranges = np.array([config.class_range[name] for name in DETECTION_CLASSES], dtype=np.float64)
    dist = ego_distance(boxes.translation, gt.ego_translation[gt_sample])
    keep = dist < ranges[boxes.label]
    after_distance = int(keep.sum())
    keep &= boxes.num_pts != 0
    after_points = int(keep.sum())
    cycles = keep & np.isin(boxes.label, _CYCLES)
    if cycles.any():
        idx = np.flatnonzero(cycles)
        racked = in_bike_rack(boxes.translation[idx], gt_sample[idx], gt.rack_translation, gt.rack_size,
                              gt.rack_rotation, gt.rack_sample)
        keep[idx[racked]] = False
    counts = FilterCounts(len(boxes), after_distance, after_points, int(keep.sum()))
    log.debug("filter: %d boxes, %d after distance, %d after points, %d after bike racks",
              counts.total, counts.after_distance, counts.after_points, counts.after_bike_racks)
    return keep, counts
