"""numba kernel of the store's writer: float32 -> float16 bits (numba has no float16 type).

numpy's own cast to float16 is a scalar loop here (~3 ns a value: 100 µs for one 6x57x100 depth
map, as much as the map's compression); this kernel gives the same bits several times faster:
a branch-free pass for zeros and values in the half-precision normal range (what depth maps
hold), and the exact scalar conversion of every value when any other value is present.
"""

from __future__ import annotations

import numpy as np

from .jit import kernel

__all__ = ["float16_bits_kernel"]


@kernel(inline="always")
def _normal_or_zero(bits32, out):
    """Half bits of zeros and of values in the normal range [2**-14, 65536) (round to nearest, ties to
    even; values that round past 65504 become infinity); True when another value is present."""
    odd = False
    for i in range(bits32.size):
        f = np.uint32(bits32[i])
        mag = f & np.uint32(0x7FFFFFFF)
        sign = (f >> np.uint32(16)) & np.uint32(0x8000)
        f_sig = f & np.uint32(0x007FFFFF)
        tie = (f_sig & np.uint32(0x00003FFF)) == np.uint32(0x00001000)  # ...0 1000...0: keep the even bit
        rounded = f_sig + (np.uint32(0) if tie else np.uint32(0x00001000))
        h_exp = ((mag & np.uint32(0x7F800000)) - np.uint32(0x38000000)) >> np.uint32(13)
        normal = (mag >= np.uint32(0x38800000)) & (mag < np.uint32(0x47800000))
        value = sign + h_exp + (rounded >> np.uint32(13))  # a carry out of the significand bumps the exponent
        out[i] = np.uint16(value if normal else sign)
        odd |= (not normal) & (mag != np.uint32(0))
    return odd


@kernel(inline="always")
def _exact(bits32, out):
    """numpy's ``npy_floatbits_to_halfbits`` for every value (subnormals, overflow, infinities, NaN)."""
    for i in range(bits32.size):
        f = np.int64(bits32[i])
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
    if _normal_or_zero(bits32, out):
        _exact(bits32, out)
