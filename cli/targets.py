"""``depthlabels targets``: object-wise depth targets for one sample of an mmdet3d info pkl."""

from __future__ import annotations

import click

from ._options import config_from_options, output_size_option, preset_option, stride_option, targets_option


@click.command("targets")
@click.option("--info", "info_path", required=True, type=click.Path(dir_okay=False),
              help="mmdet3d info pkl (v2 `data_list` or the old `infos` format).")
@click.option("--index", default=0, show_default=True, help="Which sample of the pkl (negative counts from the end).")
@click.option("--sample", "sample_token", default=None, help="Pick the sample by token instead of --index.")
@click.option("--data-root", default=None, type=click.Path(file_okay=False),
              help="Folder the pkl's relative image/LiDAR paths are relative to (default: the pkl's folder).")
@preset_option
@stride_option
@output_size_option
@targets_option()
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="Output .npz file.")
@click.option("--png", "png_path", default=None, type=click.Path(dir_okay=False),
              help="Also write an overlay montage (needs the camera images).")
def targets(info_path, index, sample_token, data_root, preset, stride, output_size, kinds, out_path, png_path) -> None:
    """Make depth targets for one sample of an info pkl and save them as .npz
    (depth, bins, owner, fg, boxes2d, valid, box_depth, cameras)."""
    from depthlabels.info_targets import write_info_targets

    summary = write_info_targets(info_path, out_path, png=png_path, index=index, token=sample_token,
                                 data_root=data_root, config=config_from_options(preset, stride, output_size),
                                 targets=kinds)
    click.echo(f"sample {summary.token}: {summary.boxes_painted} boxes painted in {summary.cameras} cameras, "
               f"fg fraction {summary.fg_fraction:.3f}; wrote {', '.join(map(str, summary.files))}")
