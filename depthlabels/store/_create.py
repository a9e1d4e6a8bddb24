"""Creating a store, or reopening one to resume and repair it (the caller holds the writer lock)."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import StoreError
from ._layout import clean_leftovers, create_layout, read_attrs, read_done, remove_store, write_done, write_tokens
from ._reader import TargetStore, load_spec
from ._spec import FORMAT_NAME, StoreSpec, spec_differences

__all__ = ["StoreState", "create_store"]

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class StoreState:
    """What :func:`create_store` found.

    Attributes
    ----------
    path : Path
    resumed : bool
        An existing store is continued.
    done : ndarray (N,) bool
        Samples that are done and read back intact.
    damaged : dict of int -> list of str
        Done samples that did not read back intact (their shards are redone).
    todo_shards : ndarray (S,) int64
        Shards that hold a sample not in ``done``: the work of this run.
    """

    path: Path
    resumed: bool
    done: np.ndarray
    damaged: dict
    todo_shards: np.ndarray


def create_store(path: str | Path, spec: StoreSpec, sample_tokens: Sequence[str], *,
                 overwrite: bool = False, verify: bool = True) -> StoreState:
    """Create a target store, or reopen one with the same spec and samples to resume and repair it.

    Call it holding the store's :class:`~depthlabels.store.WriterLock`. Leftovers of
    interrupted runs are removed first. A resumed store is verified (every done sample read
    back); the shards of damaged samples get their done flags cleared and are redone.

    Parameters
    ----------
    path : str or Path
        Directory of the store (``*.zarr`` by convention).
    spec : StoreSpec
    sample_tokens : sequence of str, length N
        Sample tokens in store order.
    overwrite : bool
        Replace an existing store whose spec or samples differ, or a format-1 store (else StoreError).
    verify : bool
        Verify a resumed store's done samples (what makes a rerun repair).

    Raises
    ------
    StoreError
        ``path`` exists and is not a depthlabels store (never deleted, even with ``overwrite``),
        or is a store with another spec (the message lists every differing field) or other
        samples, and ``overwrite`` is False.
    """
    path = Path(path)
    tokens = [str(t) for t in sample_tokens]
    if not tokens:
        raise StoreError(f"{path}: no samples to store (the dataset split is empty)")
    if len(set(tokens)) != len(tokens):
        raise StoreError(f"{path}: duplicate sample tokens in the sample list")
    clean_leftovers(path)
    if path.exists():
        if not path.is_dir():
            raise StoreError(f"{path}: exists and is not a directory; choose another output path")
        attrs = read_attrs(path)
        if attrs is None:
            if any(path.iterdir()):
                raise StoreError(f"{path}: exists and is not a zarr store; remove it or choose another output path")
        elif attrs.get("format") != FORMAT_NAME:
            raise StoreError(f"{path}: a zarr group that is not a depthlabels target store; "
                             "remove it or choose another output path")
        else:
            diffs = _differences(path, attrs, spec, tokens)
            if not diffs:
                try:
                    return _resume(path, spec, tokens, verify)
                except StoreError as exc:  # an array's metadata missing or edited: only a rebuild helps
                    if not overwrite:
                        raise StoreError(f"{exc}; pass --overwrite / overwrite=True to rebuild it") from None
                    diffs = [str(exc)]
            if not overwrite:
                raise StoreError(
                    f"{path}: the existing store was made with another configuration: " + "; ".join(diffs)
                    + " (pass --overwrite / overwrite=True to replace it, or choose another output path)"
                )
            log.info("%s: overwriting the store (%s)", path, "; ".join(diffs))
            remove_store(path)
    create_layout(path, spec, tokens)
    n = len(tokens)
    return StoreState(path=path, resumed=False, done=np.zeros(n, dtype=bool), damaged={},
                      todo_shards=np.arange(spec.num_shards(n)))


def _differences(path: Path, attrs: dict, spec: StoreSpec, tokens: list[str]) -> list[str]:
    """Why an existing store cannot be resumed with ``spec`` and ``tokens`` ([] when it can)."""
    if attrs.get("format_version") != spec.compared()["format_version"]:
        return [f"format_version: {attrs.get('format_version')} in the store, "
                f"{spec.compared()['format_version']} requested (a store of another format is rebuilt)"]
    stored = {k: attrs.get(k) for k in spec.compared()}
    stored["dataset"] = {k: (attrs.get("dataset") or {}).get(k) for k in ("version", "split")}
    diffs = spec_differences(stored, spec.compared())
    if diffs:
        return diffs
    if attrs.get("num_samples") != len(tokens):
        return [f"sample_token: {attrs.get('num_samples')} samples in the store, {len(tokens)} requested"]
    try:
        from ._layout import read_tokens

        stored_tokens = read_tokens(path, len(tokens))
    except StoreError as exc:
        log.warning("%s; rewriting it from the dataset's tokens (the spec and the sample count match)", exc)
        write_tokens(path, tokens)
        return []
    if list(stored_tokens) != tokens:
        first = next(i for i, (a, b) in enumerate(zip(stored_tokens, tokens)) if a != b)
        return [f"sample_token[{first}]: {stored_tokens[first]!r} in the store, {tokens[first]!r} requested"]
    return []


def _resume(path: Path, spec: StoreSpec, tokens: list[str], verify: bool) -> StoreState:
    load_spec(path)  # every attribute and array cross-checked: an edited store is refused, never resumed
    n = len(tokens)
    done = read_done(path, spec, n)
    damaged = TargetStore(path).verify() if verify and done.any() else {}
    for i in damaged:
        done[i] = False
    shards = np.arange(spec.num_shards(n))
    todo = np.array([s for s in shards if not done[s * spec.shard_size:(s + 1) * spec.shard_size].all()],
                    dtype=np.int64)
    for shard in sorted({i // spec.shard_size for i in damaged}):
        write_done(path, spec, shard, np.zeros(min(spec.shard_size, n - shard * spec.shard_size), dtype=bool))
    if damaged:
        log.warning("%s: %d damaged sample(s) in %d shard(s) will be recomputed", path, len(damaged),
                    len({i // spec.shard_size for i in damaged}))
    return StoreState(path=path, resumed=True, done=done, damaged=damaged, todo_shards=todo)
