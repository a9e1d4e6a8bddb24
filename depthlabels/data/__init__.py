"""Dataset readers: nuScenes tables and splits, mmdet3d info pkls, the synthetic generator.

Names are loaded lazily so that ``import depthlabels.data`` stays cheap.
"""

from __future__ import annotations

from .._lazy import lazy_exports


_LAZY = {
    "NuScenesTables": "nuscenes",
    "CAMERA_ORDER": "nuscenes",
    "iter_samples": "samples",
    "load_sample": "samples",
    "SampleInfo": "info",
    "CameraInfo": "info",
    "LidarInfo": "info",
    "GTBoxes": "info",
    "DETECTION_CLASSES": "categories",
    "CATEGORY_TO_DETECTION": "categories",
    "category_to_detection_name": "categories",
    "split_scenes": "splits",
    "resolve_split": "splits",
    "official_splits": "splits",
    "OFFICIAL_SPLITS": "splits",
    "load_info_pkl": "mmdet3d",
    "InfoPkl": "mmdet3d",
    "SampleSource": "source",
    "open_source": "source",
    "detect_version": "nuscenes",
    "unpickle_info": "info_pickle",
}

__all__ = sorted(_LAZY)


__getattr__, __dir__ = lazy_exports(__name__, _LAZY, globals(), __all__)
