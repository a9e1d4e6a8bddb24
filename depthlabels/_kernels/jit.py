"""``kernel``: ``numba.njit`` with an on-disk cache that is never stale and never fatal.

numba's ``cache=True`` stamps a function's cache with a hash of its *own* source file. A caller
compiled against a callee in another file carries the callee's machine code in its cache, so
after an edit of the callee the caller's stale code is still loaded. Here every kernel's cache
is stamped with a hash of *all* kernel sources (every ``*.py`` of this subpackage) and of the
kernel's own file: an edit of any kernel invalidates every kernel's cache, and each recompiles
on its next call. Every kernel of the package lives here, so no kernel calls one outside
the hash.

The cache directory is the first usable one of: ``NUMBA_CACHE_DIR`` (when set), the
subpackage's ``__pycache__``, numba's user-wide cache directory (under ``$HOME`` /
``$XDG_CACHE_HOME``). When none can be created and written (a read-only install with an
unwritable home), kernels are compiled in memory on each run instead of failing at import
(numba alone raises ``RuntimeError: cannot cache function ... no locator available``); one
warning is logged. docs/raster.md gives the reasoning.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
from pathlib import Path
from typing import Callable

import numba
from numba.core import caching
from numba.core import config as numba_config
from numba.misc.appdirs import AppDirs

__all__ = ["kernel", "kernel_sources_hash"]

_KERNELS_DIR = Path(__file__).resolve().parent
_logger = logging.getLogger("depthlabels")


@functools.lru_cache(maxsize=None)
def kernel_sources_hash() -> str:
    """sha256 (hex) over the names and bytes of every kernel module (``_kernels/*.py``), sorted by name.

    Computed once per process: the loaded kernels are those of the sources at first use.
    """
    digest = hashlib.sha256()
    for path in sorted(_KERNELS_DIR.glob("*.py")):
        digest.update(path.name.encode())
        digest.update(b"\0")
        digest.update(path.read_bytes())
        digest.update(b"\0")
    return digest.hexdigest()


@functools.lru_cache(maxsize=None)
def _file_hash(path: str) -> str:
    """sha256 (hex) of one source file, once per process."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _cache_dirs(py_file: str) -> list[str]:
    """Candidate cache directories of a kernel defined in ``py_file``, in order of preference."""
    subpath = caching._CacheLocator.get_suitable_cache_subpath(py_file)
    dirs = []
    if numba_config.CACHE_DIR:
        dirs.append(os.path.join(numba_config.CACHE_DIR, subpath))
    dirs.append(os.path.join(os.path.dirname(py_file), "__pycache__"))
    dirs.append(os.path.join(AppDirs(appname="numba", appauthor=False).user_cache_dir, subpath))
    return dirs


class _KernelsLocator(caching._CacheLocator):
    """numba cache locator of the kernels: the first writable directory, the all-sources stamp."""

    def __init__(self, py_func: Callable, py_file: str, cache_path: str):
        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        self._cache_path = cache_path

    def get_cache_path(self) -> str:
        return self._cache_path

    def get_source_stamp(self) -> tuple[str, str]:
        return kernel_sources_hash(), _file_hash(self._py_file)

    def get_disambiguator(self) -> str:
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func: Callable, py_file: str):
        for path in _cache_dirs(py_file):
            locator = cls(py_func, py_file, path)
            try:
                locator.ensure_cache_path()  # creates the directory and writes a temporary file in it
            except OSError:
                continue
            return locator
        return None


class _KernelsCacheImpl(caching.CompileResultCacheImpl):
    _locator_classes = [_KernelsLocator]


class _KernelsFunctionCache(caching.FunctionCache):
    _impl_class = _KernelsCacheImpl


@functools.lru_cache(maxsize=1)
def _warn_uncached() -> None:
    """Log once per process that no cache directory could be written."""
    _logger.warning("depthlabels: no writable numba cache directory (tried NUMBA_CACHE_DIR, the package's "
                    "__pycache__ and the user cache directory): kernels are compiled in memory on every run; "
                    "set NUMBA_CACHE_DIR to a writable directory to keep them between runs")


def kernel(**options) -> Callable[[Callable], Callable]:
    """``numba.njit(**options)`` with the kernels' cache (never pass ``cache``: it is always on).

    Under ``NUMBA_DISABLE_JIT`` the plain Python function is returned.
    """
    if "cache" in options:
        raise TypeError("kernel(): the cache is always on, do not pass cache=")

    def decorate(py_func: Callable) -> Callable:
        dispatcher = numba.njit(**options)(py_func)
        if not isinstance(dispatcher, numba.core.dispatcher.Dispatcher):  # NUMBA_DISABLE_JIT
            return dispatcher
        try:
            dispatcher._cache = _KernelsFunctionCache(py_func)  # what njit(cache=True) does, our locator
        except RuntimeError:  # numba's "no locator available": no writable cache directory
            _warn_uncached()
        return dispatcher

    return decorate
