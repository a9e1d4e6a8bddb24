"""Turn simulated scenes (:class:`._world.SceneWorld`) into the 13 nuScenes tables.

Record shapes follow the nuScenes v1.0 schema (field names, order and JSON types as in the
real ``v1.0-*/*.json`` files): tokens are 32 hex digits, timestamps integer microseconds,
``size`` is ``[w, l, h]``, rotations are ``[w, x, y, z]``, empty links are ``""``.
"""

from __future__ import annotations

import datetime

import numpy as np

from ._constants import (
    ATTRIBUTES,
    CATEGORIES,
    IMAGE_SIZE,
    LOCATIONS,
    VISIBILITY,
    category_description,
    fixed_token,
)
from ._geometry import quat_from_yaw
from ._world import SceneWorld

__all__ = ["TABLE_NAMES", "static_tables", "scene_tables", "random_tokens"]

TABLE_NAMES = (
    "attribute", "calibrated_sensor", "category", "ego_pose", "instance", "log", "map",
    "sample", "sample_annotation", "sample_data", "scene", "sensor", "visibility",
)
_TZ = {"boston-seaport": -4}  # others are in Singapore (+8)


def random_tokens(rng: np.random.Generator, n: int) -> list[str]:
    """``n`` random 32-hex-digit tokens drawn from ``rng``."""
    text = rng.bytes(16 * n).hex()
    return [text[i:i + 32] for i in range(0, 32 * n, 32)]


def static_tables(channels: list[tuple[str, str]]) -> dict[str, list[dict]]:
    """The tables shared by every scene: category, attribute, visibility, sensor.

    Parameters
    ----------
    channels : list of (channel, modality)
    """
    return {
        "category": [{"token": fixed_token("category", name), "name": name, "description": category_description(name)}
                     for name in (c[0] for c in CATEGORIES)],
        "attribute": [{"token": fixed_token("attribute", name), "name": name, "description": text}
                      for name, _, text in ATTRIBUTES],
        "visibility": [{"description": text, "token": token, "level": level} for token, level, text in VISIBILITY],
        "sensor": [{"token": fixed_token("sensor", ch), "channel": ch, "modality": mod} for ch, mod in channels],
    }


def _logfile(world: SceneWorld) -> tuple[str, str, str]:
    """(logfile, vehicle, date) from the scene's start time, in the location's time zone."""
    vehicle = next(v for loc, v, _ in LOCATIONS if loc == world.location)
    hours = _TZ.get(world.location, 8)
    tz = datetime.timezone(datetime.timedelta(hours=hours))
    when = datetime.datetime.fromtimestamp(world.start_us * 1e-6, tz)
    stamp = when.strftime("%Y-%m-%d-%H-%M-%S") + f"{'+' if hours >= 0 else '-'}{abs(hours):02d}00"
    return f"{vehicle}-{stamp}", vehicle, when.strftime("%Y-%m-%d")


def _sensor_times(world: SceneWorld, rng: np.random.Generator, offset_us: int, sweeps: int, is_lidar: bool):
    """Timestamps (µs), keyframe flags and owning sample index of one sensor's sample_data chain.

    A non-keyframe (sweep) between keyframes k-1 and k belongs to sample k, as in nuScenes.
    """
    sample_us = world.sample_us
    k = len(sample_us)
    key_t = sample_us + (0 if is_lidar else offset_us + rng.integers(-1000, 1001, size=k))
    times, keys, owners = [], [], []
    for i in range(k):
        if i > 0:
            for j in range(1, sweeps + 1):
                t = sample_us[i - 1] + (sample_us[i] - sample_us[i - 1]) * j // (sweeps + 1)
                times.append(int(t + (0 if is_lidar else offset_us)))
                keys.append(False)
                owners.append(i)
        times.append(int(key_t[i]))
        keys.append(True)
        owners.append(i)
    return times, keys, owners


def scene_tables(world: SceneWorld, name: str, scene_rng: np.random.Generator, sweeps: int) -> dict[str, list[dict]]:
    """Records of one scene for every per-scene table (all but the four static tables and map).

    The log record carries a private ``location`` (real field) and the scene's map is linked by
    :func:`map_records`. ``scene_rng`` draws the tokens and the per-sensor timing jitter.
    """
    k = len(world.sample_us)
    tok = random_tokens(scene_rng, 2 + k + len(world.calibs))
    log_token, scene_token = tok[0], tok[1]
    sample_tokens = tok[2:2 + k]
    calib_tokens = tok[2 + k:]
    logfile, vehicle, date = _logfile(world)

    log = [{"token": log_token, "logfile": logfile, "vehicle": vehicle, "date_captured": date,
            "location": world.location}]
    scene = [{"token": scene_token, "log_token": log_token, "nbr_samples": k,
              "first_sample_token": sample_tokens[0], "last_sample_token": sample_tokens[-1],
              "name": name, "description": f"Synthetic scene {name} (depthlabels), {world.location}."}]
    sample = [{"token": sample_tokens[i], "timestamp": int(world.sample_us[i]),
               "prev": sample_tokens[i - 1] if i > 0 else "", "next": sample_tokens[i + 1] if i + 1 < k else "",
               "scene_token": scene_token} for i in range(k)]

    calibrated_sensor = []
    for calib, token in zip(world.calibs, calib_tokens):
        calibrated_sensor.append({
            "token": token, "sensor_token": fixed_token("sensor", calib.channel),
            "translation": calib.translation.tolist(), "rotation": calib.rotation.tolist(),
            "camera_intrinsic": calib.intrinsic.tolist() if calib.intrinsic is not None else [],
        })

    sample_data, ego_pose = [], []
    height, width = IMAGE_SIZE
    for calib, calib_token in zip(world.calibs, calib_tokens):
        times, keys, owners = _sensor_times(world, scene_rng, calib.offset_us, sweeps, calib.modality == "lidar")
        n = len(times)
        sd_tokens = random_tokens(scene_rng, n)
        pose_tokens = random_tokens(scene_rng, n)
        trans, rot, _ = world.ego_pose(np.array(times, dtype=np.int64))
        ext = {"camera": ("jpg", ".jpg"), "lidar": ("pcd", ".pcd.bin"), "radar": ("pcd", ".pcd")}[calib.modality]
        is_cam = calib.modality == "camera"
        trans_l, rot_l = np.round(trans, 6).tolist(), rot.tolist()
        for i in range(n):
            folder = "samples" if keys[i] else "sweeps"
            ego_pose.append({"token": pose_tokens[i], "timestamp": times[i], "rotation": rot_l[i],
                             "translation": trans_l[i]})
            sample_data.append({
                "token": sd_tokens[i], "sample_token": sample_tokens[owners[i]], "ego_pose_token": pose_tokens[i],
                "calibrated_sensor_token": calib_token, "timestamp": times[i], "fileformat": ext[0],
                "is_key_frame": keys[i], "height": height if is_cam else 0, "width": width if is_cam else 0,
                "filename": f"{folder}/{calib.channel}/{logfile}__{calib.channel}__{times[i]}{ext[1]}",
                "prev": sd_tokens[i - 1] if i > 0 else "", "next": sd_tokens[i + 1] if i + 1 < n else "",
            })

    # instances and their annotations (annotations are sorted by instance, then sample)
    n_inst = len(world.inst_category)
    n_ann = len(world.ann_instance)
    inst_tokens = random_tokens(scene_rng, n_inst)
    ann_tokens = random_tokens(scene_rng, n_ann)
    ann_inst = world.ann_instance
    same_prev = np.zeros(n_ann, dtype=bool)
    same_prev[1:] = ann_inst[1:] == ann_inst[:-1]
    same_next = np.zeros(n_ann, dtype=bool)
    same_next[:-1] = same_prev[1:]
    starts = np.flatnonzero(~same_prev)
    ends = np.flatnonzero(~same_next)
    counts = ends - starts + 1
    category_tokens = [fixed_token("category", c[0]) for c in CATEGORIES]
    attribute_tokens = [fixed_token("attribute", a[0]) for a in ATTRIBUTES]
    instance = [{"token": inst_tokens[i], "category_token": category_tokens[world.inst_category[i]],
                 "nbr_annotations": int(counts[i]), "first_annotation_token": ann_tokens[starts[i]],
                 "last_annotation_token": ann_tokens[ends[i]]} for i in range(n_inst)]

    attr = world.inst_attribute[ann_inst].tolist()
    size = np.round(world.inst_size[ann_inst], 3).tolist()
    rot = quat_from_yaw(world.ann_yaw).tolist()
    trans = np.round(world.ann_translation, 6).tolist()
    vis = world.ann_visibility.tolist()
    n_lidar, n_radar = world.ann_num_lidar.tolist(), world.ann_num_radar.tolist()
    ann_sample, ann_inst_l = world.ann_sample.tolist(), ann_inst.tolist()
    sp, sn = same_prev.tolist(), same_next.tolist()
    sample_annotation = [{
        "token": ann_tokens[i], "sample_token": sample_tokens[ann_sample[i]],
        "instance_token": inst_tokens[ann_inst_l[i]],
        "visibility_token": str(vis[i]), "attribute_tokens": [attribute_tokens[attr[i]]] if attr[i] >= 0 else [],
        "translation": trans[i], "size": size[i], "rotation": rot[i],
        "prev": ann_tokens[i - 1] if sp[i] else "", "next": ann_tokens[i + 1] if sn[i] else "",
        "num_lidar_pts": n_lidar[i], "num_radar_pts": n_radar[i],
    } for i in range(n_ann)]

    return {"log": log, "scene": scene, "sample": sample, "calibrated_sensor": calibrated_sensor,
            "sample_data": sample_data, "ego_pose": ego_pose, "instance": instance,
            "sample_annotation": sample_annotation}


def map_records(logs: list[dict]) -> list[dict]:
    """One ``semantic_prior`` map record per location, listing the logs recorded there."""
    out = []
    for location, _, _ in LOCATIONS:
        tokens = [log["token"] for log in logs if log["location"] == location]
        if tokens:
            token = fixed_token("map", location)
            out.append({"category": "semantic_prior", "token": token, "filename": f"maps/{token}.png",
                        "log_tokens": tokens})
    return out
