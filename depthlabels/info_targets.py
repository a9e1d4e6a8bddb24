"""Depth targets of one sample of an mmdet3d info pkl, written as ``.npz`` (and a picture).

The work behind ``depthlabels targets``: read the pkl, pick one sample, load its point cloud
when a LiDAR target is asked for, make the targets with :func:`~depthlabels.object_depth_targets`
and save them. :func:`write_info_targets` does all of it; the other functions are its steps.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from .config import DepthConfig
from .data.info import SampleInfo
from .errors import DatasetError
from .targets import DepthTargets

__all__ = [
    "InfoTargetsSummary",
    "NPZ_ARRAYS",
    "NPZ_OPTIONAL_ARRAYS",
    "info_sample_targets",
    "pick_sample",
    "save_targets_npz",
    "targets_montage",
    "write_info_targets",
]

#: Arrays of :class:`~depthlabels.DepthTargets` that every ``.npz`` holds (beside ``cameras``).
NPZ_ARRAYS = ("depth", "bins", "owner", "fg", "boxes2d", "valid", "box_depth")
#: Arrays saved when the targets hold them (the ``lidar`` / ``object-lidar`` kinds).
NPZ_OPTIONAL_ARRAYS = ("lidar_depth", "object_lidar_depth")


@dataclasses.dataclass(frozen=True)
class InfoTargetsSummary:
    """What :func:`write_info_targets` made.

    Attributes
    ----------
    token : str
        The sample's token.
    boxes_painted : int
        (camera, box) pairs with a valid 2D box.
    cameras : int
        Cameras of the sample.
    fg_fraction : float
        Fraction of output cells owned by a box, over all cameras.
    files : tuple of Path
        The files written: the ``.npz``, then the picture if one was asked for.
    """

    token: str
    boxes_painted: int
    cameras: int
    fg_fraction: float
    files: tuple[Path, ...]


def pick_sample(samples: Sequence[SampleInfo], where: str, *, index: int = 0, token: str | None = None) -> SampleInfo:
    """The sample with ``token``, else ``samples[index]`` (negative counts from the end, as in Python).

    Raises
    ------
    DatasetError
        No sample has the token, or the index is out of range (the message names ``where``).
    """
    if token is not None:
        for sample in samples:
            if sample.token == token:
                return sample
        raise DatasetError(f"{where}: no sample with token {token!r}")
    if not -len(samples) <= index < len(samples):
        raise DatasetError(f"{where}: sample index {index} out of range (the pkl has {len(samples)} samples)")
    return samples[index]


def info_sample_targets(
    info_path: str | Path,
    *,
    index: int = 0,
    token: str | None = None,
    data_root: str | Path | None = None,
    config: DepthConfig | None = None,
    targets: Iterable[str] | str = ("objects",),
) -> tuple[SampleInfo, DepthTargets]:
    """Read an info pkl, pick one sample and make its depth targets.

    Parameters
    ----------
    info_path : str or Path
        An mmdet3d info pkl (any layout :func:`~depthlabels.data.mmdet3d.load_info_pkl` reads).
    index : int
        Position of the sample in the pkl (negative counts from the end); ignored with ``token``.
    token : str, optional
        Pick the sample by token instead.
    data_root : str or Path, optional
        Folder the pkl's relative image / LiDAR paths are relative to (default: the pkl's folder).
    config : DepthConfig, default ``DepthConfig()``
    targets : iterable of str or str
        Target kinds (:data:`~depthlabels.targets.TARGET_KINDS`); the LiDAR kinds read the point cloud.

    Returns
    -------
    sample : SampleInfo
        The picked sample (cameras in the pkl's order).
    targets : DepthTargets
        Its targets, cameras in ``sample.cameras`` order.

    Raises
    ------
    DatasetError
        Unreadable pkl, no such sample, a missing LiDAR file, or cameras of different image sizes.
    ConfigError
        An unknown target kind.
    """
    from .data.mmdet3d import load_info_pkl
    from .data.points import load_points
    from .targets import object_depth_targets, parse_targets

    kinds = parse_targets(targets)
    root = Path(data_root) if data_root is not None else Path(info_path).parent
    sample = pick_sample(load_info_pkl(info_path, data_root=root), str(info_path), index=index, token=token)
    sizes = sorted({c.image_size for c in sample.cameras})
    if len(sizes) > 1:
        raise DatasetError(f"{info_path}: sample {sample.token}: cameras of different sizes ({sizes}); "
                           "one call takes one image size")
    points = load_points(sample.lidar.filename) if {"lidar", "object-lidar"} & set(kinds) else None
    result = object_depth_targets(
        sample.gt.boxes, np.stack([c.lidar2img for c in sample.cameras]), sizes[0], config,
        labels=sample.gt.detection_name, points=points, targets=kinds,
    )
    return sample, result


def save_targets_npz(path: str | Path, targets: DepthTargets, cameras: Sequence[str]) -> Path:
    """Save targets as a compressed ``.npz`` at exactly ``path`` (numpy adds no suffix).

    The file holds ``cameras`` (M,) str and the arrays :data:`NPZ_ARRAYS`, plus those of
    :data:`NPZ_OPTIONAL_ARRAYS` that ``targets`` holds.
    """
    path = Path(path)
    arrays = {name: getattr(targets, name) for name in NPZ_ARRAYS}
    arrays.update({name: getattr(targets, name) for name in NPZ_OPTIONAL_ARRAYS if getattr(targets, name) is not None})
    with open(path, "wb") as file:
        np.savez_compressed(file, cameras=np.array(list(cameras)), **arrays)
    return path


def targets_montage(sample: SampleInfo, targets: DepthTargets, config: DepthConfig) -> np.ndarray:
    """The sample's cameras with the depth map and the valid 2D boxes over them, as one image.

    Returns
    -------
    ndarray of shape (H, W, 3), uint8 BGR

    Raises
    ------
    DatasetError
        A camera's image file is missing or not an image (a camera without a file name gets a
        blank canvas).
    """
    from .data.images import load_image
    from .viz import montage, overlay_targets

    size = sample.cameras[0].image_size
    tiles = []
    for m, camera in enumerate(sample.cameras):
        image = load_image(camera.filename) if camera.filename else None
        tiles.append(overlay_targets(image, size, targets.depth[m], config, targets.boxes2d[m], targets.valid[m]))
    return montage(tiles, [c.channel for c in sample.cameras], depth_max=config.depth_max)


def write_info_targets(
    info_path: str | Path,
    out: str | Path,
    *,
    png: str | Path | None = None,
    index: int = 0,
    token: str | None = None,
    data_root: str | Path | None = None,
    config: DepthConfig | None = None,
    targets: Iterable[str] | str = ("objects",),
) -> InfoTargetsSummary:
    """Targets of one sample of an info pkl saved to ``out`` (``.npz``), and a picture to ``png``.

    Parameters are those of :func:`info_sample_targets`, plus ``out`` (the ``.npz`` file) and
    ``png`` (optional image file, format from its suffix). The picture is drawn before anything
    is written, so a missing camera image fails before the ``.npz`` exists.

    Raises
    ------
    DatasetError, ConfigError
        As :func:`info_sample_targets` and :func:`targets_montage`; ConfigError for a picture
        that cannot be written (unknown suffix, missing folder).
    """
    from .viz import write_image

    config = config if config is not None else DepthConfig()
    sample, result = info_sample_targets(info_path, index=index, token=token, data_root=data_root, config=config,
                                         targets=targets)
    picture = targets_montage(sample, result, config) if png is not None else None
    files = [save_targets_npz(out, result, [c.channel for c in sample.cameras])]
    if picture is not None:
        write_image(png, picture)
        files.append(Path(png))
    return InfoTargetsSummary(token=sample.token, boxes_painted=int(result.valid.sum()), cameras=len(sample.cameras),
                              fg_fraction=float(result.fg.mean()), files=tuple(files))
