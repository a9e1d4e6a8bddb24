"""One call for a whole evaluation run into a folder (what ``depthlabels eval`` does)."""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

from ..errors import ConfigError, DepthLabelsError
from .config import load_config
from .report import format_summary, write_report

if TYPE_CHECKING:
    from .driver import EvalResult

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


def _evaluate_in_parallel(results, load_truth, cfg, *, subset: bool, strict: bool, split) -> EvalResult:
    """Read the ground truth in a forked process while this one loads the compiled kernels and
    decodes the results (which use them): the two longest steps before the evaluation proper
    overlap. Sequential where fork is unavailable, on one core, or when the child cannot start or
    dies. Errors and warnings come in the order of the sequential run: the ground truth's first."""
    if not isinstance(results, (str, Path)) or not _can_fork():
        from .driver import evaluate

        gt = load_truth()
        return evaluate(results, gt, cfg, subset=subset, split=split(gt), strict=strict)
    wait_for_gt = _forked(load_truth)
    from .driver import evaluate_loaded
    from .loaders import load_results
    from .matching import load_kernels

    try:
        with warnings.catch_warnings(record=True) as caught:  # shown after the ground truth's
            warnings.simplefilter("always")
            load_kernels()
            loaded = _Outcome.of(lambda: load_results(results, cfg, strict=strict))
    finally:
        gt = wait_for_gt()  # (its error first; its warnings now)
    for w in caught:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    preds, meta = loaded.get()
    return evaluate_loaded(preds, meta, gt, cfg, source=str(results), subset=subset, split=split(gt))


class _Outcome:
    """A value or the error that computing it raised (raised again by :meth:`get`)."""

    def __init__(self, value=None, error: BaseException | None = None) -> None:
        self.value, self.error = value, error

    @classmethod
    def of(cls, compute) -> "_Outcome":
        try:
            return cls(compute())
        except DepthLabelsError as exc:
            return cls(error=exc)

    def get(self):
        if self.error is not None:
            raise self.error
        return self.value


def _can_fork() -> bool:
    """Whether another process can run beside this one: fork exists and this process may use
    more than one core (its affinity, not the machine's count)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return "fork" in multiprocessing.get_all_start_methods() and cores > 1


def _child(conn, compute) -> None:
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            value = compute()
        conn.send(("ok", value, [(str(w.message), w.category) for w in caught]))
    except DepthLabelsError as exc:
        conn.send(("error", exc, []))
    except BaseException as exc:  # noqa: BLE001 - the parent computes it again itself
        conn.send(("crash", repr(exc), []))
    finally:
        conn.close()


def _forked(compute):
    """Start ``compute()`` in a forked child; return the function that waits for its value
    (re-emitting the child's warnings, raising its DepthLabelsError)."""
    ctx = multiprocessing.get_context("fork")
    receive, send = ctx.Pipe(duplex=False)
    try:
        child = ctx.Process(target=_child, args=(send, compute), daemon=True)
        child.start()
    except OSError:  # no process to spare: compute it here, when asked
        receive.close()
        return compute
    finally:
        send.close()

    def wait():
        try:
            status, value, caught = receive.recv()
        except (EOFError, OSError):  # the child died (killed, out of memory)
            status, value, caught = "crash", None, []
        finally:
            receive.close()
            child.join()
        if status == "error":
            raise value
        if status == "crash":
            return compute()
        for message, category in caught:
            warnings.warn(message, category, stacklevel=3)
        return value

    return wait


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

        result = _evaluate_in_parallel(results, lambda: read_gt_json(gt_json), cfg, subset=subset, strict=strict,
                                       split=lambda gt: gt.source.get("split"))
    else:
        from .groundtruth import load_gt

        if not version or not split:
            raise ConfigError("ground truth: a dataroot needs a version and a split")
        result = _evaluate_in_parallel(results, lambda: load_gt(dataroot, version, split, strict=strict), cfg,
                                       subset=subset, strict=strict, split=lambda gt: split)
    files = list(write_report(result, out).values())
    texts = [format_summary(result.summary)]
    convention_warnings: list[str] = []
    if convention_check:
        from .conventions import check_conventions

        convention_warnings = check_conventions(result)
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
    return RunOutput(result=result, text="\n\n".join(texts), warnings=convention_warnings, files=files,
                     rays=rays, distance=distance)
