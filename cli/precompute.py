"""``depthlabels precompute``: depth targets of a whole dataset split into a zarr store."""

from __future__ import annotations

import signal
import sys
import time

import click

from ._format import format_bytes
from ._options import (config_from_options, dataset_options, hw_callback, output_size_option, preset_option,
                       stride_option, targets_option)


def parse_workers(ctx, param, value: str) -> int | str:
    """``--workers``: ``auto`` or a positive integer."""
    if value == "auto":
        return value
    try:
        count = int(value)
    except ValueError:
        count = 0
    if count < 1:
        raise click.BadParameter(f"expected 'auto' or a positive integer, got {value!r}")
    return count


@click.command("precompute")
@click.option("--dataroot", required=True, type=click.Path(file_okay=False, exists=True),
              help="nuScenes-format dataroot (tables under DATAROOT/VERSION).")
@dataset_options("required")
@click.option("--info", default=None, type=click.Path(dir_okay=False, exists=True),
              help="Read the samples from this info pkl (mmdet3d, BEVDet, BEVDepth) instead of the tables; paths in "
                   "it are relative to --dataroot. No --version / --split with it.")
@click.option("--out", "out", required=True, type=click.Path(dir_okay=True, file_okay=False),
              help="Store directory (STORE.zarr).")
@preset_option
@stride_option
@output_size_option
@click.option("--image-size", default=None, metavar="HxW", callback=hw_callback,
              help="Resize + crop each camera frame to this training size first (e.g. 512x1408; docs/formats.md).")
@targets_option()
@click.option("--no-maps", is_flag=True, help="Leave the dense maps out: geometry, box rows (and points) only.")
@click.option("--workers", default="auto", show_default=True, callback=parse_workers,
              help="Local worker processes, or auto (no more than the cores and the shards to compute).")
@click.option("--dask-scheduler", default=None, metavar="ADDR",
              help="Run on a Dask distributed cluster (tcp://host:8786); needs depthlabels[dask].")
@click.option("--shard-size", type=click.IntRange(min=1), default=None,
              help="Samples per shard, the unit of writing and resuming [default: 1024, docs/formats.md].")
@click.option("--overwrite", is_flag=True, help="Replace an existing store made with another configuration.")
@click.option("--force-unlock", is_flag=True, help="Break the store's writer lock whoever holds it.")
@click.option("--quiet", "-q", is_flag=True, help="No progress bar and no summary line.")
def precompute(dataroot, version, split, info, out, preset, stride, output_size, image_size, kinds, no_maps, workers,
               dask_scheduler, shard_size, overwrite, force_unlock, quiet) -> None:
    """Precompute object-wise depth targets for every sample of a split into a zarr store.

    The LiDAR target kinds also store the points projected into each camera. A rerun resumes
    and repairs: done shards that read back intact are skipped, the others recomputed. A store
    made with another configuration is refused unless --overwrite. One run at a time writes a
    store (a lock file STORE.lock beside it).
    """
    from depthlabels.precompute import precompute as run

    if info is not None and (version is not None or split is not None):
        raise click.BadParameter("an info pkl is a split already: give no --version / --split with it",
                                 param_hint="--info")
    if dask_scheduler is not None and workers not in ("auto", 1):
        raise click.BadParameter("give --workers or --dask-scheduler, not both", param_hint="--workers")
    config = config_from_options(preset, stride, output_size)

    bar = ProgressBar() if not quiet and sys.stderr.isatty() else None
    previous = signal.signal(signal.SIGTERM, _exit_on_sigterm)  # unwind: workers killed, lock released
    try:
        summary = run(dataroot, version, out, split=split, config=config, image_size=image_size, targets=kinds,
                      maps=not no_maps, workers=workers, dask_scheduler=dask_scheduler, overwrite=overwrite,
                      force_unlock=force_unlock, shard_size=shard_size, info=info, progress=bar)
    finally:
        signal.signal(signal.SIGTERM, previous)
        if bar is not None:
            bar.close()
    if not quiet:
        repaired = f", {summary.repaired} damaged repaired" if summary.repaired else ""
        click.echo(
            f"precompute: {summary.total} samples ({summary.written} written, {summary.skipped} already done"
            f"{repaired}) in {summary.seconds:.1f} s, {summary.samples_per_second:.1f} samples/s, "
            f"{format_bytes(summary.bytes_total)} ({format_bytes(summary.bytes_per_sample)}/sample) -> {summary.path}"
        )


def _exit_on_sigterm(signum, frame) -> None:
    raise SystemExit(128 + signum)


class ProgressBar:
    """Progress on stderr: ``samples 1234/34000 (3.6%)  312.5 samples/s  ETA 1m45s``.

    The rate is an exponential moving average of the rate between reports (half-life
    ``halflife`` seconds), so the ETA neither jumps with one slow work unit nor trusts the
    first seconds (start-up: worker processes, tables, compilation).
    """

    def __init__(self, halflife: float = 20.0, clock=time.monotonic) -> None:
        self.halflife, self.clock = halflife, clock
        self.rate: float | None = None
        self._last: tuple[float, int] | None = None
        self.text = ""

    def __call__(self, finished: int, todo: int) -> None:
        now = self.clock()
        if self._last is not None and finished > self._last[1] and now > self._last[0]:
            dt = now - self._last[0]
            instant = (finished - self._last[1]) / dt
            keep = 0.5 ** (dt / self.halflife)
            self.rate = instant if self.rate is None else keep * self.rate + (1 - keep) * instant
        if self._last is None or finished > self._last[1]:
            self._last = (now, finished)
        pct = 100.0 * finished / todo if todo else 100.0
        rate = f"{self.rate:.1f} samples/s" if self.rate else "-- samples/s"
        eta = _duration((todo - finished) / self.rate) if self.rate else "--"
        self.text = f"samples {finished}/{todo} ({pct:.1f}%)  {rate}  ETA {eta}"
        click.echo("\r" + self.text + "\033[K", nl=False, err=True)

    def close(self) -> None:
        if self.text:
            click.echo("", err=True)


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    if seconds >= 3600:
        return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m"
    if seconds >= 60:
        return f"{seconds // 60}m{seconds % 60:02d}s"
    return f"{seconds}s"
