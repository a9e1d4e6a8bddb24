"""From matches to the nuScenes metrics: PR curves, AP, TP errors, NDS.

Each function is the devkit's arithmetic on arrays, in the devkit's order of operations, so the
numbers agree to the last few ulps: cumulative TP/FP counts, ``np.interp`` onto 101 recall
points (``right=0``), a NaN-aware cumulative mean of each TP error re-sampled at the
interpolated confidences, ``calc_ap`` (precision clipped at ``min_precision`` above
``min_recall``) and ``calc_tp`` (mean error between ``min_recall`` and the largest recall
reached), NaN for the TP metrics a class ignores, and ``nanmean`` over classes.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Mapping

import numpy as np

from ..errors import ConfigError
from .config import TP_METRICS, DetectionConfig

__all__ = [
    "NELEM",
    "MetricData",
    "cummean",
    "accumulate",
    "calc_ap",
    "calc_tp",
    "summarize",
    "threshold_key",
]

#: Recall points of every curve (0 %, 1 %, ..., 100 %).
NELEM = 101

_FIELDS = ("recall", "precision", "confidence", "trans_err", "vel_err", "scale_err", "orient_err", "attr_err")


@dataclasses.dataclass(frozen=True, eq=False)
class MetricData:
    """The interpolated curves of one class at one threshold (devkit ``DetectionMetricData``).

    All fields are ndarrays of shape (101,), float64, indexed by the recall points
    ``linspace(0, 1, 101)``: precision, confidence (0 beyond the largest recall reached) and
    the cumulative-mean TP errors (m, m/s, 1 - IoU, rad, 1 - accuracy).
    """

    recall: np.ndarray
    precision: np.ndarray
    confidence: np.ndarray
    trans_err: np.ndarray
    vel_err: np.ndarray
    scale_err: np.ndarray
    orient_err: np.ndarray
    attr_err: np.ndarray

    @classmethod
    def no_predictions(cls) -> "MetricData":
        """Curves of a class without matches: precision 0, all errors 1."""
        ones = np.ones(NELEM)
        return cls(np.linspace(0, 1, NELEM), np.zeros(NELEM), np.zeros(NELEM),
                   ones, ones.copy(), ones.copy(), ones.copy(), ones.copy())

    @property
    def max_recall_ind(self) -> int:
        """Index of the last recall point with a non-zero confidence (0 if none)."""
        nonzero = np.nonzero(self.confidence)[0]
        return int(nonzero[-1]) if len(nonzero) else 0

    @property
    def max_recall(self) -> float:
        return float(self.recall[self.max_recall_ind])

    def to_dict(self) -> dict[str, list[float]]:
        """The devkit's serialisation (metrics_details.json entry)."""
        return {name: getattr(self, name).tolist() for name in _FIELDS}

    def __post_init__(self) -> None:
        for name in _FIELDS:
            shape = np.shape(getattr(self, name))
            if shape != (NELEM,):
                raise ConfigError(f"MetricData.{name}: expected shape ({NELEM},) (one value per recall point), "
                                  f"got {shape}")

    @classmethod
    def from_dict(cls, content: Mapping[str, list[float]]) -> "MetricData":
        """From the devkit's serialisation (a metrics_details.json entry)."""
        missing = [name for name in _FIELDS if name not in content]
        if missing:
            raise ConfigError(f"MetricData: missing key(s) {missing}")
        return cls(**{name: np.asarray(content[name], dtype=np.float64) for name in _FIELDS})


def cummean(x: np.ndarray) -> np.ndarray:
    """NaN-aware cumulative mean; all-NaN input gives ones (an error of 1 everywhere).

    Parameters
    ----------
    x : ndarray of shape (M,), float64

    Returns
    -------
    ndarray of shape (M,), float64
        ``mean(x[:i+1])`` over the non-NaN entries (0 while there are none).
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 1:
        raise ConfigError(f"cummean: expected a 1-D array, got shape {x.shape}")
    isnan = np.isnan(x)
    if int(isnan.sum()) == len(x):
        return np.ones(len(x))
    sums = np.nancumsum(x)
    counts = np.cumsum(~isnan)
    return np.divide(sums, counts, out=np.zeros_like(sums), where=counts != 0)


def accumulate(score_sorted: np.ndarray, is_tp: np.ndarray, npos: int,
               errors: Mapping[str, np.ndarray]) -> MetricData:
    """PR curve and TP-error curves of one class at one threshold.

    Parameters
    ----------
    score_sorted : ndarray of shape (P,), float64
        Scores in visit order (descending).
    is_tp : ndarray of shape (P,), bool
        Whether each visited prediction is a true positive.
    npos : int
        Number of ground-truth boxes of the class (after filtering).
    errors : dict of str to ndarray of shape (M,)
        ``trans_err``, ``vel_err``, ``scale_err``, ``orient_err``, ``attr_err`` of the M
        true positives, in visit order.

    Returns
    -------
    MetricData
    """
    is_tp = np.asarray(is_tp)
    score_sorted = np.asarray(score_sorted, dtype=np.float64)
    if is_tp.ndim != 1 or score_sorted.shape != is_tp.shape:
        raise ConfigError(f"accumulate: score_sorted and is_tp must be 1-D of one length, got {score_sorted.shape} "
                          f"and {is_tp.shape}")
    is_tp = is_tp.astype(bool)
    n_tp = int(is_tp.sum())
    if isinstance(npos, bool) or not isinstance(npos, (int, np.integer)) or npos < 0 or 0 < npos < n_tp:
        raise ConfigError(f"accumulate: npos: expected 0 (no ground truth) or an integer >= the {n_tp} true "
                          f"positives, got {npos!r}")
    if np.any(np.diff(score_sorted) > 0):
        raise ConfigError("accumulate: score_sorted must be in visit order (non-increasing scores)")
    for key in TP_METRICS:
        if key not in errors or np.shape(errors[key]) != (n_tp,):
            raise ConfigError(f"accumulate: errors[{key!r}]: expected shape ({n_tp},) (one per true positive), got "
                              f"{np.shape(errors[key]) if key in errors else 'nothing'}")
    if npos == 0 or n_tp == 0:
        return MetricData.no_predictions()
    tp = np.cumsum(is_tp).astype(float)
    fp = np.cumsum(~is_tp).astype(float)
    conf = np.asarray(score_sorted, dtype=np.float64)
    match_conf = conf[is_tp]

    prec = tp / (fp + tp)
    rec = tp / float(npos)
    rec_interp = np.linspace(0, 1, NELEM)
    prec = np.interp(rec_interp, rec, prec, right=0)
    conf = np.interp(rec_interp, rec, conf, right=0)

    curves = {}
    for key in TP_METRICS:
        tmp = cummean(np.asarray(errors[key], dtype=np.float64))
        curves[key] = np.interp(conf[::-1], match_conf[::-1], tmp[::-1])[::-1]
    return MetricData(recall=rec_interp, precision=prec, confidence=conf, **curves)


def _check_fraction(name: str, value: float, *, upper_open: bool = False) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) or \
            not (0 <= value < 1 if upper_open else 0 <= value <= 1):
        raise ConfigError(f"{name}: expected a number in [0, {'1)' if upper_open else '1]'}, got {value!r}")


def _check_metric_data(md: object) -> None:
    if not isinstance(md, MetricData):
        raise ConfigError(f"md: expected a MetricData, got {type(md).__name__}")


def calc_ap(md: MetricData, min_recall: float, min_precision: float) -> float:
    """Average precision above ``min_recall``, with precision clipped at ``min_precision``.

    Parameters
    ----------
    md : MetricData
    min_recall : float
        In [0, 1] (the devkit asserts it).
    min_precision : float
        In [0, 1).

    Returns
    -------
    float
        In [0, 1].

    Raises
    ------
    ConfigError
        ``md`` not a MetricData, or a bound out of its range.
    """
    _check_metric_data(md)
    _check_fraction("min_recall", min_recall)
    _check_fraction("min_precision", min_precision, upper_open=True)
    prec = np.copy(md.precision)
    prec = prec[round(100 * min_recall) + 1:]
    prec -= min_precision
    prec[prec < 0] = 0
    return float(np.mean(prec)) / (1.0 - min_precision)


def calc_tp(md: MetricData, min_recall: float, metric_name: str) -> float:
    """Mean TP error between ``min_recall`` (excluded) and the largest recall reached (included).

    Parameters
    ----------
    md : MetricData
    min_recall : float
        In [0, 1].
    metric_name : str
        One of ``TP_METRICS``.

    Returns
    -------
    float
        The mean error (1.0 when the largest recall is below ``min_recall``).

    Raises
    ------
    ConfigError
        ``md`` not a MetricData, ``min_recall`` out of [0, 1], an unknown metric.
    """
    _check_metric_data(md)
    _check_fraction("min_recall", min_recall)
    if metric_name not in TP_METRICS:
        raise ConfigError(f"metric_name: expected one of {list(TP_METRICS)}, got {metric_name!r}")
    first_ind = round(100 * min_recall) + 1
    last_ind = md.max_recall_ind
    if last_ind < first_ind:
        return 1.0
    return float(np.mean(getattr(md, metric_name)[first_ind: last_ind + 1]))


def threshold_key(threshold: float) -> str:
    """A threshold as metrics_summary.json spells it (``0.5``, ``1.0``)."""
    return json.dumps(threshold)


def summarize(md: Mapping[tuple[str, float], MetricData], config: DetectionConfig) -> dict:
    """The devkit's ``metrics_summary`` (without ``eval_time`` and ``meta``).

    Parameters
    ----------
    md : dict of (class name, threshold) to MetricData
    config : DetectionConfig

    Returns
    -------
    dict
        ``label_aps``, ``mean_dist_aps``, ``mean_ap``, ``label_tp_errors``, ``tp_errors``,
        ``tp_scores``, ``nd_score`` and ``cfg``, keyed and ordered as the devkit writes them.
    """
    if not isinstance(config, DetectionConfig):
        raise ConfigError(f"config: expected a DetectionConfig, got {type(config).__name__}")
    missing = [(name, th) for name in config.class_names for th in config.dist_ths if (name, th) not in md]
    if missing:
        raise ConfigError(f"md: no MetricData for {missing[:3]} ({len(missing)} (class, threshold) pairs missing)")
    label_aps: dict[str, dict[str, float]] = {}
    label_tp: dict[str, dict[str, float]] = {}
    for name in config.class_names:
        label_aps[name] = {
            threshold_key(th): calc_ap(md[(name, th)], config.min_recall, config.min_precision)
            for th in config.dist_ths
        }
        label_tp[name] = {}
        for metric in TP_METRICS:
            if config.tp_metric_ignored(name, metric):
                label_tp[name][metric] = float("nan")
            else:
                label_tp[name][metric] = calc_tp(md[(name, config.dist_th_tp)], config.min_recall, metric)
    mean_dist_aps = {name: float(np.mean(list(aps.values()))) for name, aps in label_aps.items()}
    mean_ap = float(np.mean(list(mean_dist_aps.values())))
    tp_errors = {}
    for metric in TP_METRICS:
        values = np.array([label_tp[name][metric] for name in config.class_names], dtype=np.float64)
        tp_errors[metric] = float(np.nanmean(values)) if np.any(~np.isnan(values)) else float("nan")
    tp_scores = {metric: max(0.0, 1.0 - tp_errors[metric]) for metric in TP_METRICS}
    total = float(config.mean_ap_weight * mean_ap + np.sum(list(tp_scores.values())))
    nd_score = total / float(config.mean_ap_weight + len(tp_scores))
    return {
        "label_aps": label_aps,
        "mean_dist_aps": mean_dist_aps,
        "mean_ap": mean_ap,
        "label_tp_errors": label_tp,
        "tp_errors": tp_errors,
        "tp_scores": tp_scores,
        "nd_score": nd_score,
        "cfg": config.to_dict(),
    }
