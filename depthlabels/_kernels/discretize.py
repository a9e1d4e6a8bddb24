"""numba kernels of :mod:`depthlabels.discretize` (apart from it, so that ``import depthlabels`` stays light).

Each loops over a 1-D depth array once, one loop per mode so that it vectorises; ``c`` holds
CaDDN's scalars already cast to the depth's dtype (``discretize._constants``), so every operation
is done in that dtype, in CaDDN's order, correctly rounded (no fast-math: no contraction).
"""

from __future__ import annotations

import numba
import numpy as np

from .jit import kernel

__all__ = ["index_kernel", "target_kernel", "run"]


def run(kernel, *args) -> None:
    """Call a kernel; under ``NUMBA_DISABLE_JIT`` (coverage runs) numpy's scalar warnings are silenced."""
    if numba.config.DISABLE_JIT:
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            kernel(*args)
    else:
        kernel(*args)


@kernel()
def index_kernel(depth, mode, c, single, out):
    """Float indices of ``depth`` (1-D) into ``out``; one loop per mode so that it vectorises."""
    a, bin_size, one, eight, half, minus_half, shift, top, span = c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8]
    if mode == 0:
        for i in range(depth.shape[0]):
            out[i] = (depth[i] - a) / bin_size
    elif mode == 1:
        for i in range(depth.shape[0]):
            out[i] = minus_half + half * np.sqrt(one + eight * (depth[i] - a) / bin_size)
    elif mode == 2:
        for i in range(depth.shape[0]):
            out[i] = top * (_log1(one + depth[i], single) - shift) / span
    else:  # sid, depth already holds log(1 + d)
        for i in range(depth.shape[0]):
            out[i] = top * (depth[i] - shift) / span


@kernel()
def target_kernel(depth, mode, c, single, out):
    """Class indices of ``depth`` (1-D) into ``out``: [0, n] kept and truncated, the rest → n."""
    a, bin_size, one, eight, half, minus_half, shift, top, span = c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8]
    if mode == 0:
        for i in range(depth.shape[0]):
            x = (depth[i] - a) / bin_size
            out[i] = np.int32(x if (x >= 0) & (x <= top) else top)  # NaN fails both tests
    elif mode == 1:
        for i in range(depth.shape[0]):
            x = minus_half + half * np.sqrt(one + eight * (depth[i] - a) / bin_size)
            out[i] = np.int32(x if (x >= 0) & (x <= top) else top)
    elif mode == 2:
        for i in range(depth.shape[0]):
            x = top * (_log1(one + depth[i], single) - shift) / span
            out[i] = np.int32(x if (x >= 0) & (x <= top) else top)
    else:
        for i in range(depth.shape[0]):
            x = top * (depth[i] - shift) / span
            out[i] = np.int32(x if (x >= 0) & (x <= top) else top)


@kernel(inline="always")
def _log1(y, single):
    """log(y) in y's dtype; float32 is taken in float64 and rounded once (correctly rounded)."""
    if single:
        return np.float32(np.log(np.float64(y)))
    return np.log(y)
