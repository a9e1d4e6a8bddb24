"""The field's random augmentation policies, as configs: image (PETR, BEVDet) and BEV (global rotation, scale, flip).

* :class:`ImageAugConfig` is PETR's ``ResizeCropFlipImage`` with its ``data_aug_conf`` (``resize_lim``,
  ``final_dim``, ``bot_pct_lim``, ``rot_lim``, ``rand_flip``) and BEVDet's ``img_transform`` /
  ``sample_augmentation`` (its ``resize`` is an offset added to ``final_dim[1] / W``: ``resize_mode="offset"``;
  one draw per camera: ``per_camera=True``). :meth:`ImageAugConfig.sample` draws a
  :class:`~depthlabels.frame.CameraFrame` with the anchors' formulas, in their order of random draws
  (see the method), so the frame's matrix, its ``lidar2img`` and its image warp all follow.
* :class:`BEVAugConfig` is BEVDet's ``bda_aug_conf`` (``rot_lim`` degrees, ``scale_lim``,
  ``flip_dx_ratio``, ``flip_dy_ratio``; PETR's ``GlobalRotScaleTransImage`` without flips): a
  :class:`BEVTransform` moves boxes and points, and ``lidar2img`` follows with the inverse, so
  every LiDAR point keeps its pixel and the image-space targets do not change.

Randomness is explicit: every draw takes a random stream (anything with ``uniform(a, b)`` and
``choice(seq)``: ``random.Random``, numpy's ``Generator`` or ``RandomState``), and :func:`sample_rng`
gives each (seed, epoch, sample) its own (a counter-based :class:`SampleStream`), so an
augmentation is the same whichever worker process draws it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Mapping, Sequence

import numpy as np

from .errors import ConfigError
from .frame import CameraFrame

__all__ = ["ImageAugConfig", "IMAGE_AUG_PRESETS", "BEVAugConfig", "BEVTransform", "BEV_AUG_PRESETS", "SampleStream",
           "sample_rng"]


_M64 = (1 << 64) - 1
_GAMMA = 0x9E3779B97F4A7C15  # SplitMix64's increment: 2⁶⁴ / φ, odd


def _mix64(z: int) -> int:
    """SplitMix64's output function: a bijection of 64-bit integers that spreads every input bit."""
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _M64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _M64
    return z ^ (z >> 31)


class SampleStream:
    """One sample's random stream: SplitMix64 (Steele, Lea & Flood 2014) from a 64-bit key.

    Draw k is ``mix64(key + k·γ)``, its top 53 bits as a float in [0, 1). Starting a stream costs
    nothing (a training loop starts one per sample: Python's Mersenne Twister spends ~10 µs filling
    its 624-word state), and each draw is a few integer operations. ``uniform`` and ``choice`` are
    what the policies call, with ``random.Random``'s formulas.
    """

    __slots__ = ("_state",)

    def __init__(self, key: int) -> None:
        self._state = int(key) & _M64

    def random(self) -> float:
        """The next draw, uniform in [0, 1)."""
        self._state = (self._state + _GAMMA) & _M64
        return (_mix64(self._state) >> 11) * (1.0 / (1 << 53))

    def uniform(self, a: float, b: float) -> float:
        """Uniform in [a, b] (``a + (b - a) · random()``, as ``random.Random.uniform``)."""
        return a + (b - a) * self.random()

    def choice(self, seq: Sequence[Any]) -> Any:
        """One element of a non-empty sequence, each equally likely."""
        if not len(seq):
            raise IndexError("SampleStream.choice: cannot choose from an empty sequence")
        return seq[min(int(self.random() * len(seq)), len(seq) - 1)]


def sample_rng(seed: int, index: int, epoch: int = 0) -> SampleStream:
    """The random stream of one sample in one epoch, keyed on (seed, epoch, index).

    A :class:`SampleStream` whose key is ``mix64(mix64(seed) + (epoch·2³² + index))``: for one seed,
    every (epoch, index) has its own key (``mix64`` is a bijection). The same in every process and
    whatever else was drawn before, so an augmentation does not depend on which DataLoader worker
    makes it. Policies take any stream with ``uniform(a, b)`` and ``choice(seq)``, so a numpy
    ``Generator`` or ``RandomState`` works in its place.
    """
    seed, index, epoch = int(seed), int(index), int(epoch)
    if not (0 <= seed < 2**64 and 0 <= epoch < 2**32 and 0 <= index < 2**32):
        raise ConfigError(f"sample_rng: expected 0 <= seed < 2**64 and 0 <= epoch, index < 2**32, "
                          f"got seed={seed}, epoch={epoch}, index={index}")
    return SampleStream(_mix64((_mix64(seed) + ((epoch << 32) | index)) & _M64))


def _range(name: str, value: Sequence[float], where: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: {name} must be a (low, high) pair of numbers, got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
        raise ConfigError(f"{where}: {name} must be finite with low <= high, got {value!r}")
    return lo, hi


# -- image augmentation ---------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class ImageAugConfig:
    """PETR's / BEVDet's random resize → crop → flip → rotate of each camera image.

    Attributes
    ----------
    final_dim : (int, int)
        (H, W) pixels of the network input (PETR ``final_dim``, BEVDet ``input_size``).
    resize_lim : (float, float)
        Range of the resize factor (``resize_mode="absolute"``, PETR), or of the offset added to
        ``final_dim[1] / W`` (``"offset"``, BEVDet's ``resize``).
    bot_pct_lim : (float, float)
        Range of the fraction of the resized height cut from the bottom (PETR ``bot_pct_lim``,
        BEVDet ``crop_h``); the crop keeps ``final_dim[0]`` rows above the cut.
    rot_lim : (float, float)
        Range of the counter-clockwise rotation, degrees.
    rand_flip : bool
        Flip horizontally with probability 1/2.
    resize_mode : {"absolute", "offset"}
    resize_test : float
        BEVDet's ``resize_test`` (test mode, ``"offset"`` only): the offset used at test time.
    per_camera : bool
        One draw per camera (BEVDet) instead of one per sample shared by all cameras (PETR).
    """

    final_dim: tuple[int, int]
    resize_lim: tuple[float, float]
    bot_pct_lim: tuple[float, float] = (0.0, 0.0)
    rot_lim: tuple[float, float] = (0.0, 0.0)
    rand_flip: bool = False
    resize_mode: str = "absolute"
    resize_test: float = 0.0
    per_camera: bool = False

    def __post_init__(self) -> None:
        where = "ImageAugConfig"
        set_ = object.__setattr__
        from ._parse import parse_image_size

        set_(self, "final_dim", parse_image_size(self.final_dim, f"{where}.final_dim"))
        for name in ("resize_lim", "bot_pct_lim", "rot_lim"):
            set_(self, name, _range(name, getattr(self, name), where))
        if self.resize_mode not in ("absolute", "offset"):
            raise ConfigError(f"{where}: resize_mode must be 'absolute' or 'offset', got {self.resize_mode!r}")
        if self.resize_mode == "absolute" and self.resize_lim[0] <= 0:
            raise ConfigError(f"{where}: resize_lim must be positive factors, got {self.resize_lim!r}")
        if not (0.0 <= self.bot_pct_lim[0] and self.bot_pct_lim[1] < 1.0):
            raise ConfigError(f"{where}: bot_pct_lim must lie in [0, 1), got {self.bot_pct_lim!r}")
        set_(self, "rand_flip", bool(self.rand_flip))
        set_(self, "per_camera", bool(self.per_camera))
        set_(self, "resize_test", float(self.resize_test))

    @classmethod
    def preset(cls, name: str) -> ImageAugConfig:
        """A named policy of :data:`IMAGE_AUG_PRESETS`."""
        try:
            return IMAGE_AUG_PRESETS[name]
        except KeyError:
            raise ConfigError(f"image augmentation preset: expected one of {sorted(IMAGE_AUG_PRESETS)}, "
                              f"got {name!r}") from None

    def to_dict(self) -> dict[str, Any]:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
                for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, record: Mapping[str, Any]) -> ImageAugConfig:
        unknown = set(record) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ConfigError(f"ImageAugConfig: unknown fields {sorted(unknown)}")
        return cls(**record)

    def sample(self, source_size: Sequence[int], rng: Any = None, *, train: bool = True) -> CameraFrame:
        """One camera's frame: PETR's ``_sample_augmentation`` (BEVDet's ``sample_augmentation``).

        Train mode, with ``(H, W) = source_size`` and ``(fH, fW) = final_dim``, drawing from ``rng``
        in this order (the anchors' order, so a ``RandomState`` seeded as theirs gives their frames)::

            resize = uniform(*resize_lim)              # "offset": fW / W + uniform(*resize_lim)
            newW, newH = int(W * resize), int(H * resize)
            crop_h = int((1 - uniform(*bot_pct_lim)) * newH) - fH
            crop_w = int(uniform(0, max(0, newW - fW)))
            flip = rand_flip and choice([0, 1])        # no draw when rand_flip is False
            rotate = uniform(*rot_lim)

        Test mode (no draws): ``resize = max(fH / H, fW / W)`` ("offset": ``fW / W + resize_test``),
        ``crop_h = int((1 - mean(bot_pct_lim)) * newH) - fH``, ``crop_w = int(max(0, newW - fW) / 2)``,
        no flip, no rotation.
        """
        h, w = (int(v) for v in source_size)
        fh, fw = self.final_dim
        if train:
            if rng is None:
                raise ConfigError("ImageAugConfig.sample: train mode draws from rng; pass one "
                                  "(depthlabels.augment.sample_rng)")
            resize = float(rng.uniform(*self.resize_lim))
            if self.resize_mode == "offset":
                resize = fw / w + resize
            new_w, new_h = int(w * resize), int(h * resize)
            crop_h = int((1 - rng.uniform(*self.bot_pct_lim)) * new_h) - fh
            crop_w = int(rng.uniform(0, max(0, new_w - fw)))
            flip = bool(self.rand_flip and rng.choice([0, 1]))
            rotate = float(rng.uniform(*self.rot_lim))
        else:
            resize = fw / w + self.resize_test if self.resize_mode == "offset" else max(fh / h, fw / w)
            new_w, new_h = int(w * resize), int(h * resize)
            crop_h = int((1 - float(np.mean(self.bot_pct_lim))) * new_h) - fh
            crop_w = int(max(0, new_w - fw) / 2)
            flip, rotate = False, 0.0
        if new_w < 1 or new_h < 1 or not (resize > 0 and math.isfinite(resize)):
            raise ConfigError(f"ImageAugConfig: resize {resize:g} of a {h}x{w} image leaves no pixels")
        # every field in CameraFrame's normal form: ints, a positive float, a bool, a finite float
        return CameraFrame._unchecked((h, w), (fh, fw), resize, (new_h, new_w), (crop_w, crop_h), flip, rotate)

    def sample_cameras(self, source_sizes: Sequence[Sequence[int]], rng: Any = None, *,
                       train: bool = True) -> list[CameraFrame]:
        """The frames of one sample's cameras: one draw each (``per_camera``), or one draw shared by
        all cameras (PETR; cameras of another source size get the same resize, crop, flip and rotation)."""
        sizes = [s if type(s) is tuple and len(s) == 2 and type(s[0]) is int and type(s[1]) is int  # the hot path
                 else tuple(int(v) for v in s) for s in source_sizes]
        if self.per_camera or not train:
            return [self.sample(s, rng, train=train) for s in sizes]
        if not sizes:
            return []
        first = self.sample(sizes[0], rng, train=True)
        frames = [first]
        for s in sizes[1:]:
            frames.append(first if s == first.source_size else dataclasses.replace(
                first, source_size=s, resized_size=(int(s[0] * first.resize), int(s[1] * first.resize))))
        return frames


#: Named image policies: the anchors' nuScenes configs.
IMAGE_AUG_PRESETS: dict[str, ImageAugConfig] = {
    # PETR / CrossDTR (petr_r50dcn_gridmask_p4.py): 1600x900 → 800x320, one draw per sample
    "petr": ImageAugConfig(final_dim=(320, 800), resize_lim=(0.47, 0.625), bot_pct_lim=(0.0, 0.0),
                           rot_lim=(0.0, 0.0), rand_flip=True),
    # StreamPETR (stream_petr_r50_flash_704_bs2_seq_24e.py): 704x256
    "streampetr": ImageAugConfig(final_dim=(256, 704), resize_lim=(0.38, 0.55), bot_pct_lim=(0.0, 0.0),
                                 rot_lim=(0.0, 0.0), rand_flip=True),
    # BEVDet (bevdet-r50.py data_config): 704x256, resize 704/1600 + U(-0.06, 0.11), rotation ±5.4°, per camera
    "bevdet": ImageAugConfig(final_dim=(256, 704), resize_lim=(-0.06, 0.11), bot_pct_lim=(0.0, 0.0),
                             rot_lim=(-5.4, 5.4), rand_flip=True, resize_mode="offset", per_camera=True),
}


# -- BEV augmentation -----------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class BEVTransform:
    """One BEV augmentation: rotate about LiDAR +z, scale, then flip x and / or y (BEVDet's ``bev_transform``).

    Attributes
    ----------
    rotate_deg : float
        Counter-clockwise rotation about +z (degrees).
    scale : float
    flip_dx, flip_dy : bool
        Mirror x (x → -x, yaw → π - yaw) / y (y → -y, yaw → -yaw).
    """

    rotate_deg: float = 0.0
    scale: float = 1.0
    flip_dx: bool = False
    flip_dy: bool = False

    @functools.cached_property
    def matrix(self) -> np.ndarray:
        """(3, 3) float64 ``F @ S @ R``: original LiDAR frame → augmented LiDAR frame."""
        a = math.radians(self.rotate_deg)
        c, s = math.cos(a), math.sin(a)
        fx, fy = (-1.0 if self.flip_dx else 1.0), (-1.0 if self.flip_dy else 1.0)
        k = float(self.scale)
        return np.array([[fx * k * c, -fx * k * s, 0.0], [fy * k * s, fy * k * c, 0.0], [0.0, 0.0, k]])

    def apply_boxes(self, boxes: np.ndarray) -> np.ndarray:
        """Boxes (N, 7) ``[x, y, z, l, w, h, yaw]`` (LiDAR frame) → the augmented frame's boxes (N, 7)."""
        from ._parse import parse_boxes

        b = parse_boxes(boxes).copy()
        b[:, :3] = b[:, :3] @ self.matrix.T
        b[:, 3:6] *= float(self.scale)
        yaw = b[:, 6] + math.radians(self.rotate_deg)
        if self.flip_dx:
            yaw = math.pi - yaw
        if self.flip_dy:
            yaw = -yaw
        b[:, 6] = np.arctan2(np.sin(yaw), np.cos(yaw))
        return b

    def apply_points(self, points: np.ndarray) -> np.ndarray:
        """Points (P, 3+) → the augmented frame, float64 (x, y, z moved; extra columns kept).

        float64 on purpose: rounding the moved points back to float32 shifts the points that sit on a
        cell edge, and ~1 % of a LiDAR depth map's cells then change.
        """
        p = np.array(points, dtype=np.float64, copy=True)
        if p.ndim != 2 or p.shape[1] < 3:
            raise ConfigError(f"points: expected shape (P, 3+), got {p.shape}")
        p[:, :3] = p[:, :3] @ self.matrix.T
        return p

    def apply_lidar2img(self, lidar2img: np.ndarray) -> np.ndarray:
        """Camera matrices (..., 4, 4) that see the augmented frame as the originals saw the original:
        ``lidar2img @ inv(B4)``, so each point keeps its pixel and depth."""
        t = np.asarray(lidar2img, dtype=np.float64)
        if t.shape[-2:] != (4, 4):
            raise ConfigError(f"lidar2img: expected shape (..., 4, 4), got {t.shape}")
        inverse = np.eye(4)
        inverse[:3, :3] = self.matrix.T / float(self.scale) ** 2  # (F k R)⁻¹ = (F k R)ᵀ / k²: F, R orthogonal
        return t @ inverse


@dataclasses.dataclass(frozen=True)
class BEVAugConfig:
    """Random BEV augmentation (BEVDet's ``bda_aug_conf``).

    Attributes
    ----------
    rot_lim : (float, float)
        Degrees. scale_lim : (float, float). flip_dx_ratio, flip_dy_ratio : float in [0, 1].
    """

    rot_lim: tuple[float, float] = (0.0, 0.0)
    scale_lim: tuple[float, float] = (1.0, 1.0)
    flip_dx_ratio: float = 0.0
    flip_dy_ratio: float = 0.0

    def __post_init__(self) -> None:
        where = "BEVAugConfig"
        object.__setattr__(self, "rot_lim", _range("rot_lim", self.rot_lim, where))
        object.__setattr__(self, "scale_lim", _range("scale_lim", self.scale_lim, where))
        if self.scale_lim[0] <= 0:
            raise ConfigError(f"{where}: scale_lim must be positive, got {self.scale_lim!r}")
        for name in ("flip_dx_ratio", "flip_dy_ratio"):
            value = float(getattr(self, name))
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"{where}: {name} must lie in [0, 1], got {value!r}")
            object.__setattr__(self, name, value)

    @classmethod
    def preset(cls, name: str) -> BEVAugConfig:
        """A named policy of :data:`BEV_AUG_PRESETS`."""
        try:
            return BEV_AUG_PRESETS[name]
        except KeyError:
            raise ConfigError(f"BEV augmentation preset: expected one of {sorted(BEV_AUG_PRESETS)}, "
                              f"got {name!r}") from None

    def to_dict(self) -> dict[str, Any]:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
                for f in dataclasses.fields(self)}

    def sample(self, rng: Any = None, *, train: bool = True) -> BEVTransform:
        """BEVDet's ``sample_bda_augmentation``: rotation, scale, then ``uniform() < flip_dx_ratio``,
        ``uniform() < flip_dy_ratio``, in that order; test mode is the identity."""
        if not train:
            return BEVTransform()
        if rng is None:
            raise ConfigError("BEVAugConfig.sample: train mode draws from rng; pass one (depthlabels.augment.sample_rng)")
        rotate = float(rng.uniform(*self.rot_lim))
        scale = float(rng.uniform(*self.scale_lim))
        flip_dx = bool(rng.uniform(0.0, 1.0) < self.flip_dx_ratio)
        flip_dy = bool(rng.uniform(0.0, 1.0) < self.flip_dy_ratio)
        return BEVTransform(rotate, scale, flip_dx, flip_dy)


#: Named BEV policies.
BEV_AUG_PRESETS: dict[str, BEVAugConfig] = {
    # BEVDet (bevdet-r50.py bda_aug_conf)
    "bevdet": BEVAugConfig(rot_lim=(-22.5, 22.5), scale_lim=(0.95, 1.05), flip_dx_ratio=0.5, flip_dy_ratio=0.5),
    # PETR's GlobalRotScaleTransImage defaults (rot_range ±0.3925 rad = ±22.5°), no flips
    "petr": BEVAugConfig(rot_lim=(-22.5, 22.5), scale_lim=(0.95, 1.05)),
}
