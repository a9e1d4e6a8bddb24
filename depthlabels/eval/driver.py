"""The evaluation driver: results + ground truth → the devkit's metrics.

``evaluate`` checks that the results cover exactly the ground-truth samples (or, with
``subset=True``, evaluates only the samples the results contain), filters both sides as the
devkit does, matches each class at every threshold with one numba kernel call, and turns the
matches into the devkit's ``metrics_summary`` and ``metrics_details``.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import time
from pathlib import Path
from typing import Mapping, NamedTuple

import numpy as np

from ..errors import ConfigError, ResultsError
from ..data.categories import DETECTION_CLASSES
from .config import DetectionConfig, load_config
from .containers import EvalBoxes, GroundTruth
from .filters import filter_mask
from .matching import greedy_match, load_kernels, pair_errors, quaternion_yaw, sort_order
from .metrics import MetricData, accumulate, summarize

__all__ = ["evaluate", "evaluate_loaded", "EvalResult", "ClassMatches", "match_classes", "align_samples"]

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True, eq=False)
class ClassMatches:
    """The matching of one class.

    Attributes
    ----------
    pred_index : ndarray of shape (P,), int64
        Rows of the filtered predictions of the class, in visit order (descending score).
    gt_index : ndarray of shape (T, P), int64
        Per threshold, the row of the filtered ground truth each visited prediction matched,
        or -1 (false positive).
    npos : int
        Ground-truth boxes of the class after filtering.
    """

    pred_index: np.ndarray
    gt_index: np.ndarray
    npos: int


@dataclasses.dataclass(frozen=True, eq=False)
class EvalResult:
    """Everything an evaluation produced.

    Attributes
    ----------
    summary : dict
        The devkit's ``metrics_summary.json`` content (``label_aps``, ``mean_ap``, ...,
        ``nd_score``, ``eval_time``, ``cfg``, ``meta``).
    metric_data : dict of (class name, threshold) to MetricData
        The curves (``metrics_details.json``).
    matches : dict of class name to ClassMatches
    preds, gt : EvalBoxes
        The filtered predictions and ground truth (rows that ``matches`` index).
    pred_sample : ndarray of shape (len(preds),), int64
        Each filtered prediction's sample index in ``ground_truth.sample_tokens`` (the sample
        it is listed under: its ego pose and racks apply).
    pred_match_sample : ndarray of shape (len(preds),), int64
        The sample whose ground truth each filtered prediction is matched against: its own
        ``sample_token`` field, as in the devkit (-1: no ground-truth sample); equal to
        ``pred_sample`` unless the file lists boxes under another sample.
    ground_truth : GroundTruth
        The ground truth evaluated against (a subset with ``subset=True``).
    config : DetectionConfig
    filter_counts : dict of str to FilterCounts
        ``"pred"`` and ``"gt"``.
    raw_preds : EvalBoxes
        All predictions as loaded (before filtering).
    raw_pred_sample : ndarray of shape (len(raw_preds),), int64
        Their sample indices in ``ground_truth.sample_tokens``.
    """

    summary: dict
    metric_data: dict
    matches: dict
    preds: EvalBoxes
    gt: EvalBoxes
    pred_sample: np.ndarray
    pred_match_sample: np.ndarray
    ground_truth: GroundTruth
    config: DetectionConfig
    filter_counts: dict
    raw_preds: EvalBoxes
    raw_pred_sample: np.ndarray

    def details(self) -> dict:
        """The devkit's ``metrics_details.json`` content (keys ``"car:0.5"``, ...)."""
        return {f"{name}:{th}": md.to_dict() for (name, th), md in self.metric_data.items()}


class _TPFields(NamedTuple):
    """The fields of some boxes that the TP errors read, gathered once per class."""

    xy: np.ndarray  # (M, 2) float64, m, global
    velocity: np.ndarray  # (M, 2) float64, m/s
    size: np.ndarray  # (M, 3) float64, (w, l, h) m
    yaw: np.ndarray  # (M,) float64, rad (the devkit's quaternion_yaw, its rounding)
    attribute: np.ndarray  # (M,) int8, -1 = none

    @classmethod
    def gather(cls, boxes: EvalBoxes, rows: np.ndarray) -> "_TPFields":
        return cls(boxes.translation[rows, :2], boxes.velocity[rows], boxes.size[rows],
                   quaternion_yaw(boxes.rotation[rows]), boxes.attribute[rows])


def align_samples(preds: EvalBoxes, gt: GroundTruth, *, subset: bool = False,
                  source: str = "results", split: str | None = None) -> tuple[GroundTruth, np.ndarray]:
    """Check the results' samples against the ground truth's; map each prediction to a GT sample.

    Returns
    -------
    gt : GroundTruth
        ``gt`` itself, or its subset of the results' samples when ``subset``.
    pred_gt_sample : ndarray of shape (len(preds),), int64
        Index of each prediction's sample in ``gt.sample_tokens``.

    Raises
    ------
    ResultsError
        A results sample that is not in the ground truth (always), or a ground-truth sample
        absent from the results (unless ``subset``).
    """
    where = f"split {split!r}" if split else "the ground truth"
    index = {t: i for i, t in enumerate(gt.sample_tokens)}
    foreign = [t for t in preds.sample_tokens if t not in index]
    if foreign:
        raise ResultsError(f"{source}: sample {foreign[0]!r}, field 'results': not a sample of {where} "
                           f"({len(foreign)} such samples)")
    if subset:
        gt = gt.subset(preds.sample_tokens)
        index = {t: i for i, t in enumerate(gt.sample_tokens)}
    elif len(preds.sample_tokens) != len(index):
        present = set(preds.sample_tokens)
        missing = [t for t in gt.sample_tokens if t not in present]
        raise ResultsError(f"{source}: sample {missing[0]!r}, field 'results': missing from the results "
                           f"({len(missing)} of {len(index)} samples of {where} missing; the devkit needs every "
                           "sample, possibly with an empty list; pass subset=True / --subset to evaluate only "
                           "the samples present)")
    sample_map = np.array([index[t] for t in preds.sample_tokens], dtype=np.int64)
    return gt, sample_map[preds.sample] if len(preds) else np.zeros(0, np.int64)


def match_classes(preds: EvalBoxes, pred_sample: np.ndarray, gt: EvalBoxes, n_samples: int,
                  config: DetectionConfig) -> tuple[dict, dict]:
    """Match and accumulate every class at every threshold (filtered inputs).

    Parameters
    ----------
    preds : EvalBoxes
        Filtered predictions, rows in file order.
    pred_sample : ndarray of shape (len(preds),), int64
        Each prediction's ground-truth sample index (the sample it is matched in; -1: none, a
        false positive).
    gt : EvalBoxes
        Filtered ground truth, grouped by sample (``gt.sample`` non-decreasing).
    n_samples : int
        Number of ground-truth samples.
    config : DetectionConfig

    Returns
    -------
    metric_data : dict of (class, threshold) to MetricData
    matches : dict of class to ClassMatches
    """
    ths = config.dist_ths
    codes = np.arange(len(DETECTION_CLASSES) + 1)
    # rows of each class, in row order (a stable sort): the devkit's flat order within the class
    pred_by_label = np.argsort(preds.label, kind="stable")
    pred_bounds = np.searchsorted(preds.label[pred_by_label], codes)
    gt_by_label = np.argsort(gt.label, kind="stable")
    gt_bounds = np.searchsorted(gt.label[gt_by_label], codes)
    metric_data: dict = {}
    matches: dict = {}
    for name in config.class_names:
        code = DETECTION_CLASSES.index(name)
        gi = gt_by_label[gt_bounds[code]:gt_bounds[code + 1]]
        pi = pred_by_label[pred_bounds[code]:pred_bounds[code + 1]]
        npos = int(gi.size)
        if npos == 0:
            for th in ths:
                metric_data[(name, th)] = MetricData.no_predictions()
            matches[name] = ClassMatches(np.zeros(0, np.int64), np.full((len(ths), 0), -1, np.int64), 0)
            continue
        ptr = np.searchsorted(gt.sample[gi], np.arange(n_samples + 2), side="left").astype(np.int64)
        order = sort_order(preds.score[pi])
        pi = pi[order]  # visit order from here on: local prediction k is row pi[k]
        in_sample = np.where(pred_sample[pi] >= 0, pred_sample[pi], n_samples)  # n_samples: one without GT
        local = greedy_match(np.arange(pi.size, dtype=np.int64), in_sample, preds.translation[pi, :2], ptr,
                             gt.translation[gi, :2], ths)
        matches[name] = ClassMatches(pi, np.where(local >= 0, gi[np.maximum(local, 0)], -1), npos)
        scores = preds.score[pi]
        period = config.period_of(name)
        # the class's matched predictions (at any threshold) and its GT, gathered once
        hit = np.flatnonzero((local >= 0).any(axis=0))
        pred = _TPFields.gather(preds, pi[hit])
        truth = _TPFields.gather(gt, gi)
        slot = np.full(pi.size, -1, dtype=np.int64)
        slot[hit] = np.arange(hit.size)
        for t, th in enumerate(ths):
            is_tp = local[t] >= 0
            k = slot[is_tp]  # rows of ``pred``
            g = local[t][is_tp]  # rows of ``truth``
            trans, vel, scale, orient = pair_errors(pred.xy[k], truth.xy[g], pred.velocity[k], truth.velocity[g],
                                                    pred.size[k], truth.size[g], pred.yaw[k], truth.yaw[g], period)
            gt_attr = truth.attribute[g]
            acc = np.where(gt_attr < 0, np.nan, (gt_attr == pred.attribute[k]).astype(np.float64))
            errors = {"trans_err": trans, "vel_err": vel, "scale_err": scale, "orient_err": orient,
                      "attr_err": 1 - acc}
            metric_data[(name, th)] = accumulate(scores, is_tp, npos, errors)
    return metric_data, matches


def evaluate(results: str | Path | Mapping | EvalBoxes, ground_truth: GroundTruth,
             config: DetectionConfig | str | None = None, *, meta: Mapping | None = None, subset: bool = False,
             split: str | None = None, strict: bool = False) -> EvalResult:
    """nuScenes detection metrics, identical to the devkit's ``DetectionEval``.

    Parameters
    ----------
    results : str, Path, dict or EvalBoxes
        A results JSON file; the same document in memory (``{"meta": ..., "results":
        {sample_token: [box, ...]}}``, e.g. from a training loop); or predictions as arrays
        (:class:`EvalBoxes`, global frame).
    ground_truth : GroundTruth
        From :func:`depthlabels.eval.load_gt` (tables) or :func:`read_gt_json`.
    config : DetectionConfig, str or None
        A configuration, a shipped name / JSON path, or None for ``detection_cvpr_2019``.
    meta : dict, optional
        The results' ``meta`` when ``results`` is an EvalBoxes.
    subset : bool
        Evaluate only the ground-truth samples present in the results (without it, a missing
        sample is an error, as in the devkit).
    split : str, optional
        Name of the split, for messages.
    strict : bool
        Refuse what the devkit evaluates but that looks wrong (a non-unit quaternion, a score
        above 1, ...) instead of one :class:`~depthlabels.eval.oddities.EvalInputWarning` per kind.

    Returns
    -------
    EvalResult

    Raises
    ------
    ResultsError
        Malformed results (what the devkit refuses; with ``strict`` also its oddities), or
        samples that do not match the ground truth.
    ConfigError
        ``results`` or ``ground_truth`` of another type, or a bad configuration.
    """
    if not isinstance(config, DetectionConfig):
        config = load_config(config or "detection_cvpr_2019")
    if not isinstance(ground_truth, GroundTruth):
        raise ConfigError(f"ground_truth: expected a GroundTruth (load_gt, read_gt_json), got "
                          f"{type(ground_truth).__name__}")
    source = "results"
    if isinstance(results, EvalBoxes):
        from .loaders import check_boxes

        check_boxes(results, strict=strict)
        preds, meta = results, dict(meta or {})
    elif isinstance(results, Mapping):
        from .loaders import parse_results

        preds, meta = parse_results(results, config=config, strict=strict)
    elif isinstance(results, (str, Path)):
        from .loaders import load_results

        source = str(results)
        preds, meta = load_results(results, config, strict=strict)
    else:
        raise ConfigError(f"results: expected a results file path, a results dict or EvalBoxes, got "
                          f"{type(results).__name__}")
    return evaluate_loaded(preds, meta, ground_truth, config, source=source, subset=subset, split=split)


def evaluate_loaded(preds: EvalBoxes, meta, ground_truth: GroundTruth, config: DetectionConfig, *,
                    source: str = "results", subset: bool = False, split: str | None = None) -> EvalResult:
    """:func:`evaluate` of predictions already loaded and checked (``load_results``, ``parse_results``
    or ``check_boxes``); ``source`` names them in messages."""
    gt_all, pred_gt_sample = align_samples(preds, ground_truth, subset=subset, source=source, split=split)
    pred_match_sample = _match_samples(preds, gt_all, pred_gt_sample)
    n_samples = len(gt_all.sample_tokens)
    gt_rows_sample = gt_all.boxes.sample

    pred_keep, pred_counts = filter_mask(preds, pred_gt_sample, gt_all, config)
    gt_keep, gt_counts = filter_mask(gt_all.boxes, gt_rows_sample, gt_all, config)
    preds_f = preds.select(pred_keep)
    pred_sample_f = pred_gt_sample[pred_keep]
    pred_match_f = pred_match_sample[pred_keep]
    gt_f = gt_all.boxes.select(gt_keep)

    load_kernels()  # one-time cost of a process (numba cache), kept out of eval_time
    start = time.time()
    metric_data, matches = match_classes(preds_f, pred_match_f, gt_f, n_samples, config)
    summary = summarize(metric_data, config)
    eval_time = time.time() - start
    summary = {**{k: v for k, v in summary.items() if k != "cfg"}, "eval_time": eval_time,
               "cfg": summary["cfg"], "meta": copy.copy(meta)}
    log.info("evaluated %d predictions against %d GT boxes in %d samples: mAP %.4f, NDS %.4f",
             len(preds_f), len(gt_f), n_samples, summary["mean_ap"], summary["nd_score"])
    return EvalResult(
        summary=summary, metric_data=metric_data, matches=matches, preds=preds_f, gt=gt_f,
        pred_sample=pred_sample_f, pred_match_sample=pred_match_f, ground_truth=gt_all, config=config,
        filter_counts={"pred": pred_counts, "gt": gt_counts}, raw_preds=preds, raw_pred_sample=pred_gt_sample,
    )


def _match_samples(preds: EvalBoxes, gt: GroundTruth, pred_gt_sample: np.ndarray) -> np.ndarray:
    """Per prediction, the ground-truth sample it is matched in: its own ``sample_token`` field
    (the devkit's ``gt_boxes[pred_box.sample_token]``), -1 when that is no evaluated sample."""
    if preds.token_sample is None:
        return pred_gt_sample
    index = {t: i for i, t in enumerate(gt.sample_tokens)}
    key_to_gt = np.array([index.get(t, -1) for t in preds.sample_tokens], dtype=np.int64)
    own = preds.token_sample
    return np.where(own >= 0, key_to_gt[np.maximum(own, 0)], -1)
