"""nuScenes detection evaluation, identical to nuscenes-devkit 1.2.0's ``DetectionEval``.

The pipeline (one module each): :mod:`.config` (settings and class rules), :mod:`.containers`
(the box and ground-truth arrays), :mod:`.loaders` (results JSON → arrays, validated),
:mod:`.oddities` (what the devkit accepts but looks wrong: warnings, or errors with ``strict``),
:mod:`.groundtruth` (GT from the tables' annotation columns), :mod:`.gt_json`
(the table-free GT file), :mod:`.filters` (class range, zero points, bike racks),
:mod:`.matching` (numba greedy matching), :mod:`.metrics` (PR curves, AP, TP errors, NDS),
:mod:`.driver` (``evaluate``: a file, a results dict or arrays), :mod:`.metric`
(``DetectionMetric``: ``update`` / ``compute`` from a training loop), :mod:`.report` (JSON files
and the printed table); analyses on top: :mod:`.distance` (per-distance bins), :mod:`.rays`
(false positives along the viewing ray), :mod:`.conventions` (swapped w/l, yaw offsets,
LiDAR-frame files), :mod:`.plots` (PNG curves); and :mod:`.head`, which decodes a DETR-style
head's raw outputs into a results file.

Examples
--------
>>> from depthlabels.eval import evaluate, load_gt                      # doctest: +SKIP
>>> result = evaluate("results.json", load_gt("/data/nuscenes", "v1.0-trainval", "val"))  # doctest: +SKIP
>>> result.summary["nd_score"]                                          # doctest: +SKIP
"""

from __future__ import annotations

from .._lazy import lazy_exports


_LAZY = {
    "DetectionConfig": "config",
    "load_config": "config",
    "TP_METRICS": "config",
    "EvalBoxes": "containers",
    "GroundTruth": "containers",
    "load_results": "loaders",
    "parse_results": "loaders",
    "load_gt": "groundtruth",
    "gt_from_tables": "groundtruth",
    "read_gt_json": "gt_json",
    "write_gt_json": "gt_json",
    "evaluate": "driver",
    "DetectionMetric": "metric",
    "EvalInputWarning": "oddities",
    "EvalResult": "driver",
    "MetricData": "metrics",
    "write_report": "report",
    "format_summary": "report",
    "pedestrian_line": "report",
    "evaluate_by_distance": "distance",
    "ray_analysis": "rays",
    "check_conventions": "conventions",
    "write_plots": "plots",
    "decode_outputs": "head",
}

__all__ = sorted(_LAZY)


__getattr__, __dir__ = lazy_exports(__name__, _LAZY, globals(), __all__)
