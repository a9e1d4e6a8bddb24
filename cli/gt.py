"""``depthlabels gt``: export filter-ready ground truth to a JSON file for later evals."""

from __future__ import annotations

import click

from ._options import dataset_options


@click.command("gt")
@click.option("--dataroot", required=True, type=click.Path(file_okay=False), help="nuScenes-format dataroot.")
@dataset_options("validation")
@click.option("--out", required=True, type=click.Path(dir_okay=False), help="The GT JSON file to write.")
@click.option("--no-cameras", is_flag=True, help="Do not record the camera centres (used by --ray-analysis).")
@click.option("--strict", is_flag=True, help="Split scenes absent from the tables are an error, not a warning.")
def gt(dataroot, version, split, out, no_cameras, strict):
    """Write the evaluation's ground truth of a split (boxes, velocities, num_pts, ego translation,
    bike racks, LiDAR pose, camera centres) so that `depthlabels eval --gt` needs no tables."""
    from depthlabels.eval.groundtruth import load_gt
    from depthlabels.eval.gt_json import write_gt_json

    from .evaluate import input_warnings_to_stderr

    with input_warnings_to_stderr():
        truth = load_gt(dataroot, version, split, cameras=not no_cameras, strict=strict)
    path = write_gt_json(truth, out)
    click.echo(f"wrote {len(truth.boxes)} GT boxes of {len(truth.sample_tokens)} samples to {path}")
