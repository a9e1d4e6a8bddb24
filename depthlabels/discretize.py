"""Depth discretization: LID / UD / SID bin indices, bin edges, bin centres and the inverse.

The forward map is CaDDN's ``bin_depths`` (``pcdet/utils/depth_utils.py`` in TRAILab/CaDDN,
copied unchanged into MonoDETR's ``ddn_loss.py``), evaluated in the input's float dtype with
every operation in the same order, so a float32 depth map gives the float32 indices that the
formula gives with IEEE-754 float32 arithmetic (see docs/raster.md for where PyTorch itself
deviates: its CPU ``sqrt``/``log`` are not always correctly rounded, and CUDA divides by a
Python scalar through its reciprocal).

With index ``x`` as a function of depth ``d`` (metres), ``a = depth_min``, ``b = depth_max``,
``n = num_bins``:

* ``ud``:  ``x = (d - a) / s``,  ``s = (b - a) / n``
* ``lid``: ``x = -0.5 + 0.5 * sqrt(1 + 8 * (d - a) / s)``,  ``s = 2 (b - a) / (n (n + 1))``
* ``sid``: ``x = n * (log(1 + d) - log(1 + a)) / (log(1 + b) - log(1 + a))``

Targets (``target=True``) send ``x < 0``, ``x > n`` and non-finite ``x`` to ``n`` (background)
and truncate the rest, so a depth of exactly ``depth_max`` is bin ``n`` too.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from ._kernels.constants import MODE_CODE
from .config import MODES
from .errors import ConfigError

__all__ = ["discretize", "bin_edges", "bin_centers", "bins_to_depth"]


def _parse_mode(mode: object) -> str:
    if not isinstance(mode, str) or mode.lower() not in MODES:  # any case: CaDDN writes them upper-case
        raise ConfigError(f"discretize: mode must be one of {MODES} (any case), got {mode!r}")
    return mode.lower()


def _parse_range(mode: str, depth_min: object, depth_max: object, num_bins: object) -> tuple[float, float, int]:
    for name, value in (("depth_min", depth_min), ("depth_max", depth_max)):
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
            raise ConfigError(f"discretize: {name} must be a finite number of metres, got {value!r}")
    if not depth_min < depth_max:
        raise ConfigError(f"discretize: expected depth_min < depth_max, got {depth_min!r} >= {depth_max!r}")
    if mode == "sid" and not depth_min > -1:
        raise ConfigError(f"discretize: mode 'sid' needs depth_min > -1 (it takes log(1 + d)), got {depth_min!r}")
    if isinstance(num_bins, bool) or not isinstance(num_bins, numbers.Integral) or num_bins < 1:
        raise ConfigError(f"discretize: num_bins must be a positive integer, got {num_bins!r}")
    return float(depth_min), float(depth_max), int(num_bins)


def _work_dtype(arr: np.ndarray) -> np.dtype:
    """float32 and float64 stay; float16 → float32; everything else → float64."""
    if arr.dtype == np.float32 or arr.dtype == np.float16:
        return np.dtype(np.float32)
    return np.dtype(np.float64)


def _target_dtype(num_bins: int, out_dtype: object) -> np.dtype:
    if out_dtype is None:
        return np.dtype(np.uint8 if num_bins <= 255 else np.int16)
    try:
        dtype = np.dtype(out_dtype)
    except TypeError as exc:
        raise ConfigError(f"discretize: out_dtype must be an integer dtype, got {out_dtype!r}") from exc
    if dtype.kind not in "iu" or np.iinfo(dtype).max < num_bins:
        raise ConfigError(
            f"discretize: out_dtype must be an integer dtype that holds num_bins={num_bins}, got {dtype}"
        )
    return dtype


def discretize(
    depth: np.ndarray,
    mode: str,
    depth_min: float,
    depth_max: float,
    num_bins: int,
    target: bool = True,
    out_dtype: object = None,
) -> np.ndarray:
    """Depth (m) → depth-bin index, CaDDN's ``bin_depths``.

    Parameters
    ----------
    depth : array_like of any shape, float
        Depth in metres (camera z). float32 input is computed in float32 throughout, float64
        (and integer) input in float64.
    mode : {"lid", "ud", "sid"}
        Case-insensitive ("LID" as in CaDDN works).
    depth_min, depth_max : float
        Depth range in metres; the foreground bins cover [depth_min, depth_max).
    num_bins : int
        Number of foreground bins; index ``num_bins`` is the background class.
    target : bool, default True
        True: integer class indices in [0, num_bins] (out of range, NaN and ±inf → num_bins).
        False: the continuous float index (NaN where the formula has no real value).
    out_dtype : integer dtype, optional
        Dtype of the targets; default uint8 when num_bins <= 255 else int16.

    Returns
    -------
    ndarray, same shape as ``depth``
        Targets in ``out_dtype``, or float indices in the working float dtype.

    Examples
    --------
    >>> import numpy as np
    >>> discretize(np.array([0.0, 1.0, 30.0, 61.2]), "lid", 1e-3, 61.2, 64)
    array([64,  7, 44, 64], dtype=uint8)
    """
    mode = _parse_mode(mode)
    a, b, n = _parse_range(mode, depth_min, depth_max, num_bins)
    arr = np.asarray(depth)
    work = _work_dtype(arr)
    flat = np.ascontiguousarray(arr, dtype=work).reshape(-1)
    consts = discretize_constants(mode, a, b, n, work)
    code, single = MODE_CODE[mode], work == np.float32
    if code == 2 and not single:
        # libm's and numpy's float64 log differ in the last bit now and then; torch agrees with numpy
        with np.errstate(invalid="ignore", divide="ignore"):
            flat, code = np.log(1 + flat), 3
    kernels = _load_kernels()
    if not target:
        index = np.empty(flat.shape, work)
        kernels.run(kernels.index_kernel, flat, code, consts, single, index)
        return index.reshape(arr.shape)
    out = np.empty(flat.shape, _target_dtype(n, out_dtype))
    kernels.run(kernels.target_kernel, flat, code, consts, single, out)
    return out.reshape(arr.shape)


def discretize_constants(mode: str, a: float, b: float, n: int, work: np.dtype) -> np.ndarray:
    """CaDDN's scalars, computed in Python floats as its code does, then cast to the working dtype.

    Layout: [depth_min, bin_size, 1, 8, 0.5, -0.5, log(1 + depth_min), num_bins, log range].
    (PyTorch casts a Python scalar to the tensor's dtype before the op; so does numpy.)
    """
    if mode == "ud":
        bin_size = (b - a) / n
    elif mode == "lid":
        bin_size = 2 * (b - a) / (n * (1 + n))
    else:
        bin_size = 1.0
    log_shift = math.log(1 + a) if mode == "sid" else 0.0
    log_range = (math.log(1 + b) - log_shift) if mode == "sid" else 1.0
    return np.array([a, bin_size, 1, 8, 0.5, -0.5, log_shift, n, log_range], dtype=work)


def _load_kernels():
    """The numba kernels, imported on first use (``import depthlabels`` imports this module)."""
    from ._kernels import discretize as kernels

    return kernels


def bins_to_depth(index: np.ndarray, mode: str, depth_min: float, depth_max: float, num_bins: int) -> np.ndarray:
    """Float bin index → depth (m): the inverse of ``discretize(..., target=False)``.

    Parameters
    ----------
    index : array_like, float or int
        Continuous bin index, meaningful in [0, num_bins] (``lid`` is a parabola below -0.5).
    mode, depth_min, depth_max, num_bins
        As for :func:`discretize`.

    Returns
    -------
    ndarray, same shape as ``index``
        Depth in metres, computed in float64; float32 for float32 input, else float64.
    """
    mode = _parse_mode(mode)
    a, b, n = _parse_range(mode, depth_min, depth_max, num_bins)
    arr = np.asarray(index)
    x = arr.astype(np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        if mode == "ud":
            depth = a + x * ((b - a) / n)
        elif mode == "lid":
            depth = a + (2 * (b - a) / (n * (1 + n))) * x * (x + 1) / 2
        else:
            depth = np.expm1(math.log1p(a) + x / n * (math.log1p(b) - math.log1p(a)))
    return np.asarray(depth, dtype=np.float32 if arr.dtype == np.float32 else np.float64)


def bin_edges(mode: str, depth_min: float, depth_max: float, num_bins: int) -> np.ndarray:
    """Depth (m) of the ``num_bins + 1`` bin edges: edge ``i`` is the depth at index ``i``.

    Returns
    -------
    ndarray of shape (num_bins + 1,) float64
        Increasing from ``depth_min`` to ``depth_max``; bin ``i`` is [edge i, edge i+1).

    Examples
    --------
    >>> bin_edges("ud", 0.0, 4.0, 4)
    array([0., 1., 2., 3., 4.])
    """
    mode = _parse_mode(mode)
    a, b, n = _parse_range(mode, depth_min, depth_max, num_bins)
    edges = bins_to_depth(np.arange(n + 1, dtype=np.float64), mode, a, b, n)
    edges[0], edges[-1] = a, b  # exact ends (the formulas reach them up to rounding)
    return edges


def bin_centers(mode: str, depth_min: float, depth_max: float, num_bins: int) -> np.ndarray:
    """Depth (m) at index ``i + 0.5`` of every bin: the centre in index space.

    Returns
    -------
    ndarray of shape (num_bins,) float64
        For ``lid`` / ``sid`` this is not the midpoint of the two edges in metres.
    """
    mode = _parse_mode(mode)
    a, b, n = _parse_range(mode, depth_min, depth_max, num_bins)
    return bins_to_depth(np.arange(n, dtype=np.float64) + 0.5, mode, a, b, n)
