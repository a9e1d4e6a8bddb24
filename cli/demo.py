"""``depthlabels demo``: targets for a built-in synthetic scene, written as PNGs."""

from __future__ import annotations

import click


@click.command("demo")
@click.option("--out", "out_dir", default="out/demo", show_default=True, type=click.Path(file_okay=False),
              help="Folder for the PNGs.")
@click.option("--seed", default=0, show_default=True, help="Seed of the synthetic dataset.")
@click.option("--real-sample", default=None, type=click.Path(file_okay=False, exists=True),
              help="Also draw a real sample: a folder with an mmdet3d info pkl, its JPEGs and LiDAR file.")
def demo(out_dir: str, seed: int, real_sample: str | None) -> None:
    """Build object-wise depth targets (default and crossdtr presets) for a small synthetic
    nuScenes dataset (written under OUT/dataroot) and write montages of the depth maps with
    their 2D boxes over the camera images."""
    from depthlabels.demo import run_demo

    for path in run_demo(out_dir, seed=seed, real_sample=real_sample):
        click.echo(f"wrote {path}")
