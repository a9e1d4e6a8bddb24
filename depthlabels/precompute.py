"""Precompute object-wise depth targets for a whole nuScenes-format dataset into a zarr store.

``precompute(dataroot, version, out, ...)`` reads the tables, creates (or resumes) the store,
then fills it block by block: serially, in a local process pool (``workers=N``) or on a Dask
distributed cluster (``dask_scheduler=ADDRESS``). Each worker opens the tables and the store
itself and writes its own samples' chunks; ``done[i]`` is set after sample i's chunks, so a
run killed at any moment and rerun gives the arrays of an uninterrupted run (docs/formats.md).

Per sample (:func:`sample_targets`): the reader's :class:`~depthlabels.data.info.SampleInfo`
(boxes of the detection classes, every point count) → optional resize + crop of the camera
frame (:meth:`depthlabels.frame.CameraFrame.fit`) → ``object_depth_targets``
with the config's class / visibility / point filters.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import threading
import time
import uuid
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from .config import DepthConfig
from .errors import ConfigError, DatasetError
from .frame import CameraFrame
from .targets import parse_targets

__all__ = [
    "sample_targets",
    "PrecomputeJob",
    "PrecomputeSummary",
    "precompute",
    "parse_targets",
]

log = logging.getLogger(__name__)


# -- one sample ---------------------------------------------------------------------------------
def sample_targets(
    sample,
    config: DepthConfig,
    *,
    image_size: Sequence[int] | None = None,
    targets: Sequence[str] = ("objects",),
    points: np.ndarray | None = None,
):
    """Depth targets of one reader sample, in the store's camera frame.

    Parameters
    ----------
    sample : depthlabels.data.SampleInfo
        Cameras (lidar2img, sizes) and LiDAR-frame GT boxes with names, point counts and visibility.
    config : DepthConfig
        Its class / visibility / point filters apply to the sample's boxes.
    image_size : (H, W) or None
        Resize + crop every camera frame to this size first (:meth:`CameraFrame.fit`); None
        keeps the source frame (all cameras must then share one size).
    targets : sequence of str
        Target kinds (see ``object_depth_targets``).
    points : ndarray (P, 3+) float, optional
        LiDAR points in the LiDAR frame (metres), needed by the ``lidar`` / ``object-lidar`` targets.

    Returns
    -------
    DepthTargets
    """
    from .geometry import apply_image_aug
    from .targets import object_depth_targets

    sizes = sample.image_sizes
    lidar2img = sample.lidar2img
    if image_size is not None:
        frames = [CameraFrame.fit(s, image_size) for s in sizes]
        lidar2img = apply_image_aug(lidar2img, np.stack([f.matrix for f in frames]))
        size = tuple(int(v) for v in image_size)
    else:
        if len(sizes) and not np.all(sizes == sizes[0]):
            raise DatasetError(f"sample {sample.token!r}: cameras of different sizes "
                               f"{sorted({tuple(s) for s in sizes.tolist()})}; pass an image size "
                               "(--image-size HxW) to bring them to one frame")
        size = tuple(int(v) for v in sizes[0])
    gt = sample.gt
    num_points = gt.num_points if np.all(gt.num_lidar_pts >= 0) and np.all(gt.num_radar_pts >= 0) else None
    return object_depth_targets(
        gt.boxes, lidar2img, size, config,
        labels=gt.detection_name, num_points=num_points, visibility=gt.visibility,
        points=points, targets=tuple(targets),
    )


# -- the job ------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class PrecomputeJob:
    """What every worker needs to fill its blocks (picklable, sent to processes / Dask workers).

    ``dataroot`` and ``store`` are absolute paths that every worker must see.
    """

    dataroot: str
    version: str
    store: str
    config: DepthConfig
    targets: tuple[str, ...]
    image_size: tuple[int, int] | None
    cameras: tuple[str, ...]
    classes: tuple[str, ...]
    run_id: str = ""


_STATE: dict[str, Any] = {}
_STATE_LOCK = threading.Lock()


def _worker_state(job: PrecomputeJob) -> dict[str, Any]:
    """This process's tables and store writer for ``job``'s run (a new run drops the last one's).

    Dask workers live across runs: keying by ``run_id`` keeps a rerun from writing through a
    writer opened on a store that was since replaced, and frees the previous run's tables.
    """
    with _STATE_LOCK:
        if _STATE.get("run_id") != job.run_id or _STATE.get("pid") != os.getpid():
            _STATE.clear()
            _STATE.update(run_id=job.run_id, pid=os.getpid())
        if "tables" not in _STATE:
            from .data.nuscenes import NuScenesTables

            _STATE["tables"] = NuScenesTables(job.dataroot, job.version)
        if "writer" not in _STATE:
            from .store import TargetWriter

            _STATE["writer"] = TargetWriter(job.store)
        return _STATE


def _load(job: PrecomputeJob, tables, token: str):
    from .data.samples import load_sample

    return load_sample(tables, token, classes=job.classes, min_points=None, cameras=job.cameras)


def _compute_and_write(job: PrecomputeJob, index: int, token: str) -> int:
    from .store import box_rows

    state = _worker_state(job)
    sample = _load(job, state["tables"], token)
    points = None
    if "lidar" in job.targets or "object-lidar" in job.targets:
        from .data.points import load_points

        try:
            points = load_points(sample.lidar.filename)
        except DatasetError as exc:
            raise DatasetError(f"sample {token!r}: {exc}") from None
    t = sample_targets(sample, job.config, image_size=job.image_size, targets=job.targets, points=points)
    arrays = {"depth": t.depth, "bins": t.bins}
    if t.lidar_depth is not None:
        arrays["lidar_depth"] = t.lidar_depth
    if t.object_lidar_depth is not None:
        arrays["object_lidar_depth"] = t.object_lidar_depth
    lookup = {name: i for i, name in enumerate(job.classes)}
    labels = np.array([lookup.get(str(n), -1) for n in sample.gt.detection_name], dtype=np.int64)
    return state["writer"].write(index, arrays, box_rows(t.boxes2d, t.valid, t.box_depth, labels))


def _run_block(job: PrecomputeJob, block: Sequence[tuple[int, str]]) -> tuple[int, int]:
    """Compute and write the samples of one block; returns (samples written, bytes written)."""
    nbytes = 0
    for index, token in block:
        nbytes += _compute_and_write(job, int(index), str(token))
    return len(block), nbytes


# -- the driver ---------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class PrecomputeSummary:
    """What a precompute run did.

    Attributes
    ----------
    path : Path
    total : int
        Samples in the store.
    written : int
        Samples computed and written by this run.
    skipped : int
        Samples already done by an earlier run.
    seconds : float
        Wall time of the run (tables loading included).
    bytes_total : int
        Bytes of the store on disk.
    bytes_per_sample : float
        Bytes on disk of the per-sample arrays per done sample.
    resumed : bool
        An existing store was continued.
    """

    path: Path
    total: int
    written: int
    skipped: int
    seconds: float
    bytes_total: int
    bytes_per_sample: float
    resumed: bool

    @property
    def samples_per_second(self) -> float:
        return self.written / self.seconds if self.seconds > 0 else 0.0


def _blocks(todo: np.ndarray, tokens: Sequence[str], size: int) -> list[list[tuple[int, str]]]:
    return [[(int(i), tokens[int(i)]) for i in todo[s:s + size]] for s in range(0, len(todo), size)]


def precompute(
    dataroot: str | Path,
    version: str,
    out: str | Path,
    *,
    split: str | Path | Sequence[str] | None = None,
    config: DepthConfig | None = None,
    image_size: Sequence[int] | None = None,
    targets: Iterable[str] | str = ("objects",),
    workers: int = 1,
    dask_scheduler: str | None = None,
    overwrite: bool = False,
    block_size: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> PrecomputeSummary:
    """Fill (or resume) a target store for every sample of a dataset split.

    Parameters
    ----------
    dataroot : str or Path
        nuScenes-format dataroot (tables under ``dataroot/version``).
    version : str
        Table folder, e.g. ``"v1.0-trainval"``.
    out : str or Path
        Store directory.
    split : str, path or list of scene names, optional
        A split name (``"val"``, ``"mini_train"``...), a split file or scene names; None = all samples.
    config : DepthConfig, default ``DepthConfig()``
    image_size : (H, W), optional
        Training resolution: each camera frame is resized and cropped to it first
        (:meth:`CameraFrame.fit`), e.g. (512, 1408).
    targets : iterable of str or "a,b"
        Target kinds: ``objects`` (always), ``lidar``, ``object-lidar`` (these read the LiDAR files).
    workers : int
        Local worker processes (1 = this process).
    dask_scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:8786``) to run the blocks on;
        needs the ``dask`` extra. The store and dataroot paths must be the same on every worker.
    overwrite : bool
        Replace an existing store made with another configuration.
    block_size : int, optional
        Samples per task (default: about 8 tasks per worker, at most 32 samples).
    progress : callable(finished, todo), optional
        Called with the samples this run has finished so far and the samples it has to do:
        once before the first block (``finished = 0``), then after each block.

    Returns
    -------
    PrecomputeSummary

    Raises
    ------
    DatasetError
        A bad dataroot / table / sample (from the reader).
    StoreError
        ``out`` holds a store with another configuration (and ``overwrite`` is False), or
        something that is not a target store.
    """
    from .data.categories import DETECTION_CLASSES
    from .data.nuscenes import NuScenesTables
    from .store import StoreSpec, create_store, per_sample_bytes, store_bytes

    start = time.perf_counter()
    config = config if config is not None else DepthConfig()
    kinds = parse_targets(targets)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"workers: expected a positive integer, got {workers!r}")
    if dask_scheduler is not None and workers != 1:
        raise ConfigError("workers and dask_scheduler: give one of them (Dask workers are set up on the cluster)")
    size = None if image_size is None else tuple(int(v) for v in image_size)
    if size is not None and (len(size) != 2 or min(size) <= 0):
        raise ConfigError(f"image_size: expected positive (H, W), got {image_size!r}")
    if dask_scheduler is not None:  # a typo or a stopped scheduler fails before the tables are read
        from ._dask import check_scheduler_address

        check_scheduler_address(dask_scheduler)
    dataroot = Path(dataroot).resolve()
    out = Path(out).resolve()

    tables = NuScenesTables(dataroot, version)
    tokens = tables.sample_tokens(split)
    if not tokens:
        raise DatasetError(f"{tables.table_root}: split {split!r} has no samples")
    classes = tuple(config.classes) if config.classes is not None else tuple(DETECTION_CLASSES)
    job = PrecomputeJob(dataroot=str(dataroot), version=str(version), store=str(out), config=config,
                        targets=kinds, image_size=size, cameras=tuple(tables.channels()), classes=classes,
                        run_id=uuid.uuid4().hex)

    first = _load(job, tables, tokens[0])
    sizes = first.image_sizes
    if size is None:
        if not np.all(sizes == sizes[0]):
            raise DatasetError(f"sample {first.token!r}: cameras of different sizes; pass an image size "
                               "(--image-size HxW) to bring them to one frame")
        frame = (int(sizes[0][0]), int(sizes[0][1]))
        image_info = {"size": list(frame), "resize": None}
    else:
        frame = size
        image_info = {"size": list(frame), "rule": "petr-test: resize = max(H/H0, W/W0), crop bottom rows, centre columns",
                      "cameras": {c.channel: CameraFrame.fit(s, size).to_dict()
                                  for c, s in zip(first.cameras, sizes)}}
    out_h, out_w, _, _ = config.output_shape(frame)
    most = max(len(tables.sample_annotations(t)) for t in tokens)
    spec = StoreSpec(
        config=config, cameras=job.cameras, image_size=frame, output_shape=(out_h, out_w), targets=kinds,
        box_names=classes, box_rows=max(1, most * len(job.cameras)),
        dataset={"version": str(version), "split": _split_attr(split), "dataroot": str(dataroot)},
        image=image_info,
    )
    state = create_store(out, spec, tokens, overwrite=overwrite)
    with _STATE_LOCK:  # the serial path reuses this process's tables
        _STATE.clear()
        _STATE.update(run_id=job.run_id, pid=os.getpid(), tables=tables)
    todo = np.flatnonzero(~state.done)
    log.info("%s: %d samples, %d already done, %d to compute", out, len(tokens), len(tokens) - len(todo), len(todo))

    parallel = dask_scheduler is not None or workers > 1
    if block_size is None:
        lanes = workers if dask_scheduler is None else 2
        block_size = max(1, min(32, math.ceil(len(todo) / (8 * lanes)))) if parallel else 16
    blocks = _blocks(todo, tokens, int(block_size))
    finished = 0

    def report(n: int) -> None:
        nonlocal finished
        finished += n
        if progress is not None:
            progress(finished, len(todo))

    report(0)
    try:
        if not blocks:
            pass
        elif dask_scheduler is not None:
            _run_dask(job, blocks, dask_scheduler, report)
        elif workers > 1:
            _run_pool(job, blocks, workers, report)
        else:
            for block in blocks:
                report(_run_block(job, block)[0])
    finally:
        with _STATE_LOCK:
            _STATE.clear()

    seconds = time.perf_counter() - start
    sizes_on_disk = store_bytes(out)
    return PrecomputeSummary(
        path=out, total=len(tokens), written=len(todo), skipped=len(tokens) - len(todo), seconds=seconds,
        bytes_total=sizes_on_disk["total"], bytes_per_sample=per_sample_bytes(out),
        resumed=state.resumed,
    )


def _split_attr(split: Any) -> Any:
    if split is None or isinstance(split, str):
        return split
    if isinstance(split, Path):
        return str(split)
    return [str(s) for s in split]


def _run_pool(job: PrecomputeJob, blocks: list, workers: int, report: Callable[[int], None]) -> None:
    """Blocks on a local pool of spawned processes (each opens the tables and the store once)."""
    import multiprocessing
    from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait

    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = {pool.submit(_run_block, job, block) for block in blocks}
        try:
            while futures:
                finished, futures = wait(futures, return_when=FIRST_EXCEPTION)
                for fut in finished:
                    report(fut.result()[0])
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise


def _run_dask(job: PrecomputeJob, blocks: list, address: str, report: Callable[[int], None]) -> None:
    """Blocks as tasks on a Dask distributed cluster; each worker process writes its own chunks."""
    from ._dask import connect_client

    client = connect_client(address)  # a ConfigError within seconds for a bad or unreachable address
    from distributed import as_completed
    try:
        futures = client.map(_run_block, [job] * len(blocks), blocks, pure=False)
        for fut in as_completed(futures, loop=client.loop):
            report(fut.result()[0])
    finally:
        client.close()
