"""``depthlabels synth``: write a synthetic nuScenes-format dataroot."""

from __future__ import annotations

import click

from depthlabels.data.synth import VERSIONS


@click.command("synth")
@click.argument("out", type=click.Path(file_okay=False, writable=True))
@click.option("--scenes", type=click.IntRange(min=1), default=2, show_default=True, help="Number of scenes.")
@click.option("--samples", type=click.IntRange(min=1), default=10, show_default=True,
              help="Keyframes per scene (2 Hz).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seed; the same arguments write the same bytes.")
@click.option("--version", "version", type=click.Choice(sorted(VERSIONS)), default="v1.0-mini",
              show_default=True, help="Table version (folder OUT/VERSION); picks the official scene names.")
@click.option("--val-scenes", type=click.IntRange(min=0), default=None,
              help="Number of val scenes [default: half, rounded up, at most the official val count].")
@click.option("--boxes-per-sample", type=click.FloatRange(min=0, min_open=True), default=30.0, show_default=True,
              help="Mean annotations per keyframe, about.")
@click.option("--sweeps", type=click.IntRange(min=0), default=1, show_default=True,
              help="Non-keyframe sample_data per sensor between keyframes.")
@click.option("--lidar", is_flag=True, help="Also write LIDAR_TOP .pcd.bin files.")
@click.option("--images", is_flag=True, help="Also write 1600x900 camera JPEGs with the boxes drawn.")
@click.option("--no-results", is_flag=True, help="Do not write OUT/results.json (noisy detections of the val scenes).")
@click.option("--infos", is_flag=True,
              help="Also write OUT/nuscenes_infos_{train,val}.pkl (mmdet3d v2) and *_legacy.pkl (docs/data.md).")
def synth(out, scenes, samples, seed, version, val_scenes, boxes_per_sample, sweeps, lidar, images, no_results,
          infos):
    """Write a synthetic nuScenes dataroot OUT that the official devkit loads.

    OUT/VERSION/*.json holds the 13 tables and splits.json, OUT/maps/ the map rasters and
    OUT/results.json noisy detections of the val scenes (docs/synth.md).
    """
    from depthlabels.data.synth import write_synthetic_dataset

    root = write_synthetic_dataset(
        out, scenes=scenes, samples=samples, seed=seed, version=version, lidar=lidar, images=images,
        results=not no_results, boxes_per_sample=boxes_per_sample, sweeps=sweeps, val_scenes=val_scenes, infos=infos,
    )
    click.echo(f"dataroot: {root}")
    click.echo(f"tables:   {root / version}")
    if not no_results:
        click.echo(f"results:  {root / 'results.json'}")
    if infos:
        from depthlabels.data.synth import INFO_LAYOUTS, info_pkl_path

        for layout in INFO_LAYOUTS:
            click.echo(f"infos:    {', '.join(str(info_pkl_path(root, s, layout)) for s in ('train', 'val'))}")
