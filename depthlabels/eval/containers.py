"""Array containers of the evaluation: boxes of many samples, and the ground truth around them.

No per-box Python objects: a set of boxes is a handful of flat arrays in the devkit's order
(samples in their order, then each sample's boxes in theirs), which is the order that breaks
ties in the matching.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from ..data.categories import ATTRIBUTE_NAMES, DETECTION_CLASSES
from ..errors import ConfigError

__all__ = ["EvalBoxes", "GroundTruth"]


@dataclasses.dataclass(frozen=True, eq=False)
class EvalBoxes:
    """Boxes of many samples (predictions or ground truth) in the global frame.

    Attributes
    ----------
    sample_tokens : tuple of str, length S
        The samples, in order.
    sample : ndarray of shape (N,), int64
        Index into ``sample_tokens`` of each box; non-decreasing (boxes grouped by sample).
    translation : ndarray of shape (N, 3), float64
        Box centre (m, global frame).
    size : ndarray of shape (N, 3), float64
        ``(w, l, h)`` in metres, as nuScenes records it.
    rotation : ndarray of shape (N, 4), float64
        Orientation quaternion ``(w, x, y, z)``, global frame.
    velocity : ndarray of shape (N, 2), float64
        ``(vx, vy)`` in m/s, global frame; NaN where unknown.
    label : ndarray of shape (N,), int16
        Index in ``DETECTION_CLASSES``.
    attribute : ndarray of shape (N,), int8
        Index in ``ATTRIBUTE_NAMES``; -1 = no attribute (``""``).
    score : ndarray of shape (N,), float64
        Detection score (ground truth: -1).
    num_pts : ndarray of shape (N,), int64
        LiDAR + radar points in the box (predictions: -1 unless the file gives ``num_pts``).
    token_sample : ndarray of shape (N,), int64, or None
        Only for a results file with boxes whose ``sample_token`` field differs from the sample
        they are listed under: the index in ``sample_tokens`` of each box's own field (-1: not
        one of these samples). The devkit matches such a box in its own field's sample; None
        (the rule) when every box names the sample it is listed under.
    """

    sample_tokens: tuple[str, ...]
    sample: np.ndarray
    translation: np.ndarray
    size: np.ndarray
    rotation: np.ndarray
    velocity: np.ndarray
    label: np.ndarray
    attribute: np.ndarray
    score: np.ndarray
    num_pts: np.ndarray
    token_sample: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = self.sample.shape[0]
        shapes = {
            "sample": (n,), "translation": (n, 3), "size": (n, 3), "rotation": (n, 4),
            "velocity": (n, 2), "label": (n,), "attribute": (n,), "score": (n,), "num_pts": (n,),
        }
        if self.token_sample is not None:
            shapes["token_sample"] = (n,)
        for name, shape in shapes.items():
            got = np.shape(getattr(self, name))
            if got != shape:
                raise ConfigError(f"EvalBoxes.{name}: expected shape {shape}, got {got}")
        if n > 1 and np.any(np.diff(self.sample) < 0):  # matching and filters rely on it (searchsorted)
            raise ConfigError("EvalBoxes.sample: boxes must be grouped by sample (non-decreasing indices)")

    def __len__(self) -> int:
        return int(self.sample.shape[0])

    @classmethod
    def empty(cls, sample_tokens: Sequence[str] = ()) -> "EvalBoxes":
        """A set of ``S`` samples without boxes."""
        z = np.zeros
        return cls(tuple(sample_tokens), z(0, np.int64), z((0, 3)), z((0, 3)), z((0, 4)), z((0, 2)),
                   z(0, np.int16), z(0, np.int8), z(0), z(0, np.int64))

    def select(self, mask: np.ndarray) -> "EvalBoxes":
        """The boxes where ``mask`` is true, order kept; samples unchanged.

        Parameters
        ----------
        mask : ndarray of shape (N,), bool
        """
        fields = {f.name: getattr(self, f.name)[mask] for f in dataclasses.fields(self)
                  if f.name != "sample_tokens" and getattr(self, f.name) is not None}
        return EvalBoxes(sample_tokens=self.sample_tokens, **fields)

    def replace(self, **changes) -> "EvalBoxes":
        """A copy with some arrays replaced."""
        return dataclasses.replace(self, **changes)

    def match_sample(self) -> np.ndarray:
        """Per box, the index in ``sample_tokens`` of the sample whose ground truth it is matched
        against (its own ``sample_token`` field; -1: none of these samples), (N,) int64."""
        return self.sample if self.token_sample is None else self.token_sample

    def counts(self) -> np.ndarray:
        """Boxes per sample, (S,) int64."""
        return np.bincount(self.sample, minlength=len(self.sample_tokens)).astype(np.int64)

    def detection_names(self) -> list[str]:
        """Per box, its detection name."""
        return [DETECTION_CLASSES[i] for i in self.label]

    def attribute_names(self) -> list[str]:
        """Per box, its attribute name (``""`` for none)."""
        return ["" if a < 0 else ATTRIBUTE_NAMES[a] for a in self.attribute]


@dataclasses.dataclass(frozen=True, eq=False)
class GroundTruth:
    """Everything the evaluation needs from a dataset, without its tables.

    Attributes
    ----------
    boxes : EvalBoxes
        The GT boxes of the detection classes (not yet filtered), in each sample's
        annotation order; ``boxes.sample_tokens`` are the evaluated samples.
    ego_translation : ndarray of shape (S, 3), float64
        Translation (m, global) of the ego pose of each sample's LIDAR_TOP keyframe; ego
        distances are measured from it (xy).
    rack_sample : ndarray of shape (R,), int64
        Sample index of each bicycle-rack box.
    rack_translation, rack_size, rack_rotation : ndarray of shape (R, 3), (R, 3), (R, 4)
        Bicycle-rack boxes: centre (global, m), ``(w, l, h)`` (m), quaternion ``(w, x, y, z)``.
    lidar2global : ndarray of shape (S, 4, 4) or None
        LiDAR → global transform per sample (``ego2global @ lidar2ego``), when known.
    camera_sample : ndarray of shape (C,), int64 or None
        Sample index of each camera record, when calibration is known.
    camera_centre : ndarray of shape (C, 3), float64 or None
        Optical centre (m, global) of each camera at its own timestamp.
    source : dict
        Where the GT came from (dataroot, version, split or file).
    """

    boxes: EvalBoxes
    ego_translation: np.ndarray
    rack_sample: np.ndarray
    rack_translation: np.ndarray
    rack_size: np.ndarray
    rack_rotation: np.ndarray
    lidar2global: np.ndarray | None = None
    camera_sample: np.ndarray | None = None
    camera_centre: np.ndarray | None = None
    source: dict = dataclasses.field(default_factory=dict)

    @property
    def sample_tokens(self) -> tuple[str, ...]:
        return self.boxes.sample_tokens

    def subset(self, sample_tokens: Sequence[str]) -> "GroundTruth":
        """The ground truth of some samples only (in the given order)."""
        index = {t: i for i, t in enumerate(self.sample_tokens)}
        keep = np.array([index[t] for t in sample_tokens], dtype=np.int64)
        remap = np.full(len(self.sample_tokens), -1, dtype=np.int64)
        remap[keep] = np.arange(keep.size)

        def pick(sample: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            new = remap[sample]
            order = np.argsort(new[new >= 0], kind="stable")
            where = np.flatnonzero(new >= 0)[order]
            return where, new[where]

        where, new_sample = pick(self.boxes.sample)
        b = self.boxes
        boxes = EvalBoxes(
            tuple(sample_tokens), new_sample, b.translation[where], b.size[where], b.rotation[where],
            b.velocity[where], b.label[where], b.attribute[where], b.score[where], b.num_pts[where],
        )
        rwhere, rsample = pick(self.rack_sample)
        cam_sample = cam_centre = None
        if self.camera_sample is not None:
            cwhere, cam_sample = pick(self.camera_sample)
            cam_centre = self.camera_centre[cwhere]
        return GroundTruth(
            boxes=boxes,
            ego_translation=self.ego_translation[keep],
            rack_sample=rsample,
            rack_translation=self.rack_translation[rwhere],
            rack_size=self.rack_size[rwhere],
            rack_rotation=self.rack_rotation[rwhere],
            lidar2global=None if self.lidar2global is None else self.lidar2global[keep],
            camera_sample=cam_sample,
            camera_centre=cam_centre,
            source=dict(self.source),
        )
