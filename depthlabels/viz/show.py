"""Pictures of stored targets (``depthlabels show``): camera images, depth maps and 2D boxes of one sample."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DatasetError, StoreError

__all__ = ["DEPTH_MAPS", "store_montage", "write_store_montage"]

#: The depth maps a montage can draw (each present when the store was made with its target kind).
DEPTH_MAPS = ("depth", "lidar_depth", "object_lidar_depth")


def _camera_images(store, token: str, dataroot: str | Path, version: str | None
                   ) -> tuple[list[np.ndarray | None], list[str]]:
    """Each camera's image in the store's frame (None where there is none) and a note per missing one."""
    from ..data.images import load_image
    from ..data.nuscenes import NuScenesTables
    from ..frame import store_camera_frame

    version = version or (store.attrs.get("dataset") or {}).get("version")
    if not version:
        raise StoreError(f"{store.path}: the store records no dataset version; pass --version")
    tables = NuScenesTables(dataroot, version)
    images: list[np.ndarray | None] = []
    notes: list[str] = []
    for channel in store.cameras:
        try:
            record = tables.sample_data(token, channel)
            image = load_image(Path(dataroot) / record["filename"])
        except DatasetError as exc:
            notes.append(f"{channel}: {exc}")
            images.append(None)
            continue
        frame = store_camera_frame(store.spec.image, channel, image.shape[:2], store.image_size, where=str(store.path))
        images.append(frame.warp(image))
    return images, notes


def _recorded_dataroot(store) -> Path:
    """The dataroot the store records (precompute writes it), checked to be a folder."""
    recorded = (store.attrs.get("dataset") or {}).get("dataroot")
    if not recorded:
        raise StoreError(f"{store.path}: the store records no dataroot; pass --dataroot (or --no-images)")
    if not Path(recorded).is_dir():
        raise StoreError(f"{store.path}: the dataroot it records, {recorded}, is not a folder; "
                         "pass --dataroot (or --no-images)")
    return Path(recorded)


def _sample_key(store, key: str | int) -> str | int:
    """A token, or an index for a string of digits (optionally negative) that is no token."""
    if isinstance(key, str) and key not in store.sample_tokens and key.removeprefix("-").isdigit():
        return int(key)
    return key


def store_montage(
    store_path: str | Path,
    key: str | int,
    *,
    dataroot: str | Path | None = None,
    version: str | None = None,
    images: bool = True,
    target: str = "depth",
    scale: float = 0.5,
) -> tuple[np.ndarray, dict[str, Any]]:
    """A montage (3 columns) of one stored sample's cameras with the depth map and 2D boxes over them.

    Parameters
    ----------
    store_path : str or Path
    key : str or int
        Sample token or store index; a string of digits (``"-1"`` too) that is no token is taken
        as an index, negative counting from the end as in Python.
    dataroot : str or Path, optional
        Dataroot of the camera images (brought into the store's frame); default: the dataroot
        the store records. A camera whose image is missing gets a blank canvas and a note.
    version : str, optional
        Table folder (default: the store's dataset version).
    images : bool
        False: blank canvases, no dataroot needed.
    target : one of :data:`DEPTH_MAPS`
    scale : float
        Scale of each tile.

    Returns
    -------
    image : ndarray (H, W, 3) uint8 BGR
    info : dict
        ``token``, ``boxes`` (rows drawn), ``images`` (cameras with an image), ``cameras``,
        ``notes`` (list of str: why a camera has no image).

    Raises
    ------
    StoreError
        No such sample or depth map; no usable dataroot (``images=True`` without ``dataroot``
        and the store records none, or a recorded one that is gone).
    DatasetError
        The dataroot's tables cannot be read.
    """
    from ..store import open_targets
    from .montage import montage
    from .overlay import overlay_targets

    store = open_targets(store_path)
    i = store.index(_sample_key(store, key))
    token = store.sample_tokens[i]
    maps = store[i]
    if target not in DEPTH_MAPS:
        raise StoreError(f"target {target!r}: expected one of the depth maps {list(DEPTH_MAPS)}")
    if target not in maps:
        raise StoreError(f"{store.path}: no {target!r} array (the store has targets {list(store.targets)})")
    rows = store.boxes(i)
    if images:
        dataroot = dataroot if dataroot is not None else _recorded_dataroot(store)
        pictures, notes = _camera_images(store, token, dataroot, version)
    else:
        pictures, notes = [None] * len(store.cameras), []
    tiles = []
    for c, channel in enumerate(store.cameras):
        mine = rows["camera"] == c
        tiles.append(overlay_targets(pictures[c], store.image_size, maps[target][c], store.config,
                                     rows["uv"][mine].astype(np.float64)))
    picture = montage(tiles, list(store.cameras), cols=3, scale=scale, depth_max=store.config.depth_max)
    info = {"token": token, "boxes": int(len(rows["camera"])), "images": sum(im is not None for im in pictures),
            "cameras": len(store.cameras), "notes": notes}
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
