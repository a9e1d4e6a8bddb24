"""depthlabels: object-wise sparse depth supervision for multi-camera 3D detectors.

The public API is re-exported here and loaded lazily, so ``import depthlabels`` stays
cheap (numba, zarr and shapely are imported only by the functions that need them).
"""

from __future__ import annotations

from ._lazy import lazy_exports


from ._version import __version__
from .config import DepthConfig

# numpy-only and sharing its module's name: imported eagerly so that `depthlabels.discretize`
# is the function, not the submodule
from .discretize import bin_centers, bin_edges, bins_to_depth, discretize
from .errors import (
    ConfigError,
    DatasetError,
    DepthLabelsError,
    MissingExtraError,
    ResultsError,
    StoreError,
)

# public name -> module that defines it (imported on first access)
_LAZY = {
    # geometry
    "project": "geometry",
    "quaternion_to_rotation": "geometry",
    "rotation_to_quaternion": "geometry",
    "quaternion_multiply": "geometry",
    "quaternion_about_axis": "geometry",
    "transform_matrix": "geometry",
    "invert_rigid": "geometry",
    "intrinsics_4x4": "geometry",
    "lidar2img_from_records": "geometry",
    "lidar2cam_from_records": "geometry",
    "aug_resize": "geometry",
    "aug_crop": "geometry",
    "aug_hflip": "geometry",
    "aug_rotate": "geometry",
    "compose_aug": "geometry",
    "image_aug_matrix": "geometry",
    "apply_image_aug": "geometry",
    # the camera frame (resize / crop / flip / rotate)
    "CameraFrame": "frame",
    # boxes
    "box_corners": "boxes",
    "boxes_from_annotations": "boxes",
    "boxes_from_mmdet3d": "boxes",
    "boxes_from_convention": "boxes",
    "boxes_2d": "boxes",
    "select_boxes": "boxes",
    # raster
    "rasterize_boxes": "raster",
    "lidar_depth_map": "raster",
    "projected_lidar_depth_map": "raster",
    "object_lidar_depth": "raster",
    "points_in_boxes": "raster",
    # one sample
    "object_depth_targets": "targets",
    "DepthTargets": "targets",
    # stores
    "open_targets": "store",
    "TargetStore": "store",
    # evaluation (devkit-exact nuScenes metrics) and head decoding
    "evaluate": "eval",
    "load_results": "eval",
    "decode_outputs": "eval.head",
    # synthetic nuScenes-format data
    "write_synthetic_dataset": "data.synth",
}

__all__ = [
    "__version__",
    "DepthConfig",
    "DepthLabelsError",
    "ConfigError",
    "DatasetError",
    "ResultsError",
    "StoreError",
    "MissingExtraError",
    "discretize",
    "bin_edges",
    "bin_centers",
    "bins_to_depth",
    *_LAZY,
]


__getattr__, __dir__ = lazy_exports(__name__, _LAZY, globals(), __all__)
