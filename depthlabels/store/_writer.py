"""Writing one shard: every array's shard file whole, then the done flags of its samples.

A worker fills one :class:`ShardWriter` per shard of its work unit, sample by sample in store
order; :meth:`ShardWriter.commit` renames every shard file into place and only then writes the
shard's ``done`` chunk. Memory stays flat: each sample's chunks are compressed and appended to
the shard's temporary files as soon as they are made.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Mapping

import numpy as np

from ..errors import StoreError
from ._layout import shard_path, write_done
from ._shards import ShardFile, encode_chunk
from ._spec import BOX_COLUMNS, BOX3D_COLUMNS, POINTS_PER_SAMPLE, VISIBILITY_CODES, StoreSpec, array_layouts

_BOX_FIELDS = 4  # label, num_lidar_pts, num_radar_pts, visibility code

__all__ = ["SampleRecord", "ShardWriter", "box_rows", "box_fields", "quantize_points"]


@dataclasses.dataclass(frozen=True, eq=False)
class SampleRecord:
    """Everything a store keeps of one sample (what :meth:`ShardWriter.add` takes).

    Attributes
    ----------
    maps : dict of str -> ndarray (C, H_out, W_out)
        The dense maps of ``spec.image_arrays`` (depth in metres, any float dtype; bins int).
    lidar2img, lidar2cam : ndarray (C, 4, 4) float64
        Per camera, source image frame (before any ``--image-size``).
    camera_size : ndarray (C, 2) int
        Source (H, W) pixels per camera.
    lidar_pose : ndarray (2, 4, 4) float64
        ``[lidar2ego, ego2global]`` at the LiDAR timestamp.
    timestamp : int
        Microseconds.
    boxes3d : ndarray (N, 9) float64
        ``[x, y, z, l, w, h, yaw, vx, vy]`` LiDAR frame (m, rad, m/s).
    box_fields : ndarray (N, 4) int
        :func:`box_fields`: ``[label, num_lidar_pts, num_radar_pts, visibility code]``.
    boxes2d : ndarray (K, 8) float32
        :func:`box_rows`.
    points : ndarray (P, 3) uint16 or None
        :func:`quantize_points`, camera-major; ``point_counts`` (C,) int the rows of each camera.
    point_boxes : ndarray (P,) int or None
        Row by row with ``points`` (stores with ``points_box``): the row of ``boxes3d`` whose box
        contains the point in 3D, -1 for none (a point in several boxes has one row per box).
    """

    maps: Mapping[str, np.ndarray]
    lidar2img: np.ndarray
    lidar2cam: np.ndarray
    camera_size: np.ndarray
    lidar_pose: np.ndarray
    timestamp: int
    boxes3d: np.ndarray
    box_fields: np.ndarray
    boxes2d: np.ndarray
    points: np.ndarray | None = None
    point_counts: np.ndarray | None = None
    point_boxes: np.ndarray | None = None


def box_rows(boxes2d: np.ndarray, valid: np.ndarray, box_depth: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """The flat 2D-box table rows of one sample.

    Parameters
    ----------
    boxes2d : ndarray (C, N, 4) float
        ``[u1, v1, u2, v2]`` pixels (the targets' camera frame) of every box in every camera.
    valid : ndarray (C, N) bool
        Which boxes were painted in which camera; only these become rows.
    box_depth : ndarray (C, N) float
        Centre depth (m).
    labels : ndarray (N,) int
        Index of each box's detection name in the store's ``box_names``.

    Returns
    -------
    ndarray (K, 8) float32
        Rows ``[camera, box_index, label, u1, v1, u2, v2, depth]``, camera-major, then box index.
    """
    cam, box = np.nonzero(np.asarray(valid, dtype=bool))
    rows = np.empty((len(cam), len(BOX_COLUMNS)), dtype=np.float32)
    rows[:, 0] = cam
    rows[:, 1] = box
    rows[:, 2] = np.asarray(labels)[box]
    rows[:, 3:7] = np.asarray(boxes2d)[cam, box]
    rows[:, 7] = np.asarray(box_depth)[cam, box]
    return rows


def box_fields(labels: np.ndarray, num_lidar_pts: np.ndarray, num_radar_pts: np.ndarray,
               visibility: np.ndarray) -> np.ndarray:
    """(N, 4) int32 ``[label, num_lidar_pts, num_radar_pts, visibility code]`` (codes: :data:`VISIBILITY_CODES`)."""
    codes = np.array([VISIBILITY_CODES.get(str(v), 0) for v in visibility], dtype=np.int32)
    out = np.empty((len(codes), _BOX_FIELDS), dtype=np.int32)
    out[:, 0], out[:, 1], out[:, 2], out[:, 3] = labels, num_lidar_pts, num_radar_pts, codes
    return out


def quantize_points(uv: np.ndarray, depth: np.ndarray, uv_scale: int, depth_scale: int) -> np.ndarray:
    """(P, 3) uint16 ``[round(u * uv_scale), round(v * uv_scale), round(depth * depth_scale)]``.

    ``uv`` (P, 2) source pixels in ``[0, W) x [0, H)``, ``depth`` (P,) metres; the caller keeps
    only points that fit (docs/formats.md states the precision: half a step).
    """
    out = np.empty((len(depth), 3), dtype=np.uint16)
    out[:, :2] = np.clip(np.rint(np.asarray(uv) * uv_scale), 0, 65535)
    out[:, 2] = np.clip(np.rint(np.asarray(depth) * depth_scale), 0, 65535)
    return out


def _as_float16(values: np.ndarray) -> np.ndarray:
    """``values.astype(np.float16)``, bit for bit; float32 through a kernel (numpy's cast is a slow scalar loop)."""
    if values.dtype != np.float32:
        return values.astype(np.float16, copy=False)
    from .._kernels.halffloat import float16_bits_kernel

    flat = np.ascontiguousarray(values).reshape(-1)
    out = np.empty(flat.size, dtype=np.uint16)
    float16_bits_kernel(flat.view(np.uint32), out)
    return out.view(np.float16).reshape(values.shape)


#: Most boxes a sample may have in a store with ``points_box`` (its box rows are int16).
MAX_POINT_BOX = int(np.iinfo(np.int16).max)


def _check_point_boxes(root: Path, index: int, point_boxes: np.ndarray | None, rows: int, boxes: int) -> None:
    if point_boxes is None:
        raise StoreError(f"{root}: sample {index}: the store keeps the box of each projected point; none given")
    if np.shape(point_boxes) != (rows,):
        raise StoreError(f"{root}: sample {index}: {np.shape(point_boxes)} point box rows for {rows} projected points")
    if boxes > MAX_POINT_BOX + 1:
        raise StoreError(f"{root}: sample {index}: {boxes} boxes, more than the int16 'points_box' rows can "
                         f"name ({MAX_POINT_BOX + 1})")
    if rows and (int(np.min(point_boxes)) < -1 or int(np.max(point_boxes)) >= boxes):
        raise StoreError(f"{root}: sample {index}: point box rows must be -1 or a box row 0..{boxes - 1}")


class ShardWriter:
    """Writes one shard of a store: :meth:`add` each of its samples in order, then :meth:`commit`.

    Parameters
    ----------
    root : Path
        The store.
    spec : StoreSpec
    num_samples : int
        N of the store.
    shard : int
        The shard: samples ``[shard * shard_size, min(N, (shard + 1) * shard_size))``.
    """

    def __init__(self, root: Path, spec: StoreSpec, num_samples: int, shard: int):
        self.root, self.spec, self.shard = Path(root), spec, int(shard)
        self.lo = self.shard * spec.shard_size
        self.hi = min(int(num_samples), self.lo + spec.shard_size)
        self.layouts = array_layouts(spec)
        self._files = {}
        self._rows: dict[str, list[np.ndarray]] = {}
        self._row_base: dict[str, int] = {}
        self._row_used: dict[str, int] = {}
        self._flushed: dict[str, int] = {}
        try:
            for name, layout in self.layouts.items():
                n_inner = layout.inner_per_shard(spec.shard_size)
                self._files[name] = ShardFile(shard_path(self.root, layout, self.shard), n_inner)
                if layout.per == "row":
                    self._rows[name], self._row_used[name], self._flushed[name] = [], 0, 0
                    self._row_base[name] = self.shard * layout.rows_per_shard
        except BaseException:
            self.abort()
            raise
        self._next = self.lo
        self.nbytes = 0

    def _sample(self, name: str, index: int, value: np.ndarray) -> None:
        layout = self.layouts[name]
        value = np.asarray(value)
        if value.shape != layout.item_shape:
            raise StoreError(f"{self.root}: sample {index}: array {name!r} has shape {value.shape}, "
                             f"expected {layout.item_shape}")
        value = _as_float16(value) if layout.dtype == np.float16 else value.astype(layout.dtype, copy=False)
        self._files[name].add(index - self.lo, encode_chunk(value, layout.compressor))
        self.nbytes += value.nbytes

    def _append_rows(self, name: str, index: int, rows: np.ndarray) -> int:
        """Queue a sample's rows of a ragged table; returns their global start row."""
        layout = self.layouts[name]
        rows = np.asarray(rows, dtype=layout.dtype).reshape(-1, *layout.item_shape)
        start = self._row_base[name] + self._row_used[name]
        if self._row_used[name] + len(rows) > layout.rows_per_shard:
            raise StoreError(f"{self.root}: sample {index}: table {name!r} needs more than the shard's "
                             f"{layout.rows_per_shard} rows (a sample has more boxes or points than the "
                             "tables announced)")
        self._rows[name].append(rows)
        self._row_used[name] += len(rows)
        self.nbytes += rows.nbytes
        self._flush_rows(name, final=False)
        return start

    def _flush_rows(self, name: str, final: bool) -> None:
        layout = self.layouts[name]
        pending = self._row_used[name] - self._flushed[name] * layout.inner_rows
        if pending < layout.inner_rows and not (final and pending > 0):
            return
        data = np.concatenate(self._rows[name]) if len(self._rows[name]) != 1 else self._rows[name][0]
        full = len(data) // layout.inner_rows
        for j in range(full):
            chunk = data[j * layout.inner_rows:(j + 1) * layout.inner_rows]
            self._files[name].add(self._flushed[name], encode_chunk(chunk, layout.compressor))
            self._flushed[name] += 1
        rest = data[full * layout.inner_rows:]
        if final and len(rest):
            chunk = np.full((layout.inner_rows, *layout.item_shape), layout.fill_value, dtype=layout.dtype)
            chunk[: len(rest)] = rest
            self._files[name].add(self._flushed[name], encode_chunk(chunk, layout.compressor))
            self._flushed[name] += 1
            rest = rest[:0]
        self._rows[name] = [rest] if len(rest) else []

    def add(self, index: int, record: SampleRecord) -> None:
        """Add sample ``index`` (the next one of the shard, in order)."""
        if index != self._next or not self.lo <= index < self.hi:
            raise StoreError(f"{self.root}: shard {self.shard}: sample {index} given, sample {self._next} expected")
        spec = self.spec
        missing = [name for name in spec.image_arrays if name not in record.maps]
        if missing:
            raise StoreError(f"{self.root}: sample {index}: missing target array(s) {missing}")
        for name in spec.image_arrays:
            self._sample(name, index, record.maps[name])
        boxes = np.asarray(record.boxes3d, dtype=np.float64).reshape(-1, len(BOX3D_COLUMNS) - _BOX_FIELDS)
        fields = np.asarray(record.box_fields, dtype=np.int64).reshape(-1, _BOX_FIELDS)
        if len(fields) != len(boxes):
            raise StoreError(f"{self.root}: sample {index}: {len(boxes)} boxes but {len(fields)} box field rows")
        start3d = self._append_rows("boxes3d", index, np.concatenate([boxes, fields.astype(np.float64)], axis=1))
        rows2d = np.asarray(record.boxes2d, dtype=np.float32).reshape(-1, len(BOX_COLUMNS))
        start2d = self._append_rows("boxes2d", index, rows2d)
        sizes = np.asarray(record.camera_size, dtype=np.int64).reshape(len(spec.cameras), 2)
        info = [int(record.timestamp), *sizes.reshape(-1).tolist(), start3d, len(boxes), start2d, len(rows2d)]
        if spec.has_points:
            if record.points is None or record.point_counts is None:
                raise StoreError(f"{self.root}: sample {index}: the store keeps projected LiDAR points; none given")
            counts = np.asarray(record.point_counts, dtype=np.int64).reshape(len(spec.cameras))
            if int(counts.sum()) != len(record.points) or len(record.points) > POINTS_PER_SAMPLE:
                raise StoreError(f"{self.root}: sample {index}: {len(record.points)} projected points, counts "
                                 f"{counts.tolist()} (at most {POINTS_PER_SAMPLE})")
            start = self._append_rows("points", index, record.points)
            if spec.points_box:
                _check_point_boxes(self.root, index, record.point_boxes, len(record.points), len(boxes))
                same = self._append_rows("points_box", index, record.point_boxes)
                assert same == start, (same, start)  # one capacity and one row count: the tables stay aligned
            info += [start, *counts.tolist()]
        self._sample("sample_info", index, np.asarray(info, dtype=np.int64))
        self._sample("cameras", index, np.stack([record.lidar2img, record.lidar2cam], axis=1))
        self._sample("lidar_pose", index, record.lidar_pose)
        self._next += 1

    def commit(self) -> int:
        """Write every shard file whole (index, fsync, rename), then the shard's done flags.

        Returns the bytes of uncompressed data written.
        """
        if self._next != self.hi:
            raise StoreError(f"{self.root}: shard {self.shard}: {self._next - self.lo} of "
                             f"{self.hi - self.lo} samples added")
        try:
            for name in self._rows:
                self._flush_rows(name, final=True)
            for file in self._files.values():
                file.commit()
        except BaseException:
            self.abort()
            raise
        write_done(self.root, self.spec, self.shard, np.ones(self.hi - self.lo, dtype=bool))
        return self.nbytes

    def abort(self) -> None:
        for file in self._files.values():
            file.abort()
