"""Typed, lean decoding of the 13 nuScenes JSON tables (no nuscenes-devkit at run time).

Each table is decoded by :mod:`msgspec` straight into a small ``Struct`` that keeps only the
fields depthlabels reads (unknown fields are skipped by the decoder without being built, which
is what makes loading fast and lean). ``Struct`` instances are not tracked by the garbage
collector (``gc=False``) and sequences are decoded as tuples (which the collector untracks),
so millions of records add no garbage-collection work; JSON arrays therefore come back as
tuples, not lists.

Files are strict JSON; a file that is not (``NaN`` / ``Infinity`` literals, as Python's
``json.dump`` writes them and the devkit reads them) is decoded again with :mod:`json` and then
checked against the same schema, so that a NaN calibration is reported as such.

Errors (missing file, malformed JSON, a field of the wrong type or missing) become
:class:`~depthlabels.errors.DatasetError` naming the table file, the record token and the field.
"""

from __future__ import annotations

import contextlib
import json
import re
from operator import attrgetter
from pathlib import Path
from typing import Annotated, Any, BinaryIO, Callable, Iterator, Union

import msgspec

from ..errors import DatasetError
from ._files import MAX_TABLE_BYTES, open_regular, read_regular

__all__ = ["TABLE_NAMES", "SCHEMAS", "decode_table", "decode_table_filtered", "decode_chunks", "record_error"]

#: Integers are int64 (the arrays they go into): a larger literal is a DatasetError, not an
#: OverflowError later.
Int64 = Annotated[int, msgspec.Meta(ge=-(2**63), le=2**63 - 1)]
Number = Union[Int64, float]


class _Record(msgspec.Struct, gc=False, kw_only=True):
    token: str


class Attribute(_Record, gc=False, kw_only=True):
    name: str


class CalibratedSensor(_Record, gc=False, kw_only=True):
    sensor_token: str
    translation: tuple[float, ...]
    rotation: tuple[float, ...]
    camera_intrinsic: tuple[tuple[float, ...], ...] = ()


class Category(_Record, gc=False, kw_only=True):
    name: str


class EgoPose(_Record, gc=False, kw_only=True):
    timestamp: Number
    translation: tuple[float, ...]
    rotation: tuple[float, ...]


class Instance(_Record, gc=False, kw_only=True):
    category_token: str


class Log(_Record, gc=False, kw_only=True):
    location: str = ""
    logfile: str = ""
    vehicle: str = ""
    date_captured: str = ""


class Map(_Record, gc=False, kw_only=True):
    filename: str = ""
    category: str = ""
    log_tokens: tuple[str, ...] = ()


class Sample(_Record, gc=False, kw_only=True):
    timestamp: Number
    scene_token: str
    prev: str = ""
    next: str = ""


class SampleAnnotation(_Record, gc=False, kw_only=True):
    sample_token: str
    instance_token: str
    translation: tuple[float, ...]
    size: tuple[float, ...]
    rotation: tuple[float, ...]
    visibility_token: str = ""
    attribute_tokens: tuple[str, ...] = ()
    prev: str = ""
    next: str = ""
    num_lidar_pts: Int64 = 0
    num_radar_pts: Int64 = 0


class SampleData(_Record, gc=False, kw_only=True):
    sample_token: str
    ego_pose_token: str
    calibrated_sensor_token: str
    timestamp: Number
    filename: str
    is_key_frame: bool
    fileformat: str = ""
    width: Union[Int64, None] = None
    height: Union[Int64, None] = None
    prev: str = ""
    next: str = ""
    # filled from calibrated_sensor -> sensor after loading (the devkit's "decoration")
    channel: str = ""
    sensor_modality: str = ""


class Scene(_Record, gc=False, kw_only=True):
    name: str
    log_token: str
    nbr_samples: Int64 = 0
    first_sample_token: str = ""
    last_sample_token: str = ""
    description: str = ""


class Sensor(_Record, gc=False, kw_only=True):
    channel: str
    modality: str


class Visibility(_Record, gc=False, kw_only=True):
    level: str = ""
    description: str = ""


SCHEMAS: dict[str, type[_Record]] = {
    "attribute": Attribute,
    "calibrated_sensor": CalibratedSensor,
    "category": Category,
    "ego_pose": EgoPose,
    "instance": Instance,
    "log": Log,
    "map": Map,
    "sample": Sample,
    "sample_annotation": SampleAnnotation,
    "sample_data": SampleData,
    "scene": Scene,
    "sensor": Sensor,
    "visibility": Visibility,
}
TABLE_NAMES: tuple[str, ...] = tuple(SCHEMAS)

_DECODERS: dict[str, msgspec.json.Decoder] = {}
_PATH_RE = re.compile(r"\$\[(\d+)\](?:\.(\w+))?")


def record_error(path: Path, token: str, field: str, what: str) -> DatasetError:
    """A DatasetError naming the table file, the record token and the field."""
    return DatasetError(f"{path}: record {token!r}: field {field!r}: {what}")


@contextlib.contextmanager
def _nesting_guard(path: Path, name: str) -> Iterator[None]:
    """A RecursionError of the decoders (values nested thousands deep) as one DatasetError."""
    try:
        yield
    except RecursionError:
        raise DatasetError(f"{path}: table {name!r}: values nested too deeply to decode (a table nests at most 3 "
                           "levels)") from None


def decode_table(path: Path, name: str) -> list[Any]:
    """Decode one table file into a list of its schema's Structs.

    Parameters
    ----------
    path : Path
        ``DATAROOT/VERSION/<name>.json``.
    name : str
        One of :data:`TABLE_NAMES`.

    Raises
    ------
    DatasetError
        The file is missing or unreadable, is not JSON, or a record lacks a field / has a
        field of the wrong type (the message names file, record token and field).
    """
    data = _read(path, name)
    with _nesting_guard(path, name):
        return _decode(path, name, data)


def _decode(path: Path, name: str, data: bytes) -> list[Any]:
    try:
        return _decoder(name).decode(data)
    except msgspec.ValidationError as exc:
        raise _validation_error(path, lambda: msgspec.json.decode(data), str(exc)) from None
    except msgspec.DecodeError:
        pass
    # Not strict JSON. Python's json module (which the devkit uses) also reads NaN / Infinity,
    # as json.dump writes them: decode with it, then let the schema check the values.
    try:
        records = json.loads(data)
    except (ValueError, RecursionError) as exc:
        raise DatasetError(f"{path}: malformed JSON in table {name!r}: {exc}") from None
    try:
        return msgspec.convert(records, list[SCHEMAS[name]])
    except msgspec.ValidationError as exc:
        raise _validation_error(path, lambda: records, str(exc)) from None


_RAW_LIST = msgspec.json.Decoder(list[msgspec.Raw])


class KeyFrameFlag(msgspec.Struct, gc=False):
    """Just enough of a ``sample_data`` record to decide whether to keep it."""

    is_key_frame: bool


class TokenOnly(msgspec.Struct, gc=False):
    """Just enough of a record to select it by token."""

    token: str


def decode_table_filtered(path: Path, name: str, probe: type,
                          keep: Union[Callable[[Any], bool], set, frozenset]) -> list[Any]:
    """Decode a table keeping only the records for which ``keep(probe_record)`` is true.

    ``keep`` may also be a set of tokens: keep the records whose ``token`` is in it.

    The file is read in pieces of whole records (as :func:`decode_chunks` cuts it), so it is
    never in memory at once. Each piece is decoded as the small ``probe`` Struct (e.g. only
    ``is_key_frame``) and, alongside, as raw byte slices; only the kept slices are decoded
    with the table's schema. The dropped records (the non-keyframe ``sample_data`` and their
    ego poses, ~85% of trainval's 2.6M each) are never built. A file that cannot be cut, is not
    strict JSON or has a bad record is decoded whole, exactly. Errors are those of
    :func:`decode_table`.
    """
    tokens = keep if isinstance(keep, (set, frozenset)) else None
    if tokens is not None:
        keep = lambda record: record.token in tokens  # noqa: E731
    with _nesting_guard(path, name):
        records = _decode_filtered_pieces(path, name, probe, keep, tokens)
        return records if records is not None else _decode_filtered(path, name, probe, keep, tokens)


def _decode_filtered_pieces(path: Path, name: str, probe: type, keep: Callable[[Any], bool],
                            tokens: Union[set, frozenset, None]) -> Union[list[Any], None]:
    """:func:`decode_table_filtered` piece by piece; None when the exact path must decide."""
    probe_decoder = msgspec.json.Decoder(list[probe])
    decoder = _decoder(name)
    out: list[Any] = []
    pieces = _pieces(path, name)
    try:
        for piece in pieces:
            if piece is None:
                return None
            try:
                probes = probe_decoder.decode(piece)
                if tokens is not None:
                    flags = list(map(tokens.__contains__, map(attrgetter("token"), probes)))
                else:
                    flags = list(map(keep, probes))
                del probes
                if all(flags):
                    out.extend(decoder.decode(piece))
                elif any(flags):
                    raws = _RAW_LIST.decode(piece)
                    out.extend(decoder.decode(b"[" + b",".join(r for r, f in zip(raws, flags) if f) + b"]"))
                    del raws
            except msgspec.DecodeError:  # (ValidationError too) a bad record, a bad cut, not strict JSON
                return None
        return out
    finally:
        pieces.close()


def _decode_filtered(path: Path, name: str, probe: type, keep: Callable[[Any], bool],
                     tokens: Union[set, frozenset, None]) -> list[Any]:
    """:func:`decode_table_filtered` on the whole file (its exact errors)."""
    data = _read(path, name)
    try:
        probes = msgspec.json.decode(data, type=list[probe])
    except (msgspec.DecodeError, msgspec.ValidationError):  # not strict JSON, a bad record: the exact path
        records = _decode(path, name, data)
        return [r for r in records if keep(r)]
    if tokens is not None:  # the same test, at C level
        flags = list(map(tokens.__contains__, map(attrgetter("token"), probes)))
    else:
        flags = list(map(keep, probes))
    del probes
    if all(flags):  # nothing to drop (no sweeps): one plain decode
        return _decode(path, name, data)
    raws = _RAW_LIST.decode(data)
    kept = [raw for raw, flag in zip(raws, flags) if flag]
    del flags, raws
    text = b"[" + b",".join(kept) + b"]"
    del kept, data
    try:
        return _decoder(name).decode(text)
    except msgspec.ValidationError as exc:
        raise _validation_error(path, lambda: msgspec.json.decode(text), str(exc)) from None


#: Between two records of a table as ``json.dump`` writes it (the nuScenes tables), and compact:
#: where :func:`decode_chunks` first tries to cut the file.
_SEPARATORS = (b"}, {", b"},{")
_PIECE_BYTES = 2 << 20
_LIST_START = re.compile(rb"\s*\[")


def decode_chunks(path: Path, name: str, struct: type, chunk: int = 4096) -> Iterator[list[Any]]:
    """Decode a table into lists of ``struct`` records, a chunk at a time, in file order.

    For column-wise readers of large tables (the evaluation's ``sample_annotation``): only one
    chunk of records (and of the file) exists at a time, so the memory is about the caller's
    columns. ``struct`` is a ``msgspec.Struct`` naming the fields to keep. Errors
    are those of :func:`decode_table` (file, record token, field), raised when their chunk
    is decoded.

    The file is read in blocks of 2 MiB and cut, without parsing it, at the last record
    separator (``}, {`` or ``},{``) of what was read; each piece is decoded as a list. A cut
    that is not between two records (inside a string or a nested value) leaves a piece that
    is not valid JSON, so the pieces before the first that fails to decode are exact; from
    that one on (and for files with errors), the records are delimited by parsing (``chunk``
    records at a time).
    """
    with _nesting_guard(path, name):
        yield from _decode_chunks(path, name, struct, chunk)


def _decode_chunks(path: Path, name: str, struct: type, chunk: int) -> Iterator[list[Any]]:
    decoder = msgspec.json.Decoder(list[struct])
    done = 0
    pieces = _pieces(path, name)
    for piece in pieces:
        if piece is None:  # not a list: the exact path says so
            break
        try:
            records = decoder.decode(piece)
        except msgspec.DecodeError:  # (ValidationError too) the exact path decides and names it
            break
        done += len(records)
        del piece
        yield records
        del records
    else:
        return
    pieces.close()
    yield from _decode_chunks_exact(path, name, _read(path, name), decoder, struct, chunk, done)


def _pieces(path: Path, name: str) -> Iterator[Union[bytes, None]]:
    """The file as JSON lists of whole records (if the cuts are right), or one None: not a list."""
    with _open(path, name) as file:
        block = file.read(_PIECE_BYTES)
        start = _LIST_START.match(block)
        if start is None:
            yield None
            return
        separator = next((sep for sep in _SEPARATORS if block.find(sep, start.end()) >= 0), _SEPARATORS[0])
        pending = bytearray(memoryview(block)[start.end():])
        while True:
            block = file.read(_PIECE_BYTES)
            if not block:
                yield b"".join((b"[", pending))
                return
            pending += block
            cut = pending.rfind(separator)
            if cut < 0:
                continue
            with memoryview(pending) as view:
                piece = b"".join((b"[", view[:cut + 1], b"]"))
            del pending[:cut + len(separator) - 1]
            yield piece
            del piece


def _decode_chunks_exact(path: Path, name: str, data: bytes, decoder: msgspec.json.Decoder, struct: type,
                         chunk: int, skip: int) -> Iterator[list[Any]]:
    """:func:`decode_chunks` by parsing, from record ``skip`` on."""
    try:
        raws = _RAW_LIST.decode(data)
    except msgspec.ValidationError as exc:  # not a list
        raise _validation_error(path, lambda: msgspec.json.decode(data), str(exc)) from None
    except msgspec.DecodeError:  # not strict JSON (NaN, ...) or malformed: Python's json, then the schema
        try:
            records = json.loads(data)
        except (ValueError, RecursionError) as exc:
            raise DatasetError(f"{path}: malformed JSON in table {name!r}: {exc}") from None
        try:
            if not isinstance(records, list):
                msgspec.convert(records, list[struct])  # the "Expected `array`" error
            records = records[skip:]
            yield msgspec.convert(records, list[struct])
        except msgspec.ValidationError as exc:
            raise _validation_error(path, lambda: records, str(exc)) from None
        return
    for start in range(skip, len(raws), chunk):
        text = b"[" + b",".join(raws[start:start + chunk]) + b"]"
        try:
            records = decoder.decode(text)
        except msgspec.ValidationError as exc:
            raise _validation_error(path, lambda: msgspec.json.decode(text), str(exc)) from None
        del text
        yield records
        del records


def _decoder(name: str) -> msgspec.json.Decoder:
    decoder = _DECODERS.get(name)
    if decoder is None:
        decoder = _DECODERS[name] = msgspec.json.Decoder(list[SCHEMAS[name]])
    return decoder


def _read(path: Path, name: str) -> bytes:
    try:
        return read_regular(path, f"table {name!r}", MAX_TABLE_BYTES)
    except FileNotFoundError:
        raise _not_found(path, name) from None


def _open(path: Path, name: str) -> BinaryIO:
    try:
        return open_regular(path, f"table {name!r}", MAX_TABLE_BYTES)
    except FileNotFoundError:
        raise _not_found(path, name) from None


def _not_found(path: Path, name: str) -> DatasetError:
    return DatasetError(f"{path}: table {name!r} not found (a nuScenes dataroot has DATAROOT/VERSION/{name}.json)")


def _validation_error(path: Path, records: Callable[[], Any], message: str) -> DatasetError:
    """Turn msgspec's ``... - at `$[12].width``` into file / record token / field."""
    where = _PATH_RE.search(message)
    detail = message.split(" - at ", 1)[0]
    if where is None:
        return DatasetError(f"{path}: {detail} (expected a JSON list of records)")
    index = int(where.group(1))
    field = where.group(2)
    if field is None:
        missing = re.search(r"missing required field `(\w+)`", message)
        field = missing.group(1) if missing else "?"
    try:  # slow path, errors only: find the offending record's token
        record = records()[index]
        token = record["token"] if isinstance(record, dict) and isinstance(record.get("token"), str) else f"#{index}"
    except (msgspec.DecodeError, IndexError, TypeError, KeyError):
        token = f"#{index}"
    return record_error(path, token, field, detail)
