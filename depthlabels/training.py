"""Online depth targets for training code: a dataset source → random augmentation → targets of the augmented frame.

The cache (``depthlabels precompute``) holds targets for one fixed camera frame; training with
PETR's / BEVDet's random resize, crop, flip and rotation (and BEV rotation, scale and flip) needs
targets of the frame each sample was actually augmented to. They are cheap to make per sample
(object targets at stride 16 for 6 cameras take ~0.05 ms, ~0.3 ms with the draws), so this module
makes them online:

* a source: :class:`DatasetSource` — a dataset's samples through the data readers (nuScenes tables
  or an mmdet3d / BEVDet / PETR info pkl), held in memory as
  :class:`~depthlabels.data.SampleInfo` (cameras, GT boxes, LiDAR file); or :class:`StoreSource` —
  a format-2 target store's per-sample geometry and projected LiDAR points with their boxes
  (objects, ``lidar`` and ``object-lidar`` targets; no tables needed);
* :class:`OnlineTargets` — draws the augmentation of (seed, epoch, sample) (an
  :class:`~depthlabels.augment.ImageAugConfig` per camera frame, a
  :class:`~depthlabels.augment.BEVAugConfig` for the LiDAR frame) and makes the targets:
  exactly ``object_depth_targets`` on the augmented boxes, ``lidar2img`` and points;
* :class:`DepthTargetsTransform` — the same as an mmdet3d pipeline step: a plain callable on a
  results dict, placed after the image augmentation, that adds the targets. It registers itself
  with mmdet3d's ``TRANSFORMS`` (or mmdet's ``PIPELINES``) registry when those import, and never
  needs them.

The torch ``Dataset`` over these is :class:`depthlabels.model.OnlineTargetsDataset`. docs/training.md
has recipes.
"""

from __future__ import annotations

import dataclasses
import logging
import weakref
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from .augment import BEVAugConfig, BEVTransform, ImageAugConfig, sample_rng
from .config import DepthConfig
from .errors import ConfigError, DatasetError
from .frame import CameraFrame
from .targets import DepthTargets, object_depth_targets, parse_targets

__all__ = ["DatasetSource", "StoreSource", "Augmentation", "AugmentedSample", "OnlineTargets", "DepthTargetsTransform"]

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
        ``A4_m @ lidar2img_m @ inv(B4)``."""
        cams = np.asarray(lidar2img, dtype=np.float64)
        if cams.shape != (len(self.frames), 4, 4):
            raise ConfigError(f"lidar2img: expected ({len(self.frames)}, 4, 4) for {len(self.frames)} camera "
                              f"frames, got {cams.shape}")
        from .geometry import apply_image_aug

        first = self.frames[0].matrix if self.frames else np.eye(3)
        same = all(f is self.frames[0] for f in self.frames)  # PETR: one frame for every camera
        out = apply_image_aug(cams, first if same else np.stack([f.matrix for f in self.frames]))
        return out if self.bev == _IDENTITY else self.bev.apply_lidar2img(out)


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
class _SampleArrays:
    """What the targets read of a sample, gathered once (the sample's arrays do not change)."""

    lidar2img: np.ndarray  # (M, 4, 4) source frame
    image_sizes: tuple[tuple[int, int], ...]
    boxes: np.ndarray  # (N, 7)
    names: np.ndarray  # (N,) detection names
    num_points: np.ndarray | None  # (N,), None when unknown
    visibility: np.ndarray  # (N,)

    @classmethod
    def of(cls, sample: Any) -> _SampleArrays:
        """From a reader's SampleInfo or a store's SampleGeometry (``TargetStore.geometry``)."""
        gt = getattr(sample, "gt", sample)  # SampleGeometry carries the box arrays itself
        known = bool(np.all(gt.num_lidar_pts >= 0) and np.all(gt.num_radar_pts >= 0))
        if hasattr(sample, "cameras"):
            sizes, names = tuple(c.image_size for c in sample.cameras), gt.detection_name
        else:
            sizes, names = tuple((int(h), int(w)) for h, w in sample.image_sizes), gt.names
        return cls(np.asarray(sample.lidar2img, dtype=np.float64), sizes, gt.boxes, names,
                   gt.num_points if known else None, gt.visibility)


class OnlineTargets:
    """Draw a sample's augmentation and make its targets for the augmented frame.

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
            arrays = self._arrays[sample] = _SampleArrays.of(sample)
            return arrays
        except TypeError:  # a sample that cannot be weakly referenced: gather every time
            return _SampleArrays.of(sample)

    @property
    def needs_points(self) -> bool:
        """Whether the targets include LiDAR kinds (callers then pass the sample's points)."""
        return self.targets != ("objects",)

    def augmentation(self, sample: Any, index: int, epoch: int = 0) -> Augmentation:
        """The augmentation of sample ``index`` in ``epoch``: the same on every call and in every process."""
        sizes = self._sample_arrays(sample).image_sizes
        rng = sample_rng(self.seed, index, epoch) if self.train else None
        if self.image_aug is not None:
            frames = self.image_aug.sample_cameras(sizes, rng, train=self.train)
        elif self.image_size is not None:
            frames = [CameraFrame.fit(s, self.image_size) for s in sizes]
        else:
            frames = [CameraFrame.identity(s) for s in sizes]
        bev = self.bev_aug.sample(rng, train=True) if (self.bev_aug is not None and self.train) else BEVTransform()
        return Augmentation(tuple(frames), bev)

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
        aug = self.augmentation(sample, index, epoch)
        sizes = {f.size for f in aug.frames}
        if len(sizes) > 1:
            raise DatasetError(f"sample {sample.token!r}: cameras of different sizes {sorted(sizes)} after the "
                               "augmentation; give an image policy or image_size to bring them to one")
        size = sizes.pop() if sizes else (1, 1)
        arrays = self._sample_arrays(sample)
        lidar2img = aug.lidar2img(arrays.lidar2img)
        identity = aug.bev == _IDENTITY
        boxes = arrays.boxes if identity else aug.bev.apply_boxes(arrays.boxes)
        moved = None
        projected = isinstance(points, Mapping)
        if self.needs_points:
            if points is None:
                raise ConfigError(f"OnlineTargets: targets {self.targets} need the sample's LiDAR points (points=)")
            if projected and "object-lidar" in self.targets and "box" not in points:
                raise ConfigError(f"sample {sample.token!r}: the object-lidar target needs the 3D box of each "
                                  "projected point ('box'), which stores made before the points_box array lack: "
                                  "rebuild the store with precompute --targets objects,object-lidar --overwrite")
            if not projected:
                moved = np.asarray(points, dtype=np.float64) if identity else aug.bev.apply_points(points)
        kinds = ("objects",) if projected else self.targets
        targets = object_depth_targets(boxes, lidar2img, size, self.config, labels=arrays.names,
                                       num_points=arrays.num_points, visibility=arrays.visibility, points=moved,
                                       targets=kinds)
        if projected and self.needs_points:
            targets = _projected_lidar_targets(points, aug.frames, size, self.config, self.targets, targets)
        return AugmentedSample(sample.token, aug, lidar2img, boxes, size, targets, moved)


def _projected_lidar_targets(points: Mapping[str, np.ndarray], frames: Sequence[CameraFrame],
                             size: tuple[int, int], config: DepthConfig, kinds: Sequence[str],
                             targets: DepthTargets) -> DepthTargets:
    """``targets`` with the ``lidar`` / ``object-lidar`` maps (M, H_out, W_out) float32 of ``kinds`` made from
    source-pixel points moved by each camera's frame (``object-lidar``: with each point's ``box``).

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
    if "lidar" in kinds:
        targets = dataclasses.replace(targets, lidar_depth=projected_lidar_depth_map(
            moved, points["depth"], camera, len(frames), size, grid, config.depth_min, config.depth_max))
    if "object-lidar" in kinds:  # owner j is row j of the sample's boxes, as the stored box rows are
        targets = dataclasses.replace(targets, object_lidar_depth=projected_object_lidar_depth(
            targets.depth, targets.owner, moved, points["depth"], camera, points["box"], size, grid,
            config.depth_min, config.depth_max))
    return targets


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
