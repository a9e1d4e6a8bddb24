"""``depthlabels show``: a montage of one stored sample's cameras with depth maps and 2D boxes."""

from __future__ import annotations

import click

from cli._options import library_errors_exit_2


@click.command("show")
@click.argument("store", type=click.Path(file_okay=False))
@click.option("--sample", "sample", required=True, help="Sample token (or an integer index into the store).")
@click.option("--dataroot", default=None, type=click.Path(file_okay=False),
              help="Dataroot with the camera images [default: blank canvases].")
@click.option("--version", "version", default=None, help="Table folder [default: the store's dataset version].")
@click.option("--target", "target", default="depth", show_default=True,
              type=click.Choice(["depth", "lidar_depth", "object_lidar_depth"]), help="Which depth map to draw.")
@click.option("--scale", type=click.FloatRange(min=0.05, max=4.0), default=0.5, show_default=True,
              help="Scale of each camera tile.")
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False), help="Output image (.png / .jpg).")
@library_errors_exit_2
def show(store, sample, dataroot, version, target, scale, out) -> None:
    """Write a montage of the cameras of one sample of STORE (images, or blank canvases when the
    images are absent), the colour-mapped depth map and the 2D boxes over them."""
    from depthlabels.viz import write_store_montage

    info = write_store_montage(store, sample, out, dataroot=dataroot, version=version, target=target, scale=scale)
    click.echo(f"sample {info['token']}: {info['boxes']} boxes, {info['images']}/{info['cameras']} camera "
               f"images; wrote {out}")
