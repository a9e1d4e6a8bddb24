"""The writer's float32 -> float16 conversion (a kernel: numpy's cast is a slow scalar loop) gives numpy's bits."""

from __future__ import annotations

import numpy as np

from depthlabels._kernels.halffloat import float16_bits_kernel
from depthlabels.store._writer import _as_float16


def _bits(values: np.ndarray) -> np.ndarray:
    out = np.empty(values.size, np.uint16)
    float16_bits_kernel(np.ascontiguousarray(values, dtype=np.float32).view(np.uint32), out)
    return out


def test_every_kind_of_float32_converts_as_numpy_does():
    rng = np.random.default_rng(0)
    random_bits = rng.integers(0, 2**32, 2_000_000, dtype=np.uint64).astype(np.uint32)
    # dense around the half range: subnormal halves, the normal range, the overflow to infinity
    edges = np.arange(0x33000000 - 4096, 0x47800000 + 4096, 997, dtype=np.uint64).astype(np.uint32)
    values = np.concatenate([random_bits, edges, edges | np.uint32(0x80000000)]).view(np.float32)
    special = np.array([0.0, -0.0, 65504.0, 65519.99, 65520.0, 1e9, -1e9, np.inf, -np.inf, 2.0**-14, 2.0**-24,
                        2.0**-25, 2.0**-25 * 1.0001, 6.1e-5, 1.00048828125, 1.000732421875, 60.0], np.float32)
    with np.errstate(over="ignore"):
        for batch in (values, special, special[1:2], np.r_[special[-1:], special[-1:]]):
            ref = batch.astype(np.float16).view(np.uint16)
            nan = np.isnan(batch)
            got = _bits(batch)
            np.testing.assert_array_equal(got[~nan], ref[~nan])
            assert np.isnan(got[nan].view(np.float16)).all()


def test_writer_conversion_of_a_depth_map_is_astype():
    rng = np.random.default_rng(1)
    depth = np.where(rng.random((6, 57, 100)) < 0.3, rng.uniform(1, 61.2, (6, 57, 100)), 0).astype(np.float32)
    got = _as_float16(depth)
    assert got.dtype == np.float16 and got.shape == depth.shape
    np.testing.assert_array_equal(got.view(np.uint16), depth.astype(np.float16).view(np.uint16))
    strided = depth[:, ::2]  # not contiguous
    np.testing.assert_array_equal(_as_float16(strided).view(np.uint16), strided.astype(np.float16).view(np.uint16))
    assert _as_float16(depth.astype(np.float64)).dtype == np.float16
