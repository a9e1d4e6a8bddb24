"""Online depth targets for training code: a dataset source → random augmentation → targets of the augmented frame.

The cache (``depthlabels precompute``) holds targets for one fixed camera frame; training with
PETR's / BEVDet's random resize, crop, flip and rotation (and BEV rotation, scale and flip) needs
targets of the frame each sample was actually augmented to. They are cheap to make (object
targets at stride 16 for 6 cameras take ~0.03 ms a sample, ~0.1 ms with the draws when a batch is
made at once), so this module makes them online:

* a source: :class:`DatasetSource` — a dataset's samples through the data readers (nuScenes tables
  or an mmdet3d / BEVDet / PETR info pkl), held in memory as
  :class:`~depthlabels.data.SampleInfo` (cameras, GT boxes, LiDAR file); or :class:`StoreSource` —
  a format-2 target store's per-sample geometry and projected LiDAR points with their boxes
  (objects, ``lidar`` and ``object-lidar`` targets; no tables needed);
* :class:`OnlineTargets` — draws the augmentation of (seed, epoch, sample) (an
  :class:`~depthlabels.augment.ImageAugConfig` per camera frame, a
  :class:`~depthlabels.augment.BEVAugConfig` for the LiDAR frame) and makes the targets:
  exactly ``object_depth_targets`` on the augmented boxes, ``lidar2img`` and points; one sample a
  call, or a batch (:meth:`OnlineTargets.batch`, two kernel calls for all its samples, each
  sample's result the same as its own call's);
* :class:`DepthTargetsTransform` — the same as an mmdet3d pipeline step: a plain callable on a
  results dict, placed after the image augmentation, that adds the targets. It registers itself
  with mmdet3d's ``TRANSFORMS`` (or mmdet's ``PIPELINES``) registry when those import, and never
  needs them.

The torch ``Dataset`` over these is :class:`depthlabels.model.OnlineTargetsDataset`. docs/training.md
has recipes.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import logging
import weakref
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from .augment import BEVAugConfig, BEVTransform, ImageAugConfig, sample_rng
from .config import DepthConfig
from .errors import ConfigError, DatasetError
from .frame import CameraFrame
from .targets import DepthTargets, object_depth_targets, parse_targets

__all__ = ["DatasetSource", "StoreSource", "Augmentation", "AugmentedSample", "AugmentedBatch", "OnlineTargets",
           "DepthTargetsTransform"]

log = logging.getLogger(__name__)

_IDENTITY = BEVTransform()


# -- the source ---------------------------------------------------------------------------------------
class DatasetSource:
    """A dataset's samples, read once through the data readers and held in memory.

    Build it with :meth:`from_tables` (a nuScenes-format dataroot) or :meth:`from_info` (an info
    pkl); ``source[i]`` is the i-th :class:`~depthlabels.data.SampleInfo` and
    :meth:`points` reads its LiDAR sweep.

    Parameters
    ----------
    samples : sequence of SampleInfo
    where : str
        What the samples came from, for messages.
    """

    def __init__(self, samples: Sequence[Any], where: str = "samples") -> None:
        self.samples = list(samples)
        self.where = where

    @classmethod
    def from_tables(cls, dataroot: str | Path, version: str, split: Any = None, **reader_options: Any) -> DatasetSource:
        """Every sample of ``split`` of a nuScenes-format dataroot (``data.iter_samples``; its options pass on)."""
        from .data.nuscenes import NuScenesTables
        from .data.samples import iter_samples

        tables = NuScenesTables(dataroot, version)
        return cls(list(iter_samples(tables, split, **reader_options)), where=f"{tables.table_root}")

    @classmethod
    def from_info(cls, info: str | Path, data_root: str | Path | None = None, **reader_options: Any) -> DatasetSource:
        """Every sample of an info pkl (``data.mmdet3d.load_info_pkl``; its options pass on)."""
        from .data.mmdet3d import load_info_pkl

        return cls(load_info_pkl(info, data_root=data_root, **reader_options), where=str(info))

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> Any:
        return self.samples[index]

    def points(self, index: int) -> np.ndarray:
        """(P, 5) float32 LiDAR points of sample ``index`` (LiDAR frame, metres); DatasetError when unreadable."""
        from .data.points import load_points

        sample = self.samples[index]
        if not sample.lidar.filename:
            raise DatasetError(f"{self.where}: sample {sample.token!r} has no LiDAR file")
        return load_points(sample.lidar.filename)


class StoreSource:
    """The samples of a target store (format 2) through their stored geometry: no tables needed.

    ``source[i]`` is ``store.geometry(i)`` (:class:`~depthlabels.store.SampleGeometry`: source-frame
    ``lidar2img``, image sizes, GT boxes and their filter fields), for the store's done samples in
    store order. :meth:`points` gives the sample's LiDAR points as the store keeps them, projected
    into the source images, each with the row of the 3D box that contains it (a store made with
    ``--targets lidar`` or ``object-lidar``): enough for the ``lidar`` and ``object-lidar``
    targets of any image and BEV augmentation. Images are not in the store (use
    :class:`DatasetSource` for images).

    Parameters
    ----------
    store : str, Path or TargetStore
    """

    def __init__(self, store: Any) -> None:
        from .store import TargetStore, open_targets

        self.store = store if isinstance(store, TargetStore) else open_targets(store)
        self.indices = np.flatnonzero(self.store.done)
        self.where = str(self.store.path)

    def __len__(self) -> int:
        return int(self.indices.size)

    def __getitem__(self, index: int) -> Any:
        return self.store.geometry(int(self.indices[index]))

    def points(self, index: int) -> dict[str, np.ndarray]:
        """The sample's projected LiDAR points, ``TargetStore.lidar_points``: ``uv`` (P, 2) source
        pixels, ``depth`` (P,) m, ``camera`` (P,), ``counts`` (C,), ``box`` (P,) (-1 = in no box; absent
        in stores made before the ``points_box`` array); ConfigError when the store has none."""
        if not self.store.spec.has_points:
            raise ConfigError(f"{self.where}: the store holds no LiDAR points, so it cannot make the lidar targets "
                              "(precompute it with --targets objects,lidar, or use a DatasetSource)")
        return self.store.lidar_points(int(self.indices[index]))


# -- one sample's augmentation and targets ------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Augmentation:
    """What was drawn for one sample: each camera's frame and the BEV transform.

    Attributes
    ----------
    frames : tuple of CameraFrame
        One per camera, source image → network input.
    bev : BEVTransform
        Original LiDAR frame → augmented LiDAR frame.
    """

    frames: tuple[CameraFrame, ...]
    bev: BEVTransform = BEVTransform()

    def lidar2img(self, lidar2img: np.ndarray) -> np.ndarray:
        """(M, 4, 4) source-frame camera matrices → those of the augmented images and LiDAR frame:
        ``A4_m @ lidar2img_m @ inv(B4)`` (the numbers :class:`OnlineTargets` makes its targets with)."""
        cams = np.asarray(lidar2img, dtype=np.float64)
        if cams.shape != (len(self.frames), 4, 4):
            raise ConfigError(f"lidar2img: expected ({len(self.frames)}, 4, 4) for {len(self.frames)} camera "
                              f"frames, got {cams.shape}")
        cams_out, _, _ = _augment_batch([self], cams[None], np.zeros((0, 7)), np.zeros(2, np.int64))
        return cams_out[0]


def _augment_batch(augmentations: Sequence[Augmentation], src_cams: np.ndarray, boxes: np.ndarray,
                   box_start: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(B, M, 4, 4) augmented ``lidar2img``, (sum N, 7) BEV-moved boxes and (B, 3, 3) BEV matrices of a
    batch, in one kernel call, which makes the frames' matrices from their parameters too.

    ``src_cams`` (B, M, 4, 4) float64 source frame; ``boxes`` (sum N, 7) float64, sample b's rows
    ``box_start[b]:box_start[b + 1]``. A sample without BEV augmentation keeps its boxes and gets
    ``A4 @ lidar2img`` only.
    """
    count, cams = src_cams.shape[:2]
    rows: list[tuple[float, ...]] = []
    frame_of: list[int] = []
    for aug in augmentations:
        frames = aug.frames
        if len(frames) != cams:
            raise ConfigError(f"augmentation: {len(frames)} camera frames for {cams} cameras")
        first = frames[0] if frames else None
        if all(f is first for f in frames):  # PETR: one frame for every camera, one row
            frame_of += [len(rows)] * cams
            rows.append(_frame_row(first))
        else:
            frame_of += range(len(rows), len(rows) + cams)
            rows += [_frame_row(f) for f in frames]
    transforms = np.array([(t.rotate_deg, t.scale, t.flip_dx, t.flip_dy) for t in (a.bev for a in augmentations)],
                          np.float64).reshape(count, 4)
    return _augment_rows(np.array(rows, np.float64).reshape(-1, 7), np.array(frame_of, np.int64).reshape(count, cams),
                         transforms, src_cams, boxes, box_start)


@functools.lru_cache(maxsize=None)
def _online_kernels() -> Any:
    """``_kernels.online`` (numba), imported on first use and then looked up for free (a batch's hot path)."""
    from ._kernels import online

    return online


def _augment_rows(rows: np.ndarray, frame_of: np.ndarray, transforms: np.ndarray, src_cams: np.ndarray,
                  boxes: np.ndarray, box_start: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_augment_batch` of augmentations given as the kernel's arrays: frame rows (F, 7)
    (``_frame_row``), ``frame_of`` (B, M) int64, BEV ``transforms`` (B, 4) float64."""
    cams_out = np.empty_like(src_cams)
    boxes_out = np.empty_like(boxes)
    bev_out = np.empty((src_cams.shape[0], 3, 3))
    _online_kernels().augment_kernel(src_cams, rows, frame_of, transforms, box_start, boxes, cams_out, boxes_out,
                                     bev_out)
    return cams_out, boxes_out, bev_out


def _frame_row(frame: CameraFrame | None) -> tuple[float, ...]:
    """A camera frame's parameters as ``_kernels.online.image_matrix`` reads them."""
    if frame is None:
        return (1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0)
    crop, size = frame.crop, frame.size
    return (frame.resize, float(crop[0]), float(crop[1]), 1.0 if frame.flip else 0.0, frame.rotate_deg,
            float(size[1]), float(size[0]))


class _DrawnAugmentations:
    """What a batch's :class:`Augmentation` objects are drawn from, for when they are first read.

    The batch's kernel drew their parameters (``_kernels.online.draw_kernel``: the numbers of
    :meth:`OnlineTargets.augmentation`); :meth:`draw` draws the objects again in Python, for a
    caller that reads them (image warps, LiDAR points), which a batch of targets alone never
    does. It keeps the policies and seed the batch was made with, whatever happens to its
    ``OnlineTargets`` afterwards.
    """

    def __init__(self, seed: int, image_aug: ImageAugConfig, bev_aug: BEVAugConfig | None,
                 sizes: Sequence[tuple[tuple[int, int], ...]], indices: Sequence[int], epoch: int) -> None:
        self.seed, self.image_aug, self.bev_aug = seed, image_aug, bev_aug
        self.sizes, self.indices, self.epoch = sizes, indices, epoch

    def draw(self) -> tuple[Augmentation, ...]:
        return tuple(_draw(self.image_aug, self.bev_aug, None, self.seed, True, s, i, self.epoch)
                     for s, i in zip(self.sizes, self.indices))


def _draw(image_aug: ImageAugConfig | None, bev_aug: BEVAugConfig | None, image_size: tuple[int, int] | None,
          seed: int, train: bool, sizes: Sequence[tuple[int, int]], index: int, epoch: int) -> Augmentation:
    """One sample's augmentation under these policies (``OnlineTargets``' fields), from (seed, epoch,
    index)'s stream in train mode: the image policy's draws, then the BEV policy's."""
    rng = sample_rng(seed, index, epoch) if train else None
    if image_aug is not None:
        frames = image_aug.sample_cameras(sizes, rng, train=train)
    elif image_size is not None:
        frames = [CameraFrame.fit(s, image_size) for s in sizes]
    else:
        frames = [CameraFrame.identity(s) for s in sizes]
    bev = bev_aug.sample(rng, train=True) if (bev_aug is not None and train) else _IDENTITY
    return Augmentation(tuple(frames), bev)


@dataclasses.dataclass(frozen=True, eq=False)
class AugmentedSample:
    """One sample after augmentation, with its targets.

    Attributes
    ----------
    token : str
    augmentation : Augmentation
    lidar2img : ndarray of shape (M, 4, 4), float64
        Camera matrices of the augmented images, for the augmented LiDAR frame.
    boxes : ndarray of shape (N, 7), float64
        GT boxes in the augmented LiDAR frame (BEV-transformed), ``[x, y, z, l, w, h, yaw]``.
    image_size : (int, int)
        (H, W) of every augmented image.
    targets : DepthTargets
        Targets of the augmented frame; ``targets.valid`` / ``boxes2d`` index ``boxes``.
    points : ndarray of shape (P, C) or None
        LiDAR points in the augmented frame (float64), when the targets needed them.
    """

    token: str
    augmentation: Augmentation
    lidar2img: np.ndarray
    boxes: np.ndarray
    image_size: tuple[int, int]
    targets: DepthTargets
    points: np.ndarray | None = None


@dataclasses.dataclass(frozen=True, eq=False)
class AugmentedBatch:
    """B samples after augmentation, with their targets stacked: what :meth:`OnlineTargets.batch` makes.

    ``batch[b]`` is sample b's :class:`AugmentedSample` (views into these arrays), the same as
    ``OnlineTargets(...)(sample, index, epoch)`` gives.

    Attributes
    ----------
    tokens : tuple of str
    augmentations : tuple of Augmentation
    lidar2img : ndarray of shape (B, M, 4, 4), float64
        Camera matrices of the augmented images, for the augmented LiDAR frames.
    boxes : ndarray of shape (sum N, 7), float64
        GT boxes of every sample in its augmented LiDAR frame, sample b's rows
        ``box_start[b]:box_start[b + 1]``.
    box_start : ndarray of shape (B + 1,), int64
    image_size : (int, int)
        (H, W) of every augmented image.
    depth, bins, owner : ndarray of shape (B, M, H_out, W_out)
        The object targets (:class:`~depthlabels.targets.DepthTargets`), float32 / uint8 / int32.
    lidar_depth, object_lidar_depth : ndarray of shape (B, M, H_out, W_out), float32, or None
    config : DepthConfig
    """

    tokens: tuple[str, ...]
    _augmentations: tuple[Augmentation, ...] | _DrawnAugmentations  # made when first read (``augmentations``)
    lidar2img: np.ndarray
    boxes: np.ndarray
    box_start: np.ndarray
    image_size: tuple[int, int]
    depth: np.ndarray
    bins: np.ndarray
    owner: np.ndarray
    config: DepthConfig
    lidar_depth: np.ndarray | None = None
    object_lidar_depth: np.ndarray | None = None
    _boxes2d: np.ndarray | None = None  # (M · sum N · 4,), sample b's block from 4 · M · box_start[b]
    _valid: np.ndarray | None = None  # (M · sum N,)
    _box_depth: np.ndarray | None = None  # (M · sum N,)
    _points: tuple[np.ndarray | None, ...] = ()
    bev: np.ndarray | None = None  # (B, 3, 3) float64: each sample's ``augmentations[b].bev.matrix``

    def __len__(self) -> int:
        return len(self.tokens)

    @functools.cached_property
    def augmentations(self) -> tuple[Augmentation, ...]:
        """Each sample's :class:`Augmentation` (drawn again in Python, the first time, when the
        batch's kernel drew them)."""
        made = self._augmentations
        return made if isinstance(made, tuple) else made.draw()

    @functools.cached_property
    def fg(self) -> np.ndarray:
        """(B, M, H_out, W_out) bool: cells owned by a box."""
        return self.owner >= 0

    def __getitem__(self, b: int) -> AugmentedSample:
        lo, hi = int(self.box_start[b]), int(self.box_start[b + 1])
        cams = self.lidar2img.shape[1]
        at, n = cams * lo, hi - lo
        per_box = slice(at, at + cams * n)
        targets = DepthTargets(
            depth=self.depth[b], bins=self.bins[b], owner=self.owner[b],
            boxes2d=self._boxes2d[4 * at:4 * (at + cams * n)].reshape(cams, n, 4),
            valid=self._valid[per_box].reshape(cams, n), box_depth=self._box_depth[per_box].reshape(cams, n),
            config=self.config,
            lidar_depth=None if self.lidar_depth is None else self.lidar_depth[b],
            object_lidar_depth=None if self.object_lidar_depth is None else self.object_lidar_depth[b])
        return AugmentedSample(self.tokens[b], self.augmentations[b], self.lidar2img[b], self.boxes[lo:hi],
                               self.image_size, targets, self._points[b] if self._points else None)


@dataclasses.dataclass(frozen=True, eq=False)
class _SampleArrays:
    """What the targets read of a sample, parsed and checked once (the sample's arrays do not change)."""

    lidar2img: np.ndarray  # (M, 4, 4) float64 source frame
    image_sizes: tuple[tuple[int, int], ...]
    size_array: np.ndarray  # (M, 2) int64: image_sizes
    boxes: np.ndarray  # (N, 7) float64
    keep: np.ndarray  # (N,) bool: the config's class, visibility and point filters
    names: np.ndarray  # (N,) detection names
    num_points: np.ndarray | None  # (N,), None when unknown
    visibility: np.ndarray  # (N,)

    @classmethod
    def of(cls, sample: Any, config: DepthConfig) -> _SampleArrays:
        """From a reader's SampleInfo or a store's SampleGeometry (``TargetStore.geometry``), with
        ``object_depth_targets``' checks (``parse_boxes``, ``parse_lidar2img``, ``select_boxes``)."""
        from ._parse import parse_boxes, parse_lidar2img
        from .boxes import select_boxes

        gt = getattr(sample, "gt", sample)  # SampleGeometry carries the box arrays itself
        known = bool(np.all(gt.num_lidar_pts >= 0) and np.all(gt.num_radar_pts >= 0))
        if hasattr(sample, "cameras"):
            sizes, names = tuple(c.image_size for c in sample.cameras), gt.detection_name
        else:
            sizes, names = tuple((int(h), int(w)) for h, w in sample.image_sizes), gt.names
        boxes = parse_boxes(gt.boxes, allow_nonfinite=True)
        num_points = gt.num_points if known else None
        keep = select_boxes(config, len(boxes), labels=names, num_points=num_points, visibility=gt.visibility)
        return cls(parse_lidar2img(sample.lidar2img), sizes, np.array(sizes, np.int64).reshape(-1, 2), boxes, keep,
                   names, num_points, gt.visibility)


class OnlineTargets:
    """Draw a sample's augmentation and make its targets for the augmented frame.

    ``online(sample, index, epoch)`` makes one sample, :meth:`batch` many at once (one kernel call
    for all of them: what a DataLoader's batch should use); a sample's result is the same either
    way, whatever else is in its batch.

    Parameters
    ----------
    config : DepthConfig
        Grid, discretization and box filters of the targets.
    image_aug : ImageAugConfig, optional
        Random image policy (PETR, BEVDet...). None: every camera goes to ``image_size`` with
        PETR's test-time resize + crop (``CameraFrame.fit``), or stays as it is without
        ``image_size``.
    bev_aug : BEVAugConfig, optional
        Random BEV policy; None: no BEV augmentation.
    image_size : (H, W), optional
        Network input without ``image_aug`` (with it, ``image_aug.final_dim`` is the size).
    targets : iterable of str
        ``objects`` (always), ``lidar``, ``object-lidar``; the latter two need points.
    seed : int
        Seed of every sample's stream (:func:`~depthlabels.augment.sample_rng` of (seed, epoch, index)).
    train : bool
        Random draws (True) or the policies' test mode (False: deterministic, no BEV augmentation).
    """

    def __init__(
        self,
        config: DepthConfig | None = None,
        image_aug: ImageAugConfig | None = None,
        bev_aug: BEVAugConfig | None = None,
        *,
        image_size: Sequence[int] | None = None,
        targets: Iterable[str] | str = ("objects",),
        seed: int = 0,
        train: bool = True,
    ) -> None:
        from ._parse import parse_image_size

        self.config = config if config is not None else DepthConfig()
        if not isinstance(self.config, DepthConfig):
            raise ConfigError(f"OnlineTargets: config must be a DepthConfig, got {type(self.config).__name__}")
        if image_aug is not None and not isinstance(image_aug, ImageAugConfig):
            raise ConfigError(f"OnlineTargets: image_aug must be an ImageAugConfig, got {type(image_aug).__name__}")
        if bev_aug is not None and not isinstance(bev_aug, BEVAugConfig):
            raise ConfigError(f"OnlineTargets: bev_aug must be a BEVAugConfig, got {type(bev_aug).__name__}")
        if image_aug is not None and image_size is not None and parse_image_size(image_size) != image_aug.final_dim:
            raise ConfigError(f"OnlineTargets: image_size {tuple(image_size)} differs from image_aug.final_dim "
                              f"{image_aug.final_dim}; give one of them")
        self.image_aug = image_aug
        self.bev_aug = bev_aug
        self.image_size = None if image_size is None else parse_image_size(image_size)
        self.targets = parse_targets(targets)
        self.seed = int(seed)
        self.train = bool(train)
        self._arrays: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

    def __getstate__(self) -> dict[str, Any]:  # to worker processes: without the per-sample cache
        state = dict(self.__dict__)
        state["_arrays"] = None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._arrays = weakref.WeakKeyDictionary()

    def _sample_arrays(self, sample: Any) -> _SampleArrays:
        try:
            return self._arrays[sample]
        except KeyError:
            arrays = self._arrays[sample] = _SampleArrays.of(sample, self.config)
            return arrays
        except TypeError:  # a sample that cannot be weakly referenced: gather every time
            return _SampleArrays.of(sample, self.config)

    @property
    def needs_points(self) -> bool:
        """Whether the targets include LiDAR kinds (callers then pass the sample's points)."""
        return self.targets != ("objects",)

    def augmentation(self, sample: Any, index: int, epoch: int = 0) -> Augmentation:
        """The augmentation of sample ``index`` in ``epoch``: the same on every call and in every process."""
        return self._draw(self._sample_arrays(sample).image_sizes, index, epoch)

    def _draw(self, sizes: Sequence[tuple[int, int]], index: int, epoch: int) -> Augmentation:
        return _draw(self.image_aug, self.bev_aug, self.image_size, self.seed, self.train, sizes, index, epoch)

    def _draw_in_kernel(self, arrays: Sequence[_SampleArrays], indices: Sequence[int],
                        epoch: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The batch's augmentations as ``augment_kernel``'s arrays (frame rows, ``frame_of``, BEV
        transforms), drawn by ``draw_kernel``: the numbers :meth:`_draw` gives, for train mode with
        an image policy. None where :meth:`_draw` must run instead (other modes; an index, epoch or
        seed ``sample_rng`` refuses; a resize that leaves no pixels), which also raises its errors."""
        if not self.train or self.image_aug is None or not indices:
            return None
        if not (0 <= self.seed < 2**64 and 0 <= epoch < 2**32 and 0 <= min(indices) and max(indices) < 2**32):
            return None
        count, cams = len(arrays), arrays[0].lidar2img.shape[0]
        if not cams:  # no frame to take the size from (the Python path's (1, 1))
            return None
        image, bev = _policy_arrays(self.image_aug, self.bev_aug)
        rows = np.empty((count * cams, 7))
        frame_of = np.empty((count, cams), np.int64)
        transforms = np.empty((count, 4))
        ok = np.empty(count, np.bool_)
        used = _online_kernels().draw_kernel(
            np.uint64(self.seed), np.uint64(epoch), np.array(indices, np.uint64),
            np.concatenate([a.size_array for a in arrays]).reshape(count, cams, 2), image, bev, rows, frame_of,
            transforms, ok)
        if not ok.all():
            return None
        return rows[:used], frame_of, transforms

    def __call__(self, sample: Any, index: int, epoch: int = 0, points: np.ndarray | None = None) -> AugmentedSample:
        """The augmented sample ``index`` (a :class:`~depthlabels.data.SampleInfo`) with its targets.

        Parameters
        ----------
        sample : SampleInfo
        index : int
            The sample's index in its source (with ``epoch``, it picks the random stream).
        epoch : int
        points : ndarray of shape (P, 3+) or dict, optional
            The sample's LiDAR points (LiDAR frame, metres), for the ``lidar`` / ``object-lidar``
            targets; or the points projected into the source images as :meth:`StoreSource.points`
            gives them (``uv`` (P, 2) pixels, ``depth`` (P,) m, ``camera`` (P,), and for
            ``object-lidar`` ``box`` (P,), the row of the sample's boxes containing the point):
            each camera frame's matrix moves ``uv`` to the augmented pixels and
            :func:`~depthlabels.raster.projected_lidar_depth_map` /
            :func:`~depthlabels.raster.projected_object_lidar_depth` make the maps.
        """
        return self.batch([sample], [index], epoch, None if points is None else [points])[0]

    def load_kernels(self, bins_dtype: Any = None) -> None:
        """Load (compile, or read from numba's cache) the kernels :meth:`batch` calls, now.

        Call it before starting worker processes by fork (``OnlineTargetsDataset`` does): they then
        inherit the loaded kernels instead of each loading them (~1-2 s) on its first batch.
        ``bins_dtype``: the one :meth:`batch` will be asked for (default the config's).
        """
        src = np.zeros((1, 1, 4, 4))
        src[0, 0] = np.eye(4)
        box_start = np.zeros(2, np.int64)
        lidar2img, boxes, _ = _augment_batch([Augmentation((CameraFrame.identity((16, 16)),))], src,
                                             np.zeros((0, 7)), box_start)
        if self.config.rule != "devkit":
            _object_targets(boxes, box_start, np.zeros(0, np.bool_), lidar2img, (16, 16), self.config,
                            bins_dtype=bins_dtype)
        if self.train and self.image_aug is not None:
            image, bev = _policy_arrays(self.image_aug, self.bev_aug)
            _online_kernels().draw_kernel(np.uint64(0), np.uint64(0), np.zeros(1, np.uint64),
                                          np.full((1, 1, 2), 16, np.int64), image, bev, np.empty((1, 7)),
                                          np.empty((1, 1), np.int64), np.empty((1, 4)), np.empty(1, np.bool_))

    def batch(self, samples: Sequence[Any], indices: Sequence[int], epoch: int = 0,
              points: Sequence[Any] | None = None, *, empty: Callable[..., np.ndarray] = np.empty,
              bins_dtype: Any = None) -> AugmentedBatch:
        """Samples ``indices`` (their ``samples``) augmented, with their targets, made together.

        Sample b's augmentation is drawn from (seed, epoch, ``indices[b]``) and its targets made by
        the same code as a call of one sample, so ``batch(...)[b]`` equals ``self(samples[b],
        indices[b], epoch)`` whatever else is in the batch. The samples must have the same number
        of cameras, and the same image size after the augmentation (to stack).

        Parameters
        ----------
        samples : sequence of SampleInfo (or SampleGeometry)
        indices : sequence of int
            Each sample's index in its source.
        epoch : int
        points : sequence, optional
            Each sample's points, as :meth:`__call__` takes them (needed for the LiDAR kinds).
        empty : callable, optional
            ``empty(shape, dtype)`` → an uninitialised array, for the (B, M, H_out, W_out) float32
            depth maps of the fused kernel (rules exact / corners / crossdtr): a DataLoader worker
            makes them in the shared memory its batch leaves through. Default ``np.empty``.
        bins_dtype : numpy integer dtype, optional
            The dtype of ``bins`` (default ``config.bins_dtype``); torch's int64 for a training
            batch saves widening the bins afterwards. ``empty`` makes them too (rules exact / corners /
            crossdtr).
        """
        samples, indices = list(samples), [int(i) for i in indices]
        if not samples or len(samples) != len(indices):
            raise ConfigError(f"OnlineTargets.batch: expected one index per sample and at least one sample, got "
                              f"{len(samples)} samples and {len(indices)} indices")
        if self.needs_points and (points is None or len(points) != len(samples)):
            raise ConfigError(f"OnlineTargets: targets {self.targets} need the sample's LiDAR points (points=)")
        arrays = [self._sample_arrays(s) for s in samples]
        cams = {a.lidar2img.shape[0] for a in arrays}
        if len(cams) > 1:
            raise DatasetError(f"samples {[s.token for s in samples]}: different numbers of cameras {sorted(cams)} "
                               "in one batch")
        (cams,) = cams
        box_start = np.array(list(itertools.accumulate((a.boxes.shape[0] for a in arrays), initial=0)), np.int64)
        boxes = np.concatenate([a.boxes for a in arrays])
        src_cams = np.concatenate([a.lidar2img for a in arrays]).reshape(len(arrays), cams, 4, 4)
        drawn = self._draw_in_kernel(arrays, indices, epoch)
        if drawn is not None:  # train mode with an image policy: the draws too in a kernel
            augs: tuple[Augmentation, ...] | _DrawnAugmentations = _DrawnAugmentations(
                self.seed, self.image_aug, self.bev_aug, [a.image_sizes for a in arrays], indices, epoch)
            size = self.image_aug.final_dim
            lidar2img, boxes, bev = _augment_rows(*drawn, src_cams, boxes, box_start)
        else:
            augs = tuple(self._draw(a.image_sizes, i, epoch) for a, i in zip(arrays, indices))
            size = _output_size(samples, augs)
            lidar2img, boxes, bev = _augment_batch(augs, src_cams, boxes, box_start)

        config = self.config
        if config.rule == "devkit":  # shapely: object_depth_targets' composed path, one sample at a time
            per_sample = [object_depth_targets(boxes[box_start[b]:box_start[b + 1]], lidar2img[b], size, config,
                                               labels=a.names, num_points=a.num_points, visibility=a.visibility)
                          for b, a in enumerate(arrays)]
            depth, bins, owner = (np.stack([getattr(t, k) for t in per_sample]) for k in ("depth", "bins", "owner"))
            if bins_dtype is not None:
                bins = bins.astype(bins_dtype, copy=False)
            uv, valid, box_depth = (np.concatenate([getattr(t, k).ravel() for t in per_sample])
                                    for k in ("boxes2d", "valid", "box_depth"))
        else:
            keep = np.concatenate([a.keep for a in arrays])
            uv, valid, box_depth, depth, owner, bins = _object_targets(boxes, box_start, keep, lidar2img, size, config,
                                                                       empty, bins_dtype)
        maps = depth.shape
        lidar = obj_lidar = None
        moved: list[np.ndarray | None] = []
        if self.needs_points:
            out_shape = config.output_shape(size)
            drawn_augs = augs if isinstance(augs, tuple) else augs.draw()
            lidar = np.zeros(maps, np.float32) if "lidar" in self.targets else None
            obj_lidar = np.zeros(maps, np.float32) if "object-lidar" in self.targets else None
            for b, (sample, aug, pts) in enumerate(zip(samples, drawn_augs, points)):
                moved.append(self._lidar_targets(sample, aug, pts, lidar2img[b], boxes[box_start[b]:box_start[b + 1]],
                                                 depth[b], owner[b], size, out_shape,
                                                 None if lidar is None else lidar[b],
                                                 None if obj_lidar is None else obj_lidar[b]))
        return AugmentedBatch(tuple(s.token for s in samples), augs, lidar2img, boxes, box_start, size,
                              depth, bins, owner, config, lidar, obj_lidar, uv, valid, box_depth, tuple(moved), bev)

    def _lidar_targets(self, sample: Any, aug: Augmentation, points: Any, lidar2img: np.ndarray, boxes: np.ndarray,
                       depth: np.ndarray, owner: np.ndarray, size: tuple[int, int], out_shape: tuple,
                       lidar_out: np.ndarray | None, object_lidar_out: np.ndarray | None) -> np.ndarray | None:
        """One sample's LiDAR kinds into ``lidar_out`` / ``object_lidar_out`` (M, H_out, W_out); the
        points moved to the augmented LiDAR frame (None for projected points)."""
        from .raster import lidar_depth_map, object_lidar_depth

        config = self.config
        if points is None:
            raise ConfigError(f"OnlineTargets: targets {self.targets} need the sample's LiDAR points (points=)")
        if isinstance(points, Mapping):
            if object_lidar_out is not None and "box" not in points:
                raise ConfigError(f"sample {sample.token!r}: the object-lidar target needs the 3D box of each "
                                  "projected point ('box'), which stores made before the points_box array lack: "
                                  "rebuild the store with precompute --targets objects,object-lidar --overwrite")
            lidar, object_lidar = _projected_lidar_maps(points, aug.frames, size, config, self.targets, depth, owner)
            if lidar_out is not None:
                lidar_out[:] = lidar
            if object_lidar_out is not None:
                object_lidar_out[:] = object_lidar
            return None
        moved = np.asarray(points, dtype=np.float64) if aug.bev == _IDENTITY else aug.bev.apply_points(points)
        if lidar_out is not None:
            lidar_out[:] = lidar_depth_map(moved, lidar2img, size, out_shape, config.depth_min, config.depth_max)
        if object_lidar_out is not None:
            object_lidar_out[:] = object_lidar_depth(depth, owner, moved, boxes, lidar2img, size, out_shape,
                                                     config.depth_min, config.depth_max)
        return moved


def _object_targets(boxes: np.ndarray, box_start: np.ndarray, keep: np.ndarray, lidar2img: np.ndarray,
                    size: tuple[int, int], config: DepthConfig,
                    empty: Callable[..., np.ndarray] = np.empty, bins_dtype: Any = None) -> tuple[np.ndarray, ...]:
    """A batch's object targets in one kernel call (rules exact / corners / crossdtr): each sample's
    are ``object_depth_targets``' fused path on its rows of ``boxes`` / ``keep`` and its ``lidar2img``.

    Returns (uv, valid, box_depth) flat (sample b's block from ``M · box_start[b]``, read as
    (M, N_b, 4) / (M, N_b)) and the (B, M, H_out, W_out) depth, owner and bins (``bins_dtype``, default the
    config's); ``empty`` makes the depth maps, and the bins when ``bins_dtype`` is given.
    """
    count, cams = lidar2img.shape[:2]
    total = int(box_start[-1])
    (out_h, out_w), scalars, consts = _kernel_constants(config, size)
    maps = (count, cams, out_h, out_w)
    depth, owner = empty(maps, np.float32), np.empty(maps, np.int32)
    bins = np.empty(maps, config.bins_dtype) if bins_dtype is None else empty(maps, bins_dtype)
    uv, valid, box_depth = np.empty(cams * total * 4), np.empty(cams * total, np.bool_), np.empty(cams * total)
    _online_kernels().batch_targets_kernel(boxes, box_start, keep, lidar2img, *scalars, consts, config.num_bins,
                                           uv, valid, box_depth, depth, owner, bins)
    return uv, valid, box_depth, depth, owner, bins


@functools.lru_cache(maxsize=64)
def _kernel_constants(config: DepthConfig, size: tuple[int, int]) -> tuple[tuple[int, int], tuple, np.ndarray]:
    """``batch_targets_kernel``'s fixed arguments for a config and image size (H, W): the output
    (H_out, W_out), the scalars from ``width`` to ``mode`` in its order, discretize's constants.
    Memoised: a batch's hot path (DepthConfig is frozen and hashable)."""
    from ._kernels.constants import MODE_CODE, PIXEL_CODE, RULE_CODE
    from .targets import _discretize_constants

    out_h, out_w, cell_h, cell_w = config.output_shape(size)
    scalars = (float(size[1]), float(size[0]), RULE_CODE[config.rule], config.z_near, config.depth_filter,
               config.depth_min, config.depth_max, PIXEL_CODE[config.pixel], float(cell_h), float(cell_w),
               MODE_CODE[config.mode])
    return (out_h, out_w), scalars, _discretize_constants(config)


@functools.lru_cache(maxsize=16)
def _policy_arrays(image_aug: ImageAugConfig, bev_aug: BEVAugConfig | None) -> tuple[np.ndarray, np.ndarray]:
    """``_kernels.online.draw_kernel``'s (11,) image and (7,) BEV parameter arrays of two policies
    (memoised: the configs are frozen and hashable, and a batch's hot path asks for them)."""
    image = np.array([*image_aug.final_dim, *image_aug.resize_lim, *image_aug.bot_pct_lim, *image_aug.rot_lim,
                      image_aug.rand_flip, image_aug.resize_mode == "offset", image_aug.per_camera], np.float64)
    if bev_aug is None:
        bev = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0])
    else:
        bev = np.array([*bev_aug.rot_lim, *bev_aug.scale_lim, bev_aug.flip_dx_ratio, bev_aug.flip_dy_ratio, 1.0])
    return image, bev


def _output_size(samples: Sequence[Any], augs: Sequence[Augmentation]) -> tuple[int, int]:
    """The one (H, W) of every augmented image of the samples; DatasetError naming them when sizes differ."""
    sizes = {f.size for aug in augs for f in aug.frames}
    if len(sizes) > 1:
        for sample, aug in zip(samples, augs):
            own = {f.size for f in aug.frames}
            if len(own) > 1:
                raise DatasetError(f"sample {sample.token!r}: cameras of different sizes {sorted(own)} after the "
                                   "augmentation; give an image policy or image_size to bring them to one")
        raise DatasetError(f"samples {[s.token for s in samples]}: images of different sizes {sorted(sizes)} after "
                           "the augmentation in one batch; give an image policy or image_size to bring them to one")
    return sizes.pop() if sizes else (1, 1)


def _projected_lidar_maps(points: Mapping[str, np.ndarray], frames: Sequence[CameraFrame], size: tuple[int, int],
                         config: DepthConfig, kinds: Sequence[str], depth: np.ndarray,
                         owner: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The ``lidar`` and ``object-lidar`` maps (M, H_out, W_out) float32 of ``kinds`` (None for a kind not
    asked for) made from source-pixel points moved by each camera's frame; ``object-lidar`` fills the
    object ``depth`` / ``owner`` maps (M, H_out, W_out) of the augmented frame with each point's ``box``.

    A BEV augmentation moves the points, boxes and ``lidar2img`` together, so it leaves their pixels
    and box memberships as they are; only the image augmentation (``frame.matrix``, source →
    augmented pixels) applies. Depth is camera z, which an image augmentation does not change.
    """
    from .raster import projected_lidar_depth_map, projected_object_lidar_depth

    missing = sorted({"uv", "depth", "camera"} - set(points))
    if missing:
        raise ConfigError(f"points: projected points need 'uv', 'depth' and 'camera'; missing {missing}")
    uv = np.asarray(points["uv"], dtype=np.float64)
    camera = np.asarray(points["camera"], dtype=np.int64)
    if uv.ndim != 2 or uv.shape[1] != 2 or camera.shape != (uv.shape[0],):
        raise ConfigError(f"points: expected uv (P, 2) and camera (P,), got {uv.shape} and {camera.shape}")
    if camera.size and (camera.min() < 0 or camera.max() >= len(frames)):
        raise ConfigError(f"points: camera indices must be 0..{len(frames) - 1} for {len(frames)} camera frames")
    mats = np.stack([f.matrix for f in frames]) if frames else np.zeros((0, 3, 3))
    a = mats[camera]  # (P, 3, 3)
    h = np.einsum("pij,pj->pi", a[:, :, :2], uv) + a[:, :, 2]  # A @ [u, v, 1]
    moved = h[:, :2] / h[:, 2:3]
    grid = config.output_shape(size)
    lidar = object_lidar = None
    if "lidar" in kinds:
        lidar = projected_lidar_depth_map(moved, points["depth"], camera, len(frames), size, grid, config.depth_min,
                                          config.depth_max)
    if "object-lidar" in kinds:  # owner j is row j of the sample's boxes, as the stored box rows are
        object_lidar = projected_object_lidar_depth(depth, owner, moved, points["depth"], camera, points["box"], size,
                                                    grid, config.depth_min, config.depth_max)
    return lidar, object_lidar


# -- the mmdet3d pipeline step ------------------------------------------------------------------------
class DepthTargetsTransform:
    """An mmdet3d pipeline step that adds depth targets to a results dict.

    Place it after the image augmentation (and any BEV augmentation): it reads the results as
    they are then, ``gt_bboxes_3d``, ``lidar2img`` (one (4, 4) per camera, augmented),
    ``img_shape`` (and ``gt_labels_3d`` + ``class_names`` for the class filter; ``points`` for the
    LiDAR kinds), calls :func:`~depthlabels.object_depth_targets`, and adds

    * ``gt_depth`` (M, H_out, W_out) float32 metres, ``gt_depth_bins`` (M, H_out, W_out) int64
      (``num_bins`` = background), ``gt_depth_fg`` (M, H_out, W_out) bool;
    * ``gt_lidar_depth`` / ``gt_object_lidar_depth`` for those kinds.

    Parameters
    ----------
    config : DepthConfig or dict, optional
        A DepthConfig, its ``to_dict()``, or ``{"preset": "crossdtr"}`` (an mmdet3d config holds dicts).
    targets : iterable of str
        Target kinds.
    box_convention : {"depthlabels", "mmdet3d", "mmdet3d-v0"}, optional
        How a plain ``gt_bboxes_3d`` tensor is laid out (docs/conventions.md); not needed for an
        mmdet3d box object, which is read through its own attributes.

    Examples
    --------
    In an mmdet3d config, after ``ResizeCropFlipImage``::

        dict(type="DepthTargetsTransform", config=dict(preset="crossdtr")),  # box objects need no box_convention
    """

    def __init__(self, config: DepthConfig | Mapping[str, Any] | None = None,
                 targets: Iterable[str] | str = ("objects",), box_convention: str | None = None) -> None:
        if config is None:
            config = DepthConfig()
        elif isinstance(config, Mapping):
            config = dict(config)
            preset = config.pop("preset", None)
            config = DepthConfig.preset(preset, **config) if preset else DepthConfig.from_dict(config)
        if not isinstance(config, DepthConfig):
            raise ConfigError(f"DepthTargetsTransform: config must be a DepthConfig or a dict, got {config!r}")
        from .boxes import BOX_CONVENTIONS

        if box_convention is not None and box_convention not in BOX_CONVENTIONS:
            raise ConfigError(f"DepthTargetsTransform: box_convention must be one of {BOX_CONVENTIONS}, "
                              f"got {box_convention!r}")
        self.config = config
        self.targets = parse_targets(targets)
        self.box_convention = box_convention

    def __call__(self, results: dict) -> dict:
        points = None
        if self.targets != ("objects",):
            if "points" not in results:
                raise ConfigError(f"DepthTargetsTransform: targets {self.targets} need results['points']")
            points = results["points"]
            points = getattr(points, "tensor", points)
            points = np.asarray(points.numpy() if hasattr(points, "numpy") else points)
        t = object_depth_targets(results, config=self.config, points=points, targets=self.targets,
                                 box_convention=self.box_convention)
        results["gt_depth"] = t.depth
        results["gt_depth_bins"] = t.bins.astype(np.int64)
        results["gt_depth_fg"] = t.fg
        if t.lidar_depth is not None:
            results["gt_lidar_depth"] = t.lidar_depth
        if t.object_lidar_depth is not None:
            results["gt_object_lidar_depth"] = t.object_lidar_depth
        return results

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(config={self.config!r}, targets={self.targets!r}, "
                f"box_convention={self.box_convention!r})")


def _register_with_mmdet3d() -> None:
    """Register :class:`DepthTargetsTransform` where an mmdet3d / mmengine / mmdet registry imports."""
    import importlib

    for module, name in (("mmdet3d.registry", "TRANSFORMS"), ("mmengine.registry", "TRANSFORMS"),
                         ("mmdet.datasets.builder", "PIPELINES")):
        try:
            registry = getattr(importlib.import_module(module), name)
        except Exception:  # noqa: BLE001 - absent, or broken (mmcv ops not compiled): nothing to register with
            continue
        try:
            registry.register_module(module=DepthTargetsTransform, force=True)
        except Exception as exc:  # noqa: BLE001 - an unusual registry: say so, never fail the import
            log.debug("could not register DepthTargetsTransform with %s.%s: %s", module, name, exc)


_register_with_mmdet3d()
