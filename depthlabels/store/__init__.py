"""The depth-target store, format 2: sharded zarr v3 arrays, checksummed, one writer at a time.

``docs/formats.md`` documents the layout. :func:`open_targets` reads (:class:`TargetStore`:
dense maps, 2D-box rows, per-sample geometry, projected LiDAR points); :func:`create_store`,
:class:`ShardWriter` and :class:`WriterLock` write (``depthlabels.precompute`` drives them).
"""

from ._create import StoreState, create_store
from ._lock import WriterLock, lock_path
from ._reader import SampleGeometry, TargetStore, open_targets
from ._spec import (BOX_COLUMNS, BOX3D_COLUMNS, DEFAULT_SHARD_SIZE, FORMAT_NAME, FORMAT_VERSION,
                    TARGET_ARRAYS, StoreSpec, array_layouts, check_format, points_scales, round_rows,
                    spec_differences)
from ._summary import StoreSummary, per_sample_bytes, store_bytes, summarize_store, verify_store
from ._writer import MAX_POINT_BOX, SampleRecord, ShardWriter, box_fields, box_rows, quantize_points

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "BOX_COLUMNS",
    "BOX3D_COLUMNS",
    "DEFAULT_SHARD_SIZE",
    "MAX_POINT_BOX",
    "TARGET_ARRAYS",
    "StoreSpec",
    "StoreState",
    "SampleRecord",
    "SampleGeometry",
    "ShardWriter",
    "TargetStore",
    "StoreSummary",
    "WriterLock",
    "array_layouts",
    "box_fields",
    "box_rows",
    "check_format",
    "create_store",
    "lock_path",
    "open_targets",
    "per_sample_bytes",
    "points_scales",
    "quantize_points",
    "round_rows",
    "spec_differences",
    "store_bytes",
    "summarize_store",
    "verify_store",
]
