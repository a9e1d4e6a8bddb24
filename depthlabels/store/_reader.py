"""Reading a target store: :func:`open_targets` → :class:`TargetStore` (maps, box rows, geometry, points).

Every read verifies what it reads (the crc32c of each inner chunk and of each shard index,
the decoded size): a missing, truncated or damaged file raises :class:`StoreError` naming the
store, the sample and the array, never zeros. Shard files are read with one ``pread`` per
inner chunk through a small per-process cache of open files and indexes. :meth:`TargetStore.geometry`
reads the small geometry arrays a whole shard at a time into a bounded per-process cache of
decoded, verified arrays (``store._cache``: verification happens when a shard is decoded; see
that module for what this means for damage done later).
"""

from __future__ import annotations

import collections
import dataclasses
import json
import os
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from ..config import DepthConfig
from ..errors import SampleIndexError, StoreError
from ._cache import DEFAULT_GEOMETRY_CACHE_BYTES, ShardCache, decode_shard, decoded_nbytes
from ._layout import edited_attributes, read_attrs, read_done_shard, read_tokens, shard_key
from ._shards import ChunkError, decode_chunk, read_index, read_inner
from ._spec import BOX_COLUMNS, VISIBILITY_CODES, ArrayLayout, StoreSpec, array_layouts
from ._spec import check_format, spec_differences

__all__ = ["TargetStore", "SampleGeometry", "open_targets", "load_spec"]

_VISIBILITY = np.array(sorted(VISIBILITY_CODES, key=VISIBILITY_CODES.get), dtype=str)
_REPAIR = "rerun precompute with the same options to repair it; `depthlabels inspect --verify` lists the damaged samples"


def _open_files_limit() -> int:
    """Shard files a reader keeps open: half this process's descriptor limit, at most 4096 (a trainval
    store has ~400 files; reopening one means reading its index again)."""
    try:
        import resource

        soft = resource.getrlimit(resource.RLIMIT_NOFILE)[0]
    except (ImportError, OSError, ValueError):
        return 256
    if soft == resource.RLIM_INFINITY:
        return 4096
    return max(32, min(4096, soft // 2))


def load_spec(path: Path) -> tuple[StoreSpec, dict[str, Any], int]:
    """The spec, attributes and sample count of the store at ``path``, every attribute cross-checked."""
    if not path.exists():
        raise StoreError(f"{path}: no such target store")
    attrs = read_attrs(path)
    if attrs is None:
        raise StoreError(f"{path}: not a zarr store (no zarr.json)")
    check_format(attrs, path)
    edited = edited_attributes(attrs)
    if edited:
        raise StoreError(f"{path}: attribute(s) {edited} no longer match the hashes recorded when the store was "
                         "made (edited by hand?); the store is refused: restore them, or rebuild the store "
                         "with precompute --overwrite")
    spec = StoreSpec.from_attrs(attrs, path)
    n = attrs.get("num_samples")
    if not isinstance(n, int) or n < 1:
        raise StoreError(f"{path}: attribute 'num_samples' is {n!r}, expected a positive integer")
    _check_array_metadata(path, spec, n)
    return spec, attrs, n


def _check_array_metadata(path: Path, spec: StoreSpec, n: int) -> None:
    """Every array's zarr.json agrees with the attributes (shape, dtype, shard and chunk shapes)."""
    shards = spec.num_shards(n)
    expect = {name: (list(l.shape(n, shards)), l.dtype.name) for name, l in array_layouts(spec).items()}
    expect["done"] = ([n], "bool")
    expect["sample_token"] = ([n], None)
    for name, (shape, dtype) in expect.items():
        meta = path / name / "zarr.json"
        try:
            doc = json.loads(meta.read_text())
        except FileNotFoundError:
            raise StoreError(f"{path}: array {name!r} is missing ({meta} not found): the store is refused") from None
        except (OSError, ValueError) as exc:
            raise StoreError(f"{path}: array {name!r}: unreadable metadata {meta} ({exc})") from None
        if doc.get("shape") != shape or (dtype is not None and doc.get("data_type") != dtype):
            raise StoreError(f"{path}: array {name!r} has shape {doc.get('shape')} and dtype "
                             f"{doc.get('data_type')!r}, but the attributes give {shape} and {dtype!r} "
                             "(an attribute or the array was edited): the store is refused")
        layout = array_layouts(spec).get(name)
        if layout is not None:
            codec = (doc.get("codecs") or [{}])[0]
            inner = (codec.get("configuration") or {}).get("chunk_shape")
            outer = (doc.get("chunk_grid", {}).get("configuration") or {}).get("chunk_shape")
            if outer != list(layout.shard_shape(spec.shard_size)) or inner != list(layout.inner_shape()):
                raise StoreError(f"{path}: array {name!r}: shards {outer} / chunks {inner} differ from the "
                                 f"attributes' {list(layout.shard_shape(spec.shard_size))} / "
                                 f"{list(layout.inner_shape())}: the store is refused")


@dataclasses.dataclass(frozen=True, eq=False)
class SampleGeometry:
    """What training code needs of one sample besides images (no tables needed).

    Frames: LiDAR x forward, y left, z up; matrices act on column vectors. The camera axis
    follows :attr:`TargetStore.cameras`.

    Attributes
    ----------
    token : str
    index : int
        Position in the store.
    timestamp : int
        Microseconds (LiDAR keyframe).
    lidar2img : ndarray (C, 4, 4) float64
        LiDAR → source image pixels: ``d·[u, v, 1, 1/d]ᵀ = lidar2img·[x, y, z, 1]ᵀ``.
    lidar2cam : ndarray (C, 4, 4) float64
    image_sizes : ndarray (C, 2) int64
        Source (H, W) pixels.
    store_aug : ndarray (C, 3, 3) float64
        Source pixels → the store's frame (``--image-size``'s resize + crop; identity without).
    lidar2ego, ego2global : ndarray (4, 4) float64
        Poses at the LiDAR timestamp (for BEV / temporal augmentation).
    boxes : ndarray (N, 7) float64
        ``[x, y, z, l, w, h, yaw]`` every GT box of the store's classes, LiDAR frame (m, rad),
        in the order precompute loaded them (``box_index`` of the 2D-box rows).
    velocity : ndarray (N, 2) float64
        m/s in the LiDAR frame (NaN when unknown).
    labels : ndarray (N,) int64
        Index into :attr:`TargetStore.box_names` (-1: not one of them).
    names : ndarray (N,) str
        Detection names ('' for label -1).
    num_lidar_pts, num_radar_pts : ndarray (N,) int64
        Points in each box (-1 unknown); what the config's point filter reads.
    visibility : ndarray (N,) str
        ``"1"``..``"4"``, '' unknown; what the config's visibility filter reads.
    """

    token: str
    index: int
    timestamp: int
    lidar2img: np.ndarray
    lidar2cam: np.ndarray
    image_sizes: np.ndarray
    store_aug: np.ndarray
    lidar2ego: np.ndarray
    ego2global: np.ndarray
    boxes: np.ndarray
    velocity: np.ndarray
    labels: np.ndarray
    names: np.ndarray
    num_lidar_pts: np.ndarray
    num_radar_pts: np.ndarray
    visibility: np.ndarray

    @property
    def intrinsic(self) -> np.ndarray:
        """(C, 3, 3) float64 camera matrices K (``lidar2img = K4 @ lidar2cam``)."""
        return self.lidar2img[:, :3, :3] @ np.linalg.inv(self.lidar2cam[:, :3, :3])

    @property
    def num_points(self) -> np.ndarray:
        """(N,) int64 ``num_lidar_pts + num_radar_pts`` (what ``object_depth_targets(num_points=)`` takes)."""
        return self.num_lidar_pts + self.num_radar_pts


class _Files:
    """A per-process LRU of open shard files and their decoded indexes."""

    def __init__(self) -> None:
        self._open: collections.OrderedDict[str, tuple[int, np.ndarray]] = collections.OrderedDict()
        self._limit = _open_files_limit()

    def get(self, path: str, n_inner: int) -> tuple[int, np.ndarray]:
        entry = self._open.get(path)
        if entry is not None:
            self._open.move_to_end(path)
            return entry
        try:
            fd = os.open(path, os.O_RDONLY)
        except FileNotFoundError:
            raise ChunkError(f"the shard file {path} is missing") from None
        try:
            index = read_index(fd, os.fstat(fd).st_size, n_inner)
        except BaseException:
            os.close(fd)
            raise
        self._open[path] = (fd, index)
        while len(self._open) > self._limit:
            _, (old, _) = self._open.popitem(last=False)
            os.close(old)
        return fd, index

    def drop(self, path: str) -> None:
        entry = self._open.pop(path, None)
        if entry is not None:
            os.close(entry[0])

    def close(self) -> None:
        while self._open:
            os.close(self._open.popitem()[1][0])


class TargetStore:
    """Read access to a target store: ``store[token]`` / ``store[i]`` → dict of dense maps.

    Made by :func:`open_targets`. Random access is O(1): one ``pread`` per inner chunk, every
    read verified. :meth:`geometry` reads whole shards of the small geometry arrays
    (``sample_info``, ``cameras``, ``lidar_pose``, ``boxes3d``) once, verifies and decodes them,
    and keeps them in a per-process cache of at most ``geometry_cache`` bytes (default 256 MiB,
    enough for a trainval store's ~180 MB; 0 turns it off); later samples of a cached shard cost
    a slice. The object is picklable and reopens its files in each process (fork or spawn), so
    it can be handed to DataLoader workers; a forked worker keeps the parent's cached shards
    (shared pages), a spawned one starts with an empty cache.

    Attributes
    ----------
    path : Path
    spec : StoreSpec
    attrs : dict
        The store's group attributes.
    """

    def __init__(self, path: str | Path, expect_config: DepthConfig | Mapping[str, Any] | str | None = None, *,
                 geometry_cache: int = DEFAULT_GEOMETRY_CACHE_BYTES):
        self.path = Path(path)
        self._cache = ShardCache(geometry_cache)
        self.spec, self.attrs, self._n = load_spec(self.path)
        self._layouts = array_layouts(self.spec)
        if expect_config is not None:
            self._check_config(expect_config)
        self._tokens = read_tokens(self.path, self._n)
        self._index: dict[str, int] | None = None
        self._reset()

    def _reset(self) -> None:
        self._files, self._pid = _Files(), os.getpid()
        self._paths: dict[tuple[str, int], str] = {}
        self._names = np.asarray(list(self.spec.box_names) + [""], dtype=str)
        self._done = np.zeros(self._n, dtype=bool)  # flags seen set (a set flag is never unset but by a rewrite)
        self._aug: np.ndarray | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {"path": self.path, "spec": self.spec, "attrs": self.attrs, "_n": self._n, "_tokens": self._tokens,
                "_cache_limit": self._cache.limit}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self._cache = ShardCache(state.pop("_cache_limit"))
        self.__dict__.update(state)
        self._layouts = array_layouts(self.spec)
        self._index = None
        self._reset()

    def __del__(self) -> None:
        files = self.__dict__.get("_files")
        if files is not None and self.__dict__.get("_pid") == os.getpid():
            files.close()

    def __repr__(self) -> str:
        return (f"TargetStore({str(self.path)!r}: {len(self)} samples x {len(self.cameras)} cameras, "
                f"{self.output_shape[0]}x{self.output_shape[1]}, targets {list(self.targets)})")

    def _check_config(self, expect: DepthConfig | Mapping[str, Any] | str) -> None:
        if isinstance(expect, str):
            if expect != self.attrs.get("config_hash"):
                raise StoreError(f"{self.path}: config_hash is {self.attrs.get('config_hash')!r}, "
                                 f"expected {expect!r}")
            return
        if isinstance(expect, Mapping):
            expect = DepthConfig.from_dict(expect)
        diffs = spec_differences(self.spec.config.to_dict(), expect.to_dict(), "config.")
        if diffs:
            raise StoreError(f"{self.path}: the store's config differs from the expected one: "
                             + "; ".join(d.replace(" requested", " expected") for d in diffs))

    # -- metadata ---------------------------------------------------------------------------
    @property
    def config(self) -> DepthConfig:
        return self.spec.config

    @property
    def cameras(self) -> tuple[str, ...]:
        return self.spec.cameras

    @property
    def image_size(self) -> tuple[int, int]:
        return self.spec.image_size

    @property
    def output_shape(self) -> tuple[int, int]:
        return self.spec.output_shape

    @property
    def targets(self) -> tuple[str, ...]:
        return self.spec.targets

    @property
    def box_names(self) -> tuple[str, ...]:
        return self.spec.box_names

    @property
    def sample_tokens(self) -> tuple[str, ...]:
        return self._tokens

    @property
    def done(self) -> np.ndarray:
        """(N,) bool: which samples are completely written (read afresh on each access)."""
        spec = self.spec
        return np.concatenate([read_done_shard(self.path, spec, self._n, s) for s in range(spec.num_shards(self._n))])

    def __len__(self) -> int:
        return self._n

    def __iter__(self) -> Iterator[dict[str, np.ndarray]]:
        for i in range(len(self)):
            yield self[i]

    def index(self, key: str | int) -> int:
        """Store position of a sample token (or a checked integer index, negative from the end)."""
        if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
            n = len(self)
            i = int(key) + n if key < 0 else int(key)
            if not 0 <= i < n:
                raise SampleIndexError(f"{self.path}: sample index {int(key)} out of range for {n} samples")
            return i
        if isinstance(key, str):
            if self._index is None:
                self._index = {t: i for i, t in enumerate(self.sample_tokens)}
            try:
                return self._index[key]
            except KeyError:
                raise StoreError(f"{self.path}: no sample with token {key!r} in the store") from None
        raise TypeError(f"a sample token (str) or index (int) is expected, got {type(key).__name__}")

    # -- low-level reads --------------------------------------------------------------------
    def _files_here(self) -> _Files:
        if self._pid != os.getpid():
            self._reset()
        return self._files

    def _checked(self, key: str | int) -> int:
        """The index of a sample that is done (read first: a writer sets it last)."""
        i = self.index(key)
        if not self._done[i]:
            shard = i // self.spec.shard_size
            flags = read_done_shard(self.path, self.spec, self._n, shard)
            self._done[shard * self.spec.shard_size:shard * self.spec.shard_size + len(flags)] = flags
            if not self._done[i]:
                raise StoreError(f"{self.path}: sample {self.sample_tokens[i]!r} (index {i}) is not done yet "
                                 "(resume the precompute run)")
        self._files_here()
        return i

    def _fail(self, i: int, name: str, exc: Exception) -> StoreError:
        """The StoreError of a damaged read; its ``problem`` attribute is the array and the reason alone."""
        err = StoreError(f"{self.path}: sample {self.sample_tokens[i]!r} (index {i}), array {name!r}: {exc}; {_REPAIR}")
        err.problem = f"array {name!r}: {exc}"
        return err

    def _inner(self, layout: ArrayLayout, shard: int, k: int, shape: tuple[int, ...]) -> np.ndarray:
        """Inner chunk ``k`` of a shard, verified; retried once on a fresh open (a repair may have replaced it)."""
        path = self._paths.get((layout.name, shard))
        if path is None:
            path = self._paths[(layout.name, shard)] = shard_key(str(self.path), layout, shard)
        n_inner = layout.inner_per_shard(self.spec.shard_size)
        for attempt in (0, 1):
            try:
                fd, index = self._files.get(path, n_inner)
                return decode_chunk(read_inner(fd, index, k), layout.dtype, shape, layout.compressor)
            except ChunkError:
                self._files.drop(path)
                if attempt:
                    raise
        raise AssertionError("unreachable")

    def _decoded(self, layout: ArrayLayout, shard: int):
        """The cached decoded shard of an array (decoded now if it fits the cache), or None."""
        key = (layout.name, shard)
        found = self._cache.get(key)
        if found is not None or self._cache.limit <= 0:
            return found
        path = self._paths.get(key)
        if path is None:
            path = self._paths[key] = shard_key(str(self.path), layout, shard)
        try:
            fd, index = self._files.get(path, layout.inner_per_shard(self.spec.shard_size))
        except ChunkError:
            self._files.drop(path)
            return None  # the uncached read reports it (or finds a repaired file)
        if not self._cache.fits(key, decoded_nbytes(index, layout)):
            return None
        found = decode_shard(fd, index, layout)
        self._cache.add(key, found)
        return found

    def _sample_array(self, name: str, i: int, cached: bool = False) -> np.ndarray:
        layout = self._layouts[name]
        shard, k = divmod(i, self.spec.shard_size)
        if cached:
            decoded = self._decoded(layout, shard)
            if decoded is not None and decoded.holds(k, k, 1):
                return decoded.values[k]
        try:
            return self._inner(layout, shard, k, layout.inner_shape())[0]
        except ChunkError as exc:
            raise self._fail(i, name, exc) from None

    def _rows(self, name: str, i: int, start: int, count: int, cached: bool = False) -> np.ndarray:
        """Rows ``[start, start + count)`` of a ragged table (global row numbers)."""
        layout = self._layouts[name]
        if count == 0:
            return np.zeros((0, *layout.item_shape), dtype=layout.dtype)
        cap, step = layout.rows_per_shard, layout.inner_rows
        shard, local = divmod(int(start), cap)
        if count < 0 or local + count > cap:
            raise self._fail(i, "sample_info", ChunkError(f"rows [{start}, {start + count}) of {name!r} lie outside "
                                                          f"shard {shard}"))
        first, last = local // step, (local + count - 1) // step
        if cached:
            decoded = self._decoded(layout, shard)
            if decoded is not None and decoded.holds(first, last, step):
                return decoded.values[local:local + count]
        try:
            parts = [self._inner(layout, shard, k, layout.inner_shape()) for k in range(first, last + 1)]
        except ChunkError as exc:
            raise self._fail(i, name, exc) from None
        data = parts[0] if len(parts) == 1 else np.concatenate(parts)
        lo = local - first * step
        return data[lo:lo + count]

    def _info(self, i: int, cached: bool = False) -> list[int]:
        """``sample_info`` of sample i (see ``info_columns``) as Python ints."""
        return self._sample_array("sample_info", i, cached).tolist()

    @property
    def _rows_at(self) -> int:
        """Position of ``boxes3d_start`` in ``sample_info`` (after the timestamp and 2 sizes per camera)."""
        return 1 + 2 * len(self.spec.cameras)

    # -- public reads -----------------------------------------------------------------------
    def __getitem__(self, key: str | int) -> dict[str, np.ndarray]:
        """Dense maps of one sample: ``{"depth", "bins", ["lidar_depth"], ["object_lidar_depth"]}``.

        Depth maps come back as float32 metres (stored as float16: ~0.03 m resolution at 60 m),
        shape (C, H_out, W_out); ``bins`` as stored (uint8, or int16 with > 255 bins), computed
        from the float32 depth before rounding. A sample that is not done, or a damaged one,
        raises StoreError; a store made with ``--no-maps`` raises StoreError.
        """
        i = self._checked(key)
        if not self.spec.maps:
            raise StoreError(f"{self.path}: the store was made with --no-maps: it holds geometry only "
                             "(use geometry(i) and make the targets online)")
        out = {}
        for name in self.spec.image_arrays:
            value = self._sample_array(name, i)
            out[name] = value.copy() if name == "bins" else value.astype(np.float32)
        return out

    def boxes(self, key: str | int) -> dict[str, np.ndarray]:
        """The sample's rows of the 2D-box table.

        Returns
        -------
        dict
            ``camera`` (K,) int64 index into :attr:`cameras`, ``box_index`` (K,) int64 (position
            of the box in :meth:`geometry`'s ``boxes``), ``name`` (K,) str detection name, ``uv``
            (K, 4) float32 ``[u1, v1, u2, v2]`` pixels in the store's camera frame, ``depth`` (K,)
            float32 centre depth (m).
        """
        i = self._checked(key)
        at = self._rows_at
        info = self._info(i)
        return _decode_rows(self._rows("boxes2d", i, info[at + 2], info[at + 3]), self.spec.box_names)

    def box_table(self) -> dict[str, np.ndarray]:
        """The flat 2D-box table of every done sample: :meth:`boxes` columns plus ``sample`` (K,) int64."""
        done = np.flatnonzero(self.done)
        parts = [self.boxes(int(i)) for i in done]
        out = {"sample": np.concatenate([np.full(len(p["camera"]), i, np.int64) for i, p in zip(done, parts)]
                                        or [np.zeros(0, np.int64)])}
        empty = _decode_rows(np.zeros((0, len(BOX_COLUMNS)), np.float32), self.spec.box_names)
        for key in ("camera", "box_index", "name", "uv", "depth"):
            out[key] = np.concatenate([p[key] for p in parts] or [empty[key]])
        return out

    def store_aug(self) -> np.ndarray:
        """(C, 3, 3) float64: source pixels → the store's camera frame, per camera (identity without --image-size)."""
        if self._aug is None:
            from ..frame import CameraFrame

            cams = (self.spec.image or {}).get("cameras") or {}
            mats = [np.eye(3) if cams.get(channel) is None else CameraFrame.from_dict(cams[channel]).matrix
                    for channel in self.cameras]
            self._aug = np.stack(mats)
        return self._aug

    def geometry(self, key: str | int) -> SampleGeometry:
        """The sample's cameras, poses and 3D boxes with their filter fields (:class:`SampleGeometry`).

        Enough to make object targets online for any image augmentation::

            g = store.geometry(i)
            t = dl.object_depth_targets(g.boxes, dl.apply_image_aug(g.lidar2img, aug), size, store.config,
                                        labels=g.names, num_points=g.num_points, visibility=g.visibility)

        Its arrays are read-only (views of the geometry cache: copy before changing them). The
        first read of a shard decodes and verifies that shard's geometry (see the class docstring).
        """
        return self._geometry(key, cached=True)

    def _geometry(self, key: str | int, cached: bool) -> SampleGeometry:
        i = self._checked(key)
        info = self._info(i, cached)
        at, c = self._rows_at, len(self.spec.cameras)
        boxes = self._rows("boxes3d", i, info[at], info[at + 1], cached)
        cameras = self._sample_array("cameras", i, cached)
        pose = self._sample_array("lidar_pose", i, cached)
        fields = boxes[:, 9:13].astype(np.int64)  # label, num_lidar_pts, num_radar_pts, visibility: exact ints
        labels = fields[:, 0]
        return SampleGeometry(
            token=self.sample_tokens[i], index=i, timestamp=info[0],
            lidar2img=cameras[:, 0], lidar2cam=cameras[:, 1],
            image_sizes=np.array(info[1:1 + 2 * c], dtype=np.int64).reshape(c, 2), store_aug=self.store_aug(),
            lidar2ego=pose[0], ego2global=pose[1],
            boxes=boxes[:, :7], velocity=boxes[:, 7:9], labels=labels,
            names=self._names.take(labels, mode="wrap"),  # -1 (no class) wraps to the trailing ''
            num_lidar_pts=fields[:, 1], num_radar_pts=fields[:, 2],
            visibility=_VISIBILITY.take(fields[:, 3], mode="clip"),
        )

    def lidar_points(self, key: str | int) -> dict[str, np.ndarray]:
        """The sample's LiDAR points projected into each source image (stores with LiDAR targets).

        Returns
        -------
        dict
            ``uv`` (P, 2) float32 source pixels, ``depth`` (P,) float32 metres, ``camera`` (P,)
            int64 index into :attr:`cameras` (rows are camera-major), ``counts`` (C,) int64 rows per
            camera; with ``spec.points_box`` (stores made since the array exists) also ``box`` (P,)
            int64: the row of :meth:`geometry`'s ``boxes`` whose 3D box contains the point, -1 for
            none (a point inside several boxes has one row per box: equal ``uv`` and ``depth``).
            Precision: half a fixed-point step (docs/formats.md): ±1/(2·``points_uv_scale``) px,
            ±1/(2·``points_depth_scale``) m.
        """
        if not self.spec.has_points:
            raise StoreError(f"{self.path}: the store has no projected LiDAR points (made without --targets lidar "
                             "or object-lidar)")
        i = self._checked(key)
        info = self._info(i)
        at = self._rows_at + 4
        counts = np.array(info[at + 1:], dtype=np.int64)
        rows = self._rows("points", i, info[at], int(counts.sum()))
        out = {
            "uv": rows[:, :2].astype(np.float32) / np.float32(self.spec.points_uv_scale),
            "depth": rows[:, 2].astype(np.float32) / np.float32(self.spec.points_depth_scale),
            "camera": np.repeat(np.arange(len(counts)), counts),
            "counts": counts,
        }
        if self.spec.points_box:
            out["box"] = self._rows("points_box", i, info[at], int(counts.sum())).astype(np.int64)
        return out

    def verify(self, samples: Sequence[int] | None = None) -> dict[int, list[str]]:
        """Read every array of every done sample (or of ``samples``); ``{index: [problems]}`` of the damaged ones."""
        done = self.done
        todo = np.flatnonzero(done) if samples is None else [self.index(int(s)) for s in samples]
        damaged: dict[int, list[str]] = {}
        readers = [("maps", self.__getitem__)] if self.spec.maps else []
        readers += [("boxes2d", self.boxes), ("geometry", lambda i: self._geometry(i, cached=False))]  # the files now
        if self.spec.has_points:
            readers.append(("points", self.lidar_points))
        for i in todo:
            i = int(i)
            for _, read in readers:
                try:
                    read(i)
                except StoreError as exc:
                    damaged.setdefault(i, []).append(getattr(exc, "problem", str(exc)))
        return damaged


def _decode_rows(rows: np.ndarray, names: Sequence[str]) -> dict[str, np.ndarray]:
    label = rows[:, 2].astype(np.int64)
    lookup = np.asarray(list(names) + [""], dtype=str)
    return {
        "camera": rows[:, 0].astype(np.int64),
        "box_index": rows[:, 1].astype(np.int64),
        "name": lookup[np.where(label >= 0, label, len(names))],
        "uv": rows[:, 3:7].copy(),
        "depth": rows[:, 7].copy(),
    }


def open_targets(path: str | Path, expect_config: DepthConfig | Mapping[str, Any] | str | None = None, *,
                 geometry_cache: int = DEFAULT_GEOMETRY_CACHE_BYTES) -> TargetStore:
    """Open a target store written by ``depthlabels precompute`` for reading.

    Parameters
    ----------
    path : str or Path
        The store directory.
    expect_config : DepthConfig, dict or str, optional
        The configuration training code expects (a DepthConfig, its ``to_dict()`` or its
        ``hash()``); a store made with another raises StoreError naming the differing fields.
    geometry_cache : int, default 256 MiB
        Bytes of decoded geometry shards :meth:`TargetStore.geometry` keeps per process (0: none).

    Returns
    -------
    TargetStore

    Raises
    ------
    StoreError
        No store, a format-1 store (rebuild it), an attribute edited by hand, an array whose
        metadata disagrees with the attributes, a missing or damaged token chunk.

    Examples
    --------
    >>> store = open_targets("val.zarr", expect_config=DepthConfig.preset("crossdtr"))   # doctest: +SKIP
    >>> t = store[store.sample_tokens[0]]                                                 # doctest: +SKIP
    >>> t["depth"].shape, t["bins"].dtype                                                 # doctest: +SKIP
    ((6, 32, 88), dtype('uint8'))
    """
    return TargetStore(path, expect_config, geometry_cache=geometry_cache)

