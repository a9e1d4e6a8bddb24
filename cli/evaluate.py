"""``depthlabels eval``: nuScenes detection metrics identical to the official devkit."""

from __future__ import annotations

import contextlib
import warnings

import click

from ._options import dataset_options


@click.command("eval")
@click.argument("results", type=click.Path(dir_okay=False))
@click.option("--dataroot", type=click.Path(file_okay=False), default=None,
              help="nuScenes-format dataroot (DATAROOT/VERSION/*.json).")
@dataset_options("validation")
@click.option("--gt", "gt_json", type=click.Path(dir_okay=False), default=None,
              help="A GT JSON file from `depthlabels gt` (instead of --dataroot).")
@click.option("--out", required=True, type=click.Path(file_okay=False), help="Output folder.")
@click.option("--config", "config", default="detection_cvpr_2019", show_default=True,
              help="A shipped configuration name or a devkit-style JSON file.")
@click.option("--plots", is_flag=True, help="Write PNG PR and TP-error curves to OUT/plots (needs matplotlib).")
@click.option("--ray-analysis", is_flag=True, help="Count false positives on a GT box's viewing ray (docs/eval.md).")
@click.option("--ray-angle", type=float, default=1.0, show_default=True, help="Angular tolerance of --ray-analysis (deg).")
@click.option("--distance-bins", default=None, metavar="EDGES",
              help="AP and TP errors per ego-distance bin, e.g. 0,20,30,40,50 (m).")
@click.option("--subset", is_flag=True,
              help="Evaluate only the samples present in the results (default: a missing sample is an error).")
@click.option("--no-convention-check", is_flag=True, help="Skip the swapped-w/l / yaw-offset / frame check.")
@click.option("--strict", is_flag=True,
              help="Refuse what the devkit evaluates but looks wrong (non-unit quaternions, scores above 1, ...; "
                   "docs/eval.md) instead of one warning per kind.")
def evaluate(results, dataroot, version, split, gt_json, out, config, plots, ray_analysis, ray_angle,
             distance_bins, subset, no_convention_check, strict):
    """Evaluate RESULTS.json (nuScenes submission format) against --dataroot or --gt.

    Writes OUT/metrics_summary.json and OUT/metrics_details.json (the devkit's files) and prints
    the devkit's table and the pedestrian AP at 0.5 / 1 / 4 m.
    """
    from depthlabels.eval.pipeline import run_evaluation

    ctx = click.get_current_context()
    dataroot_given = ctx.get_parameter_source("dataroot") == click.core.ParameterSource.COMMANDLINE
    if gt_json is not None and dataroot_given:
        raise click.BadParameter("give either --gt or --dataroot, not both", param_hint="--gt")
    if gt_json is None and not dataroot_given:
        raise click.UsageError("the ground truth is missing: give --dataroot D --version V --split S, or --gt GT.json")
    with input_warnings_to_stderr():
        run = run_evaluation(
            results, out, gt_json=gt_json, dataroot=dataroot if gt_json is None else None,
            version=version, split=split, config=config, plots=plots, ray_analysis=ray_analysis,
            ray_angle_deg=ray_angle, distance_bins=distance_bins, subset=subset,
            convention_check=not no_convention_check, strict=strict)
    click.echo(run.text)
    for warning in run.warnings:
        click.echo(f"warning: {warning}", err=True)
    click.echo(f"\n{written_line(out, run.files)}")


@contextlib.contextmanager
def input_warnings_to_stderr():
    """Print each :class:`~depthlabels.eval.oddities.EvalInputWarning` raised inside as one
    ``warning: ...`` line on stderr (after the block); other warnings pass on unchanged."""
    from depthlabels.eval.oddities import EvalInputWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", EvalInputWarning)
        yield
    for w in caught:
        if issubclass(w.category, EvalInputWarning):
            click.echo(f"warning: {w.message}", err=True)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)


def written_line(out, files) -> str:
    """``wrote N files into OUT: a.json, b.json, plots/c.png`` (paths relative to OUT)."""
    from pathlib import Path

    out = Path(out)
    names = [str(Path(f).relative_to(out)) if Path(f).is_relative_to(out) else str(f) for f in files]
    return f"wrote {len(names)} files into {out}: {', '.join(names)}"
