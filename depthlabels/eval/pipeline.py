"""One call for a whole evaluation run into a folder (what ``depthlabels eval`` does)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Sequence

from ..errors import ConfigError
from .config import load_config
from .driver import EvalResult, evaluate
from .report import format_summary, write_report

__all__ = ["run_evaluation", "RunOutput", "format_rays", "format_distance"]


@dataclasses.dataclass(frozen=True, eq=False)
class RunOutput:
    """What :func:`run_evaluation` produced.

    Attributes
    ----------
    result : EvalResult
    text : str
        The report: the devkit's table, the pedestrian line, the optional tables.
    warnings : list of str
        The convention check's findings.
    files : list of Path
        Every file written, in the order written (``metrics_summary.json``,
        ``metrics_details.json``, then ``metrics_distance.json``, ``ray_analysis.json`` and
        ``plots/*.png`` as asked).
    rays, distance : dict or None
        The ray analysis and the per-distance metrics, when asked for.
    """

    result: EvalResult
    text: str
    warnings: list[str]
    files: list[Path]
    rays: dict | None = None
    distance: dict | None = None


def format_rays(rays: dict) -> str:
    """A table of the ray analysis."""
    lines = [f"Depth-ray false positives (angle <= {rays['angle_tol_deg']:g} deg from the "
             f"{rays['origin']} ray of a GT box, depth off by >= {rays['threshold']:g} m):",
             "%-20s\t%-8s\t%-8s\t%-6s\t%-8s\t%-6s" % ("Object Class", "FP", "ray FP", "rate", "dup/GT", "max")]
    for name, c in rays["classes"].items():
        lines.append("%-20s\t%-8d\t%-8d\t%-6.3f\t%-8.3f\t%-6d" % (
            name, c["false_positives"], c["ray_false_positives"], c["rate"], c["ray_fp_per_gt_hit"],
            c["max_per_gt"]))
    return "\n".join(lines)


def format_distance(distance: dict) -> str:
    """A table of the per-distance-bin metrics."""
    lines = ["Per distance bin (m):", "%-10s\t%-7s\t%-7s\t%-6s\t%-6s\t%-6s\t%-6s\t%-6s\t%-6s\t%-6s" % (
        "bin", "GT", "pred", "mAP", "mATE", "mASE", "mAOE", "mAVE", "mAAE", "NDS")]
    for label, d in distance.items():
        e = d["tp_errors"]
        lines.append("%-10s\t%-7d\t%-7d\t%-6.3f\t%-6.3f\t%-6.3f\t%-6.3f\t%-6.3f\t%-6.3f\t%-6.3f" % (
            label, d["num_gt"], d["num_pred"], d["mean_ap"], e["trans_err"], e["scale_err"], e["orient_err"],
            e["vel_err"], e["attr_err"], d["nd_score"]))
    return "\n".join(lines)


def run_evaluation(
    results: str | Path,
    out: str | Path,
    *,
    gt_json: str | Path | None = None,
    dataroot: str | Path | None = None,
    version: str | None = None,
    split: str | None = None,
    config: str | Path = "detection_cvpr_2019",
    plots: bool = False,
    ray_analysis: bool = False,
    ray_angle_deg: float = 1.0,
    distance_bins: str | Sequence[float] | None = None,
    subset: bool = False,
    convention_check: bool = True,
    strict: bool = False,
) -> RunOutput:
    """Evaluate ``results`` against a GT JSON file or a dataroot and write everything into ``out``.

    Writes ``metrics_summary.json``, ``metrics_details.json``, and with the options
    ``metrics_distance.json``, ``ray_analysis.json``, ``plots/*.png``; the returned
    :class:`RunOutput` lists them all. ``strict``: refuse the inputs the devkit accepts but that
    look wrong (see :func:`~depthlabels.eval.loaders.load_results`) instead of warning.
    """
    if (gt_json is None) == (dataroot is None):
        raise ConfigError("ground truth: give either a GT JSON file or a dataroot (with version and split)")
    cfg = load_config(config)
    if distance_bins is not None:
        from .distance import parse_bins

        distance_bins = parse_bins(distance_bins)  # fail before the (slow) loading
    if gt_json is not None:
        from .gt_json import read_gt_json

        gt = read_gt_json(gt_json)
        split_name = gt.source.get("split")
    else:
        from .groundtruth import load_gt

        if not version or not split:
            raise ConfigError("ground truth: a dataroot needs a version and a split")
        gt = load_gt(dataroot, version, split, strict=strict)
        split_name = split
    result = evaluate(results, gt, cfg, subset=subset, split=split_name, strict=strict)
    files = list(write_report(result, out).values())
    texts = [format_summary(result.summary)]
    warnings: list[str] = []
    if convention_check:
        from .conventions import check_conventions

        warnings = check_conventions(result)
    distance = rays = None
    if distance_bins is not None:
        from .distance import evaluate_by_distance

        distance = evaluate_by_distance(result, distance_bins)
        path = Path(out) / "metrics_distance.json"
        path.write_text(json.dumps(distance, indent=2))
        files.append(path)
        texts.append(format_distance(distance))
    if ray_analysis:
        from .rays import ray_analysis as analyse

        rays = analyse(result, angle_tol_deg=ray_angle_deg)
        path = Path(out) / "ray_analysis.json"
        path.write_text(json.dumps(rays, indent=2))
        files.append(path)
        texts.append(format_rays(rays))
    if plots:
        from .plots import write_plots

        files.extend(write_plots(result, Path(out) / "plots"))
    return RunOutput(result=result, text="\n\n".join(texts), warnings=warnings, files=files,
                     rays=rays, distance=distance)
