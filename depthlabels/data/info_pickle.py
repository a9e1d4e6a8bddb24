"""Unpickling info pkls safely: numpy arrays of plain dtypes and Python containers, nothing else.

A pickle is a program. :func:`unpickle_info` runs it with a restricted ``find_class`` that
resolves only numpy's array / scalar / dtype reconstructors and a few builtins, never imports
anything else (mmdet3d, torch) and never calls a function from the file. Within numpy it also
closes the holes a crafted pickle could use to crash the process:

* **no dtype state.** A pickled dtype is ``dtype(code, align, copy)`` followed by a state
  (byte order, fields, item size, *flags*). A state that clears an object dtype's flags makes
  numpy copy raw bytes into what it then treats as object pointers: a 150-byte file crashes
  the reader with SIGSEGV. Here a dtype is built fresh from its arguments; its pickled state is
  accepted only when it equals the state numpy itself pickles for that dtype.
* **no object dtypes** (nor structured dtypes holding objects): info pkls hold numbers and
  strings, and an object array is exactly what raw bytes must never become.
* **every array checked** after unpickling: a plain ``ndarray`` of a fresh, object-free dtype.
  The whole unpickled structure is walked, to a depth of :data:`MAX_DEPTH`.
"""

from __future__ import annotations

import importlib
import io
import pickle
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DatasetError
from ._files import MAX_INFO_BYTES, read_regular

__all__ = ["unpickle_info", "MAX_DEPTH"]

#: Deepest nesting of containers accepted in an info pkl (mmdet3d's are ~6 deep).
MAX_DEPTH = 100


class _Refused(Exception):
    """A construct of the pickle that is not admitted (turned into a DatasetError naming the file)."""


class _DtypeSpec:
    """What a pickled ``numpy.dtype(...)`` call asked for; becomes a fresh dtype when used."""

    __slots__ = ("dtype", "state_seen")

    def __init__(self, *args: Any) -> None:
        try:
            self.dtype = np.dtype(*args)
        except Exception as exc:  # noqa: BLE001 - any bad argument is a bad pickle
            raise _Refused(f"dtype{args!r}: {exc}") from None
        if self.dtype.hasobject:
            raise _Refused(f"object dtype {self.dtype!r}")
        self.state_seen = False

    def __setstate__(self, state: Any) -> None:
        dtype = self.dtype
        if isinstance(state, tuple) and len(state) > 1 and state[1] in ("<", ">") and dtype.byteorder != "|":
            dtype = dtype.newbyteorder(state[1])  # the byte order is the one thing a state may say
        if isinstance(state, tuple) and len(state) == 8 and state[3] is not None:  # a structured dtype
            dtype, state = _structured(state)
        if not _same_state(state, _state(dtype)):
            raise _Refused(f"a dtype state {state!r} other than numpy's own for {self.dtype!r}")
        self.dtype = dtype
        self.state_seen = True


def _structured(state: tuple) -> tuple[np.dtype, tuple]:
    """The structured dtype a state describes (fields of fresh plain dtypes), and the state with them."""
    names, fields, itemsize = state[3], state[4], state[5]
    if not (isinstance(names, tuple) and isinstance(fields, dict) and set(names) == set(fields)
            and all(isinstance(f, tuple) and len(f) == 2 for f in fields.values())):
        raise _Refused("a structured dtype state other than numpy's")
    resolved = {name: (_dtype_of(fields[name][0]), fields[name][1]) for name in names}
    try:
        dtype = np.dtype({"names": list(names), "formats": [resolved[n][0] for n in names],
                          "offsets": [resolved[n][1] for n in names], "itemsize": itemsize})
    except Exception as exc:  # noqa: BLE001 - a bad field layout
        raise _Refused(f"a structured dtype: {exc}") from None
    if dtype.hasobject:
        raise _Refused(f"object dtype {dtype!r}")
    return dtype, (*state[:4], {name: resolved[name] for name in fields}, *state[5:])


def _state(dtype: np.dtype) -> Any:
    reduced = dtype.__reduce__()
    return reduced[2] if len(reduced) > 2 else None


def _same_state(state: Any, canonical: Any) -> bool:
    try:
        return bool(state == canonical) and type(state) is type(canonical)
    except Exception:  # noqa: BLE001 - comparing a hostile object
        return False


def _dtype_of(spec: Any) -> np.dtype:
    if not isinstance(spec, _DtypeSpec):
        raise _Refused(f"an array or scalar whose dtype is a {type(spec).__name__}")
    return spec.dtype


class _Array(np.ndarray):
    """An array being unpickled: its state is checked before numpy sees it (converted to ndarray after)."""

    def __setstate__(self, state: Any) -> None:
        if not isinstance(state, tuple) or len(state) not in (4, 5):
            raise _Refused("an array state that is not numpy's")
        head, (shape, spec, fortran, raw) = state[:-4], state[-4:]
        dtype = _dtype_of(spec)
        if not isinstance(raw, (bytes, bytearray)):
            raise _Refused(f"array data of type {type(raw).__name__} (only raw bytes of plain dtypes)")
        np.ndarray.__setstate__(self, (*head, shape, dtype, fortran, raw))


def _reconstruct(subtype: Any, shape: Any, dtype_code: Any) -> _Array:
    if subtype is not np.ndarray:
        raise _Refused(f"an array of type {subtype!r}")
    return np.ndarray.__new__(_Array, (0,), np.uint8)


def _numpy(module: str, name: str) -> Any:
    """numpy's own reconstructor (``numpy._core`` under numpy 2, ``numpy.core`` before)."""
    core = "numpy._core" if np.lib.NumpyVersion(np.__version__) >= "2.0.0" else "numpy.core"
    return getattr(importlib.import_module(f"{core}.{module}"), name)


def _scalar(spec: Any, data: Any = None) -> Any:
    dtype = _dtype_of(spec)
    if not isinstance(data, bytes):
        raise _Refused(f"a numpy scalar from {type(data).__name__}")
    return _numpy("multiarray", "scalar")(dtype, data)


def _frombuffer(buffer: Any, spec: Any, shape: Any, order: Any) -> np.ndarray:
    return _numpy("numeric", "_frombuffer")(buffer, _dtype_of(spec), shape, order)


_ARRAY_MODULES = ("numpy.core.multiarray", "numpy._core.multiarray")
_NUMERIC_MODULES = ("numpy.core.numeric", "numpy._core.numeric")
def _bytes(*args: Any) -> bytes:
    """``bytes()`` as protocols 0-2 write ``b""``; never ``bytes(n)`` (n zero bytes: a memory bomb)."""
    if args:
        raise _Refused("bytes(...) with arguments")
    return b""


def _bytearray(data: Any = b"", *encoding: Any) -> bytearray:
    """``bytearray(b"...")`` / ``bytearray("...", "latin-1")`` as protocols 0-4 write it; never ``bytearray(n)``."""
    if not isinstance(data, (bytes, str)) or encoding not in ((), ("latin-1",), ("latin1",)):
        raise _Refused("bytearray(...) of anything but bytes")
    return bytearray(data, *encoding) if encoding else bytearray(data)


def _latin1(text: Any, encoding: Any = "latin1") -> bytes:
    """``_codecs.encode(str, "latin1")``: how protocols 0-2 write bytes (no other codec is run)."""
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise _Refused(f"_codecs.encode with {encoding!r}")
    return text.encode("latin1")


_PLAIN = {"set": set, "frozenset": frozenset, "slice": slice, "complex": complex, "bytes": _bytes,
          "bytearray": _bytearray}
_BUILTINS = {**{(module, name): value for module in ("builtins", "__builtin__") for name, value in _PLAIN.items()},
             ("collections", "OrderedDict"): OrderedDict, ("numpy", "ndarray"): np.ndarray,
             ("numpy", "dtype"): _DtypeSpec}


class _NumpyOnlyUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _BUILTINS:
            return _BUILTINS[module, name]
        if module in _ARRAY_MODULES and name == "_reconstruct":
            return _reconstruct
        if module in _ARRAY_MODULES and name == "scalar":
            return _scalar
        if module in _NUMERIC_MODULES and name == "_frombuffer":
            return _frombuffer
        if (module, name) == ("_codecs", "encode"):
            return _latin1
        raise _Refused(f"the pickle references {module}.{name}; only numpy arrays, numpy scalars and plain "
                       "Python containers are unpickled (nothing else is imported or run)")


def unpickle_info(path: str | Path) -> Any:
    """Unpickle an info file, admitting only numpy arrays / scalars of plain dtypes and builtins.

    Raises
    ------
    DatasetError
        Missing, unreadable, not a regular file or beyond ``MAX_INFO_BYTES``; a corrupt pickle;
        one that references any other class or function (which is then neither imported nor
        called); an object dtype, a dtype state other than numpy's own, or nesting deeper than
        :data:`MAX_DEPTH`.
    """
    path = Path(path)
    try:
        data = read_regular(path, "info pkl", MAX_INFO_BYTES)
    except FileNotFoundError:
        raise DatasetError(f"{path}: info pkl not found") from None
    try:
        obj = _NumpyOnlyUnpickler(io.BytesIO(data)).load()
        return _checked(obj)
    except _Refused as exc:
        raise DatasetError(f"{path}: {exc}; refused") from None
    except RecursionError:
        raise DatasetError(f"{path}: nested deeper than {MAX_DEPTH} levels; refused") from None
    except Exception as exc:  # noqa: BLE001 - pickle raises many types for corrupt input
        raise DatasetError(f"{path}: not a readable pickle ({type(exc).__name__}: {exc})") from None


def _checked(obj: Any, depth: int = 0) -> Any:
    """``obj`` with every array a plain, object-free ndarray (containers rebuilt where one changed)."""
    if depth > MAX_DEPTH:
        raise _Refused(f"nested deeper than {MAX_DEPTH} levels")
    if isinstance(obj, np.ndarray):
        if obj.dtype.hasobject:
            raise _Refused(f"an array of object dtype {obj.dtype!r}")
        return obj.view(np.ndarray) if type(obj) is not np.ndarray else obj
    if isinstance(obj, _DtypeSpec):
        return obj.dtype
    if isinstance(obj, (str, bytes, int, float, bool, complex, type(None), np.generic, slice, bytearray)):
        return obj
    if isinstance(obj, dict):  # (OrderedDict too) keys are hashable scalars / tuples
        out = type(obj)()
        for key, value in obj.items():
            out[_checked(key, depth + 1)] = _checked(value, depth + 1)
        return out
    if isinstance(obj, list):
        return [_checked(v, depth + 1) for v in obj]
    if isinstance(obj, (tuple, set, frozenset)):
        return type(obj)(_checked(v, depth + 1) for v in obj)
    raise _Refused(f"an object of type {type(obj).__name__}")
