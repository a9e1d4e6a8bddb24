"""``depthlabels precompute``: depth targets of a whole dataset split into a zarr store."""

from __future__ import annotations

import sys

import click

from ._format import format_bytes
from ._options import (config_from_options, hw_callback, output_size_option, preset_option, stride_option,
                       targets_option, dataset_options)


@click.command("precompute")
@click.option("--dataroot", required=True, type=click.Path(file_okay=False, exists=True),
              help="nuScenes-format dataroot (tables under DATAROOT/VERSION).")
@dataset_options("required")
@click.option("--out", "out", required=True, type=click.Path(dir_okay=True, file_okay=False),
              help="Store directory (STORE.zarr).")
@preset_option
@stride_option
@output_size_option
@click.option("--image-size", default=None, metavar="HxW", callback=hw_callback,
              help="Resize + crop each camera frame to this training size first (e.g. 512x1408; docs/formats.md).")
@targets_option()
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Local worker processes.")
@click.option("--dask-scheduler", default=None, metavar="ADDR",
              help="Run on a Dask distributed cluster (tcp://host:8786); needs depthlabels[dask].")
@click.option("--block-size", type=click.IntRange(min=1), default=None,
              help="Samples per task [default: about 8 tasks per worker, at most 32].")
@click.option("--overwrite", is_flag=True, help="Replace an existing store made with another configuration.")
@click.option("--quiet", "-q", is_flag=True, help="No progress bar and no summary line.")
def precompute(dataroot, version, split, out, preset, stride, output_size, image_size, kinds, workers,
               dask_scheduler, block_size, overwrite, quiet) -> None:
    """Precompute object-wise depth targets for every sample of a split into a zarr store.

    A rerun resumes: samples already done are skipped. A store made with another
    configuration is refused unless --overwrite.
    """
    from depthlabels.precompute import precompute as run

    if dask_scheduler is not None and workers != 1:
        raise click.BadParameter("give --workers or --dask-scheduler, not both", param_hint="--workers")
    config = config_from_options(preset, stride, output_size)

    bar = _ProgressBar() if not quiet and sys.stderr.isatty() else None
    try:
        summary = run(dataroot, version, out, split=split, config=config, image_size=image_size, targets=kinds,
                      workers=workers, dask_scheduler=dask_scheduler, overwrite=overwrite, block_size=block_size,
                      progress=bar)
    finally:
        if bar is not None:
            bar.close()
    if not quiet:
        click.echo(
            f"precompute: {summary.total} samples ({summary.written} written, {summary.skipped} already done) "
            f"in {summary.seconds:.1f} s, {summary.samples_per_second:.1f} samples/s, "
            f"{format_bytes(summary.bytes_total)} ({format_bytes(summary.bytes_per_sample)}/sample) -> {summary.path}"
        )


class _ProgressBar:
    """A click progress bar on stderr, opened at the first report (when the work is known)."""

    def __init__(self) -> None:
        self._bar = None

    def __call__(self, finished: int, todo: int) -> None:
        if self._bar is None:
            self._bar = click.progressbar(length=todo, label="samples", file=sys.stderr, show_pos=True, show_eta=True)
            self._bar.__enter__()
        self._bar.update(finished - self._bar.pos)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.__exit__(None, None, None)
