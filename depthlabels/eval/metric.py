"""Evaluation from a training loop: feed predictions batch by batch, compute the devkit's metrics.

:class:`DetectionMetric` collects the predictions of a validation pass in memory (no file is
written or read) and :meth:`~DetectionMetric.compute` evaluates them with :func:`evaluate`, so
its numbers are those of ``depthlabels eval`` on a results file with the same boxes.

Examples
--------
>>> from depthlabels.eval import DetectionMetric, load_gt             # doctest: +SKIP
>>> metric = DetectionMetric(load_gt("/data/nuscenes", "v1.0-trainval", "val"))  # doctest: +SKIP
>>> for batch in val_loader:                                           # doctest: +SKIP
...     metric.update(to_nuscenes_boxes(model(batch)))   # {sample_token: [box dict, ...]}
>>> metric.compute()["nd_score"]                                       # doctest: +SKIP
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ..data.categories import ATTRIBUTE_NAMES, DETECTION_CLASSES
from ..errors import ConfigError, ResultsError
from .config import DetectionConfig, load_config
from .containers import EvalBoxes, GroundTruth
from .driver import EvalResult, evaluate

__all__ = ["DetectionMetric"]


def _box_dicts(boxes: EvalBoxes) -> dict[str, list[dict[str, Any]]]:
    """Predictions as arrays → the submission's ``{sample_token: [box, ...]}`` (order kept)."""
    out: dict[str, list[dict[str, Any]]] = {token: [] for token in boxes.sample_tokens}
    own = boxes.sample if boxes.token_sample is None else boxes.token_sample
    for i in range(len(boxes)):
        out[boxes.sample_tokens[boxes.sample[i]]].append({
            "sample_token": boxes.sample_tokens[own[i]] if own[i] >= 0 else "",
            "translation": boxes.translation[i].tolist(), "size": boxes.size[i].tolist(),
            "rotation": boxes.rotation[i].tolist(), "velocity": boxes.velocity[i].tolist(),
            "detection_name": DETECTION_CLASSES[boxes.label[i]],
            "detection_score": float(boxes.score[i]),
            "attribute_name": "" if boxes.attribute[i] < 0 else ATTRIBUTE_NAMES[boxes.attribute[i]],
            **({"num_pts": int(boxes.num_pts[i])} if boxes.num_pts[i] != -1 else {}),
        })
    return out


class DetectionMetric:
    """The nuScenes detection metrics of predictions given batch by batch.

    Parameters
    ----------
    ground_truth : GroundTruth
        From :func:`~depthlabels.eval.load_gt` or :func:`~depthlabels.eval.read_gt_json`, loaded
        once for the whole training run.
    config : DetectionConfig, str or None
        As :func:`evaluate` takes it (None: ``detection_cvpr_2019``).
    subset : bool
        Evaluate only the samples updated (e.g. a quick pass over part of the split); without
        it, :meth:`compute` needs every sample of the ground truth, as the devkit does.
    strict : bool
        Refuse the inputs the devkit accepts but that look wrong instead of warning.
    meta : dict, optional
        The submission's ``meta`` (recorded in the summary).
    """

    def __init__(self, ground_truth: GroundTruth, config: DetectionConfig | str | None = None, *,
                 subset: bool = False, strict: bool = False, meta: Mapping | None = None) -> None:
        if not isinstance(ground_truth, GroundTruth):
            raise ConfigError(f"ground_truth: expected a GroundTruth (load_gt, read_gt_json), got "
                              f"{type(ground_truth).__name__}")
        self.ground_truth = ground_truth
        self.config = config if isinstance(config, DetectionConfig) else load_config(config or "detection_cvpr_2019")
        self.subset = subset
        self.strict = strict
        self.meta = dict(meta or {"use_camera": True, "use_lidar": False, "use_radar": False, "use_map": False,
                                  "use_external": False})
        self.result: EvalResult | None = None
        self._boxes: dict[str, list] = {}

    def reset(self) -> None:
        """Forget the predictions (start a new validation pass)."""
        self._boxes = {}
        self.result = None

    def update(self, predictions: Mapping[str, list] | EvalBoxes) -> None:
        """Add the predictions of some samples.

        Parameters
        ----------
        predictions : dict of str to list of dict, or EvalBoxes
            ``{sample_token: [box, ...]}`` with the submission's box dicts (``translation``,
            ``size`` (w, l, h), ``rotation`` (w, x, y, z), ``velocity``, ``detection_name``,
            ``detection_score``, ``attribute_name``; global frame), or a whole results document
            ``{"results": ..., "meta": ...}``, or predictions as arrays. A sample with no
            detection is given with an empty list.

        Raises
        ------
        ResultsError
            A sample given in an earlier update too.
        ConfigError
            Another type.
        """
        if isinstance(predictions, EvalBoxes):
            predictions = _box_dicts(predictions)
        elif isinstance(predictions, Mapping) and "results" in predictions and isinstance(predictions["results"],
                                                                                            Mapping):
            predictions = predictions["results"]
        elif not isinstance(predictions, Mapping):
            raise ConfigError(f"predictions: expected {{sample_token: [box, ...]}}, a results document or EvalBoxes, "
                              f"got {type(predictions).__name__}")
        again = [token for token in predictions if token in self._boxes]
        if again:
            raise ResultsError(f"predictions: sample {again[0]!r}, field 'results': given in an earlier update "
                               f"({len(again)} such samples); give each sample's boxes once")
        self._boxes.update({token: list(boxes) if isinstance(boxes, (list, tuple)) else boxes
                            for token, boxes in predictions.items()})
        self.result = None

    def compute(self) -> dict:
        """The devkit's ``metrics_summary`` of everything updated (``mean_ap``, ``nd_score``,
        ``label_aps``, ...), as ``depthlabels eval`` writes it; :attr:`result` holds the whole
        :class:`~depthlabels.eval.driver.EvalResult` (curves, matches)."""
        if self.result is None:
            self.result = evaluate({"meta": self.meta, "results": self._boxes}, self.ground_truth, self.config,
                                   subset=self.subset, strict=self.strict)
        return self.result.summary

    def __len__(self) -> int:
        """Number of samples updated."""
        return len(self._boxes)

    def num_boxes(self) -> int:
        """Number of boxes updated."""
        return int(np.sum([len(b) for b in self._boxes.values()], dtype=np.int64))
