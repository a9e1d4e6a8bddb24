"""The camera frame: resize → crop → flip → rotate of one camera image, as one value.

A :class:`CameraFrame` takes a source image of ``source_size`` (H0, W0) pixels to an image of
``size`` (H, W) pixels, in the order PETR's ``ResizeCropFlipImage`` and BEVDet's
``img_transform`` apply the steps:

1. resize by ``resize`` (both axes) to ``resized_size``;
2. crop: the output's pixel (0, 0) is pixel ``crop = (x0, y0)`` of the resized image;
3. flip horizontally (``flip``), within the W-pixel-wide crop;
4. rotate by ``rotate_deg`` counter-clockwise (as displayed) about the centre (W/2, H/2).

Everything that follows a camera through these steps uses the same value: :attr:`CameraFrame.matrix`
(3x3, source pixels → output pixels, ``geometry.image_aug_matrix``), :meth:`CameraFrame.apply`
(``lidar2img`` of the output image, ``geometry.apply_image_aug``) and :meth:`CameraFrame.warp`
(the output image itself). Pixel coordinates are continuous with pixel edges at integers: pixel
(row i, column j) covers ``[j, j+1) x [i, i+1)``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Mapping, Sequence

import numpy as np

from ._parse import parse_image_size
from .errors import ConfigError

__all__ = ["CameraFrame", "store_camera_frame"]


def _size(name: str, value: Sequence[int]) -> tuple[int, int]:
    if type(value) is tuple and len(value) == 2 and type(value[0]) is int and type(value[1]) is int \
            and value[0] > 0 and value[1] > 0:
        return value  # the common case, fast: frames are made per sample in training loops
    return parse_image_size(value, f"CameraFrame {name}")


@dataclasses.dataclass(frozen=True)
class CameraFrame:
    """One camera image's resize, crop, flip and rotation (see the module docstring for the order).

    Attributes
    ----------
    source_size : (int, int)
        (H0, W0) pixels of the source image.
    size : (int, int)
        (H, W) pixels of the output image.
    resize : float
        Scale factor of both axes (the matrix uses it; the image is resized to ``resized_size``).
    resized_size : (int, int)
        (H0', W0') pixels after the resize, before the crop (PETR: ``int(H0 * resize)``).
    crop : (float, float)
        ``(x0, y0)`` pixels: top-left corner of the crop in the resized image (may lie outside it:
        the output is then padded with zeros).
    flip : bool
        Horizontal flip after the crop.
    rotate_deg : float
        Counter-clockwise rotation (degrees, as displayed) about the output centre, last.
    """

    source_size: tuple[int, int]
    size: tuple[int, int]
    resize: float = 1.0
    resized_size: tuple[int, int] | None = None
    crop: tuple[float, float] = (0.0, 0.0)
    flip: bool = False
    rotate_deg: float = 0.0

    def __post_init__(self) -> None:
        set_ = object.__setattr__  # frozen: normalise the fields once, here
        source = _size("source_size", self.source_size)
        set_(self, "source_size", source)
        set_(self, "size", _size("size", self.size))
        resize = float(self.resize)
        if not (math.isfinite(resize) and resize > 0):
            raise ConfigError(f"CameraFrame: resize must be a positive number, got {self.resize!r}")
        set_(self, "resize", resize)
        if self.resized_size is None:
            # int() as PETR does, guarded against 791.9999... when the product is an integer
            set_(self, "resized_size", (max(int(source[0] * resize + 1e-6), 1), max(int(source[1] * resize + 1e-6), 1)))
        else:
            set_(self, "resized_size", _size("resized_size", self.resized_size))
        try:
            x0, y0 = (float(v) for v in self.crop)
        except (TypeError, ValueError):
            raise ConfigError(f"CameraFrame: crop must be (x0, y0) pixels, got {self.crop!r}") from None
        if not (math.isfinite(x0) and math.isfinite(y0)):
            raise ConfigError(f"CameraFrame: crop must be finite, got {self.crop!r}")
        set_(self, "crop", (int(x0) if x0.is_integer() else x0, int(y0) if y0.is_integer() else y0))
        set_(self, "flip", bool(self.flip))
        rotate = float(self.rotate_deg)
        if not math.isfinite(rotate):
            raise ConfigError(f"CameraFrame: rotate_deg must be finite, got {self.rotate_deg!r}")
        set_(self, "rotate_deg", rotate)

    # -- constructors ---------------------------------------------------------------------------
    @classmethod
    def _unchecked(cls, source_size: tuple[int, int], size: tuple[int, int], resize: float,
                   resized_size: tuple[int, int], crop: tuple[int | float, int | float], flip: bool,
                   rotate_deg: float) -> CameraFrame:
        """A frame of fields already in their normal form (what ``__post_init__`` would make of
        them): the augmentation policies make one per camera per sample, where the checks cost as
        much as the draws."""
        frame = object.__new__(cls)
        frame.__dict__.update(source_size=source_size, size=size, resize=resize, resized_size=resized_size,
                              crop=crop, flip=flip, rotate_deg=rotate_deg)
        return frame

    @classmethod
    def identity(cls, size: Sequence[int]) -> CameraFrame:
        """The frame that leaves an image of ``size`` (H, W) as it is."""
        return cls(source_size=size, size=size)

    @classmethod
    def fit(cls, source_size: Sequence[int], size: Sequence[int]) -> CameraFrame:
        """PETR's test-time resize + crop from a source (H0, W0) frame to a target (H, W).

        ``resize = max(H / H0, W / W0)`` (the resized frame covers the target), the resized frame
        is ``(int(H0 * resize), int(W0 * resize))``, and the crop keeps the bottom rows
        (``y0 = H0' - H``) and the centre columns (``x0 = (W0' - W) // 2``): the sky goes first,
        as in PETR / BEVDet (``bot_pct_lim = (0, 0)``). 900x1600 → 512x1408: resize 0.88 to
        792x1408, crop ``(0, 280)``.

        Examples
        --------
        >>> CameraFrame.fit((900, 1600), (512, 1408)).crop
        (0, 280)
        """
        h0, w0 = _size("source_size", source_size)
        h, w = _size("size", size)
        resize = max(h / h0, w / w0)
        new_h, new_w = max(int(h0 * resize + 1e-6), h), max(int(w0 * resize + 1e-6), w)
        return cls(source_size=(h0, w0), size=(h, w), resize=resize, resized_size=(new_h, new_w),
                   crop=((new_w - w) // 2, new_h - h))

    def rescaled(self, size: Sequence[int]) -> CameraFrame:
        """This frame followed by a resize of its output to ``size`` (H, W), as one frame.

        The scale must be the same on both axes (a frame resizes uniformly): 512x1408 → 256x704
        is fine, 512x1408 → 256x256 raises :class:`ConfigError`. The crop scales along and may
        become fractional (the warp then interpolates).
        """
        h, w = _size("size", size)
        if (h, w) == self.size:
            return self
        scale = w / self.size[1]
        if round(self.size[0] * scale) != h:
            raise ConfigError(f"CameraFrame: cannot resize a {self.size[0]}x{self.size[1]} frame to {h}x{w}: "
                              "a frame resizes both axes by one scale; keep the aspect ratio")
        resized = (max(int(self.resized_size[0] * scale + 1e-6), 1), max(int(self.resized_size[1] * scale + 1e-6), 1))
        return dataclasses.replace(self, size=(h, w), resize=self.resize * scale, resized_size=resized,
                                   crop=(self.crop[0] * scale, self.crop[1] * scale))

    # -- what follows the camera -----------------------------------------------------------------
    @functools.cached_property
    def matrix(self) -> np.ndarray:
        """(3, 3) float64: source pixels → output pixels, ``[u', v', 1]ᵀ = A [u, v, 1]ᵀ``.

        ``geometry.image_aug_matrix(resize, crop, flip, rotate)``.
        """
        from .geometry import image_aug_matrix

        h, w = self.size
        return image_aug_matrix(resize=self.resize, crop=(float(self.crop[0]), float(self.crop[1])),
                                flip_width=float(w) if self.flip else None, rotate_deg=self.rotate_deg,
                                rotate_center=(w / 2.0, h / 2.0))

    def apply(self, lidar2img: np.ndarray) -> np.ndarray:
        """Camera matrices (..., 4, 4) of the source image → those of the output image (``A4 @ lidar2img``)."""
        from .geometry import apply_image_aug

        return apply_image_aug(lidar2img, self.matrix)

    def warp(self, image: np.ndarray) -> np.ndarray:
        """The output image of a source image (H0, W0[, C]) of any dtype: (H, W[, C]), zeros outside.

        The resize runs first (``cv2.resize`` to ``resized_size``, area-averaged when it shrinks,
        so thin features survive a large downscale; bilinear when it grows); the rest of
        :attr:`matrix` (after the resize the image actually got: ``resized_size / source_size``
        per axis, which may differ from ``resize`` by under a pixel) follows, an exact copy when it
        is an integer shift (a crop, the flip), else one bilinear ``cv2.warpAffine``. So a point
        at source pixel ``p`` lands at ``matrix @ p`` in the output.

        Raises
        ------
        ConfigError
            The image is not ``source_size``.
        """
        import cv2

        image = np.asarray(image)
        if image.ndim not in (2, 3) or image.shape[:2] != self.source_size:
            raise ConfigError(f"CameraFrame.warp: expected an image of {self.source_size[0]}x{self.source_size[1]} "
                              f"(H, W) pixels, got shape {image.shape}")
        (h0, w0), (new_h, new_w), (h, w) = self.source_size, self.resized_size, self.size
        if (new_h, new_w) != (h0, w0):
            shrink = new_w < w0
            image = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
        # resized-image pixels → output pixels: the matrix after the resize the image actually got
        rest = self.matrix @ np.diag([w0 / new_w, h0 / new_h, 1.0])
        flip = -1.0 if self.flip else 1.0
        shift = rest[:2, 2] - ([w, 0.0] if self.flip else 0.0)
        if np.allclose(rest[:2, :2], [[flip, 0.0], [0.0, 1.0]], rtol=0, atol=1e-9) and \
                np.allclose(shift, np.round(shift), rtol=0, atol=1e-6):
            out = np.zeros((h, w) + image.shape[2:], dtype=image.dtype)
            x0, y0 = -int(round(flip * shift[0])), -int(round(shift[1]))  # top-left of the crop
            src = image[max(y0, 0):max(y0 + h, 0), max(x0, 0):max(x0 + w, 0)]
            out[max(-y0, 0):max(-y0, 0) + src.shape[0], max(-x0, 0):max(-x0, 0) + src.shape[1]] = src
            return np.ascontiguousarray(out[:, ::-1]) if self.flip else out
        # cv2 puts pixel centres at integers: conjugate by a half-pixel shift
        centres = np.array([[1.0, 0.0, -0.5], [0.0, 1.0, -0.5], [0.0, 0.0, 1.0]]) @ rest @ \
            np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.5], [0.0, 0.0, 1.0]])
        return cv2.warpAffine(image, centres[:2], (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                              borderValue=0)

    # -- records ---------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """A JSON-able record (a store's ``image`` attribute holds one per camera)."""
        return {"source_size": list(self.source_size), "size": list(self.size), "resize": self.resize,
                "resized_size": list(self.resized_size), "crop": list(self.crop), "flip": self.flip,
                "rotate_deg": self.rotate_deg}

    @classmethod
    def from_dict(cls, record: Mapping[str, Any]) -> CameraFrame:
        """The frame of a :meth:`to_dict` record (``flip`` / ``rotate_deg`` default to none)."""
        try:
            return cls(source_size=record["source_size"], size=record["size"], resize=record["resize"],
                       resized_size=record.get("resized_size"), crop=record.get("crop", (0, 0)),
                       flip=record.get("flip", False), rotate_deg=record.get("rotate_deg", 0.0))
        except (KeyError, TypeError) as exc:
            raise ConfigError(f"camera frame record: missing or malformed field ({exc!r}) in {dict(record)!r}") from None


def store_camera_frame(image_record: Mapping[str, Any], channel: str, source_size: Sequence[int],
                       size: Sequence[int], where: str = "store") -> CameraFrame:
    """The frame that takes a camera's source image to a target store's camera frame.

    Parameters
    ----------
    image_record : dict
        The store's ``image`` attribute: per channel, under ``"cameras"``, the
        :meth:`CameraFrame.to_dict` record precompute applied (absent for a store made in the
        source frame).
    channel : str
        Camera channel, e.g. ``"CAM_FRONT"``.
    source_size, size : (H, W)
        Pixels of the camera's image and of the store's frame.
    where : str
        The store's path, for error messages.

    Raises
    ------
    DatasetError
        The image is not the size the store's targets were made from.
    StoreError
        The store records frames, but none for ``channel``.
    """
    from .errors import DatasetError, StoreError

    source_size, size = _size("source_size", source_size), _size("size", size)
    records = (image_record or {}).get("cameras") or {}
    record = records.get(channel)
    if record is not None:
        frame = CameraFrame.from_dict(record)
        if frame.source_size != source_size:
            raise DatasetError(f"{where}: camera {channel}: the targets were made from {list(frame.source_size)} "
                               f"(H, W) images, this one is {list(source_size)}")
        return frame
    if records:
        raise StoreError(f"{where}: attribute 'image' records no camera frame for {channel!r}")
    if source_size != size:
        raise DatasetError(f"{where}: camera {channel}: the targets were made in the images' own "
                           f"{list(size)} (H, W) frame, this image is {list(source_size)}")
    return CameraFrame.identity(size)
