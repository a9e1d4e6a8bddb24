"""The nuScenes tables, read without the nuscenes-devkit: :class:`NuScenesTables`.

``NuScenesTables(dataroot, version)`` loads the 13 tables of ``DATAROOT/VERSION`` with typed
decoders that keep only the fields depthlabels reads, builds token indices and validates the
references and calibrations the readers rely on. Everything a bad dataroot can do wrong
(missing file, malformed JSON, a dangling reference, a NaN / zero-norm / singular calibration,
a camera image without a size) raises :class:`~depthlabels.errors.DatasetError` in the
constructor, before anything is computed or written; the message names the table file, the
record token and the field.

Differences from ``nuscenes.NuScenes`` (all documented in docs/data.md):

* ``sample_data`` keeps keyframes only (``keyframes_only=True``) and ``ego_pose`` keeps only
  the poses those keyframes reference; records keep only the fields of
  :mod:`depthlabels.data._tables`' schemas (plus ``channel`` / ``sensor_modality`` on
  ``sample_data`` records, as the devkit adds).
* ``sample_annotation`` is held as columns (:mod:`depthlabels.data._annotations`, ~1/8 of the
  memory of records); its records are rebuilt when asked for.
* ``prev`` / ``next`` links (of samples and annotations) that point to records absent from the
  table, as in cut-down subsets such as the Lyft fixture, are chain ends: ``box_velocity`` then
  behaves as if the link were empty, where the devkit raises ``KeyError``.
"""

from __future__ import annotations

import gc
import itertools
import logging
import math
import re
from operator import attrgetter
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Collection, Iterable, Iterator, Mapping, Sequence, ValuesView

import numpy as np

from ..errors import DatasetError
from .gt_rules import box_velocities
from .splits import ALL_SAMPLES, resolve_split
from ._annotations import AnnotationColumns
from ._tables import (
    TABLE_NAMES,
    Int64,
    KeyFrameFlag,
    TokenOnly,
    decode_chunks,
    decode_table,
    decode_table_filtered,
    record_error,
)

__all__ = ["NuScenesTables", "detect_version", "check_version", "table_folders", "CAMERA_ORDER", "CORE_TABLES",
           "TABLE_NAMES", "Int64", "record_error"]



log = logging.getLogger(__name__)

#: The usual order of the six nuScenes cameras (mmdet3d's); other camera channels follow, sorted.
CAMERA_ORDER = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")

# (table, field, target table): references that must resolve. Empty strings are allowed only
# where listed in _OPTIONAL_REFS. ``prev`` / ``next`` chains are not references (see module doc).
_REFERENCES = (
    ("calibrated_sensor", "sensor_token", "sensor"),
    ("sample_data", "sample_token", "sample"),
    ("sample_data", "calibrated_sensor_token", "calibrated_sensor"),
    ("sample_data", "ego_pose_token", "ego_pose"),
    ("sample", "scene_token", "scene"),
    ("scene", "log_token", "log"),
    ("instance", "category_token", "category"),
    ("sample_annotation", "sample_token", "sample"),
    ("sample_annotation", "instance_token", "instance"),
    ("sample_annotation", "visibility_token", "visibility"),
)
_OPTIONAL_REFS = {("sample_annotation", "visibility_token")}  # '' = no visibility (Lyft)

#: The tables every NuScenesTables loads (the sample / keyframe / calibration indices need them);
#: the others (log, map, visibility, instance, category, attribute, sample_annotation) can be left out.
CORE_TABLES = ("sensor", "calibrated_sensor", "sample_data", "ego_pose", "sample", "scene")
# tables loaded with a table of ``tables=`` (the targets of its references that are checked)
_LOADED_WITH = {"sample_annotation": ("instance", "attribute", "visibility"), "instance": ("category",)}


#: A table folder is named like ``v1.0-trainval``, ``v1.0-mini`` (nuScenes), ``v1.01-train`` (Lyft).
VERSION_NAME = re.compile(r"v\d+(\.\d+)*-\S+")


def table_folders(dataroot: str | Path) -> list[str]:
    """Names of the table folders (``v1.0-*``-style directories, :data:`VERSION_NAME`) of a dataroot, sorted.

    Raises
    ------
    DatasetError
        The dataroot does not exist, is not a directory or cannot be listed.
    """
    root = Path(dataroot)
    try:
        return sorted(p.name for p in root.iterdir() if VERSION_NAME.fullmatch(p.name) and p.is_dir())
    except FileNotFoundError:
        raise DatasetError(f"{root}: dataroot not found") from None
    except NotADirectoryError:
        raise DatasetError(f"{root}: dataroot is not a directory") from None
    except OSError as exc:
        raise DatasetError(f"{root}: cannot list the dataroot: {exc.strerror or exc}") from None


def detect_version(dataroot: str | Path) -> str:
    """The version of a dataroot: the name of its one ``v1.0-*`` table folder.

    Raises
    ------
    DatasetError
        No such folder, or several (the message lists what the dataroot holds).
    """
    folders = table_folders(dataroot)
    if len(folders) == 1:
        return folders[0]
    if folders:
        raise DatasetError(f"{dataroot}: {len(folders)} table folders ({', '.join(folders)}); "
                           "choose one as the version")
    raise DatasetError(f"{dataroot}: no table folder v1.0-* (it holds {_listing(Path(dataroot))})")


def check_version(dataroot: str | Path, version: str) -> Path:
    """``DATAROOT/VERSION``, the table folder; DatasetError naming the table folders there when it is missing."""
    table_root = Path(dataroot) / version
    if not table_root.is_dir():
        present = table_folders(dataroot)
        raise DatasetError(f"{table_root}: no table folder for version {version!r} under dataroot {dataroot} "
                           f"(table folders there: {', '.join(present) if present else 'none'})")
    return table_root


def _listing(root: Path, limit: int = 8) -> str:
    """What a folder holds, for a message: ``'a/', 'b.json'`` (at most ``limit``), or ``nothing``."""
    names = sorted(p.name + ("/" if p.is_dir() else "") for p in root.iterdir())
    if not names:
        return "nothing"
    more = f" and {len(names) - limit} more" if len(names) > limit else ""
    return ", ".join(names[:limit]) + more


class NuScenesTables:
    """The 13 tables of a nuScenes-format dataroot, indexed by token.

    Parameters
    ----------
    dataroot : str or Path
        Folder holding ``VERSION/`` (the tables) and the sensor files (``samples/``, ...).
    version : str or None
        Table folder name, e.g. ``"v1.0-trainval"``, ``"v1.0-mini"``; None: the dataroot's
        one ``v1.0-*`` folder (:func:`detect_version`).
    keyframes_only : bool
        Keep only keyframe ``sample_data`` records (and the ego poses they use). The readers
        need no sweeps; this halves load time and memory on trainval.
    lidar_channel : str or None
        The LiDAR whose frame boxes are expressed in. Default: ``LIDAR_TOP`` when the sensor
        table has it, else the only LiDAR.
    tables : collection of str or None
        Load only these tables (plus :data:`CORE_TABLES`, always loaded, and the tables
        ``sample_annotation`` and ``instance`` refer to); None = all 13. The checks that
        involve a table left out are skipped; reading one raises DatasetError.
        The evaluation uses this to decode ``sample_annotation`` itself, column-wise.

    Raises
    ------
    DatasetError
        A missing or malformed table, a dangling reference, a non-finite or zero-norm rotation,
        a non-finite translation, a missing / non-finite / singular camera intrinsic, a camera
        keyframe without a positive width and height, or duplicate tokens.

    Examples
    --------
    >>> tables = NuScenesTables("/data/nuscenes", "v1.0-mini")        # doctest: +SKIP
    >>> token = tables.sample_tokens("mini_val")[0]                    # doctest: +SKIP
    >>> tables.sample_data(token, "CAM_FRONT")["filename"]             # doctest: +SKIP
    'samples/CAM_FRONT/n015-2018-07-18-11-07-57+0800__CAM_FRONT__1531883530412470.jpg'
    """

    def __init__(
        self,
        dataroot: str | Path,
        version: str | None = None,
        *,
        keyframes_only: bool = True,
        lidar_channel: str | None = None,
        tables: Collection[str] | None = None,
    ) -> None:
        self.dataroot = Path(dataroot)
        self.version = detect_version(self.dataroot) if version is None else str(version)
        self.table_root = check_version(self.dataroot, self.version)
        self.keyframes_only = bool(keyframes_only)
        if tables is None:
            self._wanted = frozenset(TABLE_NAMES)
        else:
            unknown = sorted(set(tables).difference(TABLE_NAMES))
            if unknown:
                raise DatasetError(f"{self.table_root}: unknown table(s) {unknown} (tables: {', '.join(TABLE_NAMES)})")
            wanted = set(tables).union(CORE_TABLES)
            for name in ("sample_annotation", "instance"):  # (in dependency order)
                if name in wanted:
                    wanted.update(_LOADED_WITH[name])
            self._wanted = frozenset(wanted)
        self._index: dict[str, dict[str, Any]] = {}
        self._rows: dict[str, Mapping[str, int]] = {}
        # millions of new objects would trigger many full collections that find nothing
        gc_was_enabled = gc.isenabled()
        gc.disable()
        try:
            self._load()
            self._check_references()
            self._decorate_sample_data()
            self._check_calibration()
            self._check_image_sizes()
            self._build_reverse_indices()
        finally:
            if gc_was_enabled:
                gc.enable()
        self.lidar_channel = self._pick_lidar(lidar_channel)
        self._channels = self._camera_channels()

    # -- loading ----------------------------------------------------------------------------
    def table_path(self, table: str) -> Path:
        """The file of ``table``: ``DATAROOT/VERSION/<table>.json``."""
        return self.table_root / f"{table}.json"

    def _load(self) -> None:
        for name in ("sensor", "calibrated_sensor"):
            self._index[name] = self._indexed(name, decode_table(self.table_path(name), name))
        if self.keyframes_only:
            # sweeps and their ego poses are dropped before their records are built
            self._index["sample_data"] = self._indexed("sample_data", decode_table_filtered(
                self.table_path("sample_data"), "sample_data", KeyFrameFlag, attrgetter("is_key_frame")))
            used_poses = set(map(attrgetter("ego_pose_token"), self._index["sample_data"].values()))
            self._index["ego_pose"] = self._indexed("ego_pose", decode_table_filtered(
                self.table_path("ego_pose"), "ego_pose", TokenOnly, used_poses))
        for name in TABLE_NAMES:
            if name not in self._index and name in self._wanted and name != "sample_annotation":
                self._index[name] = self._indexed(name, decode_table(self.table_path(name), name))
        self._annotations: AnnotationColumns | None = None
        if "sample_annotation" in self._wanted:  # columns, not records (see _annotations.py)
            self._annotations = AnnotationColumns(
                self.table_path("sample_annotation"), list(self._index["sample"]), list(self._index["instance"]),
                list(self._index["visibility"]), list(self._index["attribute"]))

    def _indexed(self, name: str, records: list[Any]) -> dict[str, Any]:
        index = dict(zip(map(_TOKEN, records), records))
        if len(index) != len(records):
            seen: set[str] = set()
            for r in records:
                if r.token in seen:
                    raise record_error(self.table_path(name), r.token, "token", "duplicate token")
                seen.add(r.token)
        return index

    # -- validation -------------------------------------------------------------------------
    def _check_references(self) -> None:
        for table, field, target in _REFERENCES:
            if table not in self._index or target not in self._index:  # (sample_annotation: in its columns)
                continue
            records = self._index[table].values()
            targets = self._index[target]
            values = set(map(attrgetter(field), records))
            if (table, field) in _OPTIONAL_REFS:
                values.discard("")
            if values.issubset(targets.keys()):
                continue
            for r in records:  # error path: name the first offending record
                value = getattr(r, field)
                if value not in targets and not ((table, field) in _OPTIONAL_REFS and value == ""):
                    raise record_error(
                        self.table_path(table), r.token, field,
                        f"points to {target} {value!r}, which is not in {self.table_path(target).name}",
                    )
        if self._annotations is not None and self._annotations.absent_links:
            log.info("%s: %d prev/next links point to annotations absent from the table; "
                     "treated as chain ends", self.table_path("sample_annotation"), self._annotations.absent_links)

    def _decorate_sample_data(self) -> None:
        calibs = self._index["calibrated_sensor"]
        sensors = self._index["sensor"]
        samples = self._index["sample"]
        for sd in self._index["sample_data"].values():
            calib = calibs[sd.calibrated_sensor_token]
            sensor = sensors[calib.sensor_token]
            sd.channel = sensor.channel
            sd.sensor_modality = sensor.modality
            # one string object per token (the decoder makes one per occurrence): ~60 MB less at trainval
            sd.calibrated_sensor_token = calib.token
            sd.sample_token = samples[sd.sample_token].token

    def _check_calibration(self) -> None:
        sensors = self._index["sensor"]
        calibs = list(self._index["calibrated_sensor"].values())
        _check_poses(self.table_path("calibrated_sensor"), calibs)
        path = self.table_path("calibrated_sensor")
        cameras = [cs for cs in calibs if sensors[cs.sensor_token].modality == "camera"]
        if not _intrinsics_ok(cameras):  # the per-record check names the first bad one
            for cs in cameras:
                _check_intrinsic(path, cs)
        _check_poses(self.table_path("ego_pose"), list(self._index["ego_pose"].values()))

    def _check_image_sizes(self) -> None:
        path = self.table_path("sample_data")
        cameras = [sd for sd in self._index["sample_data"].values()
                   if sd.sensor_modality == "camera" and sd.is_key_frame]
        widths = list(map(attrgetter("width"), cameras))
        heights = list(map(attrgetter("height"), cameras))
        if None not in widths and None not in heights and min(widths, default=1) > 0 and min(heights, default=1) > 0:
            return  # the fast check; the loop below names the first bad record
        for sd in cameras:
            if sd.sensor_modality != "camera" or not sd.is_key_frame:
                continue
            for field in ("width", "height"):
                value = getattr(sd, field)
                if value is None or value <= 0:
                    raise record_error(
                        path, sd.token, field, f"camera image size missing or not positive (got {value!r})",
                    )

    def _build_reverse_indices(self) -> None:
        samples = self._index["sample"]
        self._sample_data_of: dict[str, dict[str, Any]] = {t: {} for t in samples}
        for sd in self._index["sample_data"].values():
            if sd.is_key_frame:
                self._sample_data_of[sd.sample_token][sd.channel] = sd  # last wins, as in the devkit
        self._sample_stamp = np.array([s.timestamp for s in samples.values()])  # (int µs; float for Lyft)
        scenes = self._index["scene"]
        self._samples_of_scene: dict[str, list[Any]] = {t: [] for t in scenes}
        for s in samples.values():
            self._samples_of_scene[s.scene_token].append(s)
        for lst in self._samples_of_scene.values():
            lst.sort(key=lambda s: (s.timestamp, s.token))
        self._scene_order = sorted(scenes.values(), key=lambda sc: (sc.name, sc.token))
        self._scene_by_name: dict[str, Any] = {}
        for sc in scenes.values():
            if sc.name in self._scene_by_name:
                raise record_error(self.table_path("scene"), sc.token, "name", f"duplicate scene name {sc.name!r}")
            self._scene_by_name[sc.name] = sc

    def _pick_lidar(self, requested: str | None) -> str:
        lidars = sorted({s.channel for s in self._index["sensor"].values() if s.modality == "lidar"})
        if requested is not None:
            if requested not in lidars:
                raise DatasetError(f"{self.table_path('sensor')}: no lidar sensor with channel {requested!r} "
                                   f"(lidar channels: {lidars})")
            return requested
        if "LIDAR_TOP" in lidars:
            return "LIDAR_TOP"
        if len(lidars) == 1:
            return lidars[0]
        raise DatasetError(f"{self.table_path('sensor')}: field 'channel': no LIDAR_TOP and {len(lidars)} lidar "
                           f"channels {lidars}; pass lidar_channel=")

    def _camera_channels(self) -> tuple[str, ...]:
        cams = {s.channel for s in self._index["sensor"].values() if s.modality == "camera"}
        return tuple(c for c in CAMERA_ORDER if c in cams) + tuple(sorted(cams.difference(CAMERA_ORDER)))

    # -- access -------------------------------------------------------------------------------
    # Two kinds of answer: records (the decoder's ``msgspec.Struct`` objects, attributes named as
    # the JSON fields, arrays as tuples, shared with the reader: read, never modify) for code
    # that reads many of them, and dicts (shallow copies) for everything else.
    def _table_index(self, table: str) -> dict[str, Any]:
        index = self._index.get(table)
        if index is None and table == "sample_annotation" and self._annotations is not None:
            raise AssertionError("sample_annotation is held as columns")  # pragma: no cover - callers check
        if index is None:
            if table in TABLE_NAMES:
                raise DatasetError(f"{self.table_path(table)}: table {table!r} was not loaded (tables=...)")
            raise DatasetError(f"{self.table_root}: unknown table {table!r} (tables: {', '.join(TABLE_NAMES)})")
        return index

    def record(self, table: str, token: str) -> Any:
        """The record of ``table`` with ``token`` (a read-only ``msgspec.Struct``, see above).

        Raises
        ------
        DatasetError
            Unknown or not loaded table, or no record with that token (the message names both).
        """
        if table == "sample_annotation":
            row = self._annotation_columns().row(token)
            record = self._annotations.record(row) if row >= 0 else None
        else:
            record = self._table_index(table).get(token)
        if record is None:
            extra = ""
            if table == "sample_data" and self.keyframes_only:
                extra = " (only keyframe sample_data are loaded)"
            elif table == "ego_pose" and self.keyframes_only:
                extra = " (only ego poses of keyframe sample_data are loaded)"
            raise DatasetError(f"{self.table_path(table)}: no record with token {token!r}{extra}")
        return record

    def get(self, table: str, token: str) -> dict[str, Any]:
        """:meth:`record` as a dict (a shallow copy; the kept fields only)."""
        return _asdict(self.record(table, token))

    def table(self, name: str) -> list[dict[str, Any]]:
        """All records of table ``name`` as dicts, in file order (built on each call: O(n))."""
        return [_asdict(r) for r in self.records(name)]

    def records(self, name: str) -> Sequence[Any] | ValuesView[Any]:
        """All records of table ``name``, in file order (row order), without copies: a read-only view. O(1).

        ``sample_annotation`` is held as columns: its view rebuilds each record when it is
        reached (prefer :meth:`annotation_records` and :meth:`annotation_columns`).
        """
        if name == "sample_annotation":
            return self._annotation_columns().records()
        return self._table_index(name).values()

    def rows(self, name: str) -> Mapping[str, int]:
        """Token -> row (the position in :meth:`records`) of table ``name``; built once, read-only."""
        if name == "sample_annotation":
            return self._annotation_columns().token_rows()
        rows = self._rows.get(name)
        if rows is None:
            rows = self._rows[name] = MappingProxyType(dict(zip(self._table_index(name), itertools.count())))
        return rows

    def has_record(self, table: str, token: str) -> bool:
        """Whether the loaded ``table`` has a record with ``token``."""
        if table == "sample_annotation":
            return self._annotation_columns().row(token) >= 0
        return token in self._table_index(table)

    def annotation_columns(self) -> AnnotationColumns:
        """``sample_annotation`` as the reader holds it: columns (see :mod:`depthlabels.data._annotations`)."""
        return self._annotation_columns()

    def _annotation_columns(self) -> AnnotationColumns:
        if self._annotations is None:
            raise DatasetError(f"{self.table_path('sample_annotation')}: table 'sample_annotation' was not loaded "
                               "(tables=...)")
        return self._annotations

    def loaded_tables(self) -> tuple[str, ...]:
        """Names of the tables this reader loaded (all 13 unless ``tables=`` was given)."""
        return tuple(name for name in TABLE_NAMES
                     if name in self._index or (name == "sample_annotation" and self._annotations is not None))

    def decode_chunks(self, name: str, struct: type, chunk: int = 4096) -> Iterator[list[Any]]:
        """Decode table ``name`` from its file, a chunk of ``struct`` records at a time, in file order.

        For column-wise readers of a table not loaded here (the evaluation's
        ``sample_annotation``): ``struct`` is a ``msgspec.Struct`` naming the fields to keep.
        Errors (malformed record, wrong type) are :class:`~depthlabels.errors.DatasetError`
        naming file, record token and field (:func:`depthlabels.data._tables.decode_chunks`).
        """
        return decode_chunks(self.table_path(name), name, struct, chunk)

    def __len__(self) -> int:
        """Number of samples."""
        return len(self._index["sample"])

    def __repr__(self) -> str:
        return (f"NuScenesTables({str(self.dataroot)!r}, {self.version!r}: {len(self._index['scene'])} scenes, "
                f"{len(self._index['sample'])} samples, {len(self._annotations or ())} annotations)")

    def channels(self) -> tuple[str, ...]:
        """Camera channels of the dataset (``sensor.modality == 'camera'``), nuScenes order first."""
        return self._channels

    def scene_of_sample(self, sample_token: str) -> dict[str, Any]:
        """The ``scene`` record (dict) the sample belongs to."""
        return _asdict(self._index["scene"][self.record("sample", sample_token).scene_token])

    def scene_names(self) -> list[str]:
        """Names of all scenes, sorted."""
        return [sc.name for sc in self._scene_order]

    def sample_tokens(self, split: str | Path | Sequence[str] | None = None, *, strict: bool = False,
                      warn: Callable[[str], None] | None = None) -> list[str]:
        """Sample tokens ordered by scene name, then timestamp.

        Parameters
        ----------
        split : str, Path, sequence of str or None
            ``None`` or ``"all"``: every sample. A split name (``"train"``, ``"val"``,
            ``"test"``, ``"mini_train"``, ``"mini_val"`` or a key of ``VERSION/splits.json``), a
            path to a text file of scene names or sample tokens (one per line), or a sequence
            of scene names / sample tokens. See :func:`depthlabels.data.splits.resolve_split`.
        strict : bool
            Scenes / entries of the split absent from the tables are an error (DatasetError)
            instead of a warning (the present ones are used, as mmdet3d's converter does).
        warn : callable, optional
            Receives that warning line (default: logged).
        """
        if split is None or (isinstance(split, str) and split == ALL_SAMPLES):
            return [s.token for sc in self._scene_order for s in self._samples_of_scene[sc.token]]

        scene_names, sample_tokens = resolve_split(split, self.scene_names(), self._index["sample"].keys(),
                                                   version=self.version, dataroot=self.dataroot, strict=strict,
                                                   warn=warn)
        wanted = set(sample_tokens)
        out = []
        for sc in self._scene_order:
            take_all = sc.name in scene_names
            out.extend(s.token for s in self._samples_of_scene[sc.token] if take_all or s.token in wanted)
        return out

    def annotation_records(self, sample_token: str) -> list[Any]:
        """The sample's ``sample_annotation`` records (Structs rebuilt from the columns), in table order."""
        self.record("sample", sample_token)
        columns = self._annotation_columns()
        return [columns.record(int(r)) for r in columns.rows_of_sample(self.rows("sample")[sample_token])]

    def sample_annotations(self, sample_token: str) -> list[dict[str, Any]]:
        """:meth:`annotation_records` as dicts (as the devkit's ``anns``)."""
        return [_asdict(a) for a in self.annotation_records(sample_token)]

    def keyframe(self, sample_token: str, channel: str) -> Any:
        """The keyframe ``sample_data`` record (a read-only Struct) of ``channel`` in the sample.

        Raises
        ------
        DatasetError
            No such sample, or it has no keyframe for the channel.
        """
        self.record("sample", sample_token)
        sd = self._sample_data_of[sample_token].get(channel)
        if sd is None:
            raise DatasetError(f"{self.table_path('sample_data')}: sample {sample_token!r} has no keyframe for "
                               f"channel {channel!r} (it has {sorted(self._sample_data_of[sample_token])})")
        return sd

    def sample_data(self, sample_token: str, channel: str) -> dict[str, Any]:
        """:meth:`keyframe` as a dict."""
        return _asdict(self.keyframe(sample_token, channel))

    def keyframe_records(self, sample_token: str) -> Mapping[str, Any]:
        """The sample's keyframe ``sample_data`` records by channel (read-only), without copies."""
        self.record("sample", sample_token)
        return MappingProxyType(self._sample_data_of[sample_token])

    def sample_channels(self, sample_token: str) -> list[str]:
        """Channels (all modalities) with a keyframe in the sample."""
        self.record("sample", sample_token)
        return list(self._sample_data_of[sample_token])

    def sensor_records(self, sample_token: str, channel: str) -> tuple[dict, dict, dict]:
        """``(sample_data, calibrated_sensor, ego_pose)`` records (dicts) of the channel's keyframe."""
        sd = self.keyframe(sample_token, channel)
        return (_asdict(sd), _asdict(self._index["calibrated_sensor"][sd.calibrated_sensor_token]),
                _asdict(self._index["ego_pose"][sd.ego_pose_token]))

    def box_velocity(self, ann_token: str, max_time_diff: float = 1.5) -> np.ndarray:
        """Velocity (3,) float64 m/s, global frame, of an annotation, as ``NuScenes.box_velocity``.

        The centred difference between the previous and next annotation of the instance (one
        side when only one exists), NaN when the instance has a single annotation or when the
        time difference exceeds ``max_time_diff`` seconds (doubled for a centred difference).
        Links to annotations absent from the table count as absent
        (:func:`depthlabels.data.gt_rules.box_velocities`).
        """
        return self.box_velocities([ann_token], max_time_diff)[0]

    def box_velocities(self, ann_tokens: Iterable[str], max_time_diff: float = 1.5) -> np.ndarray:
        """:meth:`box_velocity` of many annotations: (N, 3) float64 m/s, global frame."""
        return self.annotation_velocities([self.record("sample_annotation", t) for t in ann_tokens], max_time_diff)

    def annotation_velocities(self, anns: Sequence[Any], max_time_diff: float = 1.5) -> np.ndarray:
        """:meth:`box_velocity` of annotation records (from :meth:`annotation_records`): (N, 3) float64 m/s."""
        columns = self._annotation_columns()
        rows = columns.find([a.token for a in anns]).astype(np.int64)
        m = rows.size
        # the rows, then their previous and next annotations, as one small table for box_velocities
        prev, nxt = columns.prev[rows].astype(np.int64), columns.next[rows].astype(np.int64)
        table = np.concatenate([rows, np.maximum(prev, 0), np.maximum(nxt, 0)])
        none = np.full(2 * m, -1, dtype=np.int64)
        velocity = box_velocities(
            np.concatenate([np.where(prev >= 0, m + np.arange(m), -1), none]),
            np.concatenate([np.where(nxt >= 0, 2 * m + np.arange(m), -1), none]),
            self._sample_stamp[columns.sample[table]], columns.translation[table], max_time_diff)
        return velocity[:m]


_TOKEN = attrgetter("token")


# -- record checks (constructor) ---------------------------------------------------------------
def _asdict(record: Any) -> dict[str, Any]:
    return {f: getattr(record, f) for f in record.__struct_fields__}


def _check_poses(path: Path, records: list[Any]) -> None:
    """Rotation: 4 finite values of non-zero norm; translation: 3 finite values (vectorised)."""
    if not records:
        return
    for field, count in (("rotation", 4), ("translation", 3)):
        values = list(map(attrgetter(field), records))
        lengths = np.fromiter(map(len, values), dtype=np.int64, count=len(values))
        bad = lengths != count
        if not bad.any():
            arr = np.array(values, dtype=np.float64)
            bad = ~np.isfinite(arr).all(axis=1)
            if field == "rotation" and not bad.any():
                bad = np.linalg.norm(arr, axis=1) < 1e-6
        if bad.any():
            record = records[int(np.argmax(bad))]
            _check_pose(path, record)
            raise AssertionError("vectorised and scalar pose checks disagree")  # pragma: no cover


def _check_pose(path: Path, record: Any) -> None:
    rot = record.rotation
    if len(rot) != 4 or not all(map(math.isfinite, rot)):
        raise record_error(path, record.token, "rotation", f"expected a finite (w, x, y, z) quaternion, got {rot!r}")
    if math.sqrt(sum(v * v for v in rot)) < 1e-6:
        raise record_error(path, record.token, "rotation", f"quaternion of zero norm {rot!r}")
    t = record.translation
    if len(t) != 3 or not all(map(math.isfinite, t)):
        raise record_error(path, record.token, "translation", f"expected 3 finite metres, got {t!r}")


def _intrinsics_ok(records: list[Any]) -> bool:
    """True when every record's ``camera_intrinsic`` passes :func:`_check_intrinsic` (vectorised)."""
    if not records:
        return True
    try:
        arr = np.array([r.camera_intrinsic for r in records], dtype=np.float64)
    except ValueError:  # ragged
        return False
    if arr.shape != (len(records), 3, 3) or not np.isfinite(arr).all():
        return False
    with np.errstate(all="ignore"):
        return bool((np.abs(np.linalg.det(arr)) >= 1e-9).all() and (np.linalg.cond(arr) <= 1e12).all())


def _check_intrinsic(path: Path, record: Any) -> None:
    k = record.camera_intrinsic
    if len(k) != 3 or any(len(row) != 3 for row in k):
        raise record_error(path, record.token, "camera_intrinsic", f"expected a 3x3 matrix, got {k!r}")
    arr = np.asarray(k, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise record_error(path, record.token, "camera_intrinsic", f"NaN or inf in {k!r}")
    if abs(np.linalg.det(arr)) < 1e-9 or np.linalg.cond(arr) > 1e12:
        raise record_error(path, record.token, "camera_intrinsic", f"singular matrix {k!r}")

