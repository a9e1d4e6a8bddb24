"""A torch ``Dataset`` of camera images (from a nuScenes-format dataroot) and cached depth targets.

Each item is one sample: its N camera images resized to the network's input size, the
matching ``lidar2img`` matrices, and the targets of a ``depthlabels`` store
(:func:`depthlabels.store.open_targets`) for the same sample, cameras in the store's order.
The images go through the same resize / crop that ``depthlabels precompute`` applied when it
made the targets (the store's ``image`` attribute), then through a resize to ``image_size``;
``lidar2img`` follows (``geometry.apply_image_aug``), so the targets' grid and the images agree.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch

from ..errors import ConfigError, DatasetError, StoreError
from ._checks import pair

__all__ = ["DepthTargetsDataset", "collate_targets", "read_image"]


def read_image(path: str | Path) -> np.ndarray:
    """An image file as (H, W, 3) uint8 RGB; DatasetError naming the file when it cannot be read."""
    from ..data.images import load_image

    return load_image(path)[..., ::-1]


def _warp(image: np.ndarray, aug: np.ndarray, out_size: tuple[int, int],
          resized_size: tuple[int, int] | None = None) -> np.ndarray:
    """Apply a resize-then-crop pixel map ``aug`` (3, 3) to ``image``, output ``out_size`` (H, W).

    The image is first resized to ``resized_size`` (H', W') (default: the source size times the
    scales, rounded) with area averaging, so thin features survive a large downscale; the crop
    is then an integer shift when it can be, a linear warp otherwise. Pixels outside are 0.
    """
    import cv2

    if abs(aug[0, 1]) > 1e-12 or abs(aug[1, 0]) > 1e-12 or np.any(np.abs(aug[2] - [0, 0, 1]) > 1e-12):
        raise ConfigError(f"image transform must be a resize and crop (no rotation / flip), got {aug.tolist()}")
    height, width = image.shape[:2]
    sx, sy, tx, ty = aug[0, 0], aug[1, 1], aug[0, 2], aug[1, 2]
    if sx <= 0 or sy <= 0:
        raise ConfigError(f"image transform must keep the image upright (positive scales), got {aug.tolist()}")
    if resized_size is None:
        rh, rw = max(int(round(height * sy)), 1), max(int(round(width * sx)), 1)
    else:
        rh, rw = (int(v) for v in resized_size)
    if (rw, rh) != (width, height):
        image = cv2.resize(image, (rw, rh), interpolation=cv2.INTER_AREA if rw < width else cv2.INTER_LINEAR)
    out_h, out_w = out_size
    if abs(tx - round(tx)) < 1e-6 and abs(ty - round(ty)) < 1e-6:
        out = np.zeros((out_h, out_w, image.shape[2]), dtype=image.dtype)
        x0, y0 = -int(round(tx)), -int(round(ty))  # top-left of the crop in the resized image
        src = image[max(y0, 0):max(y0 + out_h, 0), max(x0, 0):max(x0 + out_w, 0)]
        out[max(-y0, 0):max(-y0, 0) + src.shape[0], max(-x0, 0):max(-x0, 0) + src.shape[1]] = src
        return out
    shift = np.array([[1.0, 0.0, tx], [0.0, 1.0, ty]])
    return cv2.warpAffine(image, shift, (out_w, out_h), flags=cv2.INTER_LINEAR, borderValue=0)


class DepthTargetsDataset(torch.utils.data.Dataset):
    """Images from a dataroot + targets from a depthlabels store, one item per stored sample.

    Parameters
    ----------
    dataroot : str or Path
        The nuScenes-format dataroot the store was made from (tables and ``samples/``).
    store : str, Path or TargetStore
        A store written by ``depthlabels precompute`` (or its opened :class:`~depthlabels.store.TargetStore`).
    version : str, optional
        Table folder; default: the version the store records.
    image_size : (H, W), optional
        Network input size in pixels; default: the store's camera frame (``store.image_size``).
    sample_tokens : sequence of str, optional
        A subset of the store's samples (default: all done samples, in store order).
    transform : callable, optional
        Called on each item dict (numpy arrays) before conversion to tensors.
    mean, std : 3 floats
        Per-channel RGB normalization of images scaled to [0, 1] (default: none).

    Items
    -----
    dict with ``token`` (str); ``images`` float32 (N, 3, H, W); ``lidar2img`` float32 (N, 4, 4)
    for those images; ``bins`` int64 (N, Ho, Wo) (``num_bins`` = background); ``fg`` bool
    (N, Ho, Wo) (object depth > 0); ``depth`` float32 (N, Ho, Wo) metres; and every other image
    array of the store (``lidar_depth``, ...) as float32.
    """

    def __init__(
        self,
        dataroot: str | Path,
        store: Any,
        *,
        version: str | None = None,
        image_size: Sequence[int] | None = None,
        sample_tokens: Sequence[str] | None = None,
        transform: Callable[[dict], dict] | None = None,
        mean: Sequence[float] = (0.0, 0.0, 0.0),
        std: Sequence[float] = (1.0, 1.0, 1.0),
    ) -> None:
        from ..data.nuscenes import NuScenesTables
        from ..store import TargetStore, open_targets

        self.store = store if isinstance(store, TargetStore) else open_targets(store)
        version = version or self.store.spec.dataset.get("version")
        if not version:
            raise StoreError(f"{self.store.path}: the store records no dataset version; pass version=")
        self.tables = NuScenesTables(dataroot, version)
        self.image_size = pair("image_size", image_size or self.store.image_size, where="DepthTargetsDataset")
        if sample_tokens is None:
            done = self.store.done
            self.tokens = [t for t, d in zip(self.store.sample_tokens, done) if d]
        else:
            self.tokens = [str(t) for t in sample_tokens]
            for token in self.tokens:
                self.store.index(token)  # StoreError naming an unknown token
        self.transform = transform
        self.mean = np.asarray(mean, dtype=np.float32).reshape(3, 1, 1)
        self.std = np.asarray(std, dtype=np.float32).reshape(3, 1, 1)

    def __len__(self) -> int:
        return len(self.tokens)

    def store_frame(self, channel: str, source_size: tuple[int, int]) -> tuple[np.ndarray, tuple[int, int] | None]:
        """Pixel map (3, 3) from a camera's source image (H0, W0) to the store's camera frame.

        Uses the resize and crop precompute recorded for ``channel`` (the store's ``image``
        attribute); a store made in the source frame gives the identity. Returns the matrix and
        the resized (H', W') before the crop (None when there is no resize).
        """
        from ..geometry import aug_resize, image_aug_matrix

        info = self.store.spec.image or {}
        plans = info.get("cameras") or {}
        plan = plans.get(channel)
        if plan is not None:
            if [int(v) for v in plan.get("source_size", source_size)] != list(source_size):
                raise DatasetError(f"camera {channel}: the store's targets were made from "
                                   f"{plan['source_size']} (H, W) images, the dataroot's are {list(source_size)}")
            crop = plan.get("crop", (0, 0))
            resized = plan.get("resized_size")
            return (image_aug_matrix(resize=float(plan["resize"]), crop=(float(crop[0]), float(crop[1]))),
                    None if resized is None else (int(resized[0]), int(resized[1])))
        store_h, store_w = self.store.image_size
        if (store_h, store_w) == tuple(source_size):
            return np.eye(3), None
        if plans:
            raise StoreError(f"{self.store.path}: attribute 'image' records no resize for camera {channel!r}")
        return aug_resize(store_w / source_size[1], store_h / source_size[0]), (store_h, store_w)

    def __getitem__(self, index: int) -> dict[str, Any]:
        from ..data.samples import load_sample
        from ..geometry import apply_image_aug, aug_resize, compose_aug

        token = self.tokens[index]
        targets = self.store[token]
        sample = load_sample(self.tables, token, cameras=self.store.cameras)
        height, width = self.image_size
        store_h, store_w = self.store.image_size
        to_input = aug_resize(width / store_w, height / store_h)
        images, lidar2img = [], []
        for cam in sample.cameras:
            to_store, resized = self.store_frame(cam.channel, cam.image_size)
            pixels = read_image(cam.filename)
            if pixels.shape[:2] != cam.image_size:
                raise DatasetError(f"{cam.filename}: image is {pixels.shape[1]}x{pixels.shape[0]} pixels, the "
                                   f"sample_data record of {cam.channel} in sample {token!r} says "
                                   f"{cam.width}x{cam.height}")
            pixels = _warp(pixels, to_store, (store_h, store_w), resized)
            if (height, width) != (store_h, store_w):
                pixels = _warp(pixels, to_input, (height, width))
            images.append(pixels)
            lidar2img.append(apply_image_aug(cam.lidar2img, compose_aug(to_store, to_input)))
        pixels = np.stack(images).transpose(0, 3, 1, 2).astype(np.float32) / 255.0
        item: dict[str, Any] = {
            "token": token,
            "images": (pixels - self.mean) / self.std,
            "lidar2img": np.stack(lidar2img).astype(np.float32),
            "bins": targets["bins"].astype(np.int64),
            "fg": targets["depth"] > 0,
        }
        item.update({k: v for k, v in targets.items() if k != "bins"})
        if self.transform is not None:
            item = self.transform(item)
        return {k: (torch.from_numpy(np.ascontiguousarray(v)) if isinstance(v, np.ndarray) else v)
                for k, v in item.items()}


def collate_targets(items: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Stack items of :class:`DepthTargetsDataset` into a batch (tensors gain a leading B axis)."""
    if not items:
        raise ConfigError("collate_targets: no items to collate")
    out: dict[str, Any] = {}
    for key in items[0]:
        values = [item[key] for item in items]
        out[key] = torch.stack(values) if isinstance(values[0], torch.Tensor) else list(values)
    return out
