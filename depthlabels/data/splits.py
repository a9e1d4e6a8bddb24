"""Dataset splits: the official nuScenes scene lists, per-dataroot overrides and custom lists.

The official lists (``train``, ``val``, ``test``, ``mini_train``, ``mini_val``) are the
nuscenes-devkit's ``create_splits_scenes()``, stored as data in ``splits.json`` beside this
module (regenerate with ``.venv-devkit/bin/python scripts/make_splits_json.py``). Which split is
valid for which version: ``*-mini``: mini_train, mini_val; ``*-trainval``: train, val;
``*-test``: test.

A dataroot may carry its own lists in ``DATAROOT/VERSION/splits.json``
(``{"train": [scene names], "val": [...]}``, the devkit's custom-split file, which the
synthetic generator writes): a split name found there overrides the official list of that name
and is valid whatever the version.

A custom split is a text file with one scene name or sample token per line (blank lines and
``#`` comments are skipped), or a sequence of such strings.
"""

from __future__ import annotations

import functools
import json
import logging
from importlib import resources
from pathlib import Path
from typing import Callable, Collection, Sequence

from ..errors import ConfigError, DatasetError
from ._files import MAX_SPLIT_BYTES, read_regular

log = logging.getLogger(__name__)

__all__ = [
    "OFFICIAL_SPLITS",
    "VERSION_SPLITS",
    "official_splits",
    "split_scenes",
    "dataroot_splits",
    "read_split_file",
    "resolve_split",
    "named_splits",
    "require_split",
    "validation_split",
    "ALL_SAMPLES",
]

#: The split name that selects every sample (``--split all``).
ALL_SAMPLES = "all"

OFFICIAL_SPLITS = ("train", "val", "test", "mini_train", "mini_val")
#: version suffix (the part after the last '-') -> the official splits valid for it
VERSION_SPLITS = {"mini": ("mini_train", "mini_val"), "trainval": ("train", "val"), "test": ("test",)}


@functools.lru_cache(maxsize=1)
def official_splits() -> dict[str, tuple[str, ...]]:
    """The official split scene lists: split name -> scene names (tuple), devkit order."""
    doc = json.loads(resources.files(__package__).joinpath("splits.json").read_text())
    return {name: tuple(scenes) for name, scenes in doc["splits"].items()}


def _version_kind(version: str) -> str:
    return str(version).rsplit("-", 1)[-1]


def split_scenes(split: str, version: str, dataroot: str | Path | None = None) -> list[str]:
    """Scene names of a named split.

    Parameters
    ----------
    split : str
        ``train``, ``val``, ``test``, ``mini_train``, ``mini_val``, or a key of
        ``DATAROOT/VERSION/splits.json`` when ``dataroot`` is given and has that file.
    version : str
        Table version, e.g. ``"v1.0-mini"``.
    dataroot : str or Path, optional
        Where to look for ``VERSION/splits.json``.

    Raises
    ------
    ConfigError
        Unknown split, or an official split that does not belong to ``version``.
    DatasetError
        A malformed ``VERSION/splits.json``.
    """
    if dataroot is not None:
        custom = dataroot_splits(Path(dataroot) / version)
        if custom is not None and split in custom:
            return list(custom[split])
    valid = VERSION_SPLITS.get(_version_kind(version), ())
    if split not in OFFICIAL_SPLITS:
        raise ConfigError(f"split: unknown split {split!r} for version {version!r} "
                          f"(official: {', '.join(OFFICIAL_SPLITS)}; or a file of scene names / sample tokens)")
    if split not in valid:
        hint = f"valid for {version}: {', '.join(valid)}" if valid else (
            f"version {version!r} has no official splits; use VERSION/splits.json or a file of scene names")
        raise ConfigError(f"split: {split!r} is not a split of version {version!r} ({hint})")
    return list(official_splits()[split])


def named_splits(version: str, dataroot: str | Path | None = None) -> list[str]:
    """The split names valid for a dataset: the official ones of its version, then its ``splits.json`` keys."""
    names = list(VERSION_SPLITS.get(_version_kind(version), ()))
    custom = dataroot_splits(Path(dataroot) / version) if dataroot is not None else None
    names += [name for name in (custom or {}) if name not in names]
    return names


def require_split(split: str | Path | Sequence[str] | None, version: str,
                  dataroot: str | Path | None = None) -> str | Path | Sequence[str]:
    """``split``, or an error when it is None and the dataset has named splits.

    A whole-dataset run over a dataset with train and val splits mixes them; asking for
    :data:`ALL_SAMPLES` (``"all"``) says so explicitly. Without named splits, None becomes
    ``"all"``.

    Raises
    ------
    ConfigError
        ``split`` is None and the dataset has named splits (the message lists them).
    """
    if split is not None:
        return split
    names = named_splits(version, dataroot)
    if names:
        where = f"{Path(dataroot) / version}" if dataroot is not None else f"version {version}"
        raise ConfigError(f"split: {where} has the splits {', '.join(names)}; choose one, or {ALL_SAMPLES!r} for "
                          "every sample (mixing them)")
    return ALL_SAMPLES


def validation_split(version: str, dataroot: str | Path | None = None) -> str:
    """The split an evaluation uses by default: ``val`` of ``splits.json``, else the version's official one.

    ``mini_val`` for ``*-mini``, ``val`` for ``*-trainval``.

    Raises
    ------
    ConfigError
        The dataset has no validation split (the message lists the splits it has).
    """
    custom = dataroot_splits(Path(dataroot) / version) if dataroot is not None else None
    if custom is not None and "val" in custom:
        return "val"
    official = {"mini": "mini_val", "trainval": "val"}.get(_version_kind(version))
    if official is not None:
        return official
    names = named_splits(version, dataroot)
    raise ConfigError(f"split: version {version!r} has no validation split (its splits: "
                      f"{', '.join(names) if names else 'none'}); give a split")


def dataroot_splits(table_root: str | Path) -> dict[str, list[str]] | None:
    """The lists of ``TABLE_ROOT/splits.json`` (split -> scene names), or None if it does not exist.

    Raises
    ------
    DatasetError
        The file is not JSON or not an object of lists of strings (names file and key).
    """
    path = Path(table_root) / "splits.json"
    try:
        data = read_regular(path, "split lists", MAX_SPLIT_BYTES)
    except FileNotFoundError:
        return None
    try:
        doc = json.loads(data)
    except (ValueError, RecursionError) as exc:
        raise DatasetError(f"{path}: cannot read split lists: {exc}") from None
    if not isinstance(doc, dict):
        raise DatasetError(f"{path}: expected an object {{split: [scene names]}}, got {type(doc).__name__}")
    for key, value in doc.items():
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise DatasetError(f"{path}: split {key!r}: expected a list of scene names")
    return doc


def read_split_file(path: str | Path) -> list[tuple[int, str]]:
    """``(line number, entry)`` of a custom split file (blank lines and ``#`` comments skipped)."""
    path = Path(path)
    try:
        text = read_regular(path, "split file", MAX_SPLIT_BYTES).decode()
    except FileNotFoundError:
        raise DatasetError(f"{path}: split file not found") from None
    except UnicodeDecodeError as exc:
        raise DatasetError(f"{path}: cannot read split file: {exc}") from None
    out = []
    for number, line in enumerate(text.splitlines(), start=1):
        entry = line.split("#", 1)[0].strip()
        if entry:
            out.append((number, entry))
    return out


def resolve_split(
    split: str | Path | Sequence[str],
    scene_names: Collection[str],
    sample_tokens: Collection[str],
    *,
    version: str,
    dataroot: str | Path | None = None,
    strict: bool = False,
    warn: Callable[[str], None] | None = None,
) -> tuple[set[str], set[str]]:
    """``(scene names, sample tokens)`` a split selects among the given scenes and samples.

    Parameters
    ----------
    split : str, Path or sequence of str
        A split name (see :func:`split_scenes`), a path to a split file, or a sequence of scene
        names / sample tokens.
    scene_names, sample_tokens : collection of str
        The scenes and samples present (e.g. ``tables.scene_names()`` and the sample tokens).
    version : str
        Table version (which official splits are valid).
    dataroot : str or Path, optional
        Where ``VERSION/splits.json`` (the dataroot's own lists) is looked for; also named in messages.
    strict : bool
        Entries absent from the given scenes / samples are an error instead of a warning.
    warn : callable, optional
        Receives the one-line warning about absent entries; default: this module's logger.

    Raises
    ------
    ConfigError
        Unknown split name / not a split of the version.
    DatasetError
        Entries of the split absent from the scenes and samples given, when ``strict`` or when
        none is present (names the split, the count and the first entries).
    """
    where_tables = str(Path(dataroot) / version) if dataroot is not None else f"version {version}"
    known_scenes = scene_names if isinstance(scene_names, (set, frozenset)) else set(scene_names)
    if isinstance(split, str) and not _is_file(split):
        scenes = split_scenes(split, version, dataroot)
        present = {s for s in scenes if s in known_scenes}
        absent = [s for s in scenes if s not in known_scenes]
        _report_absent(f"{where_tables}: split {split!r}", "scenes absent from scene.json", absent, len(scenes),
                       strict, warn)
        return present, set()
    if isinstance(split, (str, Path)):
        where = str(split)
        entries = read_split_file(split)
    else:
        where = "split list"
        entries = list(enumerate(map(str, split), start=1))
    scenes, samples, absent = set(), set(), []
    for number, entry in entries:
        if entry in known_scenes:
            scenes.add(entry)
        elif entry in sample_tokens:
            samples.add(entry)
        else:
            absent.append(f"line {number}: {entry!r}" if isinstance(split, (str, Path)) else repr(entry))
    _report_absent(where, f"entries that are neither a scene name nor a sample token of {where_tables}", absent,
                   len(entries), strict, warn)
    return scenes, samples


def _report_absent(what: str, kind: str, absent: list[str], total: int, strict: bool,
                   warn: Callable[[str], None] | None) -> None:
    """Absent split entries: an error when strict or when nothing is left, else one warning line."""
    if not absent:
        return
    message = f"{what}: {len(absent)} of {total} {kind}, e.g. {', '.join(absent[:3])}"
    if strict or len(absent) == total:
        suffix = " (strict)" if strict and len(absent) < total else " (none of its entries is present)"
        raise DatasetError(message + suffix)
    (warn or log.warning)(message + f"; the {total - len(absent)} present are used")


def _is_file(text: str) -> bool:
    if text in OFFICIAL_SPLITS:
        return False
    try:
        return Path(text).is_file()
    except OSError:
        return False
