"""``depthlabels show``: a montage of one stored sample's cameras with depth maps and 2D boxes."""

from __future__ import annotations

import click

from depthlabels.viz.show import DEPTH_MAPS


@click.command("show")
@click.argument("store", type=click.Path(file_okay=False))
@click.option("--sample", "sample", required=True,
              help="Sample token, or an index into the store (negative counts from the end; `inspect --tokens`).")
@click.option("--dataroot", default=None, type=click.Path(file_okay=False),
              help="Dataroot with the camera images [default: the dataroot the store records].")
@click.option("--version", "version", default=None, help="Table folder [default: the store's dataset version].")
@click.option("--no-images", is_flag=True, help="Draw on blank canvases instead of the camera images.")
@click.option("--target", "target", default="depth", show_default=True, type=click.Choice(DEPTH_MAPS),
              help="Which depth map to draw.")
@click.option("--scale", type=click.FloatRange(min=0.05, max=4.0), default=0.5, show_default=True,
              help="Scale of each camera tile.")
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False), help="Output image (.png / .jpg).")
def show(store, sample, dataroot, version, no_images, target, scale, out) -> None:
    """Write a montage of the cameras of one sample of STORE (its camera images, or blank
    canvases with --no-images or where an image is missing), the colour-mapped depth map and
    the 2D boxes over them."""
    from depthlabels.viz import write_store_montage

    if no_images and dataroot is not None:
        raise click.BadParameter("give --dataroot or --no-images, not both", param_hint="--no-images")
    info = write_store_montage(store, sample, out, dataroot=dataroot, version=version, images=not no_images,
                               target=target, scale=scale)
    for note in info["notes"]:
        click.echo(f"note: no image for {note}; drew a blank panel", err=True)
    click.echo(f"sample {info['token']}: {info['boxes']} boxes, {info['images']}/{info['cameras']} camera "
               f"images; wrote {out}")
