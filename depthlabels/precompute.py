"""Precompute object-wise depth targets for a whole nuScenes-format dataset into a zarr store.

``precompute(dataroot, version, out, ...)`` reads the tables, takes the store's writer lock,
creates (or resumes and repairs) the store, then fills it shard by shard: serially, in a local
process pool (``workers=N`` or ``"auto"``; the workers die with this process) or on a Dask
distributed cluster (``dask_scheduler=ADDRESS``). A work unit is a whole shard: each worker
opens the tables itself, writes the shard's files whole, then its done flags, so a run killed at
any moment and rerun gives the arrays of an uninterrupted run (docs/formats.md).

Per sample (:func:`sample_targets`): the reader's :class:`~depthlabels.data.info.SampleInfo`
(boxes of the detection classes, every point count) → optional resize + crop of the camera
frame (:meth:`depthlabels.frame.CameraFrame.fit`) → ``object_depth_targets``
with the config's class / visibility / point filters.
"""

from __future__ import annotations

import dataclasses
import logging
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
    "project_points",
    "projected_point_rows",
    "sample_record",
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


# -- one sample's record --------------------------------------------------------------------------
def project_points(points: np.ndarray, lidar2img: np.ndarray, image_sizes: np.ndarray, depth_min: float,
                   depth_max: float) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """LiDAR points seen by each camera: source pixels and depth.

    Parameters
    ----------
    points : ndarray (P, 3+) float
        LiDAR frame (m).
    lidar2img : ndarray (C, 4, 4) float64
        Source image frame.
    image_sizes : ndarray (C, 2) int
        Source (H, W) pixels.
    depth_min, depth_max : float
        Depth range kept (m), as the LiDAR targets use it.

    Returns
    -------
    uv : list of C ndarrays (P_c, 2) float64
        Pixels ``[u, v]`` inside ``[0, W) x [0, H)``.
    depth : list of C ndarrays (P_c,) float64
        Metres, within ``[depth_min, depth_max]``.
    """
    _, uvs, depths = _projected(points, lidar2img, image_sizes, depth_min, depth_max)
    return uvs, depths


def _projected(points, lidar2img, image_sizes, depth_min, depth_max):
    """:func:`project_points`, and the rows of ``points`` each camera keeps (C ascending int64 arrays)."""
    xyz1 = np.c_[np.asarray(points, dtype=np.float64)[:, :3], np.ones(len(points))]
    kept, uvs, depths = [], [], []
    for cam, (h, w) in zip(lidar2img, image_sizes):
        p = xyz1 @ cam[:3].T
        d = p[:, 2]
        ok = np.flatnonzero((d >= depth_min) & (d <= depth_max))
        u, v = p[ok, 0] / d[ok], p[ok, 1] / d[ok]
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        kept.append(ok[inside])
        uvs.append(np.c_[u[inside], v[inside]])
        depths.append(d[ok][inside])
    return kept, uvs, depths


def projected_point_rows(points: np.ndarray, lidar2img: np.ndarray, image_sizes: np.ndarray, boxes: np.ndarray,
                         depth_min: float, depth_max: float, token: str = ""):
    """The rows a store keeps of one sample's LiDAR points: each camera's projected points with the 3D box
    that contains each (one row per containing box, a row with -1 for none).

    Parameters
    ----------
    points : ndarray (P, 3+) float
        LiDAR frame (m).
    lidar2img : ndarray (C, 4, 4) float64
        Source image frame.
    image_sizes : ndarray (C, 2) int
        Source (H, W) pixels.
    boxes : ndarray (N, 7) float64
        The sample's stored boxes (LiDAR frame); the box rows index them.
    depth_min, depth_max : float
        Depth range kept (m).
    token : str
        The sample, for the error message.

    Returns
    -------
    uv : ndarray (R, 2) float64
        Source pixels, camera-major, then by point row; a point in k > 1 boxes has k equal rows.
    depth : ndarray (R,) float64
        Metres.
    box : ndarray (R,) int64
        Row of ``boxes`` containing the point (:func:`depthlabels.raster.point_box_pairs`, the
        object-lidar target's test), ascending within one point; -1 = none.
    counts : ndarray (C,) int64
        Rows per camera.

    Raises
    ------
    DatasetError
        More boxes than the int16 box rows can name (32768).
    """
    from .raster import point_box_pairs
    from .store import MAX_POINT_BOX

    if len(boxes) > MAX_POINT_BOX + 1:
        raise DatasetError(f"sample {token!r}: {len(boxes)} boxes; a store names the box of each LiDAR point "
                           f"in int16 (at most {MAX_POINT_BOX + 1} boxes a sample)")
    kept, uvs, depths = _projected(points, lidar2img, image_sizes, depth_min, depth_max)
    seen = np.unique(np.concatenate(kept)) if kept else np.zeros(0, np.int64)
    pair_point, pair_box = point_box_pairs(np.asarray(points)[seen], boxes)  # (rows of `seen`, box)
    starts = np.searchsorted(pair_point, np.arange(len(seen)))  # each point has >= 1 pair, in point order
    ends = np.append(starts[1:], len(pair_point))
    out_uv, out_depth, out_box, counts = [], [], [], []
    for rows, uv, depth in zip(kept, uvs, depths):
        at = np.searchsorted(seen, rows)
        k = ends[at] - starts[at]  # pairs (rows out) of each kept point
        repeat = np.repeat(np.arange(len(rows)), k)
        # output row r of point j (whose rows start at o_j) is pair starts[j] + (r - o_j)
        first = np.repeat(starts[at] - np.concatenate([[0], np.cumsum(k)[:-1]]), k)
        out_uv.append(uv[repeat])
        out_depth.append(depth[repeat])
        out_box.append(pair_box[first + np.arange(len(repeat))])
        counts.append(len(repeat))
    c = len(kept)
    return (np.concatenate(out_uv) if c else np.zeros((0, 2)), np.concatenate(out_depth) if c else np.zeros(0),
            np.concatenate(out_box) if c else np.zeros(0, np.int64), np.array(counts, dtype=np.int64))


def sample_record(job: "PrecomputeJob", sample, points: np.ndarray | None, spec):
    """A store record of one reader sample: its targets (store frame) and its geometry (source frame)."""
    from .store import SampleRecord, box_fields, box_rows, quantize_points

    t = sample_targets(sample, job.config, image_size=job.image_size, targets=job.targets, points=points)
    lidar2img, sizes = sample.lidar2img, sample.image_sizes  # (properties that stack on each call)
    maps = {"depth": t.depth, "bins": t.bins}
    if t.lidar_depth is not None:
        maps["lidar_depth"] = t.lidar_depth
    if t.object_lidar_depth is not None:
        maps["object_lidar_depth"] = t.object_lidar_depth
    gt = sample.gt
    labels = gt.labels(job.classes)
    pts = counts = boxes = None
    if spec.has_points:
        if np.max(sizes) * spec.points_uv_scale >= 65536:
            raise DatasetError(f"sample {sample.token!r}: a camera of {sizes.max()} px exceeds the store's "
                               f"fixed-point range for projected points (scale {spec.points_uv_scale})")
        assert spec.points_box  # precompute makes every store with points with their boxes
        uv, depth, boxes, counts = projected_point_rows(points, lidar2img, sizes, gt.boxes, job.config.depth_min,
                                                        job.config.depth_max, sample.token)
        pts = quantize_points(uv, depth, spec.points_uv_scale, spec.points_depth_scale)
    return SampleRecord(
        maps={name: maps[name] for name in spec.image_arrays},
        lidar2img=lidar2img,
        lidar2cam=np.stack([c.lidar2cam for c in sample.cameras]),
        camera_size=sizes,
        lidar_pose=np.stack([sample.lidar.lidar2ego, sample.lidar.ego2global]),
        timestamp=int(sample.timestamp),
        boxes3d=np.concatenate([gt.boxes, gt.velocity], axis=1),
        box_fields=box_fields(labels, gt.num_lidar_pts, gt.num_radar_pts, gt.visibility),
        boxes2d=box_rows(t.boxes2d, t.valid, t.box_depth, labels),
        points=pts,
        point_counts=counts,
        point_boxes=boxes,
    )


# -- the job ------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class PrecomputeJob:
    """What every worker needs to fill its work units (picklable, sent to processes / Dask workers).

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
    info: str = ""
    run_id: str = ""


_STATE: dict[str, Any] = {}
_STATE_LOCK = threading.Lock()


def _worker_state(job: PrecomputeJob) -> dict[str, Any]:
    """This process's tables, store spec and tokens for ``job``'s run (a new run drops the last one's).

    Dask workers live across runs: keying by ``run_id`` keeps a rerun from writing with a spec
    of a store that was since replaced, and frees the previous run's tables.
    """
    with _STATE_LOCK:
        if _STATE.get("run_id") != job.run_id or _STATE.get("pid") != os.getpid():
            _STATE.clear()
            _STATE.update(run_id=job.run_id, pid=os.getpid())
        if "tables" not in _STATE and "source" not in _STATE:
            if job.info:
                _STATE["source"] = _info_source(job, job.cameras)
            else:
                from .data.nuscenes import NuScenesTables

                _STATE["tables"] = NuScenesTables(job.dataroot, job.version)
        if "spec" not in _STATE:
            from .store._reader import load_spec
            from .store._layout import read_tokens

            spec, _, n = load_spec(Path(job.store))
            _STATE.update(spec=spec, n=n, tokens=read_tokens(Path(job.store), n))
        return _STATE


def _load(job: PrecomputeJob, tables, token: str):
    from .data.samples import load_sample

    return load_sample(tables, token, classes=job.classes, min_points=None, cameras=job.cameras)


def _info_source(job: PrecomputeJob, cameras: Sequence[str] | None):
    """The info pkl's samples (every box of the job's classes, cameras in ``cameras`` order)."""
    from .data.source import open_source

    return open_source(info=job.info, dataroot=job.dataroot, classes=job.classes, min_points=None, cameras=cameras)


def _record(job: PrecomputeJob, state: dict[str, Any], index: int, token: str):
    if "source" in state:
        sample = state["source"][index]
        if sample.token != token:
            raise DatasetError(f"{job.info}: sample {index} is {sample.token!r}, the store has {token!r} there "
                               "(the info pkl changed during the run)")
    else:
        sample = _load(job, state["tables"], token)
    points = None
    if "lidar" in job.targets or "object-lidar" in job.targets:
        from .data.points import load_points

        try:
            points = load_points(sample.lidar.filename)
        except DatasetError as exc:
            raise DatasetError(f"sample {token!r}: {exc}") from None
    return sample_record(job, sample, points, state["spec"])


#: Samples computed before their records are written (a few MB of records at most).
_BATCH = 32

#: Test hook: called with each sample index just before it is computed (None in normal runs).
_ON_COMPUTE: Callable[[int], None] | None = None


def _run_unit(job: PrecomputeJob, shards: Sequence[int]) -> tuple[int, int]:
    """Compute and write the shards of one work unit; returns (samples written, bytes written)."""
    from .store import ShardWriter

    state = _worker_state(job)
    spec, n, tokens = state["spec"], state["n"], state["tokens"]
    samples = nbytes = 0
    for shard in shards:
        writer = ShardWriter(Path(job.store), spec, n, int(shard))
        try:
            for lo in range(writer.lo, writer.hi, _BATCH):
                # a batch of samples is loaded and computed, then written: each phase runs with its own
                # working set in the caches (interleaved per sample, loading ran ~20 % slower)
                records = []
                for index in range(lo, min(lo + _BATCH, writer.hi)):
                    if _ON_COMPUTE is not None:
                        _ON_COMPUTE(index)
                    records.append(_record(job, state, index, tokens[index]))
                for index, record in enumerate(records, lo):
                    writer.add(index, record)
            nbytes += writer.commit()
        except BaseException:
            writer.abort()
            raise
        samples += writer.hi - writer.lo
    return samples, nbytes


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
        Samples computed and written by this run (whole shards: done samples of a redone shard count).
    skipped : int
        Samples already done by an earlier run (in shards this run did not touch).
    repaired : int
        Damaged samples found and recomputed.
    seconds : float
        Wall time of the run (tables loading included).
    bytes_total : int
        Bytes of the store on disk.
    bytes_per_sample : float
        Bytes of the store's arrays per done sample.
    resumed : bool
        An existing store was continued.
    workers : int
        Local worker processes used (1 = this process; 0 with Dask).
    shards : int
        Shards computed by this run.
    """

    path: Path
    total: int
    written: int
    skipped: int
    repaired: int
    seconds: float
    bytes_total: int
    bytes_per_sample: float
    resumed: bool
    workers: int
    shards: int

    @property
    def samples_per_second(self) -> float:
        return self.written / self.seconds if self.seconds > 0 else 0.0


def precompute(
    dataroot: str | Path,
    version: str,
    out: str | Path,
    *,
    split: str | Path | Sequence[str] | None = None,
    config: DepthConfig | None = None,
    image_size: Sequence[int] | None = None,
    targets: Iterable[str] | str = ("objects",),
    maps: bool = True,
    workers: int | str = "auto",
    dask_scheduler: str | None = None,
    overwrite: bool = False,
    force_unlock: bool = False,
    shard_size: int | None = None,
    info: str | Path | None = None,
    strict: bool = False,
    warn: Callable[[str], None] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> PrecomputeSummary:
    """Fill (or resume, or repair) a target store for every sample of a dataset split.

    Parameters
    ----------
    dataroot : str or Path
        nuScenes-format dataroot (tables under ``dataroot/version``); with ``info``, the root the
        pkl's image and LiDAR paths are relative to.
    version : str or None
        Table folder, e.g. ``"v1.0-trainval"`` (None with ``info``).
    out : str or Path
        Store directory.
    split : str, path or list of scene names, optional
        A split name (``"val"``, ``"mini_train"``...), a split file or scene names; None = all samples.
    config : DepthConfig, default ``DepthConfig()``
    image_size : (H, W), optional
        Training resolution: each camera frame is resized and cropped to it first
        (:meth:`CameraFrame.fit`), e.g. (512, 1408).
    targets : iterable of str or "a,b"
        Target kinds: ``objects`` (always), ``lidar``, ``object-lidar`` (these read the LiDAR files
        and also store the points projected into each camera, each with the 3D box containing it).
    maps : bool
        Store the dense maps (False: geometry, box rows and points only: ``--no-maps``).
    workers : int or "auto"
        Local worker processes (1 = this process); ``"auto"`` = no more than the cores and the
        work units; an explicit count above either is capped (with a logged note).
    dask_scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:8786``) to run the work units on;
        needs the ``dask`` extra. The store and dataroot paths must be the same on every worker.
        This process holds the writer lock; workers write only their own shards.
    overwrite : bool
        Replace an existing store made with another configuration (or a format-1 store).
    force_unlock : bool
        Break the writer lock whoever holds it.
    info : str or Path, optional
        An info pkl (mmdet3d v2 / legacy, BEVDet, BEVDepth: :func:`depthlabels.data.open_source`)
        instead of the tables: its samples, in its order, with its calibration and GT (every box
        of the config's classes). No ``split`` with it (a pkl is a split already).
    shard_size : int, optional
        Samples per shard (default :data:`~depthlabels.store.DEFAULT_SHARD_SIZE`, at most N); the
        unit of writing, resuming and repairing.
    strict : bool
        Scenes of ``split`` absent from the tables are an error (``DatasetError``) instead of a
        warning; by default the present scenes are used, as mmdet3d's converter does.
    warn : callable(str), optional
        Receives that warning (one line); default: the ``depthlabels.data.splits`` log.
    progress : callable(finished, todo), optional
        Called with the samples this run has finished so far and the samples it has to do:
        once before the first work unit (``finished = 0``), then after each.

    Returns
    -------
    PrecomputeSummary

    Raises
    ------
    DatasetError
        A bad dataroot / table / sample (from the reader).
    StoreError
        ``out`` holds a store with another configuration (and ``overwrite`` is False), or
        something that is not a target store, or another run holds the writer lock.
    """
    from .data.categories import DETECTION_CLASSES
    from .data.nuscenes import NuScenesTables
    from .store import DEFAULT_SHARD_SIZE, StoreSpec, WriterLock, create_store, per_sample_bytes, points_scales
    from .store import round_rows, store_bytes

    start = time.perf_counter()
    config = config if config is not None else DepthConfig()
    kinds = parse_targets(targets)
    if workers != "auto" and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ConfigError(f"workers: expected a positive integer or 'auto', got {workers!r}")
    if dask_scheduler is not None and workers not in ("auto", 1):
        raise ConfigError("workers and dask_scheduler: give one of them (Dask workers are set up on the cluster)")
    if shard_size is not None and (isinstance(shard_size, bool) or not isinstance(shard_size, int) or shard_size < 1):
        raise ConfigError(f"shard_size: expected a positive integer, got {shard_size!r}")
    size = None if image_size is None else tuple(int(v) for v in image_size)
    if size is not None and (len(size) != 2 or min(size) <= 0):
        raise ConfigError(f"image_size: expected positive (H, W), got {image_size!r}")
    if dask_scheduler is not None:  # a typo or a stopped scheduler fails before the tables are read
        from ._dask import check_scheduler_address

        check_scheduler_address(dask_scheduler)
    dataroot = Path(dataroot).resolve()
    out = Path(out).resolve()

    classes = tuple(config.classes) if config.classes is not None else tuple(DETECTION_CLASSES)
    if info is not None:
        if split is not None:
            raise ConfigError("split: an info pkl is a split already; give no split with info=")
        info = str(Path(info).resolve())
        probe = PrecomputeJob(dataroot=str(dataroot), version="", store=str(out), config=config, targets=kinds,
                              image_size=size, cameras=(), classes=classes, info=info)
        source = _info_source(probe, None)
        first = source[0]
        job = dataclasses.replace(probe, cameras=first.channels, run_id=uuid.uuid4().hex)
        source = _info_source(job, job.cameras)
        tokens = list(source.tokens)
        box_counts = [len(sample.gt) for sample in source]  # every sample read once, none kept
        dataset = {"version": source.describe().get("layout"), "split": None, "info": info, "dataroot": str(dataroot)}
        tables = None
    else:
        tables = NuScenesTables(dataroot, version)
        tokens = tables.sample_tokens(split, strict=strict, warn=warn)
        if not tokens:
            raise DatasetError(f"{tables.table_root}: split {split!r} has no samples")
        job = PrecomputeJob(dataroot=str(dataroot), version=str(version), store=str(out), config=config,
                            targets=kinds, image_size=size, cameras=tuple(tables.channels()), classes=classes,
                            run_id=uuid.uuid4().hex)
        first = _load(job, tables, tokens[0])
        box_counts = _annotation_counts(tables, tokens)
        dataset = {"version": str(version), "split": _split_attr(split), "dataroot": str(dataroot)}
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
    if shard_size is None:  # resuming: the existing store's shard size; else the default
        shard_size = _existing_shard_size(out) or DEFAULT_SHARD_SIZE
    per_shard = min(int(shard_size), len(tokens))
    shard_rows = np.add.reduceat(np.asarray(box_counts, dtype=np.int64), np.arange(0, len(tokens), per_shard))
    uv_scale, depth_scale = points_scales(sizes, config.depth_max)
    spec = StoreSpec(
        config=config, cameras=job.cameras, image_size=frame, output_shape=(out_h, out_w), targets=kinds,
        box_names=classes, shard_size=per_shard, box_rows_per_shard=round_rows(int(shard_rows.max())),
        maps=bool(maps), points_uv_scale=uv_scale, points_depth_scale=depth_scale,
        points_box="lidar" in kinds or "object-lidar" in kinds,
        dataset=dataset,
        image=image_info,
    )
    with WriterLock(out, force_unlock=force_unlock):
        state = create_store(out, spec, tokens, overwrite=overwrite)
        with _STATE_LOCK:  # the serial path reuses this process's tables (or source)
            _STATE.clear()
            _STATE.update(run_id=job.run_id, pid=os.getpid(), **({"tables": tables} if tables is not None
                                                                  else {"source": source}))
        units = [[int(s)] for s in state.todo_shards]
        todo = sum(min(per_shard, len(tokens) - s[0] * per_shard) for s in units)
        log.info("%s: %d samples in %d shard(s), %d already done, %d to compute", out, len(tokens),
                 spec.num_shards(len(tokens)), len(tokens) - todo, todo)
        used = 0
        if dask_scheduler is None:
            from ._workers import resolve_workers

            used, note = resolve_workers(workers, max(len(units), 1))
            if note:
                log.warning(note)
        finished = 0

        def report(n: int) -> None:
            nonlocal finished
            finished += n
            if progress is not None:
                progress(finished, todo)

        report(0)
        try:
            if not units:
                pass
            elif dask_scheduler is not None:
                _run_dask(job, units, dask_scheduler, report)
            elif used > 1:
                _run_pool(job, units, used, report)
            else:
                for unit in units:
                    report(_run_unit(job, unit)[0])
        finally:
            with _STATE_LOCK:
                _STATE.clear()

    seconds = time.perf_counter() - start
    sizes_on_disk = store_bytes(out)
    return PrecomputeSummary(
        path=out, total=len(tokens), written=todo, skipped=len(tokens) - todo, repaired=len(state.damaged),
        seconds=seconds, bytes_total=sizes_on_disk["total"], bytes_per_sample=per_sample_bytes(out),
        resumed=state.resumed, workers=used, shards=len(units),
    )


def _annotation_counts(tables, tokens: Sequence[str]) -> np.ndarray:
    """(N,) int64 annotations of each sample (every category: an upper bound of its stored boxes), counted
    on the table's columns (no record is built)."""
    columns = tables.annotation_columns()
    rows = tables.rows("sample")
    per_row = np.bincount(columns.sample, minlength=len(rows))
    return per_row[np.fromiter(map(rows.__getitem__, tokens), dtype=np.int64, count=len(tokens))]


def _existing_shard_size(out: Path) -> int | None:
    """The shard size of a format-2 store at ``out`` (None when there is none, or it cannot be read)."""
    from .store._layout import read_attrs
    from .store import FORMAT_VERSION
    from .errors import StoreError

    try:
        attrs = read_attrs(out) if out.is_dir() else None
    except StoreError:
        return None
    if attrs and attrs.get("format_version") == FORMAT_VERSION and isinstance(attrs.get("shard_size"), int):
        return attrs["shard_size"]
    return None


def _split_attr(split: Any) -> Any:
    """The recorded split: None for every sample (``None`` and ``"all"`` select the same), else as given."""
    from .data.splits import ALL_SAMPLES

    if split is None or split == ALL_SAMPLES:
        return None
    if isinstance(split, str):
        return split
    if isinstance(split, Path):
        return str(split)
    return [str(s) for s in split]


def _run_pool(job: PrecomputeJob, units: list, workers: int, report: Callable[[int], None]) -> None:
    """Work units on a local pool of spawned processes that die with this one (each opens the tables once)."""
    import multiprocessing
    from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait

    ctx = multiprocessing.get_context("spawn")
    from ._workers import die_with_parent

    # the initializer is a light module (stdlib only), so the kill-with-parent request comes before the
    # heavy imports of the first task
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=die_with_parent,
                               initargs=(os.getpid(),))
    try:
        futures = {pool.submit(_run_unit, job, unit) for unit in units}
        while futures:
            finished, futures = wait(futures, return_when=FIRST_EXCEPTION)
            for fut in finished:
                report(fut.result()[0])
    except BaseException:
        # stop now: cancel what has not started and kill the running workers (their shards stay
        # unwritten: a shard file is renamed into place only when whole)
        for process in list((getattr(pool, "_processes", None) or {}).values()):
            process.kill()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _run_dask(job: PrecomputeJob, units: list, address: str, report: Callable[[int], None]) -> None:
    """Work units as tasks on a Dask distributed cluster; each worker process writes its own shards."""
    from ._dask import connect_client

    client = connect_client(address)  # a ConfigError within seconds for a bad or unreachable address
    from distributed import as_completed
    try:
        futures = client.map(_run_unit, [job] * len(units), units, pure=False)
        try:
            for fut in as_completed(futures, loop=client.loop):
                report(fut.result()[0])
        except BaseException:
            client.cancel(futures)
            raise
    finally:
        client.close()
