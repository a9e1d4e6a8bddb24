"""Pictures of stored targets (``depthlabels show``): camera images, depth maps and 2D boxes of one sample."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DatasetError, StoreError

__all__ = ["store_montage", "write_store_montage"]

log = logging.getLogger(__name__)


def _camera_images(store, token: str, dataroot: str | Path, version: str | None) -> list[np.ndarray | None]:
    """Each camera's image in the store's frame, None where the dataroot has no such file."""
    import cv2

    from ..data.nuscenes import NuScenesTables
    from ..frame import store_camera_frame

    version = version or (store.attrs.get("dataset") or {}).get("version")
    if not version:
        raise StoreError(f"{store.path}: the store records no dataset version; pass --version")
    tables = NuScenesTables(dataroot, version)
    images: list[np.ndarray | None] = []
    for channel in store.cameras:
        try:
            record = tables.sample_data(token, channel)
        except DatasetError:
            images.append(None)
            continue
        path = Path(dataroot) / record["filename"]
        image = cv2.imread(str(path)) if path.is_file() else None
        if image is None:
            log.info("%s: no image, drawing a blank canvas", path)
            images.append(None)
            continue
        frame = store_camera_frame(store.spec.image, channel, image.shape[:2], store.image_size, where=str(store.path))
        images.append(frame.warp(image))
    return images


def store_montage(
    store_path: str | Path,
    key: str | int,
    *,
    dataroot: str | Path | None = None,
    version: str | None = None,
    target: str = "depth",
    scale: float = 0.5,
) -> tuple[np.ndarray, dict[str, Any]]:
    """A montage (3 columns) of one stored sample's cameras with the depth map and 2D boxes over them.

    Parameters
    ----------
    store_path : str or Path
    key : str or int
        Sample token or store index (a string of digits that is no token is taken as an index).
    dataroot : str or Path, optional
        Dataroot of the camera images (brought into the store's frame); None = blank canvases.
    version : str, optional
        Table folder (default: the store's dataset version).
    target : {"depth", "lidar_depth", "object_lidar_depth"}
    scale : float
        Scale of each tile.

    Returns
    -------
    image : ndarray (H, W, 3) uint8 BGR
    info : dict
        ``token``, ``boxes`` (rows drawn), ``images`` (cameras with an image), ``cameras``.
    """
    from ..store import open_targets
    from .montage import montage
    from .overlay import overlay_targets

    store = open_targets(store_path)
    if isinstance(key, str) and key not in store.sample_tokens and key.isdigit():
        key = int(key)
    i = store.index(key)
    token = store.sample_tokens[i]
    maps = store[i]
    if target not in maps:
        raise StoreError(f"{store.path}: no {target!r} array (the store has targets {list(store.targets)})")
    rows = store.boxes(i)
    images = _camera_images(store, token, dataroot, version) if dataroot is not None else [None] * len(store.cameras)
    tiles = []
    for c, channel in enumerate(store.cameras):
        mine = rows["camera"] == c
        tiles.append(overlay_targets(images[c], store.image_size, maps[target][c], store.config,
                                     rows["uv"][mine].astype(np.float64)))
    picture = montage(tiles, list(store.cameras), cols=3, scale=scale, depth_max=store.config.depth_max)
    info = {"token": token, "boxes": int(len(rows["camera"])), "images": sum(im is not None for im in images),
            "cameras": len(store.cameras)}
    return picture, info


def write_store_montage(store_path: str | Path, key: str | int, out: str | Path, **kwargs: Any) -> dict[str, Any]:
    """:func:`store_montage` written to ``out`` (format from its suffix); returns the info dict."""
    import cv2

    from .montage import write_image

    out = Path(out)
    if not cv2.haveImageWriter(str(out)):  # before the work, not after
        raise StoreError(f"{out}: cannot write an image with suffix {out.suffix!r}; use .png or .jpg")
    picture, info = store_montage(store_path, key, **kwargs)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_image(out, picture)
    return info
