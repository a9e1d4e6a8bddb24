"""numba kernel of the store's writer: float32 -> float16 bits (numpy cannot cast to float16 in numba).

numpy's own cast to float16 is a scalar loop here (~3 ns a value: 100 µs for one 6x57x100 depth
map, as much as the map's compression); this kernel gives the same bits ~10x faster.
"""

from __future__ import annotations

import numpy as np

from .jit import kernel

__all__ = ["float16_bits_kernel"]


@kernel()
def float16_bits_kernel(bits32, out):
    """``out[i]`` = the IEEE half-precision bits of the float32 whose bits are ``bits32[i]``.

    Round to nearest, ties to even; overflow gives a signed infinity, underflow a subnormal or a
    signed zero; a NaN stays a NaN (its top payload bits kept), as numpy's
    ``npy_floatbits_to_halfbits``.

    Parameters
    ----------
    bits32 : ndarray (P,) uint32
        ``values.view(np.uint32)`` of float32 values.
    out : ndarray (P,) uint16
        Written: ``out.view(np.float16)`` equals ``values.astype(np.float16)``.
    """
    for i in range(bits32.size):
        f = np.int64(bits32[i])
        if f == 0:  # most cells of a depth map (background)
            out[i] = 0
            continue
        sign = (f & 0x80000000) >> 16
        f_exp = f & 0x7F800000
        if f_exp >= 0x47800000:  # overflow, infinity or NaN
            f_sig = f & 0x007FFFFF
            if f_exp == 0x7F800000 and f_sig != 0:
                h = 0x7C00 + (f_sig >> 13)
                if h == 0x7C00:
                    h += 1
                out[i] = sign + h
            else:
                out[i] = sign + 0x7C00
        elif f_exp <= 0x38000000:  # a subnormal half or a signed zero
            if f_exp < 0x33000000:
                out[i] = sign
            else:
                e = f_exp >> 23
                f_sig = (0x00800000 + (f & 0x007FFFFF)) >> (113 - e)
                if (f_sig & 0x00003FFF) != 0x00001000 or (f & 0x000007FF) != 0:
                    f_sig += 0x00001000
                out[i] = sign + (f_sig >> 13)
        else:
            h_exp = (f_exp - 0x38000000) >> 13
            f_sig = f & 0x007FFFFF
            if (f_sig & 0x00003FFF) != 0x00001000:
                f_sig += 0x00001000
            out[i] = sign + h_exp + (f_sig >> 13)
