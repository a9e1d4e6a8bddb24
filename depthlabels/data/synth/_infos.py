"""Info pkls of a written dataroot, in the layouts mmdetection3d's nuScenes converter writes.

``legacy`` is what ``tools/create_data.py nuscenes`` writes (mmdet3d 1.0, and the BEVDet /
PETR / CrossDTR family): ``{"infos": [...], "metadata": {"version"}}``. ``v2`` is what
``tools/dataset_converters/update_infos_to_v2.py`` makes of it (mmdet3d >= 1.1):
``{"metainfo": {...}, "data_list": [...]}``. docs/data.md lists every field. The values come
from this package's own tables reader (:func:`~depthlabels.data.samples.load_sample`, every
annotation kept, as the converter keeps them), so a pkl and the tables give the same inputs.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from ..categories import DETECTION_CLASSES
from ..info import SampleInfo

__all__ = ["INFO_LAYOUTS", "info_pkl_path", "write_info_pkls"]

#: The layouts :func:`write_info_pkls` writes.
INFO_LAYOUTS = ("v2", "legacy")


def info_pkl_path(out: str | Path, split: str, layout: str) -> Path:
    """Where :func:`write_info_pkls` puts a split's pkl: ``OUT/nuscenes_infos_<split>[_legacy].pkl``."""
    return Path(out) / f"nuscenes_infos_{split}{'' if layout == 'v2' else '_' + layout}.pkl"


def write_info_pkls(out: str | Path, version: str, splits: dict[str, list[str]],
                    layouts: tuple[str, ...] = INFO_LAYOUTS) -> list[Path]:
    """Write the info pkls of every split of a dataroot, in each layout.

    Parameters
    ----------
    out : str or Path
        The dataroot (tables already written under ``OUT/VERSION``).
    version : str
        Its table folder.
    splits : dict of str to list of str
        Split name -> scene names; the samples of a split are written in the order of
        ``sample.json`` (as the converter walks ``nusc.sample``).
    layouts : tuple of str
        Some of :data:`INFO_LAYOUTS`.

    Returns
    -------
    list of Path
        The pkls written (:func:`info_pkl_path`).
    """
    from ...errors import ConfigError
    from ..nuscenes import NuScenesTables
    from ..samples import load_sample

    unknown = sorted(set(layouts).difference(INFO_LAYOUTS))
    if unknown:
        raise ConfigError(f"layouts: unknown {unknown} (expected some of {', '.join(INFO_LAYOUTS)})")
    tables = NuScenesTables(out, version)
    scene_of = {s.token: s.name for s in tables.records("scene")}
    written = []
    for split, scenes in splits.items():
        wanted = set(scenes)
        tokens = [s.token for s in tables.records("sample") if scene_of[s.scene_token] in wanted]
        infos = [load_sample(tables, t, classes=None, min_points=None) for t in tokens]
        sensors = [{cam.channel: tables.sensor_records(info.token, cam.channel)[1:] for cam in info.cameras}
                   for info in infos]  # channel -> (calibrated_sensor, ego_pose) records
        for layout in layouts:
            doc = _legacy(infos, sensors, version) if layout == "legacy" else _v2(infos, sensors, version)
            path = info_pkl_path(out, split, layout)
            path.write_bytes(pickle.dumps(doc, protocol=4))
            written.append(path)
    return written


def _relative(filename: str, root: Path) -> str:
    return Path(filename).relative_to(root).as_posix()


def _names(info: SampleInfo) -> np.ndarray:
    """``gt_names``: the detection name, else the category (the converter's NameMapping)."""
    return np.array([d or c for d, c in zip(info.gt.detection_name, info.gt.category)], dtype=np.str_)


def _pose(matrix: np.ndarray) -> tuple[list[float], list[float]]:
    """(translation, wxyz rotation) lists of a 4x4 rigid transform."""
    from ...geometry import rotation_to_quaternion

    return matrix[:3, 3].tolist(), rotation_to_quaternion(matrix[:3, :3]).tolist()


def _legacy(infos: list[SampleInfo], sensors: list[dict], version: str) -> dict:
    out = []
    for info, records in zip(infos, sensors):
        root = Path(info.lidar.filename).parents[2]  # DATAROOT/samples/LIDAR_TOP/<file>
        lidar2ego_t, lidar2ego_r = _pose(info.lidar.lidar2ego)
        ego2global_t, ego2global_r = _pose(info.lidar.ego2global)
        cams = {}
        for cam in info.cameras:
            cam2lidar = np.linalg.inv(cam.lidar2cam)
            calib, pose = records[cam.channel]
            cams[cam.channel] = {
                "data_path": _relative(cam.filename, root), "type": cam.channel, "sample_data_token": cam.token,
                "sensor2ego_translation": list(calib["translation"]), "sensor2ego_rotation": list(calib["rotation"]),
                "ego2global_translation": list(pose["translation"]), "ego2global_rotation": list(pose["rotation"]),
                "timestamp": cam.timestamp, "sensor2lidar_rotation": cam2lidar[:3, :3],
                "sensor2lidar_translation": cam2lidar[:3, 3], "cam_intrinsic": cam.intrinsic,
            }
        gt = info.gt
        out.append({
            "lidar_path": _relative(info.lidar.filename, root), "token": info.token, "sweeps": [], "cams": cams,
            "lidar2ego_translation": lidar2ego_t, "lidar2ego_rotation": lidar2ego_r,
            "ego2global_translation": ego2global_t, "ego2global_rotation": ego2global_r,
            "timestamp": info.timestamp,
            "gt_boxes": gt.boxes.copy(), "gt_names": _names(info), "gt_velocity": gt.velocity.copy(),
            "num_lidar_pts": gt.num_lidar_pts.copy(), "num_radar_pts": gt.num_radar_pts.copy(),
            "valid_flag": gt.num_points > 0,
        })
    return {"infos": out, "metadata": {"version": version}}


def _v2(infos: list[SampleInfo], sensors: list[dict], version: str) -> dict:
    from ...geometry import transform_matrix

    categories = {name: i for i, name in enumerate(DETECTION_CLASSES)}
    out = []
    for index, (info, records) in enumerate(zip(infos, sensors)):
        images = {}
        for cam in info.cameras:
            calib = records[cam.channel][0]
            cam2ego = transform_matrix(calib["rotation"], calib["translation"])
            images[cam.channel] = {
                "img_path": Path(cam.filename).name, "cam2img": cam.intrinsic.tolist(),
                "sample_data_token": cam.token, "timestamp": cam.timestamp / 1e6, "cam2ego": cam2ego.tolist(),
                "lidar2cam": cam.lidar2cam.tolist(),
            }
        gt = info.gt
        instances = []
        for i, name in enumerate(_names(info).tolist()):
            label = categories.get(name, -1)
            if label < 0:
                categories.setdefault(name, -1)
            instances.append({
                "bbox_3d": gt.boxes[i].tolist(), "bbox_label": label, "bbox_label_3d": label,
                "velocity": gt.velocity[i].tolist(), "num_lidar_pts": int(gt.num_lidar_pts[i]),
                "num_radar_pts": int(gt.num_radar_pts[i]), "bbox_3d_isvalid": bool(gt.num_points[i] > 0),
            })
        out.append({
            "sample_idx": index, "token": info.token, "timestamp": info.timestamp / 1e6,
            "ego2global": info.lidar.ego2global.tolist(),
            "images": images,
            "lidar_points": {"num_pts_feats": 5, "lidar_path": Path(info.lidar.filename).name,
                             "lidar2ego": info.lidar.lidar2ego.tolist()},
            "lidar_sweeps": [],
            "instances": instances,
        })
    metainfo = {"categories": categories, "dataset": "nuscenes", "version": version, "info_version": "1.1"}
    return {"metainfo": metainfo, "data_list": out}
