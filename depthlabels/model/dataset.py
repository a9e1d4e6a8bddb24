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

from collections.abc import Sequence as SequenceABC
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch

from ..errors import ConfigError, DatasetError, StoreError
from ..frame import CameraFrame, store_camera_frame
from ._checks import pair
from ._transport import TargetsBatch, reserve_slot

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

    A DataLoader with a ``batch_size`` fetches a whole batch with one call (torch's
    ``__getitems__``): :meth:`OnlineTargets.batch <depthlabels.training.OnlineTargets.batch>`
    makes every sample's targets in one kernel call and the arrays come stacked, so
    :func:`collate_targets` has nothing left to stack. The items are the same as ``data[i]``'s.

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

    Call :meth:`set_epoch` before each epoch for new draws. The epoch lives in shared memory, so
    worker processes see it too when they persist between epochs (``persistent_workers=True``,
    which saves starting the workers every epoch).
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
        from ..training import OnlineTargets, StoreSource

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
        self._epoch = torch.zeros((), dtype=torch.int64).share_memory_()  # seen by persistent workers
        self._epoch_now = self._epoch.numpy()  # a view of it, read once a batch (~0.1 µs; the tensor ~0.4 µs)
        targets.load_kernels(np.int64)  # before a DataLoader forks its workers: they inherit them

    def __getstate__(self) -> dict[str, Any]:  # to spawned workers: the shared tensor, not a copy of the view
        state = dict(self.__dict__)
        del state["_epoch_now"]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._epoch_now = self._epoch.numpy()

    @property
    def epoch(self) -> int:
        """The epoch whose augmentations are drawn (:meth:`set_epoch`)."""
        return int(self._epoch_now)

    def set_epoch(self, epoch: int) -> None:
        """Draw the augmentations of ``epoch`` from now on (in this process and in its DataLoader workers)."""
        self._epoch.fill_(int(epoch))

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, index: int) -> dict[str, Any]:
        arrays = self._arrays([index])  # a batch of one
        item = {k: v[0] for k, v in arrays.items()}
        if self.transform is not None:
            item = self.transform(item)
        return {k: (torch.from_numpy(np.ascontiguousarray(v)) if isinstance(v, np.ndarray) else v)
                for k, v in item.items()}

    def __getitems__(self, indices: Sequence[int]) -> Sequence[dict[str, Any]]:
        """The items of a batch, made together (torch's batched fetch): a sequence of item dicts that
        also holds the stacked batch, which :func:`collate_targets` returns as it is."""
        if self.transform is not None:  # a transform of each item dict: items one by one
            return [self[i] for i in indices]
        slot = None if self.images else reserve_slot()  # a worker's batch of images goes torch's way
        return _CollatedItems(self._arrays(indices, slot), slot)

    def _arrays(self, indices: Sequence[int], slot: Any = None) -> dict[str, Any]:
        """The items of ``indices`` as stacked numpy arrays (a leading B axis) and a list of tokens.

        In a DataLoader worker, ``slot`` (a :class:`~depthlabels.model._transport.SlotBuffer`) is
        where the batch's arrays are made, so that it leaves the worker without a copy. ``bins``
        is made int64 (torch's class-index dtype) by the targets kernel itself.
        """
        indices = [int(i) for i in indices]
        samples = [self.source[i] for i in indices]
        points = [self.source.points(i) for i in indices] if self.targets.needs_points else None
        empty = np.empty if slot is None else slot.empty
        got = self.targets.batch(samples, indices, self.epoch, points, empty=empty, bins_dtype=np.int64)
        lidar2img = empty(got.lidar2img.shape, np.float32)
        lidar2img[...] = got.lidar2img
        bev = empty((len(indices), 3, 3), np.float32)
        bev[...] = got.bev
        out: dict[str, Any] = {
            "token": list(got.tokens),
            "lidar2img": lidar2img,
            "bins": got.bins,
            "fg": np.greater_equal(got.owner, 0, out=empty(got.owner.shape, np.bool_)),
            "depth": got.depth,
            "bev": bev,
        }
        if got.lidar_depth is not None:
            out["lidar_depth"] = got.lidar_depth
        if got.object_lidar_depth is not None:
            out["object_lidar_depth"] = got.object_lidar_depth
        if self.images:
            out["images"] = np.stack([self._images(s, aug) for s, aug in zip(samples, got.augmentations)])
        return out

    def _images(self, sample: Any, augmentation: Any) -> np.ndarray:
        """(N, 3, H, W) float32: the sample's camera images warped by their frames, normalised."""
        pixels = []
        for cam, frame in zip(sample.cameras, augmentation.frames):
            image = read_image(cam.filename)
            if image.shape[:2] != cam.image_size:
                raise DatasetError(f"{cam.filename}: image is {image.shape[1]}x{image.shape[0]} pixels, "
                                   f"sample {sample.token!r} says {cam.width}x{cam.height}")
            pixels.append(frame.warp(image))
        stacked = np.stack(pixels).transpose(0, 3, 1, 2).astype(np.float32) / 255.0
        return (stacked - self.mean) / self.std


class _CollatedItems(SequenceABC):
    """The item dicts of one batch made together, holding the stacked batch too.

    A sequence of item dicts, which is what torch's ``__getitems__`` returns, so any collate
    function works: each item is a dict of views into the batch's tensors, made when first asked
    for. :func:`collate_targets` takes the stacked batch as it is and never makes them. In a
    DataLoader worker the arrays may lie in a slot of the worker's shared-memory pool (``slot``),
    which the batch is then sent from without a copy.
    """

    def __init__(self, arrays: dict[str, Any], slot: Any = None) -> None:
        self.arrays = arrays  # numpy, a leading B axis
        self.slot = slot
        self._batch: dict[str, Any] | None = None
        self._items: list[dict[str, Any]] | None = None

    @property
    def batch(self) -> dict[str, Any]:
        """The stacked batch: tensors (int64 bins) and lists."""
        if self._batch is None:
            self._batch = {k: (torch.from_numpy(v) if isinstance(v, np.ndarray) else v)
                           for k, v in self.arrays.items()}
        return self._batch

    def __len__(self) -> int:
        return len(self.arrays["token"])

    def __getitem__(self, index):
        if self._items is None:
            batch = self.batch
            tensors = {k: torch.unbind(v) for k, v in batch.items() if isinstance(v, torch.Tensor)}
            self._items = [{k: (tensors[k][b] if k in tensors else v[b]) for k, v in batch.items()}
                           for b in range(len(self))]
        return self._items[index]


def collate_targets(items: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Stack items of :class:`DepthTargetsDataset` / :class:`OnlineTargetsDataset` into a batch (tensors gain a
    leading B axis; other values become lists).

    A batch :class:`OnlineTargetsDataset` made together comes back as it was made (the same
    tensors). The result is a dict that a DataLoader worker sends to the main process through a
    shared-memory slot of its own when it is small (no images), which is much cheaper than torch's
    shared memory or the worker's pipe for it (``depthlabels/model/_transport.py``).
    """
    if isinstance(items, _CollatedItems):
        return TargetsBatch(items.batch, slot=items.slot)
    if not items:
        raise ConfigError("collate_targets: no items to collate")
    out = TargetsBatch()
    for key in items[0]:
        values = [item[key] for item in items]
        out[key] = torch.stack(values) if isinstance(values[0], torch.Tensor) else list(values)
    return out
