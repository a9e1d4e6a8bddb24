"""Where a store's bytes live, and creating, replacing and cleaning a store (with the lock held).

A store is created whole in a temporary sibling directory and renamed into place, so no
interrupted creation leaves a half store at the path; ``--overwrite`` renames the old store
aside (``*.deleting-*``) before deleting it, and the next run removes any such leftover.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import uuid
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..errors import StoreError
from ._shards import ChunkError, crc32c, write_file_atomic
from ._spec import ArrayLayout, StoreSpec, _jsonable, array_layouts

__all__ = [
    "attribute_hashes",
    "edited_attributes",
    "shard_path",
    "done_path",
    "token_path",
    "read_attrs",
    "read_tokens",
    "write_tokens",
    "read_done",
    "write_done",
    "create_layout",
    "remove_store",
    "clean_leftovers",
]

log = logging.getLogger(__name__)

#: Attributes whose values are hashed one by one into ``attribute_hashes`` (an edit is named).
HASHED_ATTRIBUTES = ("config", "cameras", "image_size", "output_shape", "image", "targets", "maps", "shard_size",
                     "box_rows_per_shard", "points_uv_scale", "points_depth_scale", "box_columns", "box3d_columns",
                     "info_columns", "box_names", "num_samples", "config_hash", "spec_hash")


def _value_hash(value: Any) -> str:
    text = json.dumps(_jsonable(value), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def attribute_hashes(attrs: Mapping[str, Any]) -> dict[str, str]:
    """sha256 (16 hex) of each of :data:`HASHED_ATTRIBUTES`' canonical JSON."""
    return {key: _value_hash(attrs.get(key)) for key in HASHED_ATTRIBUTES}


def edited_attributes(attrs: Mapping[str, Any]) -> list[str]:
    """The hashed attributes whose value no longer matches its recorded hash (edited by hand)."""
    recorded = attrs.get("attribute_hashes")
    if not isinstance(recorded, Mapping):
        return ["attribute_hashes"]
    now = attribute_hashes(attrs)
    return [key for key in HASHED_ATTRIBUTES if recorded.get(key) != now[key]]


# -- paths -------------------------------------------------------------------------------------
def shard_path(root: Path, layout: ArrayLayout, shard: int) -> Path:
    """The file of shard ``shard`` of an array (zarr's default chunk key encoding, ``/`` separator)."""
    return Path(shard_key(str(root), layout, shard))


def shard_key(root: str, layout: ArrayLayout, shard: int) -> str:
    """:func:`shard_path` as a string (the reader's hot path: no Path objects)."""
    return "/".join((root, layout.name, "c", str(shard), *("0",) * len(layout.item_shape)))


def done_path(root: Path, shard: int) -> Path:
    return root / "done" / "c" / str(shard)


def token_path(root: Path) -> Path:
    return root / "sample_token" / "c" / "0"


# -- attributes, tokens, done flags ----------------------------------------------------------------
def read_attrs(path: Path) -> dict[str, Any] | None:
    """The attributes of the zarr group at ``path``, or None when ``path/zarr.json`` is absent."""
    meta = path / "zarr.json"
    if not meta.is_file():
        return None
    try:
        doc = json.loads(meta.read_text())
    except (OSError, ValueError) as exc:
        raise StoreError(f"{meta}: unreadable zarr metadata ({exc})") from None
    if not isinstance(doc, dict) or doc.get("node_type") != "group":
        kind = doc.get("node_type") if isinstance(doc, dict) else None
        raise StoreError(f"{path}: a zarr {kind!r}, not a group: not a depthlabels target store")
    return dict(doc.get("attributes", {}))


def write_tokens(root: Path, tokens: Sequence[str]) -> None:
    """The ``sample_token`` chunk: vlen-utf8 (count, then length + UTF-8 bytes per token) + crc32c."""
    parts = [len(tokens).to_bytes(4, "little")]
    for token in tokens:
        data = str(token).encode()
        parts += [len(data).to_bytes(4, "little"), data]
    body = b"".join(parts)
    write_file_atomic(token_path(root), body + crc32c(body).to_bytes(4, "little"))


def read_tokens(root: Path, n: int) -> tuple[str, ...]:
    """The sample tokens; StoreError naming the store and array when the chunk is missing or damaged."""
    where = f"{root}: array 'sample_token'"
    try:
        data = token_path(root).read_bytes()
    except FileNotFoundError:
        raise StoreError(f"{where}: the chunk file {token_path(root).relative_to(root)} is missing "
                         "(rerun precompute with the same options to repair the store)") from None
    try:
        if len(data) < 8 or crc32c(data[:-4]) != int.from_bytes(data[-4:], "little"):
            raise ChunkError("checksum mismatch (crc32c)")
        count, pos, out = int.from_bytes(data[:4], "little"), 4, []
        for _ in range(count):
            size = int.from_bytes(data[pos:pos + 4], "little")
            out.append(data[pos + 4:pos + 4 + size].decode())
            pos += 4 + size
        if count != n or pos != len(data) - 4:
            raise ChunkError(f"holds {count} tokens, the store has {n} samples")
    except (ChunkError, UnicodeDecodeError) as exc:
        raise StoreError(f"{where}: the chunk is damaged ({exc}); rerun precompute with the same options "
                         "to repair the store") from None
    return tuple(out)


def read_done(root: Path, spec: StoreSpec, n: int) -> np.ndarray:
    """(N,) bool done flags; a missing, empty, truncated or garbage ``done`` chunk means "not done"."""
    out = np.zeros(n, dtype=bool)
    for shard in range(spec.num_shards(n)):
        out[shard * spec.shard_size:(shard + 1) * spec.shard_size] = read_done_shard(root, spec, n, shard)
    return out


def read_done_shard(root: Path, spec: StoreSpec, n: int, shard: int) -> np.ndarray:
    lo = shard * spec.shard_size
    count = min(spec.shard_size, n - lo)
    try:
        data = done_path(root, shard).read_bytes()
    except FileNotFoundError:
        return np.zeros(count, dtype=bool)
    if len(data) != spec.shard_size + 4 or crc32c(data[:-4]) != int.from_bytes(data[-4:], "little"):
        log.info("%s: done chunk of shard %d is empty or damaged: its samples count as not done", root, shard)
        return np.zeros(count, dtype=bool)
    flags = np.frombuffer(data[:-4], dtype=np.uint8)
    if np.any(flags > 1):
        return np.zeros(count, dtype=bool)
    return flags[:count].astype(bool)


def write_done(root: Path, spec: StoreSpec, shard: int, flags: np.ndarray) -> None:
    """Set the done flags of one shard (one chunk of ``shard_size`` bytes + crc32c), atomically."""
    body = np.zeros(spec.shard_size, dtype=np.uint8)
    body[: len(flags)] = np.asarray(flags, dtype=bool)
    data = body.tobytes()
    write_file_atomic(done_path(root, shard), data + crc32c(data).to_bytes(4, "little"))


# -- creating ----------------------------------------------------------------------------------
def create_layout(path: Path, spec: StoreSpec, tokens: Sequence[str]) -> None:
    """Create the group, every array's metadata and the token chunk in a temporary sibling, then rename
    it to ``path`` (which must not exist, or be an empty directory)."""
    import zarr
    from zarr.codecs import BloscCodec, Crc32cCodec, VLenUTF8Codec

    n = len(tokens)
    temp = path.with_name(f"{path.name}.creating-{uuid.uuid4().hex[:8]}")
    try:
        group = zarr.open_group(zarr.storage.LocalStore(temp), mode="w", zarr_format=3)
        attrs = {**spec.to_attrs(), "num_samples": n}
        attrs["attribute_hashes"] = attribute_hashes(attrs)
        group.attrs.update(attrs)
        group.create_array("sample_token", shape=(n,), dtype=str, chunks=(n,), serializer=VLenUTF8Codec(),
                           compressors=[Crc32cCodec()], fill_value="")
        group.create_array("done", shape=(n,), dtype=bool, chunks=(spec.shard_size,), compressors=[Crc32cCodec()],
                           fill_value=False)
        shards = spec.num_shards(n)
        for layout in array_layouts(spec).values():
            codecs = [Crc32cCodec()]
            if layout.compressor:
                codecs.insert(0, BloscCodec(typesize=layout.dtype.itemsize, **layout.compressor))
            group.create_array(layout.name, shape=layout.shape(n, shards), dtype=layout.dtype,
                               shards=layout.shard_shape(spec.shard_size), chunks=layout.inner_shape(),
                               compressors=codecs, fill_value=layout.fill_value)
        write_tokens(temp, tokens)
        if path.is_dir() and not any(path.iterdir()):
            path.rmdir()
        os.rename(temp, path)
    except BaseException:
        shutil.rmtree(temp, ignore_errors=True)
        raise


def remove_store(path: Path) -> None:
    """Delete a store: rename it aside first (atomic), so a kill never leaves a half-deleted store at ``path``."""
    trash = path.with_name(f"{path.name}.deleting-{uuid.uuid4().hex[:8]}")
    os.replace(path, trash)
    shutil.rmtree(trash, ignore_errors=True)


def clean_leftovers(path: Path) -> int:
    """Remove what interrupted runs left beside and inside a store (call with the lock held): the
    ``*.deleting-*`` and ``*.creating-*`` siblings of ``path`` and ``*.partial`` files inside it."""
    count = 0
    if path.parent.is_dir():
        for sibling in path.parent.iterdir():
            if sibling.name.startswith((f"{path.name}.deleting-", f"{path.name}.creating-")):
                shutil.rmtree(sibling, ignore_errors=True)
                count += 1
    if path.is_dir():
        for partial in path.rglob("*.partial"):
            partial.unlink(missing_ok=True)
            count += 1
    if count:
        log.info("%s: removed %d leftover(s) of interrupted runs", path, count)
    return count
