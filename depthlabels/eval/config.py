"""The detection-evaluation configuration and the nuScenes class rules, as data.

:class:`DetectionConfig` carries the eight fields of the devkit's ``DetectionConfig`` (its JSON
files load unchanged) plus the per-class rules that the devkit hard-codes in its functions
(which TP metrics a class ignores, the yaw period of barriers, the attributes of each class),
so that no rule is an ``if`` chain in the algorithm.
"""

from __future__ import annotations

import dataclasses
import json
import math
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from ..data.categories import DETECTION_CLASSES
from ..errors import ConfigError

__all__ = [
    "DetectionConfig",
    "load_config",
    "BIKE_RACK_CATEGORY",
    "TP_METRICS",
    "DEVKIT_TP_NAMES",
]

#: Category whose boxes remove the bicycles and motorcycles inside them from the evaluation.
BIKE_RACK_CATEGORY = "static_object.bicycle_rack"

#: The five true-positive metrics, in the devkit's order.
TP_METRICS: tuple[str, ...] = ("trans_err", "scale_err", "orient_err", "vel_err", "attr_err")

#: Short names the devkit prints for the mean TP errors.
DEVKIT_TP_NAMES: dict[str, str] = {
    "trans_err": "mATE", "scale_err": "mASE", "orient_err": "mAOE", "vel_err": "mAVE", "attr_err": "mAAE",
}

_DEVKIT_KEYS = (
    "class_range", "dist_fcn", "dist_ths", "dist_th_tp", "min_recall", "min_precision",
    "max_boxes_per_sample", "mean_ap_weight",
)


def _default_ignored() -> dict[str, tuple[str, ...]]:
    return {"traffic_cone": ("attr_err", "vel_err", "orient_err"), "barrier": ("attr_err", "vel_err")}


def _default_periods() -> dict[str, float]:
    return {"barrier": math.pi}


@dataclasses.dataclass(frozen=True)
class DetectionConfig:
    """Settings of the nuScenes detection evaluation (devkit ``DetectionConfig`` + class rules).

    Attributes
    ----------
    class_range : dict of str to float
        Per class, the ego distance (m, xy) below which boxes are evaluated (strict ``<``).
        Its key order is the class order of every output. Keys must be the ten detection names.
    dist_fcn : str
        Matching distance; only ``"center_distance"`` (xy centre distance, m) exists.
    dist_ths : tuple of float
        Matching thresholds (m); a prediction matches when its distance is strictly below.
    dist_th_tp : float
        The threshold whose matches give the TP errors; one of ``dist_ths``.
    min_recall, min_precision : float
        Recall below / precision below which the AP and TP curves are clipped.
    max_boxes_per_sample : int
        Most predictions a sample may carry (a larger sample is an error).
    mean_ap_weight : float
        Weight of mAP in the NDS (the TP scores weigh 1 each).
    ignored_tp_metrics : dict of str to tuple of str
        Per class, TP metrics reported as NaN (the devkit: traffic_cone has no attribute,
        velocity or orientation error; barrier has no attribute or velocity error).
    yaw_period : dict of str to float
        Per class, the period (rad) of the orientation error; others use 2π (barrier: π).
    """

    class_range: Mapping[str, float]
    dist_fcn: str = "center_distance"
    dist_ths: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
    dist_th_tp: float = 2.0
    min_recall: float = 0.1
    min_precision: float = 0.1
    max_boxes_per_sample: int = 500
    mean_ap_weight: float = 5
    ignored_tp_metrics: Mapping[str, tuple[str, ...]] = dataclasses.field(default_factory=_default_ignored)
    yaw_period: Mapping[str, float] = dataclasses.field(default_factory=_default_periods)

    def __post_init__(self) -> None:
        def bad(field: str, expected: str, got: Any) -> ConfigError:
            return ConfigError(f"DetectionConfig.{field}: expected {expected}, got {got!r}")

        if not isinstance(self.class_range, Mapping) or set(self.class_range) != set(DETECTION_CLASSES):
            raise bad("class_range", f"a mapping with exactly the keys {list(DETECTION_CLASSES)}", self.class_range)
        for name, rng in self.class_range.items():
            if isinstance(rng, bool) or not isinstance(rng, (int, float)) or not rng > 0:
                raise bad(f"class_range[{name!r}]", "a positive number (m)", rng)
        if self.dist_fcn != "center_distance":
            raise bad("dist_fcn", "'center_distance'", self.dist_fcn)
        ths = tuple(self.dist_ths)
        if not ths or any(isinstance(t, bool) or not isinstance(t, (int, float)) or not t > 0 for t in ths):
            raise bad("dist_ths", "a non-empty list of positive thresholds (m)", self.dist_ths)
        object.__setattr__(self, "dist_ths", ths)
        if self.dist_th_tp not in ths:
            raise bad("dist_th_tp", f"one of dist_ths {list(ths)}", self.dist_th_tp)
        if not (isinstance(self.min_recall, (int, float)) and 0 <= self.min_recall <= 1):
            raise bad("min_recall", "a number in [0, 1]", self.min_recall)
        if not (isinstance(self.min_precision, (int, float)) and 0 <= self.min_precision < 1):
            raise bad("min_precision", "a number in [0, 1)", self.min_precision)
        if isinstance(self.max_boxes_per_sample, bool) or not isinstance(self.max_boxes_per_sample, int) \
                or self.max_boxes_per_sample < 1:
            raise bad("max_boxes_per_sample", "a positive integer", self.max_boxes_per_sample)
        if not isinstance(self.mean_ap_weight, (int, float)) or self.mean_ap_weight < 0:
            raise bad("mean_ap_weight", "a non-negative number", self.mean_ap_weight)
        for name, metrics in self.ignored_tp_metrics.items():
            if name not in DETECTION_CLASSES or not set(metrics) <= set(TP_METRICS):
                raise bad("ignored_tp_metrics", f"class -> subset of {list(TP_METRICS)}", {name: metrics})
        for name, period in self.yaw_period.items():
            if name not in DETECTION_CLASSES or not period > 0:
                raise bad("yaw_period", "class -> positive period (rad)", {name: period})
        object.__setattr__(self, "class_range", dict(self.class_range))
        object.__setattr__(self, "ignored_tp_metrics", {k: tuple(v) for k, v in self.ignored_tp_metrics.items()})
        object.__setattr__(self, "yaw_period", dict(self.yaw_period))

    # -- derived -------------------------------------------------------------------------
    @property
    def class_names(self) -> tuple[str, ...]:
        """Class names in output order (the key order of ``class_range``)."""
        return tuple(self.class_range)

    def period_of(self, class_name: str) -> float:
        """Orientation-error period (rad) of a class."""
        return float(self.yaw_period.get(class_name, 2 * math.pi))

    def tp_metric_ignored(self, class_name: str, metric: str) -> bool:
        """Whether ``metric`` is reported as NaN for ``class_name``."""
        return metric in self.ignored_tp_metrics.get(class_name, ())

    # -- (de)serialisation ------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The devkit's eight keys, then the class rules (what metrics_summary.json records under
        ``cfg``; :meth:`from_dict` of it gives an equal config, and the devkit's own
        ``DetectionConfig.deserialize`` reads it too, ignoring the rules)."""
        return {
            "class_range": dict(self.class_range),
            "dist_fcn": self.dist_fcn,
            "dist_ths": list(self.dist_ths),
            "dist_th_tp": self.dist_th_tp,
            "min_recall": self.min_recall,
            "min_precision": self.min_precision,
            "max_boxes_per_sample": self.max_boxes_per_sample,
            "mean_ap_weight": self.mean_ap_weight,
            "ignored_tp_metrics": {name: list(metrics) for name, metrics in self.ignored_tp_metrics.items()},
            "yaw_period": dict(self.yaw_period),
        }

    @classmethod
    def from_dict(cls, content: Mapping[str, Any], *, source: str = "config") -> "DetectionConfig":
        """Build from a devkit-style dict; the class-rule keys are optional."""
        if not isinstance(content, Mapping):
            raise ConfigError(f"{source}: expected a JSON object, got {type(content).__name__}")
        missing = [k for k in _DEVKIT_KEYS if k not in content]
        if missing:
            raise ConfigError(f"{source}: missing key(s) {missing}")
        known = set(_DEVKIT_KEYS) | {"ignored_tp_metrics", "yaw_period"}
        extra = sorted(set(content) - known)
        if extra:
            raise ConfigError(f"{source}: unknown key(s) {extra}")
        kwargs = {k: content[k] for k in content}
        try:
            return cls(**kwargs)
        except ConfigError as exc:
            raise ConfigError(f"{source}: {exc}") from None


def load_config(name_or_path: str | Path = "detection_cvpr_2019") -> DetectionConfig:
    """Load a named configuration shipped with the package, or a devkit-style JSON file.

    Parameters
    ----------
    name_or_path : str or Path
        ``"detection_cvpr_2019"`` (the default devkit configuration) or the path of a JSON
        file with the devkit's keys.
    """
    text: str
    source = str(name_or_path)
    path = Path(name_or_path)
    if path.suffix == ".json" or path.exists():
        if not path.is_file():
            raise ConfigError(f"{source}: configuration file not found")
        text = path.read_text()
    else:
        resource = resources.files(__package__).joinpath("configs", f"{name_or_path}.json")
        if not resource.is_file():
            shipped = sorted(p.name[:-5] for p in resources.files(__package__).joinpath("configs").iterdir()
                             if p.name.endswith(".json"))
            raise ConfigError(f"unknown configuration {source!r}: expected one of {shipped} or a JSON file")
        text = resource.read_text()
    try:
        content = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{source}: not valid JSON ({exc})") from None
    return DetectionConfig.from_dict(content, source=source)
