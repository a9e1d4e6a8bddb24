"""A torch ``Dataset`` of camera images (from a nuScenes-format dataroot) and cached depth targets.

Each item is one sample: its N camera images resized to the network's input size, the
matching ``lidar2img`` matrices, and the targets of a ``depthlabels`` store
(:func:`depthlabels.store.open_targets`) for the same sample, cameras in the store's order.
The images go through the same resize / crop that ``depthlabels precompute`` applied when it
made the targets (the store's ``image`` attribute), then through a resize to ``image_size``,
as one :class:`~depthlabels.frame.CameraFrame`; ``lidar2img`` follows (``CameraFrame.apply``),
so the targets' grid and the images agree.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch

from ..errors import ConfigError, DatasetError, StoreError
from ..frame import CameraFrame, store_camera_frame
from ._checks import pair

__all__ = ["DepthTargetsDataset", "OnlineTargetsDataset", "collate_targets", "read_image"]


def read_image(path: str | Path) -> np.ndarray:
    """An image file as (H, W, 3) uint8 RGB; DatasetError naming the file when it cannot be read."""
    from ..data.images import load_image

    return load_image(path)[..., ::-1]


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
        CameraFrame.identity(self.store.image_size).rescaled(self.image_size)  # ConfigError now, not per item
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

    def camera_frame(self, channel: str, source_size: tuple[int, int]) -> CameraFrame:
        """The frame from a camera's source image (H0, W0) to the network input (``image_size``).

        The resize and crop precompute recorded for ``channel`` (the store's ``image`` attribute;
        the identity for a store made in the source frame), then a resize to ``image_size``.
        """
        frame = store_camera_frame(self.store.spec.image, channel, source_size, self.store.image_size,
                                   where=str(self.store.path))
        return frame.rescaled(self.image_size)

    def __getitem__(self, index: int) -> dict[str, Any]:
        from ..data.samples import load_sample

        token = self.tokens[index]
        targets = self.store[token]
        sample = load_sample(self.tables, token, cameras=self.store.cameras)
        images, lidar2img = [], []
        for cam in sample.cameras:
            frame = self.camera_frame(cam.channel, cam.image_size)
            pixels = read_image(cam.filename)
            if pixels.shape[:2] != cam.image_size:
                raise DatasetError(f"{cam.filename}: image is {pixels.shape[1]}x{pixels.shape[0]} pixels, the "
                                   f"sample_data record of {cam.channel} in sample {token!r} says "
                                   f"{cam.width}x{cam.height}")
            images.append(frame.warp(pixels))
            lidar2img.append(frame.apply(cam.lidar2img))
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


class OnlineTargetsDataset(torch.utils.data.Dataset):
    """Samples of a source, randomly augmented, with targets made online for the augmented frame.

    Each item is :class:`~depthlabels.training.OnlineTargets` applied to ``source[i]`` (its
    augmentation drawn from (seed, epoch, i): the same in every worker process), with the camera
    images warped by the same frames (flips and rotations included).

    Parameters
    ----------
    source : depthlabels.training.DatasetSource or StoreSource
        The samples (tables or an info pkl, through the data readers; or a store's geometry).
    targets : depthlabels.training.OnlineTargets
        Policies, target config and kinds (LiDAR kinds read each sample's LiDAR file).
    images : bool
        Read and warp the camera images (False: targets and matrices only, e.g. to train a
        depth head on cached features, or to time the targets).
    transform : callable, optional
        Called on each item dict (numpy arrays) before conversion to tensors.
    mean, std : 3 floats
        Per-channel RGB normalization of images scaled to [0, 1].

    Items
    -----
    dict with ``token`` (str); ``lidar2img`` float32 (N, 4, 4) of the augmented images and LiDAR
    frame; ``bins`` int64 (N, Ho, Wo); ``fg`` bool; ``depth`` float32 metres; ``lidar_depth`` /
    ``object_lidar_depth`` float32 for those kinds; ``bev`` float32 (3, 3), the BEV transform
    (original → augmented LiDAR frame); with ``images``, ``images`` float32 (N, 3, H, W).

    Call :meth:`set_epoch` before each epoch for new draws (DataLoader workers copy the dataset
    when an epoch starts, unless ``persistent_workers=True``).
    """

    def __init__(
        self,
        source: Any,
        targets: Any,
        *,
        images: bool = True,
        transform: Callable[[dict], dict] | None = None,
        mean: Sequence[float] = (0.0, 0.0, 0.0),
        std: Sequence[float] = (1.0, 1.0, 1.0),
    ) -> None:
        from ..training import OnlineTargets

        from ..training import StoreSource

        if not isinstance(targets, OnlineTargets):
            raise ConfigError(f"OnlineTargetsDataset: targets must be an OnlineTargets, got {type(targets).__name__}")
        if images and isinstance(source, StoreSource):
            raise ConfigError("OnlineTargetsDataset: a StoreSource holds no images; pass images=False "
                              "(or a DatasetSource of the dataroot)")
        self.source = source
        self.targets = targets
        self.images = bool(images)
        self.transform = transform
        self.mean = np.asarray(mean, dtype=np.float32).reshape(3, 1, 1)
        self.std = np.asarray(std, dtype=np.float32).reshape(3, 1, 1)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Draw the augmentations of ``epoch`` from now on."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, index: int) -> dict[str, Any]:
        sample = self.source[index]
        points = self.source.points(index) if self.targets.needs_points else None
        got = self.targets(sample, index, self.epoch, points)
        t = got.targets
        item: dict[str, Any] = {
            "token": got.token,
            "lidar2img": got.lidar2img.astype(np.float32),
            "bins": t.bins.astype(np.int64),
            "fg": t.fg,
            "depth": t.depth,
            "bev": got.augmentation.bev.matrix.astype(np.float32),
        }
        for name in ("lidar_depth", "object_lidar_depth"):
            if getattr(t, name) is not None:
                item[name] = getattr(t, name)
        if self.images:
            pixels = []
            for cam, frame in zip(sample.cameras, got.augmentation.frames):
                image = read_image(cam.filename)
                if image.shape[:2] != cam.image_size:
                    raise DatasetError(f"{cam.filename}: image is {image.shape[1]}x{image.shape[0]} pixels, "
                                       f"sample {sample.token!r} says {cam.width}x{cam.height}")
                pixels.append(frame.warp(image))
            stacked = np.stack(pixels).transpose(0, 3, 1, 2).astype(np.float32) / 255.0
            item["images"] = (stacked - self.mean) / self.std
        if self.transform is not None:
            item = self.transform(item)
        return {k: (torch.from_numpy(np.ascontiguousarray(v)) if isinstance(v, np.ndarray) else v)
                for k, v in item.items()}


def collate_targets(items: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Stack items of :class:`DepthTargetsDataset` / :class:`OnlineTargetsDataset` into a batch (tensors gain a
    leading B axis; other values become lists)."""
    if not items:
        raise ConfigError("collate_targets: no items to collate")
    out: dict[str, Any] = {}
    for key in items[0]:
        values = [item[key] for item in items]
        out[key] = torch.stack(values) if isinstance(values[0], torch.Tensor) else list(values)
    return out
