"""The synthetic world of one scene, as arrays: ego trajectory, sensor rig, timings and objects.

Frames and units: global = the nuScenes world frame (x east-ish, y north-ish, z up, ground at
z = 0), metres, radians, microseconds for timestamps. The ego drives along a constant-curvature
arc; objects either move with constant velocity in the global frame or (one car per scene)
keep a fixed offset beside the ego. :mod:`._tables` turns a :class:`SceneWorld` into
nuScenes records.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ...geometry import quaternion_about_axis, quaternion_multiply, quaternion_to_rotation, rotation_to_quaternion
from ._constants import CAMERAS, CATEGORIES, LIDAR, LOCATIONS, RADAR
from ._geometry import quat_from_yaw, small_rotation

__all__ = ["SensorCalib", "SceneWorld", "simulate_scene", "SAMPLE_PERIOD_US"]

SAMPLE_PERIOD_US = 500_000  # keyframes at 2 Hz
_CAT_INDEX = {c[0]: i for i, c in enumerate(CATEGORIES)}
_ATTR_INDEX = {
    name: i
    for i, name in enumerate(
        ("vehicle.moving", "vehicle.stopped", "vehicle.parked", "cycle.with_rider", "cycle.without_rider",
         "pedestrian.sitting_lying_down", "pedestrian.standing", "pedestrian.moving")
    )
}
_POINTS_PER_SR = 7480.0  # ~ 1 / (1.33 deg x 0.33 deg): 32-beam LiDAR angular density
_VIS_FACTOR = np.array([0.0, 0.25, 0.5, 0.7, 1.0])  # by visibility token 1..4


@dataclasses.dataclass(frozen=True)
class SensorCalib:
    """One calibrated sensor of a scene: sensor -> ego transform and intrinsics.

    Attributes
    ----------
    channel : str
        nuScenes channel, e.g. ``"CAM_FRONT"``.
    modality : {"camera", "lidar", "radar"}
    translation : ndarray of shape (3,), float64
        Sensor origin in the ego frame (m).
    rotation : ndarray of shape (4,), float64
        Sensor -> ego rotation (w, x, y, z).
    intrinsic : ndarray of shape (3, 3) or None
        Camera matrix (px); None for LiDAR / radar.
    offset_us : int
        Typical firing time of this sensor after the LiDAR keyframe (µs).
    """

    channel: str
    modality: str
    translation: np.ndarray
    rotation: np.ndarray
    intrinsic: np.ndarray | None
    offset_us: int


@dataclasses.dataclass
class SceneWorld:
    """Everything the table writer needs for one scene (see the module docstring for frames).

    Attributes
    ----------
    location : str
    start_us : int
        Timestamp of the first keyframe (µs).
    sample_us : ndarray of shape (K,), int64
        Keyframe (= LIDAR_TOP keyframe) timestamps (µs), strictly increasing.
    calibs : list of SensorCalib
        LIDAR_TOP, the six cameras, RADAR_FRONT (this scene's jittered calibration).
    traj : dict
        Ego trajectory parameters (see :meth:`ego_pose`).
    inst_category : ndarray of shape (I,), int64
        Index into ``CATEGORIES``.
    inst_attribute : ndarray of shape (I,), int64
        Index into ``ATTRIBUTES`` or -1 (no attribute).
    inst_size : ndarray of shape (I, 3), float64
        ``[w, l, h]`` (m).
    inst_first, inst_last : ndarray of shape (I,), int64
        First and last keyframe index of each instance (inclusive).
    inst_velocity : ndarray of shape (I, 2), float64
        Global-frame velocity (m/s) (beside-ego instances: NaN, they follow the ego).
    ann_instance, ann_sample : ndarray of shape (A,), int64
        Instance and keyframe index of each annotation, sorted by (instance, sample).
    ann_translation : ndarray of shape (A, 3), float64
        Box centre (gravity centre) in the global frame (m).
    ann_yaw : ndarray of shape (A,), float64
        Heading about global +z (rad).
    ann_visibility : ndarray of shape (A,), int64
        nuScenes visibility token 1..4.
    ann_num_lidar, ann_num_radar : ndarray of shape (A,), int64
        Point counts (0 and 0 for "zero-point" annotations).
    """

    location: str
    start_us: int
    sample_us: np.ndarray
    calibs: list[SensorCalib]
    traj: dict
    inst_category: np.ndarray
    inst_attribute: np.ndarray
    inst_size: np.ndarray
    inst_first: np.ndarray
    inst_last: np.ndarray
    inst_velocity: np.ndarray
    ann_instance: np.ndarray
    ann_sample: np.ndarray
    ann_translation: np.ndarray
    ann_yaw: np.ndarray
    ann_visibility: np.ndarray
    ann_num_lidar: np.ndarray
    ann_num_radar: np.ndarray

    def ego_pose(self, t_us: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ego pose at timestamps ``t_us`` (N,) µs.

        Returns
        -------
        translation : ndarray of shape (N, 3)
            Ego origin in the global frame (m); z = 0 as in nuScenes.
        rotation : ndarray of shape (N, 4)
            Ego -> global rotation (w, x, y, z): yaw along the path plus a small pitch and roll.
        yaw : ndarray of shape (N,)
            Heading (rad).
        """
        return _ego_pose(self.traj, np.asarray(t_us, dtype=np.int64), self.start_us)


def _ego_pose(traj: dict, t_us: np.ndarray, start_us: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = (t_us - start_us) * 1e-6
    v, omega, h0 = traj["speed"], traj["yaw_rate"], traj["heading"]
    yaw = h0 + omega * t
    if abs(omega) < 1e-9:
        dx, dy = v * t * np.cos(h0), v * t * np.sin(h0)
    else:
        dx = v / omega * (np.sin(yaw) - np.sin(h0))
        dy = v / omega * (np.cos(h0) - np.cos(yaw))
    trans = np.stack([traj["x0"] + dx, traj["y0"] + dy, np.zeros_like(t)], axis=-1)
    pitch = traj["pitch_amp"] * np.sin(2 * np.pi * t / 7.0 + traj["phase"])
    roll = traj["roll_amp"] * np.sin(2 * np.pi * t / 5.0 + 2 * traj["phase"])
    rot = quaternion_multiply(quat_from_yaw(yaw),
                              quaternion_multiply(quaternion_about_axis(1, pitch), quaternion_about_axis(0, roll)))
    return trans, rot, yaw


def _rig(rng: np.random.Generator) -> list[SensorCalib]:
    """This scene's calibration: the nominal rig with ~5 mm / ~0.2 deg / ~0.2 % jitter."""
    calibs = []
    name, t_lidar, q_lidar = LIDAR
    r_lidar = quaternion_to_rotation(np.array(q_lidar)) @ small_rotation(rng, np.deg2rad(0.1))
    calibs.append(SensorCalib(name, "lidar", np.array(t_lidar) + rng.normal(0, 0.005, 3),
                              rotation_to_quaternion(r_lidar), None, 0))
    # camera (x right, y down, z forward) -> ego (x forward, y left, z up) at yaw 0
    base = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    for channel, t_cam, yaw_deg, focal, (cx, cy), offset_s in CAMERAS:
        yaw = np.deg2rad(yaw_deg)
        rz = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
        rot = rz @ base @ small_rotation(rng, np.deg2rad(0.2))
        f = focal * (1.0 + rng.normal(0, 0.002))
        k = np.array([[f, 0.0, cx + rng.normal(0, 2.0)], [0.0, f, cy + rng.normal(0, 2.0)], [0.0, 0.0, 1.0]])
        calibs.append(SensorCalib(channel, "camera", np.array(t_cam) + rng.normal(0, 0.005, 3),
                                  rotation_to_quaternion(rot), k, int(round(offset_s * 1e6))))
    name, t_radar, yaw_deg, _, _ = RADAR
    r_radar = quaternion_to_rotation(quat_from_yaw(np.deg2rad(yaw_deg))) @ small_rotation(rng, np.deg2rad(0.2))
    calibs.append(SensorCalib(name, "radar", np.array(t_radar) + rng.normal(0, 0.005, 3),
                              rotation_to_quaternion(r_radar), None, int(rng.integers(-30_000, 30_000))))
    return calibs


def _draw_categories(rng: np.random.Generator, n_random: int) -> np.ndarray:
    """Every category once (so every scene has all 23), then ``n_random`` by frequency."""
    weights = np.array([c[2] for c in CATEGORIES])
    drawn = rng.choice(len(CATEGORIES), size=n_random, p=weights / weights.sum())
    return np.concatenate([np.arange(len(CATEGORIES)), drawn]).astype(np.int64)


def simulate_scene(
    rng: np.random.Generator, n_samples: int, boxes_per_sample: float, start_us: int
) -> SceneWorld:
    """Simulate one scene.

    Parameters
    ----------
    rng : numpy.random.Generator
        The scene's own generator (the scene's content depends on nothing else).
    n_samples : int
        Number of keyframes K (>= 1).
    boxes_per_sample : float
        Target mean number of annotations per keyframe (about; every category appears once).
    start_us : int
        Timestamp of the first keyframe (µs).

    Returns
    -------
    SceneWorld
    """
    k_samples = n_samples
    jitter = rng.integers(-3000, 3001, size=k_samples)
    jitter[0] = 0
    sample_us = start_us + np.arange(k_samples, dtype=np.int64) * SAMPLE_PERIOD_US + jitter

    location = LOCATIONS[int(rng.integers(len(LOCATIONS)))][0]
    moving = rng.random() > 0.15
    traj = {
        "x0": float(rng.uniform(300.0, 1700.0)),
        "y0": float(rng.uniform(300.0, 1700.0)),
        "heading": float(rng.uniform(-np.pi, np.pi)),
        "speed": float(rng.uniform(2.0, 12.0)) if moving else 0.0,
        "yaw_rate": float(rng.normal(0.0, 0.03)),
        "pitch_amp": float(rng.uniform(0.0, 0.01)),
        "roll_amp": float(rng.uniform(0.0, 0.006)),
        "phase": float(rng.uniform(0, 2 * np.pi)),
    }
    calibs = _rig(rng)
    t_rel = (sample_us - start_us) * 1e-6
    ego_trans, _, ego_yaw = _ego_pose(traj, sample_us, start_us)
    ego_vel = traj["speed"] * np.stack([np.cos(ego_yaw), np.sin(ego_yaw)], axis=-1)

    # ---- instances: every category once + frequency-drawn ones, as many as the target needs -----
    target = max(boxes_per_sample - 1.0, 0.0) * k_samples  # the beside-ego car adds one per sample
    n_pool = len(CATEGORIES) + int(4 * boxes_per_sample) + 10
    while True:
        pool = _draw_instances(rng, n_pool, k_samples, t_rel, ego_trans, ego_yaw, ego_vel)
        total = np.cumsum(pool["last"] - pool["first"] + 1)
        if total[-1] >= target:
            break
        n_pool *= 2
    n_keep = max(len(CATEGORIES), int(np.searchsorted(total, target)) + 1)
    cat, size, heading, velocity, attribute, first, last, anchor, anchor_pos = (
        pool[key][:n_keep] for key in ("cat", "size", "heading", "velocity", "attribute", "first", "last", "anchor",
                                       "anchor_pos"))
    a = _ATTR_INDEX

    # ---- bicycles parked inside each bike rack ---------------------------------------------------
    extra = []
    for i in np.flatnonzero(cat == _CAT_INDEX["static_object.bicycle_rack"]):
        m = int(rng.integers(2, 5))
        length = size[i, 1]
        along = (np.arange(m) + 0.5) / m * length * 0.9 - 0.45 * length
        c, s = np.cos(heading[i]), np.sin(heading[i])
        for x_local in along:
            bike_size = np.array(CATEGORIES[_CAT_INDEX["vehicle.bicycle"]][1]) * rng.normal(1.0, 0.04, 3)
            bike_pos = anchor_pos[i] + np.array([c * x_local, s * x_local, 0.0])
            bike_pos[2] = bike_size[2] / 2
            extra.append((bike_size, bike_pos, heading[i] + np.pi / 2 + rng.normal(0, 0.05), first[i], last[i],
                          anchor[i]))
    if extra:
        e_size, e_pos, e_head, e_first, e_last, e_anchor = (np.array(col) for col in zip(*extra))
        ne = len(extra)
        cat = np.concatenate([cat, np.full(ne, _CAT_INDEX["vehicle.bicycle"])])
        size = np.concatenate([size, e_size])
        anchor_pos = np.concatenate([anchor_pos, e_pos])
        heading = np.concatenate([heading, e_head])
        velocity = np.concatenate([velocity, np.zeros((ne, 2))])
        attribute = np.concatenate([attribute, np.full(ne, a["cycle.without_rider"])])
        first, last, anchor = (np.concatenate([x, y])
                               for x, y in ((first, e_first), (last, e_last), (anchor, e_anchor)))

    # ---- one car driving beside the ego, straddling the side cameras' image planes --------------
    side = rng.choice([-1.0, 1.0])
    beside_offset = np.array([rng.uniform(-0.5, 1.2), side * rng.uniform(2.3, 2.9), 0.0])
    beside_size = np.array(CATEGORIES[_CAT_INDEX["vehicle.car"]][1]) * rng.normal(1.0, 0.03, 3)
    beside_offset[2] = beside_size[2] / 2
    beside_yaw = rng.normal(0.0, 0.03)
    beside = len(cat)
    cat = np.concatenate([cat, [_CAT_INDEX["vehicle.car"]]])
    size = np.concatenate([size, beside_size[None]])
    anchor_pos = np.concatenate([anchor_pos, np.zeros((1, 3))])
    heading = np.concatenate([heading, [0.0]])
    velocity = np.concatenate([velocity, np.full((1, 2), np.nan)])
    attribute = np.concatenate([attribute, [a["vehicle.moving"] if traj["speed"] > 0.5 else a["vehicle.stopped"]]])
    first = np.concatenate([first, [0]])
    last = np.concatenate([last, [k_samples - 1]])
    anchor = np.concatenate([anchor, [0]])

    # ---- annotations: one per (instance, keyframe in its lifetime) --------------------------------
    counts = last - first + 1
    ann_inst = np.repeat(np.arange(len(cat)), counts)
    offsets = np.arange(len(ann_inst)) - np.repeat(np.cumsum(counts) - counts, counts)
    ann_sample = first[ann_inst] + offsets
    dt = t_rel[ann_sample] - t_rel[anchor[ann_inst]]
    trans = anchor_pos[ann_inst] + np.concatenate([velocity[ann_inst] * dt[:, None], np.zeros((len(dt), 1))], axis=1)
    yaw = heading[ann_inst].copy()
    is_beside = ann_inst == beside
    ks = ann_sample[is_beside]
    c, s = np.cos(ego_yaw[ks]), np.sin(ego_yaw[ks])
    trans[is_beside, 0] = ego_trans[ks, 0] + c * beside_offset[0] - s * beside_offset[1]
    trans[is_beside, 1] = ego_trans[ks, 1] + s * beside_offset[0] + c * beside_offset[1]
    trans[is_beside, 2] = beside_offset[2]
    yaw[is_beside] = ego_yaw[ks] + beside_yaw
    yaw = (yaw + np.pi) % (2 * np.pi) - np.pi

    # nothing drives through the ego: cut each lifetime (around its anchor) before the object
    # would come closer than 3 m + its half length to the ego's body centre
    body = ego_trans[ann_sample, :2] + 1.4 * np.stack([np.cos(ego_yaw[ann_sample]), np.sin(ego_yaw[ann_sample])], -1)
    sz = size[ann_inst]
    bad = (np.linalg.norm(trans[:, :2] - body, axis=1) < 3.0 + 0.5 * np.maximum(sz[:, 0], sz[:, 1])) & ~is_beside
    new_first, new_last = first.copy(), last.copy()
    before_anchor = bad & (ann_sample < anchor[ann_inst])
    after_anchor = bad & (ann_sample > anchor[ann_inst])
    np.maximum.at(new_first, ann_inst[before_anchor], ann_sample[before_anchor] + 1)
    np.minimum.at(new_last, ann_inst[after_anchor], ann_sample[after_anchor] - 1)
    keep = (ann_sample >= new_first[ann_inst]) & (ann_sample <= new_last[ann_inst])
    first, last = new_first, new_last
    ann_inst, ann_sample, trans, yaw, is_beside = (x[keep] for x in (ann_inst, ann_sample, trans, yaw, is_beside))

    n_ann = len(ann_inst)
    visibility = rng.choice(np.arange(1, 5), size=n_ann, p=[0.12, 0.10, 0.13, 0.65])
    visibility[is_beside] = 4
    groups = np.array([CATEGORIES[c][3] for c in cat])[ann_inst]
    num_lidar, num_radar = _point_counts(rng, calibs, ego_trans[ann_sample], ego_yaw[ann_sample], trans, yaw,
                                         size[ann_inst], visibility, groups)
    num_lidar[is_beside] = np.maximum(num_lidar[is_beside], 50)

    return SceneWorld(
        location=location, start_us=int(start_us), sample_us=sample_us, calibs=calibs, traj=traj,
        inst_category=cat.astype(np.int64), inst_attribute=attribute.astype(np.int64), inst_size=size,
        inst_first=first.astype(np.int64), inst_last=last.astype(np.int64), inst_velocity=velocity,
        ann_instance=ann_inst.astype(np.int64), ann_sample=ann_sample.astype(np.int64), ann_translation=trans,
        ann_yaw=yaw, ann_visibility=visibility.astype(np.int64), ann_num_lidar=num_lidar, ann_num_radar=num_radar,
    )


def _draw_instances(rng, n_pool, k_samples, t_rel, ego_trans, ego_yaw, ego_vel) -> dict:
    """A pool of ``n_pool`` world-frame instances (the first 23 are one of each category)."""
    cat = _draw_categories(rng, n_pool - len(CATEGORIES))
    n = len(cat)
    mean_size = np.array([CATEGORIES[c][1] for c in cat])
    size = mean_size * rng.normal(1.0, 0.07, size=(n, 3)).clip(0.8, 1.2)
    group = np.array([CATEGORIES[c][3] for c in cat])
    anchor = rng.integers(0, k_samples, size=n)
    r = np.sqrt(rng.uniform(4.0**2, 55.0**2, size=n))
    bearing = rng.uniform(-np.pi, np.pi, size=n)
    ay = ego_yaw[anchor]
    pos_xy = ego_trans[anchor, :2] + np.stack([r * np.cos(ay + bearing), r * np.sin(ay + bearing)], -1)

    # heading: vehicles along the road (same or opposite direction), others anywhere
    lane = rng.choice([0.0, np.pi, np.nan], size=n, p=[0.45, 0.35, 0.2])
    free = rng.uniform(-np.pi, np.pi, size=n)
    heading = np.where(np.isnan(lane), free, ay + np.nan_to_num(lane) + rng.normal(0, 0.05, size=n))
    is_vehicle = (group == "vehicle") | (group == "cycle")
    heading = np.where(is_vehicle, heading, free)
    barrier = cat == _CAT_INDEX["movable_object.barrier"]
    heading = np.where(barrier, ay + rng.choice([0.0, np.pi / 2], size=n), heading)

    p_move = np.select(
        [group == "vehicle", group == "cycle", group == "pedestrian", group == "animal"], [0.5, 0.5, 0.6, 0.5], 0.0
    )
    slow = np.isin(cat, [_CAT_INDEX["vehicle.construction"], _CAT_INDEX["vehicle.trailer"]])
    p_move = np.where(slow, 0.25, p_move)
    is_moving = rng.random(n) < p_move
    speed = np.select(
        [group == "vehicle", cat == _CAT_INDEX["vehicle.motorcycle"], group == "cycle", group == "pedestrian"],
        [rng.uniform(3.0, 13.0, n), rng.uniform(3.0, 12.0, n), rng.uniform(2.0, 7.0, n), rng.uniform(0.6, 1.8, n)],
        rng.uniform(0.5, 2.0, n),
    )
    speed = np.where(is_moving, speed, 0.0)
    velocity = speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], -1)

    attribute = np.full(n, -1, dtype=np.int64)
    u = rng.random(n)
    a = _ATTR_INDEX
    attribute = np.where(group == "vehicle",
                         np.where(is_moving, a["vehicle.moving"],
                                  np.where(u < 0.7, a["vehicle.parked"], a["vehicle.stopped"])),
                         attribute)
    attribute = np.where(group == "cycle",
                         np.where(is_moving | (u < 0.25), a["cycle.with_rider"], a["cycle.without_rider"]), attribute)
    attribute = np.where(group == "pedestrian",
                         np.where(is_moving, a["pedestrian.moving"],
                                  np.where(u < 0.85, a["pedestrian.standing"], a["pedestrian.sitting_lying_down"])),
                         attribute)

    # lifetimes: around the anchor, capped so that moving objects stay within ~35 m of their anchor pose
    rel_speed = np.linalg.norm(velocity - ego_vel[anchor], axis=1)
    cap = np.floor(35.0 / (rel_speed * SAMPLE_PERIOD_US * 1e-6 + 1e-9)).astype(np.int64).clip(0, k_samples)
    before = np.minimum(rng.integers(0, k_samples + 1, size=n), cap)
    after = np.minimum(rng.integers(0, k_samples + 1, size=n), cap)
    single = rng.random(n) < 0.04
    first = np.where(single, anchor, np.maximum(anchor - before, 0))
    last = np.where(single, anchor, np.minimum(anchor + after, k_samples - 1))
    z = size[:, 2] / 2 + rng.normal(0.0, 0.03, size=n)
    anchor_pos = np.concatenate([pos_xy, z[:, None]], axis=1)

    return {"cat": cat, "size": size, "heading": heading, "velocity": velocity, "attribute": attribute,
            "first": first, "last": last, "anchor": anchor, "anchor_pos": anchor_pos}


def _point_counts(rng, calibs, ego_xy, ego_yaw, trans, yaw, size_wlh, visibility, group):
    """LiDAR / radar point counts from solid angle, visibility and range; ~4 % forced to 0 and 0."""
    lidar_t = calibs[0].translation
    c, s = np.cos(ego_yaw), np.sin(ego_yaw)
    lx = ego_xy[:, 0] + c * lidar_t[0] - s * lidar_t[1]
    ly = ego_xy[:, 1] + s * lidar_t[0] + c * lidar_t[1]
    dx, dy = trans[:, 0] - lx, trans[:, 1] - ly
    rng_m = np.maximum(np.hypot(dx, dy), 1.0)
    phi = yaw - np.arctan2(dy, dx)
    w, l, h = size_wlh[:, 0], size_wlh[:, 1], size_wlh[:, 2]
    area = h * (l * np.abs(np.sin(phi)) + w * np.abs(np.cos(phi)))
    expected = _POINTS_PER_SR * area / rng_m**2 * _VIS_FACTOR[visibility] * rng.uniform(0.6, 1.4, len(trans))
    num_lidar = np.floor(expected).astype(np.int64)
    num_lidar[rng_m > 80.0] = 0

    radar_t = calibs[-1].translation
    rx = ego_xy[:, 0] + c * radar_t[0] - s * radar_t[1]
    ry = ego_xy[:, 1] + s * radar_t[0] + c * radar_t[1]
    rdx, rdy = trans[:, 0] - rx, trans[:, 1] - ry
    rel_bearing = (np.arctan2(rdy, rdx) - ego_yaw + np.pi) % (2 * np.pi) - np.pi
    in_fov = (np.abs(rel_bearing) < np.deg2rad(RADAR[3])) & (np.hypot(rdx, rdy) < RADAR[4])
    lam = np.where((group == "vehicle") | (group == "cycle"), np.minimum(15.0, 150.0 / rng_m),
                   np.where(group == "pedestrian", 0.3, 0.0))
    num_radar = np.where(in_fov, rng.poisson(lam), 0).astype(np.int64)

    zero = rng.random(len(trans)) < 0.04
    num_lidar[zero] = 0
    num_radar[zero] = 0
    return num_lidar, num_radar
