"""The generator's entry points: build the tables, write them, the sensor files and detections."""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from pathlib import Path

import numpy as np

from ...errors import ConfigError
from ._constants import CAMERAS, LIDAR, RADAR
from ._infos import write_info_pkls
from ._results import DetectionNoise, annotation_velocities, make_results
from ._tables import TABLE_NAMES, map_records, scene_tables, static_tables
from ._world import simulate_scene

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
    "TABLE_NAMES",
]

logger = logging.getLogger(__name__)

#: versions the generator writes -> (train split, val split) whose official scene names it uses
VERSIONS = {"v1.0-mini": ("mini_train", "mini_val"), "v1.0-trainval": ("train", "val")}
_BASE_US = 1_532_402_927_647_951  # 2018-07-24, a real nuScenes timestamp
_SCENE_GAP_US = 3_600_000_000
_OVERFLOW_FIRST = 1111  # real scene numbers end at scene-1110


@dataclasses.dataclass
class SyntheticDataset:
    """An in-memory synthetic nuScenes table set.

    Attributes
    ----------
    version : str
        ``"v1.0-mini"`` or ``"v1.0-trainval"``: the folder the tables go to.
    tables : dict of str to list of dict
        The 13 nuScenes tables, table name -> records (edit freely before writing).
    splits : dict of str to list of str
        ``{"train": [scene names], "val": [scene names]}``; val names are in the devkit's
        official val list for the version (``mini_val`` / ``val``), so its DetectionEval runs.
    seed : int
        The seed the tables were made with (the default seed of :func:`synthetic_results`).
    """

    version: str
    tables: dict[str, list[dict]]
    splits: dict[str, list[str]]
    seed: int

    @property
    def eval_set(self) -> str:
        """The devkit ``eval_set`` whose scenes are this set's val scenes (``mini_val`` or ``val``)."""
        return VERSIONS[self.version][1]

    def sample_tokens(self, split: str = "val") -> list[str]:
        """Tokens of the samples of the scenes of ``split`` ("train" or "val"), in scene then time order."""
        if split not in self.splits:
            raise ConfigError(f"split: expected one of {sorted(self.splits)}, got {split!r}")
        names = set(self.splits[split])
        scene_tokens = [s["token"] for s in self.tables["scene"] if s["name"] in names]
        wanted = set(scene_tokens)
        by_scene: dict[str, list[dict]] = {t: [] for t in scene_tokens}
        for sample in self.tables["sample"]:
            if sample["scene_token"] in wanted:
                by_scene[sample["scene_token"]].append(sample)
        return [s["token"] for t in scene_tokens for s in sorted(by_scene[t], key=lambda r: r["timestamp"])]

    def annotations(self, sample_token: str) -> list[dict]:
        """The sample_annotation records of one sample (the live records: edits change the tables)."""
        return [a for a in self.tables["sample_annotation"] if a["sample_token"] == sample_token]

    def ego_translation(self, sample_token: str) -> np.ndarray:
        """Ego position (3,) in the global frame (m) at the sample's LIDAR_TOP keyframe.

        This is the origin of the devkit's ``ego_dist`` (class-range filter), so e.g. a box at
        ``ego_translation(t) + [50, 0, z]`` is exactly 50 m from the ego for the evaluation.
        """
        from ._results import lidar_ego_positions

        return lidar_ego_positions(self.tables, [sample_token])[0]


def _check_int(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ConfigError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    return int(value)


def _scene_names(version: str, scenes: int, val_scenes: int | None) -> tuple[list[str], list[str]]:
    """(train names, val names): real official names; train overflows to scene-1111, ... if needed."""
    from ..splits import split_scenes

    train_split, val_split = VERSIONS[version]
    official_train = sorted(split_scenes(train_split, version))
    official_val = sorted(split_scenes(val_split, version))
    if val_scenes is None:
        n_val = min(len(official_val), math.ceil(scenes / 2))
    else:
        n_val = _check_int("val_scenes", val_scenes, 0)
        if n_val > scenes:
            raise ConfigError(f"val_scenes: expected at most scenes={scenes}, got {n_val}")
        if n_val > len(official_val):
            raise ConfigError(f"val_scenes: {version} has {len(official_val)} official {val_split} scenes, "
                              f"got {n_val}")
    n_train = scenes - n_val
    train = official_train[:n_train]
    if n_train > len(official_train):
        extra = n_train - len(official_train)
        train += [f"scene-{_OVERFLOW_FIRST + i:04d}" for i in range(extra)]
        logger.warning("%d train scenes beyond the %d official %s names are named scene-%04d...; "
                       "the devkit's own splits do not list them", extra, len(official_train), train_split,
                       _OVERFLOW_FIRST)
    return train, official_val[:n_val]


def synthetic_tables(
    scenes: int = 2,
    samples: int = 10,
    seed: int = 0,
    version: str = "v1.0-mini",
    *,
    boxes_per_sample: float = 30.0,
    sweeps: int = 1,
    val_scenes: int | None = None,
) -> SyntheticDataset:
    """Build the 13 nuScenes tables of a synthetic dataset in memory.

    Parameters
    ----------
    scenes : int
        Number of scenes (>= 1). By default half of them (rounded up, at most the number of
        official val scenes: 2 for mini, 150 for trainval) are val scenes, the rest train.
    samples : int
        Keyframes per scene (>= 1), 0.5 s apart.
    seed : int
        Seed of everything (>= 0). Scene i's content depends only on (seed, i).
    version : {"v1.0-mini", "v1.0-trainval"}
    boxes_per_sample : float
        Mean number of annotations per keyframe, about (every scene has each of the 23
        categories at least once, plus bicycles in racks and a car beside the ego).
    sweeps : int
        Non-keyframe sample_data per sensor between two keyframes (>= 0).
    val_scenes : int, optional
        Number of val scenes instead of the default.

    Returns
    -------
    SyntheticDataset

    Raises
    ------
    ConfigError
        A value out of range or an unknown version.
    """
    if version not in VERSIONS:
        raise ConfigError(f"version: expected one of {', '.join(VERSIONS)}, got {version!r}")
    scenes = _check_int("scenes", scenes, 1)
    samples = _check_int("samples", samples, 1)
    seed = _check_int("seed", seed, 0)
    sweeps = _check_int("sweeps", sweeps, 0)
    if not (isinstance(boxes_per_sample, (int, float)) and math.isfinite(boxes_per_sample) and boxes_per_sample > 0):
        raise ConfigError(f"boxes_per_sample: expected a number > 0, got {boxes_per_sample!r}")
    train, val = _scene_names(version, scenes, val_scenes)
    names = sorted(train + val)

    channels = [(LIDAR[0], "lidar")] + [(c[0], "camera") for c in CAMERAS] + [(RADAR[0], "radar")]
    tables: dict[str, list[dict]] = {name: [] for name in TABLE_NAMES}
    tables.update(static_tables(channels))
    for i, name in enumerate(names):
        start_rng = np.random.default_rng([seed, i, 2])
        start_us = _BASE_US + i * _SCENE_GAP_US + int(start_rng.integers(0, 1_000_000_000))
        world = simulate_scene(np.random.default_rng([seed, i, 0]), samples, float(boxes_per_sample), start_us)
        for table, records in scene_tables(world, name, np.random.default_rng([seed, i, 1]), sweeps).items():
            tables[table].extend(records)
    tables["map"] = map_records(tables["log"])
    return SyntheticDataset(version=version, tables=tables, splits={"train": train, "val": val}, seed=seed)


def _map_png() -> bytes:
    """A small deterministic semantic-prior raster (255 = drivable), PNG-encoded."""
    import cv2

    mask = np.zeros((200, 200), dtype=np.uint8)
    mask[80:120, :] = 255
    mask[:, 80:120] = 255
    ok, data = cv2.imencode(".png", mask)
    assert ok
    return data.tobytes()


def _prepare_dir(path: Path, what: str) -> Path:
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{what}: {path} exists and is not a directory")
    path.mkdir(parents=True, exist_ok=True)
    return path


def write_tables(out: str | Path, dataset: SyntheticDataset) -> Path:
    """Write ``OUT/VERSION/<table>.json`` for the 13 tables, ``OUT/VERSION/splits.json`` and the map PNGs.

    Parameters
    ----------
    out : str or Path
        The dataroot (created if missing; existing table files are overwritten).
    dataset : SyntheticDataset

    Returns
    -------
    Path
        The table folder ``OUT/VERSION``.
    """
    out = _prepare_dir(Path(out), "out")
    table_root = _prepare_dir(out / dataset.version, "out")
    for name in TABLE_NAMES:  # json.dumps uses the C encoder; json.dump to a file does not
        (table_root / f"{name}.json").write_text(json.dumps(dataset.tables[name]))
    with open(table_root / "splits.json", "w") as f:
        json.dump(dataset.splits, f, indent=1)
    png = _map_png()
    for record in dataset.tables["map"]:
        path = out / record["filename"]
        _prepare_dir(path.parent, "out")
        path.write_bytes(png)
    return table_root


def synthetic_results(
    dataset: SyntheticDataset,
    *,
    split: str = "val",
    seed: int | None = None,
    noise: DetectionNoise | None = None,
    max_boxes_per_sample: int = 500,
) -> dict:
    """Noisy detections of every sample of a split, in the nuScenes submission format.

    Parameters
    ----------
    dataset : SyntheticDataset
        Its (possibly edited) tables are the ground truth the detections start from.
    split : {"val", "train"}
    seed : int, optional
        Defaults to ``dataset.seed``.
    noise : DetectionNoise, optional
        Defaults to ``DetectionNoise()``; ``DetectionNoise.perfect()`` copies the GT.
    max_boxes_per_sample : int
        At most this many boxes per sample (the highest scores are kept).

    Returns
    -------
    dict
        ``{"meta": {...}, "results": {sample_token: [box, ...]}}`` with every sample of the split
        as a key (see :func:`depthlabels.data.synth._results.make_results` for the box fields).
    """
    seed = dataset.seed if seed is None else _check_int("seed", seed, 0)
    noise = DetectionNoise() if noise is None else noise
    if not isinstance(noise, DetectionNoise):
        raise ConfigError(f"noise: expected a DetectionNoise, got {type(noise).__name__}")
    rng = np.random.default_rng([seed, 7])
    return make_results(dataset.tables, dataset.sample_tokens(split), rng, noise, max_boxes_per_sample)


def write_results_document(path: str | Path, document: dict) -> Path:
    """Write a submission dict (``{"meta", "results"}``) as JSON; returns the path."""
    path = Path(path)
    if not isinstance(document, dict) or "results" not in document or "meta" not in document:
        raise ConfigError(f"document: expected a dict with 'meta' and 'results', got {type(document).__name__}")
    _prepare_dir(path.parent, "results path")
    path.write_text(json.dumps(document))
    return path


def write_sensor_files(out: str | Path, dataset: SyntheticDataset, *, lidar: bool = True, images: bool = True,
                       seed: int | None = None) -> list[Path]:
    """Write the LiDAR ``.pcd.bin`` files and / or camera JPEGs of every sample_data record.

    LiDAR files are float32 (N, 5) ``x, y, z, intensity, ring`` in the LiDAR frame: a ground
    plane scanned by 32 beams plus, for each annotation with ``num_lidar_pts = n > 0``, exactly
    ``n`` points just inside the box faces the sensor sees. Images are 1600x900 gray gradients
    with the annotation boxes drawn. RADAR_FRONT files are not written.

    Returns
    -------
    list of Path
        The files written.
    """
    from ._sensors import write_images, write_lidar

    seed = dataset.seed if seed is None else _check_int("seed", seed, 0)
    out = _prepare_dir(Path(out), "out")
    written: list[Path] = []
    if lidar:
        written += write_lidar(out, dataset.tables, seed)
    if images:
        written += write_images(out, dataset.tables)
    return written


def write_synthetic_dataset(
    out: str | Path,
    *,
    scenes: int = 2,
    samples: int = 10,
    seed: int = 0,
    version: str = "v1.0-mini",
    lidar: bool = False,
    images: bool = False,
    results: bool = True,
    boxes_per_sample: float = 30.0,
    sweeps: int = 1,
    val_scenes: int | None = None,
    infos: bool = False,
) -> Path:
    """Write a synthetic nuScenes dataroot (see the package docstring for the layout).

    Parameters are those of :func:`synthetic_tables`, plus ``lidar`` / ``images`` (write the
    sensor files, :func:`write_sensor_files`), ``results`` (write ``OUT/results.json``, the
    noisy detections of the val scenes, :func:`synthetic_results`) and ``infos`` (write the
    train / val info pkls in mmdet3d's v2 and legacy layouts, :func:`write_info_pkls`).

    Returns
    -------
    Path
        ``out``, the dataroot to pass to ``NuScenes(version, dataroot)``.
    """
    dataset = synthetic_tables(scenes, samples, seed, version, boxes_per_sample=boxes_per_sample,
                               sweeps=sweeps, val_scenes=val_scenes)
    out = Path(out)
    write_tables(out, dataset)
    if lidar or images:
        write_sensor_files(out, dataset, lidar=lidar, images=images)
    if results:
        write_results_document(out / "results.json", synthetic_results(dataset))
    if infos:
        write_info_pkls(out, dataset.version, dataset.splits)
    logger.info("wrote synthetic %s dataset with %d scenes to %s", version, scenes, out)
    return out
