"""AP and TP errors per ego-distance bin.

Each bin ``[lo, hi)`` (m, xy distance from the sample's LIDAR_TOP ego pose) is evaluated as
its own dataset: the filtered ground truth and the filtered predictions whose centres fall in
the bin, matched and scored exactly as the full evaluation. A prediction and its ground truth
on opposite sides of a bin edge do not match; bins are a view for analysis, not a partition of
the overall numbers.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..errors import ConfigError
from .driver import EvalResult, match_classes
from .filters import ego_distance
from .metrics import summarize

__all__ = ["evaluate_by_distance", "parse_bins", "bin_label"]


def parse_bins(text: str | Sequence[float]) -> tuple[float, ...]:
    """``"0,20,30,40,50"`` (or a sequence) → increasing bin edges (m); at least two."""
    if isinstance(text, str):
        try:
            edges = tuple(float(v) for v in text.split(",") if v.strip())
        except ValueError:
            raise ConfigError(f"distance bins: expected comma-separated metres such as 0,20,30,40,50, "
                              f"got {text!r}") from None
    else:
        edges = tuple(float(v) for v in text)
    if len(edges) < 2 or any(not np.isfinite(e) or e < 0 for e in edges) or any(
            b <= a for a, b in zip(edges, edges[1:])):
        raise ConfigError(f"distance bins: expected at least two increasing non-negative edges, got {text!r}")
    return edges


def bin_label(lo: float, hi: float) -> str:
    """``"0-20"`` for the bin [0, 20)."""
    def f(x: float) -> str:
        return f"{x:g}"

    return f"{f(lo)}-{f(hi)}"


def evaluate_by_distance(result: EvalResult, edges: Sequence[float] | str) -> dict[str, dict]:
    """Per-bin metrics of an evaluation.

    Parameters
    ----------
    result : EvalResult
        A finished evaluation (its filtered boxes are re-used).
    edges : sequence of float or str
        Bin edges in metres, e.g. ``(0, 20, 30, 40, 50)`` or ``"0,20,30,40,50"``.

    Returns
    -------
    dict of str to dict
        Per bin label (``"0-20"``): ``range`` [lo, hi), ``num_gt``, ``num_pred`` and the
        devkit summary keys ``label_aps``, ``mean_dist_aps``, ``mean_ap``,
        ``label_tp_errors``, ``tp_errors``, ``tp_scores``, ``nd_score``.
    """
    edges = parse_bins(edges)
    gt_all = result.ground_truth
    ego = gt_all.ego_translation
    gt_dist = ego_distance(result.gt.translation, ego[result.gt.sample])
    pred_dist = ego_distance(result.preds.translation, ego[result.pred_sample])
    out: dict[str, dict] = {}
    n_samples = len(gt_all.sample_tokens)
    for lo, hi in zip(edges, edges[1:]):
        g = (gt_dist >= lo) & (gt_dist < hi)
        p = (pred_dist >= lo) & (pred_dist < hi)
        md, _ = match_classes(result.preds.select(p), result.pred_match_sample[p], result.gt.select(g), n_samples,
                              result.config)
        summary = summarize(md, result.config)
        summary.pop("cfg")
        out[bin_label(lo, hi)] = {"range": [lo, hi], "num_gt": int(g.sum()), "num_pred": int(p.sum()), **summary}
    return out
