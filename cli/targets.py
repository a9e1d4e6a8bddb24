"""``depthlabels targets``: object-wise depth targets for one sample of an mmdet3d info pkl."""

from __future__ import annotations

from pathlib import Path

import click

from cli._options import config_from_options, library_errors_exit_2, output_size_option, preset_option, stride_option


@click.command("targets")
@click.option("--info", "info_path", required=True, type=click.Path(dir_okay=False),
              help="mmdet3d info pkl (v2 `data_list` or the old `infos` format).")
@click.option("--index", default=0, show_default=True, help="Which sample of the pkl.")
@click.option("--sample", "sample_token", default=None, help="Pick the sample by token instead of --index.")
@click.option("--data-root", default=None, type=click.Path(file_okay=False),
              help="Folder the pkl's relative image/LiDAR paths are relative to (default: the pkl's folder).")
@preset_option
@stride_option
@output_size_option
@click.option("--targets", "kinds", default="objects", show_default=True,
              help="Comma-separated subset of objects,lidar,object-lidar (lidar needs the point cloud).")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="Output .npz file.")
@click.option("--png", "png_path", default=None, type=click.Path(dir_okay=False), help="Also write an overlay montage.")
@library_errors_exit_2
def targets(info_path, index, sample_token, data_root, preset, stride, output_size, kinds, out_path, png_path) -> None:
    """Make depth targets for one sample of an info pkl and save them as .npz
    (depth, bins, owner, fg, boxes2d, valid, box_depth, cameras)."""
    import numpy as np

    from depthlabels import object_depth_targets
    from depthlabels.targets import parse_targets
    from depthlabels.data.mmdet3d import load_info_pkl
    from depthlabels.errors import DatasetError

    config = config_from_options(preset, stride, output_size)
    root = Path(data_root) if data_root else Path(info_path).parent
    samples = load_info_pkl(info_path, data_root=root)
    if sample_token is not None:
        matches = [s for s in samples if s.token == sample_token]
        if not matches:
            raise DatasetError(f"{info_path}: no sample with token {sample_token!r}")
        sample = matches[0]
    else:
        if not 0 <= index < len(samples):
            raise DatasetError(f"{info_path}: --index {index} out of range (the pkl has {len(samples)} samples)")
        sample = samples[index]
    kinds = parse_targets(kinds)
    points = None
    if "lidar" in kinds or "object-lidar" in kinds:
        from depthlabels.data.points import load_points

        points = load_points(sample.lidar.filename)
    size = sample.cameras[0].image_size
    if any(c.image_size != size for c in sample.cameras):
        raise DatasetError(f"{info_path}: sample {sample.token}: cameras of different sizes "
                           f"({sorted({c.image_size for c in sample.cameras})}); one call takes one image size")
    result = object_depth_targets(
        sample.gt.boxes, np.stack([c.lidar2img for c in sample.cameras]), size, config,
        labels=sample.gt.detection_name, points=points, targets=kinds,
    )
    arrays = {k: getattr(result, k) for k in ("depth", "bins", "owner", "fg", "boxes2d", "valid", "box_depth")}
    for k in ("lidar_depth", "object_lidar_depth"):
        if getattr(result, k) is not None:
            arrays[k] = getattr(result, k)
    np.savez_compressed(out_path, cameras=np.array([c.channel for c in sample.cameras]), **arrays)
    click.echo(f"sample {sample.token}: {int(result.valid.sum())} boxes painted in {len(sample.cameras)} cameras, "
               f"fg fraction {result.fg.mean():.3f}; wrote {out_path}")
    if png_path:
        import cv2

        from depthlabels.viz import montage, overlay_targets, write_image

        tiles = []
        for m, cam in enumerate(sample.cameras):
            image = cv2.imread(cam.filename) if cam.filename else None
            tiles.append(overlay_targets(image, size, result.depth[m], config, result.boxes2d[m], result.valid[m]))
        write_image(png_path, montage(tiles, [c.channel for c in sample.cameras], depth_max=config.depth_max))
        click.echo(f"wrote {png_path}")
