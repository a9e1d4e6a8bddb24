"""A synthetic nuScenes-format dataset: tables the official devkit loads, sensor files, detections.

One call writes a whole dataroot::

    write_synthetic_dataset("out/synth", scenes=2, samples=10, seed=0)   # -> out/synth

``out/synth/v1.0-mini/*.json`` are the 13 nuScenes tables (plus ``splits.json``),
``out/synth/maps/*.png`` the map rasters they reference, ``out/synth/results.json`` noisy
detections of the val scenes in the submission format, and optionally LiDAR sweeps
(``--lidar``) and camera JPEGs (``--images``) under ``samples/`` and ``sweeps/``.

The building blocks are public so a test can make a controlled case: build the tables in
memory (:func:`synthetic_tables`), edit the records, write them (:func:`write_tables`), make
detections from the edited tables (:func:`synthetic_results` with a :class:`DetectionNoise`,
e.g. ``DetectionNoise.perfect()``), edit those and write them (:func:`write_results_document`).
docs/synth.md describes the world, the rig and every knob. The modules: ``_world`` simulates a
scene, ``_tables`` turns it into the 13 tables, ``_sensors`` writes LiDAR files and images,
``_results`` makes detections, ``_dataset`` holds the entry points re-exported here.

Everything is deterministic for a seed: the same arguments give the same bytes.
"""

from __future__ import annotations

from ._dataset import (
    VERSIONS,
    DetectionNoise,
    SyntheticDataset,
    TABLE_NAMES,
    annotation_velocities,
    synthetic_results,
    synthetic_tables,
    write_results_document,
    write_sensor_files,
    write_synthetic_dataset,
    write_tables,
)
from ._infos import INFO_LAYOUTS, info_pkl_path, write_info_pkls

__all__ = [
    "VERSIONS",
    "SyntheticDataset",
    "DetectionNoise",
    "synthetic_tables",
    "write_tables",
    "synthetic_results",
    "write_results_document",
    "write_sensor_files",
    "write_synthetic_dataset",
    "annotation_velocities",
    "write_info_pkls",
    "info_pkl_path",
    "INFO_LAYOUTS",
    "TABLE_NAMES",
]
