"""Helpers of the bulk decoders (results JSON, ``sample_annotation``, GT JSON)."""

from __future__ import annotations

import contextlib
import gc
import itertools

import numpy as np

__all__ = ["gc_paused", "stack_rows"]


@contextlib.contextmanager
def gc_paused():
    """Pause the cyclic garbage collector while a loader builds (and drops) many small containers.

    Bulk decoding creates hundreds of thousands of tuples that the collector would scan
    repeatedly, for nothing: none of them forms a cycle. The previous state is restored.
    """
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def stack_rows(rows: list, width: int) -> np.ndarray:
    """(N, width) float64 from N tuples of ``width`` numbers (faster than ``np.array`` on tuples)."""
    flat = np.fromiter(itertools.chain.from_iterable(rows), dtype=np.float64, count=len(rows) * width)
    return flat.reshape(len(rows), width)
