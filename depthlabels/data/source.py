"""One sample source for the whole pipeline: nuScenes tables and a split, or an info pkl.

:func:`open_source` returns a :class:`SampleSource`: the samples in order (``tokens``), each as
a :class:`~depthlabels.data.info.SampleInfo` (``source[i]``, ``source.sample(token)``,
iteration), and a description of where they come from (``describe()``, JSON-able, for a store's
attributes). A source pickles small (it reopens its files in the process that unpickles it,
with the split already resolved), so a process pool or a Dask cluster can share it.

::

    source = open_source(dataroot="/data/nuscenes", split="val")             # tables + split
    source = open_source(info="nuscenes_infos_val.pkl", dataroot="/data/nuscenes")  # an info pkl
    for info in source:
        info.lidar2img, info.image_sizes, info.gt.boxes
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

from ..errors import ConfigError, DatasetError
from .categories import DETECTION_CLASSES
from .info import SampleInfo

__all__ = ["SampleSource", "open_source"]


class SampleSource:
    """The samples of a dataset, in order. Build with :func:`open_source`.

    Attributes
    ----------
    kind : {"tables", "info"}
        Where the samples come from.
    tokens : tuple of str
        Sample tokens in the source's order (tables: scene name, then time; a pkl: its order).
    """

    kind: str

    def __init__(self, spec: dict[str, Any], tokens: Sequence[str]) -> None:
        self._spec = spec
        self.tokens = tuple(tokens)
        self._index: dict[str, int] | None = None

    def __len__(self) -> int:
        return len(self.tokens)

    def __getitem__(self, index: int) -> SampleInfo:
        """Sample ``index`` (a negative index counts from the end, as in Python)."""
        if not isinstance(index, int) or isinstance(index, bool):
            raise ConfigError(f"sample index: expected an integer, got {index!r}")
        if not -len(self.tokens) <= index < len(self.tokens):
            raise ConfigError(f"sample index: {index} is out of range for {len(self.tokens)} samples")
        return self._load(index % len(self.tokens))

    def sample(self, token: str) -> SampleInfo:
        """The sample with ``token``; DatasetError when the source has none."""
        if self._index is None:
            self._index = {t: i for i, t in enumerate(self.tokens)}
        index = self._index.get(token)
        if index is None:
            raise DatasetError(f"{self.describe()['where']}: no sample {token!r}")
        return self._load(index)

    def __iter__(self) -> Iterator[SampleInfo]:
        return (self._load(i) for i in range(len(self.tokens)))

    def describe(self) -> dict[str, Any]:
        """Where the samples come from (JSON-able): ``kind``, ``where`` and the options given."""
        return {"kind": self.kind, **{k: v for k, v in self._spec.items() if k != "options"},
                "where": self._where()}

    def __reduce__(self):
        return (_reopen, (self.kind, self._spec, self.tokens))

    def __repr__(self) -> str:
        return f"SampleSource({self.kind}: {self._where()}, {len(self.tokens)} samples)"

    def _load(self, index: int) -> SampleInfo:  # pragma: no cover - abstract
        raise NotImplementedError

    def _where(self) -> str:  # pragma: no cover - abstract
        raise NotImplementedError


class _TablesSource(SampleSource):
    kind = "tables"

    def __init__(self, spec: dict[str, Any], tokens: Sequence[str] | None = None, *, strict: bool = False,
                 warn: Callable[[str], None] | None = None) -> None:
        from .nuscenes import NuScenesTables

        self.tables = NuScenesTables(spec["dataroot"], spec["version"])
        spec = {**spec, "version": self.tables.version}
        if tokens is None:
            tokens = self.tables.sample_tokens(spec["split"], strict=strict, warn=warn)
            if not tokens:
                raise DatasetError(f"{self.tables.table_root}: split {spec['split']!r} has no samples")
        super().__init__(spec, tokens)

    def _load(self, index: int) -> SampleInfo:
        from .samples import load_sample

        return load_sample(self.tables, self.tokens[index], **self._spec["options"])

    def _where(self) -> str:
        return str(self.tables.table_root)


class _InfoSource(SampleSource):
    kind = "info"

    def __init__(self, spec: dict[str, Any], tokens: Sequence[str] | None = None) -> None:
        from .mmdet3d import InfoPkl

        options = dict(spec["options"])
        cameras = options.pop("cameras")
        self.pkl = InfoPkl(spec["info"], data_root=spec["data_root"], **options)
        self._cameras = cameras
        all_tokens = self.pkl.tokens
        if tokens is not None and tuple(tokens) != tuple(all_tokens):
            raise DatasetError(f"{spec['info']}: the info pkl changed since the source was opened")
        if len(set(all_tokens)) != len(all_tokens):
            seen: set[str] = set()
            duplicate = next(t for t in all_tokens if t in seen or seen.add(t))
            raise DatasetError(f"{spec['info']}: sample token {duplicate!r} appears more than once")
        super().__init__({**spec, "layout": self.pkl.layout}, all_tokens)

    def _load(self, index: int) -> SampleInfo:
        info = self.pkl.sample(index)
        if self._cameras is None:
            return info
        import dataclasses

        return dataclasses.replace(info, cameras=tuple(info.camera(c) for c in self._cameras))

    def _where(self) -> str:
        return str(self._spec["info"])


def _reopen(kind: str, spec: dict[str, Any], tokens: tuple[str, ...]) -> SampleSource:
    return (_TablesSource if kind == "tables" else _InfoSource)(spec, tokens)


def open_source(
    *,
    dataroot: str | Path | None = None,
    version: str | None = None,
    split: str | Path | Sequence[str] | None = None,
    info: str | Path | None = None,
    classes: Sequence[str] | None = DETECTION_CLASSES,
    min_points: int | None = 1,
    cameras: Sequence[str] | None = None,
    image_size: tuple[int, int] | None = None,
    legacy_boxes: bool = False,
    strict: bool = False,
    warn: Callable[[str], None] | None = None,
) -> SampleSource:
    """The samples of a dataset: nuScenes tables and a split, or an info pkl.

    Parameters
    ----------
    dataroot : str or Path, optional
        A nuScenes-format dataroot. Without ``info``: the tables are read from
        ``DATAROOT/VERSION``. With ``info``: the root the pkl's image / LiDAR paths are
        relative to (mmdet3d's ``data_root``).
    version : str, optional
        Table folder (default: the dataroot's one ``v1.0-*`` folder). Tables only.
    split : str, Path, sequence of str or None
        What :meth:`~depthlabels.data.nuscenes.NuScenesTables.sample_tokens` takes (``"all"``
        or None: every sample). Tables only: a pkl is a split already.
    info : str or Path, optional
        An info pkl (mmdet3d v2 / legacy, BEVDet, BEVDepth; :class:`~depthlabels.data.mmdet3d.InfoPkl`):
        sample tokens and order, calibration and GT come from it.
    classes, min_points :
        The GT filter (:func:`depthlabels.data.gt_rules.keep_boxes`); defaults: the 10
        detection classes, at least one LiDAR or radar point.
    cameras : sequence of str, optional
        Camera channels in this order (default: every camera, in the source's order).
    image_size : (H, W), optional
        For pkls that store no image size (see :func:`~depthlabels.data.mmdet3d.load_info_pkl`).
    legacy_boxes : bool
        A legacy pkl written by mmdet3d 0.x (boxes ``[x, y, z, w, l, h, -yaw - π/2]``).
    strict, warn :
        Split scenes absent from the tables: an error when ``strict``, else one warning line
        passed to ``warn`` (default: logged) and the present scenes used.

    Raises
    ------
    ConfigError
        Neither a dataroot nor an info pkl, or a split / version given with an info pkl.
    DatasetError
        What the tables reader or the pkl reader raise; a split without samples; a pkl with a
        sample token twice.
    """
    options = {"classes": None if classes is None else tuple(classes), "min_points": min_points,
               "cameras": None if cameras is None else tuple(cameras)}
    if info is not None:
        if split is not None or version is not None:
            raise ConfigError("source: an info pkl is a split already; give no split or version with it")
        spec = {"info": str(info), "data_root": None if dataroot is None else str(dataroot),
                "options": {**options, "image_size": image_size, "legacy_boxes": bool(legacy_boxes)}}
        return _InfoSource(spec)
    if dataroot is None:
        raise ConfigError("source: give a dataroot (nuScenes tables) or an info pkl")
    split_value = str(split) if isinstance(split, Path) else split if isinstance(split, str) or split is None \
        else [str(s) for s in split]
    spec = {"dataroot": str(dataroot), "version": version, "split": split_value, "options": options}
    return _TablesSource(spec, strict=strict, warn=warn)
