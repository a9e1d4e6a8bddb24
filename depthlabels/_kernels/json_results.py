"""numba kernels of :mod:`depthlabels.eval._results_scan`: a results JSON file's bytes → arrays.

:func:`scan_results_kernel` reads the submission layout ``{"meta": {...}, "results": {token:
[box, ...], ...}}`` in one pass over the bytes, with no Python object per box. It accepts only
the plain form of that layout and says so (``status`` :data:`FALLBACK`) for anything else, for
the caller's general decoder to handle: a string with an escape or a control character, a box
key other than the nine known ones (or one twice), a missing box key, an array of another
length, a number that is not a JSON number, a ``num_pts`` that is not an int64, an unknown class
or attribute name, a box whose ``sample_token`` differs from the key it is listed under, any
top-level key other than ``meta`` / ``results`` (or one twice), or anything after the object.

Numbers are converted exactly (correctly rounded, as Python's ``float``): the Eisel-Lemire
algorithm (Lemire, "Number Parsing at a Gigabyte per Second", 2021) on up to 19 significant
digits, with 128-bit truncated powers of ten (:func:`powers_of_ten`). The rare numbers it
cannot decide (a product too close to a rounding boundary, more than 19 digits, an exponent
out of range) are listed as *fix-ups* (their byte spans) for the caller to convert with
``float``.
"""

from __future__ import annotations

import numpy as np

from .jit import kernel

__all__ = ["scan_results_kernel", "parse_number_kernel", "powers_of_ten", "POW10_MIN", "FIELDS", "OK",
           "FALLBACK", "FULL", "PAUSED"]

#: Status codes of :func:`scan_results_kernel`.
OK, FALLBACK, FULL, PAUSED = 0, 1, 2, 3

#: The box keys in code order: 0-3 the vectors, 4 the score, then the strings and ``num_pts``.
FIELDS = ("translation", "size", "rotation", "velocity", "detection_score", "sample_token", "detection_name",
          "attribute_name", "num_pts")

#: Smallest decimal exponent of :func:`powers_of_ten` (the table covers 10^-348 .. 10^347).
POW10_MIN = -348
_POW10_MAX = 347


def powers_of_ten() -> tuple[np.ndarray, np.ndarray]:
    """(hi, lo) uint64 arrays: the 128-bit mantissa of 10^q, q = -348..347, normalised so that bit
    127 is set; truncated for q >= 0, one above the truncation for q < 0 (as fast_float's table:
    the bound the algorithm's proof needs)."""
    hi, lo = [], []
    for q in range(POW10_MIN, _POW10_MAX + 1):
        if q >= 0:
            m = 5 ** q
            while m < 1 << 127:
                m <<= 1
            while m >= 1 << 128:
                m >>= 1
        else:
            power5 = 5 ** -q
            z = power5.bit_length()
            if (1 << (z - 1)) == power5:  # (never for 5^k, k > 0) z = ceil(log2(power5))
                z -= 1
            if q >= -27:
                m = (1 << (z + 127)) // power5 + 1
            else:
                m = (1 << (2 * z + 128)) // power5 + 1
                while m >= 1 << 128:
                    m >>= 1
        hi.append(m >> 64)
        lo.append(m & ((1 << 64) - 1))
    return np.array(hi, dtype=np.uint64), np.array(lo, dtype=np.uint64)




@kernel(inline="always")
def _mul64(a, b):
    """(hi, lo) of the 128-bit product of two uint64."""
    a_lo = a & np.uint64(0xFFFFFFFF)
    a_hi = a >> np.uint64(32)
    b_lo = b & np.uint64(0xFFFFFFFF)
    b_hi = b >> np.uint64(32)
    ll = a_lo * b_lo
    lh = a_lo * b_hi
    hl = a_hi * b_lo
    hh = a_hi * b_hi
    mid = (ll >> np.uint64(32)) + (lh & np.uint64(0xFFFFFFFF)) + (hl & np.uint64(0xFFFFFFFF))
    lo = (ll & np.uint64(0xFFFFFFFF)) | ((mid & np.uint64(0xFFFFFFFF)) << np.uint64(32))
    hi = hh + (lh >> np.uint64(32)) + (hl >> np.uint64(32)) + (mid >> np.uint64(32))
    return hi, lo


@kernel(inline="always")
def _leading_zeros(x):
    """Leading zero bits of a non-zero uint64."""
    n = 0
    if (x >> np.uint64(32)) == np.uint64(0):
        n += 32
        x = x << np.uint64(32)
    if (x >> np.uint64(48)) == np.uint64(0):
        n += 16
        x = x << np.uint64(16)
    if (x >> np.uint64(56)) == np.uint64(0):
        n += 8
        x = x << np.uint64(8)
    if (x >> np.uint64(60)) == np.uint64(0):
        n += 4
        x = x << np.uint64(4)
    if (x >> np.uint64(62)) == np.uint64(0):
        n += 2
        x = x << np.uint64(2)
    if (x >> np.uint64(63)) == np.uint64(0):
        n += 1
    return n


@kernel(inline="always")
def _eisel_lemire(man, exp10, negative, pow_hi, pow_lo):
    """(ok, bits): the float64 (as its bits) nearest to ``man * 10**exp10``; ok False when undecided."""
    sign = (np.uint64(1) << np.uint64(63)) if negative else np.uint64(0)
    if man == np.uint64(0):
        return True, sign
    if exp10 < -348 or exp10 > 347:
        return False, np.uint64(0)
    clz = _leading_zeros(man)
    man = man << np.uint64(clz)
    ret_exp2 = ((217706 * exp10) >> 16) + 64 + 1023 - clz
    x_hi, x_lo = _mul64(man, pow_hi[exp10 + 348])
    if (x_hi & np.uint64(0x1FF)) == np.uint64(0x1FF) and (x_lo + man) < man:
        y_hi, y_lo = _mul64(man, pow_lo[exp10 + 348])
        merged_hi = x_hi
        merged_lo = x_lo + y_hi
        if merged_lo < x_lo:
            merged_hi += np.uint64(1)
        if ((merged_hi & np.uint64(0x1FF)) == np.uint64(0x1FF) and merged_lo + np.uint64(1) == np.uint64(0)
                and (y_lo + man) < man):
            return False, np.uint64(0)
        x_hi = merged_hi
        x_lo = merged_lo
    msb = x_hi >> np.uint64(63)
    mantissa = x_hi >> (msb + np.uint64(9))
    ret_exp2 -= 1 - np.int64(msb)
    if x_lo == np.uint64(0) and (x_hi & np.uint64(0x1FF)) == np.uint64(0) and (mantissa & np.uint64(3)) == np.uint64(1):
        return False, np.uint64(0)  # exactly half-way: undecided here
    mantissa += mantissa & np.uint64(1)
    mantissa = mantissa >> np.uint64(1)
    if (mantissa >> np.uint64(53)) > np.uint64(0):
        mantissa = mantissa >> np.uint64(1)
        ret_exp2 += 1
    if ret_exp2 <= 0 or ret_exp2 >= 0x7FF:  # subnormal, or beyond float64: undecided here
        return False, np.uint64(0)
    bits = (np.uint64(ret_exp2) << np.uint64(52)) | (mantissa & np.uint64(0x000FFFFFFFFFFFFF))
    return True, bits | sign


@kernel(inline="always")
def _is_digit(c):
    return np.uint64(c) - np.uint64(48) <= np.uint64(9)  # (wraps below '0')


@kernel(inline="always")
def _number(buf, i, n, pow_hi, pow_lo):
    """Parse the JSON number at ``buf[i]``: (end, kind, bits, is_int, value).

    kind: 0 not a JSON number; 1 converted (``bits``, those of the float64); 2 a valid number the
    caller converts with ``float`` (a fix-up: more than 19 significant digits, or undecided).
    ``is_int``: an integer literal of at most 18 digits, of value ``value``.
    """
    negative = False
    if i < n and buf[i] == 45:  # -
        negative = True
        i += 1
    first = i
    if i >= n or not _is_digit(buf[i]):
        return i, 0, np.uint64(0), False, 0
    man = np.uint64(0)
    if buf[i] == 48:  # a leading 0 stands alone
        i += 1
    else:
        while i < n and _is_digit(buf[i]):
            man = man * np.uint64(10) + np.uint64(buf[i] - 48)
            i += 1
    n_int = i - first
    n_frac = 0
    if i < n and buf[i] == 46:  # .
        i += 1
        start = i
        while i < n and _is_digit(buf[i]):
            man = man * np.uint64(10) + np.uint64(buf[i] - 48)
            i += 1
        n_frac = i - start
        if n_frac == 0:
            return i, 0, np.uint64(0), False, 0
    exp10 = -n_frac
    is_int = n_frac == 0 and n_int <= 18
    if i < n and (buf[i] == 101 or buf[i] == 69):  # e E
        is_int = False
        i += 1
        exp_negative = False
        if i < n and (buf[i] == 43 or buf[i] == 45):
            exp_negative = buf[i] == 45
            i += 1
        if i >= n or not _is_digit(buf[i]):
            return i, 0, np.uint64(0), False, 0
        e = 0
        while i < n and _is_digit(buf[i]):
            if e < 100000:
                e = e * 10 + (buf[i] - 48)
            i += 1
        exp10 += -e if exp_negative else e
    value = -np.int64(man) if negative else np.int64(man)
    if n_int + n_frac > 19:  # man may have wrapped: count the significant digits
        k = first
        zeros = 0
        while k < i and (buf[k] == 48 or buf[k] == 46):
            if buf[k] == 48:
                zeros += 1
            k += 1
        if n_int + n_frac - zeros > 19:
            return i, 2, np.uint64(0), is_int, value
    ok, bits = _eisel_lemire(man, exp10, negative, pow_hi, pow_lo)
    if not ok:
        return i, 2, np.uint64(0), is_int, value
    return i, 1, bits, is_int, value


@kernel()
def parse_number_kernel(buf, pow_hi, pow_lo):
    """The number at the start of ``buf`` (for tests): (kind, bits, end, is_int, value), see :func:`_number`."""
    end, kind, bits, is_int, value = _number(buf, 0, buf.shape[0], pow_hi, pow_lo)
    return kind, bits, end, is_int, value


@kernel(inline="always")
def _space(buf, i, n):
    while i < n and (buf[i] == 32 or buf[i] == 10 or buf[i] == 13 or buf[i] == 9):
        i += 1
    return i


@kernel(inline="always")
def _plain_string(buf, i, n):
    """End (after the closing quote) of the string whose opening quote is at ``buf[i]``; -1 when it
    has an escape or a control character, or does not end."""
    i += 1
    while i < n:
        c = buf[i]
        if c == 34:
            return i + 1
        if c == 92 or c < 32:
            return -1
        i += 1
    return -1


@kernel(inline="always")
def _same_bytes(buf, a, b, length):
    for k in range(length):
        if buf[a + k] != buf[b + k]:
            return False
    return True


@kernel(inline="always")
def _name_code(buf, a, length, names, name_len):
    """Row of ``names`` (padded uint8 rows, ``name_len`` long) equal to ``buf[a:a + length]``; -1 none."""
    for r in range(names.shape[0]):
        if name_len[r] != length:
            continue
        same = True
        for k in range(length):
            if names[r, k] != buf[a + k]:
                same = False
                break
        if same:
            return r
    return -1


@kernel()
def _skip_value(buf, i, n):
    """End of the JSON value at ``buf[i]`` (an object, array, string or scalar), without checking it
    (the caller decodes the span); -1 when it does not end."""
    if i >= n:
        return -1
    c = buf[i]
    if c == 34:
        i += 1
        while i < n:
            if buf[i] == 92:
                i += 2
                continue
            if buf[i] == 34:
                return i + 1
            i += 1
        return -1
    if c == 123 or c == 91:
        depth = 0
        while i < n:
            c = buf[i]
            if c == 34:
                i += 1
                while i < n and buf[i] != 34:
                    if buf[i] == 92:
                        i += 1
                    i += 1
                if i >= n:
                    return -1
            elif c == 123 or c == 91:
                depth += 1
            elif c == 125 or c == 93:
                depth -= 1
                if depth == 0:
                    return i + 1
            i += 1
        return -1
    while i < n and not (buf[i] == 44 or buf[i] == 125 or buf[i] == 93 or buf[i] == 32 or buf[i] == 10
                         or buf[i] == 13 or buf[i] == 9):
        i += 1
    return i


@kernel(inline="always")
def _box(buf, i, n, key_start, key_length, b, keys, key_len, names, name_len, attrs, attr_len, pow_hi, pow_lo,
         translation, size, rotation, velocity, score, codes, num_pts, fixups, n_fix):
    """Read the box object at ``buf[i]`` into row ``b`` of the outputs: (status, end, n_fix)."""
    if i >= n or buf[i] != 123:
        return FALLBACK, i, n_fix
    i = _space(buf, i + 1, n)
    seen = 0
    num_pts[b] = -1
    while True:  # members
        if i >= n or buf[i] != 34:
            return FALLBACK, i, n_fix
        end = _plain_string(buf, i, n)
        if end < 0:
            return FALLBACK, i, n_fix
        field = _name_code(buf, i + 1, end - i - 2, keys, key_len)
        if field < 0 or (seen >> field) & 1:
            return FALLBACK, i, n_fix
        seen |= 1 << field
        i = _space(buf, end, n)
        if i >= n or buf[i] != 58:
            return FALLBACK, i, n_fix
        i = _space(buf, i + 1, n)
        if field <= 4:  # numbers: the vectors, then the score
            width = 3 if field <= 1 else 4 if field == 2 else 2 if field == 3 else 1
            if width > 1:
                if i >= n or buf[i] != 91:
                    return FALLBACK, i, n_fix
                i = _space(buf, i + 1, n)
            for k in range(width):
                if k > 0:
                    if i >= n or buf[i] != 44:
                        return FALLBACK, i, n_fix
                    i = _space(buf, i + 1, n)
                start = i
                i, kind, bits, is_int, value = _number(buf, i, n, pow_hi, pow_lo)
                if kind == 0:
                    return FALLBACK, i, n_fix
                if kind == 2:
                    if n_fix >= fixups.shape[0]:
                        return FULL, i, n_fix
                    fixups[n_fix, 0] = b
                    fixups[n_fix, 1] = field
                    fixups[n_fix, 2] = k
                    fixups[n_fix, 3] = start
                    fixups[n_fix, 4] = i
                    n_fix += 1
                if field == 0:
                    translation[b, k] = bits
                elif field == 1:
                    size[b, k] = bits
                elif field == 2:
                    rotation[b, k] = bits
                elif field == 3:
                    velocity[b, k] = bits
                else:
                    score[b] = bits
                i = _space(buf, i, n)
            if width > 1:
                if i >= n or buf[i] != 93:
                    return FALLBACK, i, n_fix
                i += 1
        elif field == 8:  # num_pts: an integer literal
            i, kind, bits, is_int, value = _number(buf, i, n, pow_hi, pow_lo)
            if kind == 0 or not is_int:
                return FALLBACK, i, n_fix
            num_pts[b] = value
        else:  # strings
            if i >= n or buf[i] != 34:
                return FALLBACK, i, n_fix
            end = _plain_string(buf, i, n)
            if end < 0:
                return FALLBACK, i, n_fix
            length = end - i - 2
            if field == 5:  # sample_token: the key it is listed under
                if length != key_length or not _same_bytes(buf, i + 1, key_start, length):
                    return FALLBACK, i, n_fix
            elif field == 6:
                code = _name_code(buf, i + 1, length, names, name_len)
                if code < 0:
                    return FALLBACK, i, n_fix
                codes[b, 0] = code
            else:
                code = _name_code(buf, i + 1, length, attrs, attr_len)
                if code < 0:
                    return FALLBACK, i, n_fix
                codes[b, 1] = code
            i = end
        i = _space(buf, i, n)
        if i < n and buf[i] == 44:
            i = _space(buf, i + 1, n)
            continue
        if i < n and buf[i] == 125:
            i += 1
            break
        return FALLBACK, i, n_fix
    if (seen & 0xFF) != 0xFF:  # a required key is missing
        return FALLBACK, i, n_fix
    return OK, i, n_fix


# the phases of the scan, kept in ``state[0]`` between calls
_START, _TOP_KEY, _SAMPLE_KEY, _AFTER_SAMPLE, _AFTER_VALUE = 0, 1, 2, 3, 4


@kernel()
def scan_results_kernel(buf, limit, state, keys, key_len, names, name_len, attrs, attr_len, pow_hi, pow_lo,
                        translation, size, rotation, velocity, score, codes, num_pts, sample_span, sample_count,
                        fixups):
    """Scan a results file into preallocated arrays, pausing at a sample boundary past ``limit``.

    Parameters
    ----------
    buf : ndarray of shape (L,), uint8
        The file's bytes.
    limit : int
        Byte offset after which the scan pauses (returns :data:`PAUSED`) at the end of a sample,
        so that the caller can release the pages read; call again with the same ``state``.
    state : ndarray of shape (8,), int64
        In / out, zeros on the first call: phase, position, samples, boxes, fix-ups, meta start,
        meta end, results seen.
    keys, names, attrs : ndarray of shape (K, W), uint8, with key_len, name_len, attr_len (K,) int64
        The box keys (:data:`FIELDS` order), class names and attribute names (``""`` first), padded.
    pow_hi, pow_lo : ndarray of shape (696,), uint64
        :func:`powers_of_ten`.
    translation, size, rotation, velocity : ndarray of shape (B, 3), (B, 3), (B, 4), (B, 2), uint64
        Out: the float64 bits of each box's vectors.
    score : ndarray of shape (B,), uint64
        Out: the float64 bits of each box's score.
    codes : ndarray of shape (B, 2), int64
        Out: class row in ``names``, attribute row in ``attrs`` (0: ``""``).
    num_pts : ndarray of shape (B,), int64
        Out: ``num_pts``, -1 when absent.
    sample_span : ndarray of shape (S, 2), int64
        Out: byte span of each sample key (inside the quotes).
    sample_count : ndarray of shape (S,), int64
        Out: boxes of each sample.
    fixups : ndarray of shape (F, 5), int64
        Out: (box, field, index, start, end) of each number to convert with ``float``.

    Returns
    -------
    int
        :data:`OK` (done; ``state`` holds the counts and the ``meta`` span), :data:`PAUSED`,
        :data:`FALLBACK` (not the plain layout) or :data:`FULL` (an output is too small).
    """
    n = buf.shape[0]
    phase, i = state[0], state[1]
    n_samples, n_boxes, n_fix = state[2], state[3], state[4]
    while True:
        if phase == _START:
            i = _space(buf, i, n)
            if i >= n or buf[i] != 123:
                return FALLBACK
            i = _space(buf, i + 1, n)
            phase = _TOP_KEY
        elif phase == _TOP_KEY:
            if i >= n or buf[i] != 34:
                return FALLBACK
            end = _plain_string(buf, i, n)
            if end < 0:
                return FALLBACK
            length = end - i - 2
            is_meta = length == 4 and buf[i + 1] == 109 and buf[i + 2] == 101 and buf[i + 3] == 116 \
                and buf[i + 4] == 97
            is_results = (length == 7 and buf[i + 1] == 114 and buf[i + 2] == 101 and buf[i + 3] == 115
                          and buf[i + 4] == 117 and buf[i + 5] == 108 and buf[i + 6] == 116 and buf[i + 7] == 115)
            i = _space(buf, end, n)
            if i >= n or buf[i] != 58:
                return FALLBACK
            i = _space(buf, i + 1, n)
            if is_meta:
                if state[6] > 0:
                    return FALLBACK  # twice
                state[5] = i
                i = _skip_value(buf, i, n)
                if i < 0:
                    return FALLBACK
                state[6] = i
                phase = _AFTER_VALUE
            elif is_results:
                if state[7]:
                    return FALLBACK  # twice
                state[7] = 1
                if i >= n or buf[i] != 123:
                    return FALLBACK
                i = _space(buf, i + 1, n)
                if i < n and buf[i] == 125:
                    i += 1
                    phase = _AFTER_VALUE
                else:
                    phase = _SAMPLE_KEY
            else:
                return FALLBACK
        elif phase == _SAMPLE_KEY:
            if i >= n or buf[i] != 34:
                return FALLBACK
            end = _plain_string(buf, i, n)
            if end < 0:
                return FALLBACK
            if n_samples >= sample_span.shape[0]:
                return FULL
            key_start = i + 1
            key_length = end - i - 2
            sample_span[n_samples, 0] = key_start
            sample_span[n_samples, 1] = key_start + key_length
            i = _space(buf, end, n)
            if i >= n or buf[i] != 58:
                return FALLBACK
            i = _space(buf, i + 1, n)
            if i >= n or buf[i] != 91:
                return FALLBACK
            i = _space(buf, i + 1, n)
            count = 0
            if i < n and buf[i] == 93:
                i += 1
            else:
                while True:  # boxes
                    if n_boxes >= num_pts.shape[0]:
                        return FULL
                    status, i, n_fix = _box(buf, i, n, key_start, key_length, n_boxes, keys, key_len, names,
                                            name_len, attrs, attr_len, pow_hi, pow_lo, translation, size, rotation,
                                            velocity, score, codes, num_pts, fixups, n_fix)
                    if status != OK:
                        return status
                    n_boxes += 1
                    count += 1
                    i = _space(buf, i, n)
                    if i < n and buf[i] == 44:
                        i = _space(buf, i + 1, n)
                        continue
                    if i < n and buf[i] == 93:
                        i += 1
                        break
                    return FALLBACK
            sample_count[n_samples] = count
            n_samples += 1
            phase = _AFTER_SAMPLE
            if i >= limit:
                state[0], state[1], state[2], state[3], state[4] = phase, i, n_samples, n_boxes, n_fix
                return PAUSED
        elif phase == _AFTER_SAMPLE:
            i = _space(buf, i, n)
            if i < n and buf[i] == 44:
                i = _space(buf, i + 1, n)
                phase = _SAMPLE_KEY
            elif i < n and buf[i] == 125:
                i += 1
                phase = _AFTER_VALUE
            else:
                return FALLBACK
        else:  # _AFTER_VALUE: a top-level member ended
            i = _space(buf, i, n)
            if i < n and buf[i] == 44:
                i = _space(buf, i + 1, n)
                phase = _TOP_KEY
            elif i < n and buf[i] == 125:
                i = _space(buf, i + 1, n)
                if i != n or state[6] <= 0 or not state[7]:
                    return FALLBACK  # something after the object, or no meta / results
                state[0], state[1], state[2], state[3], state[4] = phase, i, n_samples, n_boxes, n_fix
                return OK
            else:
                return FALLBACK
