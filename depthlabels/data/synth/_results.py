"""Noisy detections for a synthetic (or any) nuScenes table set, in the submission format.

Starting from the ground-truth annotations of the chosen samples: jitter position (mostly along
the viewing ray, growing with range), size, yaw and velocity; miss some boxes (more when far,
poorly visible or without points); confuse some classes; add false positives; and add
*depth-ray duplicates* -- a second box on the same bearing from the ego at the wrong range, the
failure mode object-wise depth supervision targets. Scores fall with the error of each box.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ...errors import ConfigError, DatasetError
from ...geometry import yaw_from_quaternion
from ..categories import CAMERA_ONLY_META, CATEGORY_TO_DETECTION, CLASS_ATTRIBUTES, DETECTION_CLASSES
from ..gt_rules import box_velocities
from ._constants import CATEGORIES
from ._geometry import quat_from_yaw

__all__ = ["DetectionNoise", "make_results", "annotation_velocities"]

_FAMILY = {"car": 0, "truck": 0, "bus": 0, "trailer": 0, "construction_vehicle": 0,
           "pedestrian": 1, "motorcycle": 2, "bicycle": 2, "traffic_cone": 3, "barrier": 3}


@dataclasses.dataclass(frozen=True)
class DetectionNoise:
    """How far the synthetic detector is from the ground truth (all lengths in metres).

    Attributes
    ----------
    detect_prob : float
        Probability of detecting a box near the ego with points and full visibility.
    range_decay : float
        Detection probability is multiplied by ``exp(-range / range_decay)`` (``inf``: no decay).
    zero_point_factor : float
        ... and by this for boxes with no LiDAR or radar point.
    low_visibility_factor : float
        ... and by this for boxes of visibility token "1" (0-40 %).
    radial_sigma, radial_sigma_per_m : float
        Std of the centre error along the ego->box ray: ``radial_sigma + radial_sigma_per_m * range``.
    tangential_sigma, tangential_sigma_per_m : float
        Same across the ray (and ``tangential_sigma`` in z).
    size_sigma : float
        Std of the log-size error.
    yaw_sigma : float
        Std of the heading error (rad).
    flip_prob : float
        Probability of a heading off by pi.
    velocity_sigma : float
        Std of each velocity component error (m/s).
    confusion_prob : float
        Probability of a wrong class within the same family (car/truck/bus/..., cycles, cone/barrier).
    attribute_error_prob : float
        Probability of a wrong (but valid) attribute.
    false_positives : float
        Mean number of false positives per sample (Poisson).
    duplicate_prob : float
        Probability that a detection gets a depth-ray duplicate (same bearing, range off by 15-40 %).
    score_sigma : float
        Std of the score logit noise; 0 with all errors 0 gives every true positive the same score.
    """

    detect_prob: float = 0.9
    range_decay: float = 90.0
    zero_point_factor: float = 0.3
    low_visibility_factor: float = 0.5
    radial_sigma: float = 0.05
    radial_sigma_per_m: float = 0.02
    tangential_sigma: float = 0.05
    tangential_sigma_per_m: float = 0.004
    size_sigma: float = 0.08
    yaw_sigma: float = 0.08
    flip_prob: float = 0.04
    velocity_sigma: float = 0.4
    confusion_prob: float = 0.03
    attribute_error_prob: float = 0.1
    false_positives: float = 4.0
    duplicate_prob: float = 0.15
    score_sigma: float = 0.6

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if not isinstance(value, (int, float)) or np.isnan(value) or value < 0 or (
                    np.isinf(value) and field.name != "range_decay"):
                raise ConfigError(f"DetectionNoise.{field.name}: expected a finite number >= 0, got {value!r}")
        for name in ("detect_prob", "zero_point_factor", "low_visibility_factor", "flip_prob", "confusion_prob",
                     "attribute_error_prob", "duplicate_prob"):
            if getattr(self, name) > 1:
                raise ConfigError(
                    f"DetectionNoise.{name}: expected a probability in [0, 1], got {getattr(self, name)!r}")
        if self.range_decay == 0:
            raise ConfigError("DetectionNoise.range_decay: expected > 0, got 0")

    @classmethod
    def perfect(cls) -> "DetectionNoise":
        """Every GT box detected exactly (translation, size, yaw, GT velocity, class, attribute),
        no false positives or duplicates, all scores equal."""
        return cls(detect_prob=1.0, range_decay=float("inf"), zero_point_factor=1.0, low_visibility_factor=1.0,
                   radial_sigma=0.0, radial_sigma_per_m=0.0,
                   tangential_sigma=0.0, tangential_sigma_per_m=0.0, size_sigma=0.0, yaw_sigma=0.0, flip_prob=0.0,
                   velocity_sigma=0.0, confusion_prob=0.0, attribute_error_prob=0.0, false_positives=0.0,
                   duplicate_prob=0.0, score_sigma=0.0)


def annotation_velocities(tables: dict[str, list[dict]], max_time_diff: float = 1.5) -> dict[str, np.ndarray]:
    """Per-annotation global velocity (m/s), exactly as the devkit's ``NuScenes.box_velocity``.

    Centred difference over prev/next when both exist (allowed time gap ``2 * max_time_diff``),
    else the one-sided difference; NaN for a single-annotation instance or too large a gap.

    Returns
    -------
    dict
        annotation token -> ndarray of shape (3,), float64.
    """
    anns = tables["sample_annotation"]
    index = {a["token"]: i for i, a in enumerate(anns)}
    sample_time = {s["token"]: s["timestamp"] for s in tables["sample"]}
    n = len(anns)
    vel = box_velocities(
        np.array([index.get(a["prev"], -1) if a["prev"] else -1 for a in anns], dtype=np.int64),
        np.array([index.get(a["next"], -1) if a["next"] else -1 for a in anns], dtype=np.int64),
        np.array([sample_time[a["sample_token"]] for a in anns]),
        np.array([a["translation"] for a in anns], dtype=np.float64).reshape(n, 3), max_time_diff)
    return {a["token"]: vel[i] for i, a in enumerate(anns)}


def make_results(
    tables: dict[str, list[dict]],
    sample_tokens: list[str],
    rng: np.random.Generator,
    noise: DetectionNoise,
    max_boxes_per_sample: int = 500,
) -> dict:
    """Noisy detections for ``sample_tokens`` (see the module docstring).

    Parameters
    ----------
    tables : dict
        nuScenes tables (table name -> list of records); needs sample, sample_data,
        calibrated_sensor, sensor, ego_pose, sample_annotation, instance, category, attribute.
    sample_tokens : list of str
        Samples to detect in; each becomes a key of ``results`` (possibly with no boxes).
    rng : numpy.random.Generator
    noise : DetectionNoise
    max_boxes_per_sample : int
        Keep at most this many boxes (highest scores) per sample (the devkit allows 500).

    Returns
    -------
    dict
        ``{"meta": {...}, "results": {sample_token: [box, ...]}}``; a box has sample_token,
        translation (3, global m), size (w, l, h m), rotation (w, x, y, z), velocity (vx, vy
        global m/s), detection_name, detection_score in [0, 1], attribute_name.
    """
    if max_boxes_per_sample < 1:
        raise ConfigError(f"max_boxes_per_sample: expected >= 1, got {max_boxes_per_sample!r}")
    sample_index = {t: i for i, t in enumerate(sample_tokens)}
    ego_xyz = lidar_ego_positions(tables, sample_tokens)
    category = {c["token"]: c["name"] for c in tables["category"]}
    inst_cat = {i["token"]: category[i["category_token"]] for i in tables["instance"]}
    attr_name = {a["token"]: a["name"] for a in tables["attribute"]}
    velocity = annotation_velocities(tables)

    s_l, cls_l, trans_l, size_l, rot_l, vel_l, attr, npts_l, vis_l = ([] for _ in range(9))
    for ann in tables["sample_annotation"]:
        s = sample_index.get(ann["sample_token"])
        if s is None:
            continue
        det = CATEGORY_TO_DETECTION.get(inst_cat[ann["instance_token"]])
        if det is None:
            continue
        attrs = ann["attribute_tokens"]
        s_l.append(s)
        cls_l.append(DETECTION_CLASSES.index(det))
        trans_l.append(ann["translation"])
        size_l.append(ann["size"])
        rot_l.append(ann["rotation"])
        vel_l.append(velocity[ann["token"]][:2])
        attr.append(attr_name[attrs[0]] if attrs else "")
        npts_l.append(ann["num_lidar_pts"] + ann["num_radar_pts"])
        vis_l.append(int(ann["visibility_token"] or 4))
    n = len(s_l)
    s_idx = np.array(s_l, dtype=np.int64)
    cls = np.array(cls_l, dtype=np.int64)
    trans = np.array(trans_l, dtype=np.float64).reshape(n, 3)
    size = np.array(size_l, dtype=np.float64).reshape(n, 3)
    yaw = yaw_from_quaternion(np.array(rot_l, dtype=np.float64).reshape(n, 4))
    vel = np.nan_to_num(np.array(vel_l, dtype=np.float64).reshape(n, 2))
    npts = np.array(npts_l, dtype=np.int64)
    vis = np.array(vis_l, dtype=np.int64)

    # ---- true positives ------------------------------------------------------------------------
    offset = trans[:, :2] - ego_xyz[s_idx, :2]
    rng_m = np.linalg.norm(offset, axis=1)
    radial = offset / np.maximum(rng_m, 1e-6)[:, None]
    tangent = np.stack([-radial[:, 1], radial[:, 0]], axis=1)
    p_det = noise.detect_prob * np.exp(-rng_m / noise.range_decay)
    p_det = p_det * np.where(npts == 0, noise.zero_point_factor, 1.0)
    p_det = p_det * np.where(vis == 1, noise.low_visibility_factor, 1.0)
    keep = rng.random(n) < p_det
    e_rad = rng.normal(0, 1, n) * (noise.radial_sigma + noise.radial_sigma_per_m * rng_m)
    e_tan = rng.normal(0, 1, n) * (noise.tangential_sigma + noise.tangential_sigma_per_m * rng_m)
    e_z = rng.normal(0, 1, n) * noise.tangential_sigma
    d_trans = np.concatenate([radial * e_rad[:, None] + tangent * e_tan[:, None], e_z[:, None]], axis=1)
    d_size = np.exp(rng.normal(0, noise.size_sigma, (n, 3)))
    d_yaw = rng.normal(0, noise.yaw_sigma, n) + np.where(rng.random(n) < noise.flip_prob, np.pi, 0.0)
    d_vel = rng.normal(0, noise.velocity_sigma, (n, 2))
    confuse = rng.random(n) < noise.confusion_prob
    pick = rng.random(n)
    wrong_attr = rng.random(n) < noise.attribute_error_prob
    pick_attr = rng.random(n)
    logit_noise = rng.normal(0, noise.score_sigma, n)

    det_cls = cls.copy()
    for i in np.flatnonzero(confuse):
        family = [j for j, c in enumerate(DETECTION_CLASSES) if _FAMILY[c] == _FAMILY[DETECTION_CLASSES[cls[i]]]
                  and j != cls[i]]
        if family:
            det_cls[i] = family[int(pick[i] * len(family))]
    det_attr = []
    for i in range(n):
        valid = CLASS_ATTRIBUTES[DETECTION_CLASSES[det_cls[i]]]
        a = attr[i] if attr[i] in valid else ""
        if valid and (not a or wrong_attr[i]):
            a = valid[int(pick_attr[i] * len(valid))]
        det_attr.append(a)
    err = np.linalg.norm(d_trans, axis=1) + np.abs(np.log(d_size)).sum(axis=1) + 0.5 * np.abs(
        np.angle(np.exp(1j * d_yaw)))
    score = 1.0 / (1.0 + np.exp(-(2.0 - 2.0 * err + logit_noise - 1.5 * confuse)))

    tp = np.flatnonzero(keep)
    out_s = [s_idx[tp]]
    out_trans = [trans[tp] + d_trans[tp]]
    out_size = [size[tp] * d_size[tp]]
    out_yaw = [yaw[tp] + d_yaw[tp]]
    out_vel = [vel[tp] + d_vel[tp]]
    out_cls = [det_cls[tp]]
    out_attr = [det_attr[i] for i in tp]
    out_score = [score[tp]]

    # ---- depth-ray duplicates: same bearing from the ego, wrong range ---------------------------
    dup = tp[rng.random(len(tp)) < noise.duplicate_prob]
    factor = 1.0 + rng.choice([-1.0, 1.0], len(dup)) * rng.uniform(0.15, 0.4, len(dup))
    base = trans[dup] + d_trans[dup]
    ego = ego_xyz[s_idx[dup]]
    dup_trans = base.copy()
    dup_trans[:, :2] = ego[:, :2] + (base[:, :2] - ego[:, :2]) * factor[:, None]
    out_s.append(s_idx[dup])
    out_trans.append(dup_trans)
    out_size.append(size[dup] * d_size[dup])
    out_yaw.append(yaw[dup] + d_yaw[dup])
    out_vel.append(vel[dup] + d_vel[dup])
    out_cls.append(det_cls[dup])
    out_attr.extend(det_attr[i] for i in dup)
    out_score.append(score[dup] * rng.uniform(0.3, 0.8, len(dup)))

    # ---- false positives -------------------------------------------------------------------------
    n_fp = rng.poisson(noise.false_positives, len(sample_tokens))
    fp_s = np.repeat(np.arange(len(sample_tokens)), n_fp)
    m = len(fp_s)
    det_freq = np.zeros(len(DETECTION_CLASSES))
    mean_size = np.zeros((len(DETECTION_CLASSES), 3))
    for name, wlh, freq, _, _ in CATEGORIES:
        det = CATEGORY_TO_DETECTION.get(name)
        if det is not None:
            j = DETECTION_CLASSES.index(det)
            det_freq[j] += freq
            mean_size[j] = wlh if not mean_size[j].any() else mean_size[j]
    fp_cls = rng.choice(len(DETECTION_CLASSES), m, p=det_freq / det_freq.sum())
    r = rng.uniform(3.0, 60.0, m)
    bearing = rng.uniform(-np.pi, np.pi, m)
    fp_size = mean_size[fp_cls] * np.exp(rng.normal(0, 0.1, (m, 3)))
    fp_trans = np.stack([ego_xyz[fp_s, 0] + r * np.cos(bearing), ego_xyz[fp_s, 1] + r * np.sin(bearing),
                         fp_size[:, 2] / 2], axis=1)
    out_s.append(fp_s)
    out_trans.append(fp_trans)
    out_size.append(fp_size)
    out_yaw.append(rng.uniform(-np.pi, np.pi, m))
    out_vel.append(rng.normal(0, 1.0, (m, 2)))
    out_cls.append(fp_cls)
    pick_fp = rng.random(m)
    for j in range(m):
        valid = CLASS_ATTRIBUTES[DETECTION_CLASSES[fp_cls[j]]]
        out_attr.append(valid[int(pick_fp[j] * len(valid))] if valid else "")
    out_score.append(1.0 / (1.0 + np.exp(-rng.normal(-2.0, 0.8, m))))

    s_all = np.concatenate(out_s)
    trans_all = np.concatenate(out_trans)
    size_all = np.concatenate(out_size)
    yaw_all = np.concatenate(out_yaw)
    yaw_all = (yaw_all + np.pi) % (2 * np.pi) - np.pi
    vel_all = np.concatenate(out_vel)
    cls_all = np.concatenate(out_cls)
    score_all = np.clip(np.concatenate(out_score), 0.0, 1.0)

    # sort by (sample, -score), stable; keep the best max_boxes_per_sample of each sample
    order = np.lexsort((-score_all, s_all))
    s_sorted = s_all[order]
    starts = np.searchsorted(s_sorted, s_sorted, side="left")
    order = order[(np.arange(len(order)) - starts) < max_boxes_per_sample]

    rot_l = quat_from_yaw(yaw_all).tolist()
    trans_l, size_l, vel_l = trans_all.tolist(), size_all.tolist(), vel_all.tolist()
    score_l, cls_l, s_l = score_all.tolist(), cls_all.tolist(), s_all.tolist()
    results: dict[str, list[dict]] = {t: [] for t in sample_tokens}
    for i in order.tolist():
        token = sample_tokens[s_l[i]]
        results[token].append({
            "sample_token": token, "translation": trans_l[i], "size": size_l[i], "rotation": rot_l[i],
            "velocity": vel_l[i], "detection_name": DETECTION_CLASSES[cls_l[i]],
            "detection_score": score_l[i], "attribute_name": out_attr[i],
        })
    return {"meta": dict(CAMERA_ONLY_META), "results": results}


def lidar_ego_positions(tables: dict[str, list[dict]], sample_tokens: list[str]) -> np.ndarray:
    """Ego translation (S, 3) at each sample's LIDAR_TOP keyframe (the devkit's ego_dist origin)."""
    channel_of_sensor = {s["token"]: s["channel"] for s in tables["sensor"]}
    channel_of_calib = {c["token"]: channel_of_sensor[c["sensor_token"]] for c in tables["calibrated_sensor"]}
    pose = {p["token"]: p["translation"] for p in tables["ego_pose"]}
    lidar_pose = {}
    for sd in tables["sample_data"]:
        if sd["is_key_frame"] and channel_of_calib[sd["calibrated_sensor_token"]] == "LIDAR_TOP":
            lidar_pose[sd["sample_token"]] = pose[sd["ego_pose_token"]]
    missing = [t for t in sample_tokens if t not in lidar_pose]
    if missing:
        raise DatasetError(f"sample_data: sample {missing[0]!r}: no LIDAR_TOP keyframe (field sample_token)")
    return np.array([lidar_pose[t] for t in sample_tokens], dtype=np.float64).reshape(len(sample_tokens), 3)
