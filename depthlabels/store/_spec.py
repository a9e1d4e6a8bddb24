"""What a target store holds: its spec (recorded in the group attributes) and its array layout.

``docs/formats.md`` documents the layout; this module is its single source: the names,
dtypes and per-sample shapes of every array (:func:`array_layouts`), the spec that fixes
them (:class:`StoreSpec`) and the checks a store's attributes must pass.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .._version import __version__
from ..config import DepthConfig
from ..errors import ConfigError, StoreError

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "BOX_COLUMNS",
    "BOX3D_COLUMNS",
    "TARGET_ARRAYS",
    "VISIBILITY_CODES",
    "ArrayLayout",
    "StoreSpec",
    "array_layouts",
    "check_format",
    "spec_differences",
]

#: ``format`` attribute of every depthlabels target store.
FORMAT_NAME = "depthlabels.targets"
#: Layout version (2: sharded and checksummed); a reader refuses other versions.
FORMAT_VERSION = 2
#: Columns of the ``boxes2d`` rows: one row per (camera, box) pair painted in that camera.
BOX_COLUMNS = ("camera", "box_index", "label", "u1", "v1", "u2", "v2", "depth")
#: Columns of the ``boxes3d`` rows (float64): the box in the LiDAR frame (m, rad), its velocity (m/s,
#: NaN when unknown), then what the config's filters read: label (index into ``box_names``, -1 none),
#: point counts (-1 unknown) and the visibility code (:data:`VISIBILITY_CODES`), all exact integers.
BOX3D_COLUMNS = ("x", "y", "z", "l", "w", "h", "yaw", "vx", "vy", "label", "num_lidar_pts", "num_radar_pts",
                 "visibility")
#: Visibility token -> the int stored in ``box_fields`` (0 = unknown).
VISIBILITY_CODES = {"": 0, "1": 1, "2": 2, "3": 3, "4": 4}
#: Target kind -> the dense per-sample maps it adds to the store.
TARGET_ARRAYS = {
    "objects": ("depth", "bins"),
    "lidar": ("lidar_depth",),
    "object-lidar": ("object_lidar_depth",),
}
#: Default samples per shard, chosen by measurement (benchmarks/store.py, docs/formats.md): at
#: 1024 a store has at most ~15 files per 1024 samples, and a shard of dense maps stays a few MB.
DEFAULT_SHARD_SIZE = 1024
#: Most projected LiDAR points one sample may have (all cameras together).
POINTS_PER_SAMPLE = 1 << 17
_FLOAT16_MAX = 65504.0
_UINT16_SPAN = 65536


#: Blosc settings by use, chosen by measurement (docs/formats.md). Dense maps and points: zstd level 5
#: with byte shuffle (a 6x57x100 float16 depth map: 508 bytes and 37 us to decode, against 1078 bytes
#: and 53 us with bit shuffle). Box rows: lz4 (small chunks: zstd costs ~60 us a call there, lz4 ~5 us).
#: Per-sample matrices: none (1.5 kB of float64 that compresses by < 5 %; decoding is a crc and a view).
ZSTD = {"cname": "zstd", "clevel": 5, "shuffle": "shuffle"}
LZ4 = {"cname": "lz4", "clevel": 5, "shuffle": "shuffle"}


@dataclasses.dataclass(frozen=True)
class ArrayLayout:
    """One array of a store.

    Attributes
    ----------
    name : str
    dtype : numpy dtype
    item_shape : tuple of int
        Shape of one sample (``per="sample"``) or of one row (``per="row"``).
    per : {"sample", "row"}
        ``sample``: axis 0 is the sample, one inner chunk per sample. ``row``: axis 0 is the row
        of a ragged table; shard s holds rows ``[s * rows_per_shard, (s + 1) * rows_per_shard)``.
    rows_per_shard : int
        Row capacity of one shard (``per="row"`` only).
    inner_rows : int
        Rows per inner chunk (``per="row"`` only).
    fill_value : int or float
    compressor : dict or None
        Blosc settings (``cname``, ``clevel``, ``shuffle``) of the inner chunks; None = stored raw.
    """

    name: str
    dtype: np.dtype
    item_shape: tuple[int, ...]
    per: str = "sample"
    rows_per_shard: int = 0
    inner_rows: int = 0
    fill_value: int | float = 0
    compressor: dict | None = None

    def shape(self, num_samples: int, num_shards: int) -> tuple[int, ...]:
        """The zarr array's full shape."""
        first = num_samples if self.per == "sample" else num_shards * self.rows_per_shard
        return (first, *self.item_shape)

    def shard_shape(self, shard_size: int) -> tuple[int, ...]:
        return ((shard_size if self.per == "sample" else self.rows_per_shard), *self.item_shape)

    def inner_shape(self) -> tuple[int, ...]:
        return ((1 if self.per == "sample" else self.inner_rows), *self.item_shape)

    def inner_per_shard(self, shard_size: int) -> int:
        """Inner chunks in one shard file (entries of its index)."""
        return shard_size if self.per == "sample" else self.rows_per_shard // self.inner_rows


# -- the store's description -------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class StoreSpec:
    """Everything that determines a store's arrays, recorded in its attributes.

    Two runs with equal specs (and equal sample tokens) fill the same store; a run with another
    spec is refused unless asked to overwrite.

    Attributes
    ----------
    config : DepthConfig
    cameras : tuple of str
        Camera channels, in the order of the C axis.
    image_size : (int, int)
        (H, W) pixels of the camera frame the dense maps are made in (after ``--image-size``).
    output_shape : (int, int)
        (H_out, W_out) of every dense map.
    targets : tuple of str
        Target kinds (``"objects"`` always first), see :data:`TARGET_ARRAYS`.
    box_names : tuple of str
        Detection names; the ``label`` columns index this list.
    shard_size : int
        Samples per shard (the unit of writing, resuming and repairing).
    box_rows_per_shard : int
        Row capacity of one shard of the 3D-box table (the most annotations of any shard);
        the 2D-box table has C times as many.
    maps : bool
        The dense maps are stored (``--no-maps`` leaves them out: geometry only).
    points_uv_scale, points_depth_scale : int
        Fixed-point scales of the projected LiDAR points (``lidar`` targets): u, v in
        1/``points_uv_scale`` source pixels, depth in 1/``points_depth_scale`` metres, as uint16.
    points_box : bool
        The projected points carry the 3D GT box that contains each (the ``points_box`` array:
        what the ``object-lidar`` target needs); stores made before it have points without it.
    dataset : dict
        ``{"version", "split", "dataroot"}`` (``dataroot`` is informative, not compared).
    image : dict
        How camera frames were resized and cropped (``resize`` / ``crop`` per channel and the
        source sizes; see docs/formats.md). Informative: it follows from ``image_size``.
    """

    config: DepthConfig
    cameras: tuple[str, ...]
    image_size: tuple[int, int]
    output_shape: tuple[int, int]
    targets: tuple[str, ...] = ("objects",)
    box_names: tuple[str, ...] = ()
    shard_size: int = DEFAULT_SHARD_SIZE
    box_rows_per_shard: int = 64
    maps: bool = True
    points_uv_scale: int = 32
    points_depth_scale: int = 1024
    points_box: bool = False
    dataset: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    image: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.config, DepthConfig):
            raise ConfigError(f"StoreSpec.config: expected a DepthConfig, got {type(self.config).__name__}")
        object.__setattr__(self, "cameras", tuple(str(c) for c in self.cameras))
        object.__setattr__(self, "image_size", tuple(int(v) for v in self.image_size))
        object.__setattr__(self, "output_shape", tuple(int(v) for v in self.output_shape))
        object.__setattr__(self, "targets", tuple(self.targets))
        object.__setattr__(self, "box_names", tuple(str(n) for n in self.box_names))
        unknown = [t for t in self.targets if t not in TARGET_ARRAYS]
        if unknown or "objects" not in self.targets:
            raise ConfigError(f"StoreSpec.targets: expected 'objects' and a subset of {tuple(TARGET_ARRAYS)}, "
                              f"got {list(self.targets)}")
        if not self.cameras:
            raise ConfigError("StoreSpec.cameras: at least one camera is needed")
        if len(set(self.cameras)) != len(self.cameras):
            raise ConfigError(f"StoreSpec.cameras: duplicate channels in {list(self.cameras)}")
        for name in ("shard_size", "box_rows_per_shard", "points_uv_scale", "points_depth_scale"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ConfigError(f"StoreSpec.{name}: expected a positive integer, got {value!r}")
        if self.config.depth_max > _FLOAT16_MAX:
            raise ConfigError(f"DepthConfig.depth_max: a store keeps depth as float16 (max {_FLOAT16_MAX}), "
                              f"got {self.config.depth_max}")
        if not isinstance(self.points_box, bool):
            raise ConfigError(f"StoreSpec.points_box: expected true or false, got {self.points_box!r}")
        if self.points_box and not self.has_points:
            raise ConfigError("StoreSpec.points_box: box memberships of projected points need the points "
                              "(the lidar or object-lidar targets)")
        if len(self.box_names) > 2**31 - 1:
            raise ConfigError("StoreSpec.box_names: too many names for the int32 label column")

    @property
    def image_arrays(self) -> tuple[str, ...]:
        """Names of the dense (N, C, H_out, W_out) maps, in :data:`TARGET_ARRAYS` order (none with ``maps=False``)."""
        if not self.maps:
            return ()
        return tuple(name for kind in TARGET_ARRAYS if kind in self.targets for name in TARGET_ARRAYS[kind])

    @property
    def has_points(self) -> bool:
        """The projected LiDAR points are stored (the ``lidar`` or ``object-lidar`` targets)."""
        return "lidar" in self.targets or "object-lidar" in self.targets

    @property
    def info_columns(self) -> tuple[str, ...]:
        """Columns of ``sample_info`` (int64): the timestamp, each camera's source size, and where the
        sample's rows lie in the ragged tables (global row numbers)."""
        cols = ("timestamp",)
        cols += tuple(f"{side}_{c}" for c in range(len(self.cameras)) for side in ("height", "width"))
        cols += ("boxes3d_start", "boxes3d_count", "boxes2d_start", "boxes2d_count")
        if self.has_points:
            cols += ("points_start", *(f"points_count_{c}" for c in range(len(self.cameras))))
        return cols

    def num_shards(self, num_samples: int) -> int:
        return -(-int(num_samples) // self.shard_size)

    def compared(self) -> dict[str, Any]:
        """The JSON-ready fields that must match for a store to be resumed (what ``spec_hash`` covers)."""
        return {
            "format_version": FORMAT_VERSION,
            "config": self.config.to_dict(),
            "cameras": list(self.cameras),
            "image_size": list(self.image_size),
            "output_shape": list(self.output_shape),
            "targets": list(self.targets),
            "box_names": list(self.box_names),
            "shard_size": int(self.shard_size),
            "box_rows_per_shard": int(self.box_rows_per_shard),
            "maps": bool(self.maps),
            "points_uv_scale": int(self.points_uv_scale),
            "points_depth_scale": int(self.points_depth_scale),
            **({"points_box": True} if self.points_box else {}),  # absent before the array existed
            "dataset": {"version": self.dataset.get("version"), "split": _jsonable(self.dataset.get("split"))},
        }

    def spec_hash(self) -> str:
        """sha256 (16 hex) of :meth:`compared`'s canonical JSON."""
        text = json.dumps(self.compared(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def to_attrs(self) -> dict[str, Any]:
        """The group attributes of a store with this spec (docs/formats.md)."""
        return {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "depthlabels_version": __version__,
            "config": self.config.to_dict(),
            "config_hash": self.config.hash(),
            "spec_hash": self.spec_hash(),
            "dataset": _jsonable(dict(self.dataset)),
            "cameras": list(self.cameras),
            "image_size": list(self.image_size),
            "output_shape": list(self.output_shape),
            "image": _jsonable(dict(self.image)),
            "targets": list(self.targets),
            "maps": bool(self.maps),
            "shard_size": int(self.shard_size),
            "box_rows_per_shard": int(self.box_rows_per_shard),
            "points_uv_scale": int(self.points_uv_scale),
            "points_depth_scale": int(self.points_depth_scale),
            "points_box": bool(self.points_box),
            "box_columns": list(BOX_COLUMNS),
            "box3d_columns": list(BOX3D_COLUMNS),
            "info_columns": list(self.info_columns),
            "box_names": list(self.box_names),
        }

    @classmethod
    def from_attrs(cls, attrs: Mapping[str, Any], path: str | Path = "") -> "StoreSpec":
        """Inverse of :meth:`to_attrs`, cross-checked: StoreError naming the store and the bad attribute.

        Every compared field must hash to ``spec_hash`` and ``config_hash`` must be the config's, so
        an attribute edited by hand is refused by name.
        """
        check_format(attrs, path)
        try:
            spec = cls(
                config=DepthConfig.from_dict(attrs["config"]),
                cameras=attrs["cameras"],
                image_size=attrs["image_size"],
                output_shape=attrs["output_shape"],
                targets=attrs["targets"],
                box_names=attrs["box_names"],
                shard_size=attrs["shard_size"],
                box_rows_per_shard=attrs["box_rows_per_shard"],
                maps=attrs["maps"],
                points_uv_scale=attrs["points_uv_scale"],
                points_depth_scale=attrs["points_depth_scale"],
                points_box=attrs.get("points_box", False),  # (absent: a store made before the array)
                dataset=attrs.get("dataset", {}),
                image=attrs.get("image", {}),
            )
        except KeyError as exc:
            raise StoreError(f"{path}: not a complete depthlabels store: attribute {exc.args[0]!r} is missing") from None
        except (ConfigError, TypeError, ValueError) as exc:
            raise StoreError(f"{path}: the store's attributes are not valid: {exc}") from None
        if attrs.get("config_hash") != spec.config.hash():
            raise StoreError(f"{path}: attribute 'config' (or 'config_hash') was edited: config hashes to "
                             f"{spec.config.hash()!r}, 'config_hash' says {attrs.get('config_hash')!r}; "
                             "the store cannot be trusted (rebuild it with precompute --overwrite)")
        if attrs.get("spec_hash") != spec.spec_hash():
            raise StoreError(f"{path}: the store's attributes do not match its 'spec_hash' (an attribute was "
                             "edited by hand); the store cannot be trusted (rebuild it with precompute --overwrite)")
        for name, expect in (("box_columns", BOX_COLUMNS), ("box3d_columns", BOX3D_COLUMNS),
                             ("info_columns", spec.info_columns)):
            if tuple(attrs.get(name, ())) != tuple(expect):
                raise StoreError(f"{path}: attribute {name!r} is {attrs.get(name)!r}, expected {list(expect)} "
                                 "(edited by hand?)")
        expect_shape = spec.config.output_shape(spec.image_size)[:2]
        if tuple(spec.output_shape) != tuple(expect_shape):
            raise StoreError(f"{path}: attribute 'output_shape' is {list(spec.output_shape)}, but the config gives "
                             f"{list(expect_shape)} for image_size {list(spec.image_size)} (edited by hand?)")
        return spec


def _jsonable(value: Any) -> Any:
    """Tuples → lists, numpy scalars → Python numbers, paths → str (recursively)."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value


def check_format(attrs: Mapping[str, Any], path: str | Path = "") -> None:
    """StoreError unless ``attrs`` are those of a depthlabels target store this version reads (format 2).

    A format-1 store (depthlabels <= 0.x, one file per sample per array) is refused with the
    command that rebuilds it; docs/formats.md explains why it is not read.
    """
    if attrs.get("format") != FORMAT_NAME:
        raise StoreError(f"{path}: not a depthlabels target store (attribute 'format' is "
                         f"{attrs.get('format')!r}, expected {FORMAT_NAME!r})")
    version = attrs.get("format_version")
    if version == 1:
        raise StoreError(f"{path}: a format-1 target store (one file per sample and array, no checksums); this "
                         f"depthlabels ({__version__}) reads format {FORMAT_VERSION} only: rebuild it with "
                         "`depthlabels precompute` and the same options plus --overwrite")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise StoreError(f"{path}: store format_version {version!r} is newer than this depthlabels "
                         f"({__version__}) reads ({FORMAT_VERSION}); upgrade depthlabels")
    if version != FORMAT_VERSION:
        raise StoreError(f"{path}: unknown store format_version {version!r} (this depthlabels reads {FORMAT_VERSION})")


def spec_differences(stored: Mapping[str, Any], requested: Mapping[str, Any], prefix: str = "") -> list[str]:
    """``"field: <stored> in the store, <requested> requested"`` for every differing leaf field."""
    out = []
    for key in sorted(set(stored) | set(requested)):
        a, b = stored.get(key), requested.get(key)
        name = f"{prefix}{key}"
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            out.extend(spec_differences(a, b, name + "."))
        elif a != b:
            out.append(f"{name}: {json.dumps(a)} in the store, {json.dumps(b)} requested")
    return out


def points_scales(source_sizes: np.ndarray, depth_max: float) -> tuple[int, int]:
    """The largest power-of-two fixed-point scales that fit uint16: (uv scale, depth scale).

    ``source_sizes`` (M, 2) (H, W) pixels; 1600 px wide gives 32 (1/32 px steps), depth_max 61.2 m
    gives 1024 (1/1024 m ~ 1 mm steps).
    """
    biggest = float(np.max(source_sizes)) if np.size(source_sizes) else 1.0
    uv = 1 << max(0, int(np.floor(np.log2((_UINT16_SPAN - 1) / biggest))))
    depth = 1 << max(0, int(np.floor(np.log2((_UINT16_SPAN - 1) / max(float(depth_max), 1e-9)))))
    return uv, depth


def array_layouts(spec: StoreSpec) -> dict[str, ArrayLayout]:
    """Every sharded array of a store with ``spec``, in write order (``done`` and ``sample_token`` apart)."""
    c, (h, w) = len(spec.cameras), spec.output_shape
    out: dict[str, ArrayLayout] = {}
    for name in spec.image_arrays:
        if name == "bins":
            out[name] = ArrayLayout(name, np.dtype(spec.config.bins_dtype), (c, h, w), fill_value=spec.config.num_bins,
                                    compressor=ZSTD)
        else:
            out[name] = ArrayLayout(name, np.dtype("float16"), (c, h, w), compressor=ZSTD)
    rows3d = spec.box_rows_per_shard
    rows2d = rows3d * c
    out["sample_info"] = ArrayLayout("sample_info", np.dtype("int64"), (len(spec.info_columns),))
    out["cameras"] = ArrayLayout("cameras", np.dtype("float64"), (c, 2, 4, 4))
    out["lidar_pose"] = ArrayLayout("lidar_pose", np.dtype("float64"), (2, 4, 4))
    out["boxes3d"] = ArrayLayout("boxes3d", np.dtype("float64"), (len(BOX3D_COLUMNS),), per="row",
                                 rows_per_shard=rows3d, inner_rows=_inner_rows(rows3d, 64), compressor=LZ4)
    out["boxes2d"] = ArrayLayout("boxes2d", np.dtype("float32"), (len(BOX_COLUMNS),), per="row",
                                 rows_per_shard=rows2d, inner_rows=_inner_rows(rows2d, 256), compressor=LZ4)
    if spec.has_points:
        rows = spec.shard_size * POINTS_PER_SAMPLE
        out["points"] = ArrayLayout("points", np.dtype("uint16"), (3,), per="row", rows_per_shard=rows,
                                    inner_rows=_inner_rows(rows, 1 << 15), compressor=ZSTD)
        if spec.points_box:  # row for row with points: the same capacity, inner chunks and offsets
            out["points_box"] = ArrayLayout("points_box", np.dtype("int16"), (), per="row", rows_per_shard=rows,
                                            inner_rows=_inner_rows(rows, 1 << 15), fill_value=-1, compressor=ZSTD)
    return out


def _inner_rows(capacity: int, want: int) -> int:
    """Rows per inner chunk: ``want`` when it divides the capacity (capacities are rounded to it)."""
    assert capacity % want == 0 or capacity < want, (capacity, want)
    return want if capacity >= want else capacity


def round_rows(rows: int, multiple: int = 256) -> int:
    """A row capacity rounded up to a multiple of ``multiple`` (so inner chunks tile shards)."""
    return max(multiple, -(-int(rows) // multiple) * multiple)
