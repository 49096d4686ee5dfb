"""The plain decimals of a MOTION block as floats, bit for bit as float() reads them:
the reader's fast path, without a Python loop per number.

BVH writers emit plain decimals ([-]ddd[.ddd]). Each one is converted from the 16 bytes
at its start with SWAR arithmetic (eight digit bytes to an integer in three multiplies,
as in simdjson's parse_eight_digits), vectorised over tokens: the mantissa is an
integer below 10^15 and the divisor an exact power of ten, so one IEEE division gives
the correctly rounded double, bit for bit what float() gives. Longer decimals go by
float() one by one; anything else (exponents, '+', 'nan') returns None and numpy's
loadtxt takes over (``bvh.block``). (numpy defines a shift by 64 or more as giving 0,
which the alignment shifts below rely on for empty digit runs.)
"""

import sys

import numpy as np

_U = np.uint64
_ONES = _U(0x0101010101010101)
_BIT4 = _U(0x1010101010101010)
_P10 = 10.0 ** np.arange(16)
_DEC_CHUNK = 1 << 17  # bytes per pass: the per-token temporaries stay in cache


def _eight_digits(v):
    """Integers of eight digit bytes per element (first digit in the low byte; bytes
    that are zero count as leading zeros)."""
    v = ((v & _U(0x0F0F0F0F0F0F0F0F)) * _U(2561)) >> _U(8)
    v = ((v & _U(0x00FF00FF00FF00FF)) * _U(6553601)) >> _U(16)
    return ((v & _U(0x0000FFFF0000FFFF)) * _U(42949672960001)) >> _U(32)


def _decimals16(lo, hi, length):
    """Values of tokens given their first 16 bytes (``lo``, ``hi`` little-endian words)
    and lengths; bytes are known to be digits, '.', or a leading '-'. Returns the
    values, the 0/1 dot flags, and the indices of tokens outside the fast form (their
    values and flags are garbage: the caller converts them otherwise)."""
    neg = ((lo & _U(0xFF)) - _U(0x2E)) >> _U(63)  # first byte below '.': a '-'
    lo = lo + neg * _U(3)  # '-' becomes '0', a leading zero of the integer digits
    z = ~lo & _BIT4  # bit 4 is clear on '.' and on whitespace, set on digits
    a = ((((~z & (z - _U(1))) >> _U(4)) & _ONES) * _ONES) >> _U(56)  # bytes before '.'/end
    dot = (a - length) >> _U(63)  # 1 where byte a is a '.' inside the token
    b = length - a - dot  # digits after the dot
    n = a + b  # digits, with the sign's zero
    bad = np.flatnonzero((a > _U(7)) | (b > _U(8)) | (n <= neg))
    if len(bad):
        b[bad] = n[bad] = 1  # keep the arithmetic below in range
    a8 = a << _U(3)
    frac = ((lo >> a8) >> _U(8)) | (hi << (_U(56) - a8))  # the bytes after the dot
    p = _P10[b.view(np.int64)]
    if not n.size or n.max() <= 8:  # all digits fit one word: close the gap of the dot
        digits = (lo & ((_U(1) << a8) - _U(1))) | (frac << a8)
        v = _eight_digits(digits << (_U(64) - (n << _U(3)))).astype(np.float64)
    else:
        v = _eight_digits(lo << (_U(64) - a8)).astype(np.float64)
        v *= p
        v += _eight_digits(frac << (_U(64) - (b << _U(3)))).astype(np.float64)
    v /= p
    v.view(np.uint64)[...] |= neg << _U(63)  # -0.0 stays -0.0, as in float()
    return v, dot, bad


def decimal_tokens(data, start=0):
    """Floats of the whitespace-separated decimals in ``data[start:]`` (bytes or a memoryview) and each
    token's byte offset from ``start``, bit for bit as float() reads them.

    Tokens of the form ``[-]ddd[.ddd]`` go by SWAR; those it does not cover (more than
    7 characters before the dot, more than 8 digits after it) go by float(), one by
    one. Returns None when a byte is not whitespace or one
    of ``-.0123456789``, or a token is not a finite number (exponents, ``+``, ``nan``,
    ``1-2``, ``1.2.3``): then the caller's general path converts or reports."""
    if sys.byteorder != "little":  # the SWAR words below are read little-endian
        return None
    arr = np.frombuffer(data, np.uint8, offset=start)
    if len(arr) < 64:  # short input: pad a copy so 16-byte reads stay inside it
        data, start = arr.tobytes() + b" " * 64, 0
        arr = np.frombuffer(data, np.uint8)
    N = len(arr)
    if arr.max() > 57:  # above '9'
        return None
    # Bytes allowed: whitespace as bytes.split() knows it (\t\n\v\f\r and ' '), - . 0-9.
    u = np.uint8
    if ((arr - u(33) < u(12)) | (arr - u(14) < u(18)) | (arr < u(9)) | (arr == u(47))).any():
        return None
    solid = arr > 32
    if ((arr[1:] == 45) & solid[:-1]).any():
        return None  # a '-' inside a token
    window = np.ndarray((N - 15,), dtype="V16", buffer=data, offset=start, strides=(1,))
    tail = np.ndarray((33,), dtype="V16", buffer=arr[N - 32:].tobytes() + b" " * 16, strides=(1,))
    values, starts, dots = [], [], 0
    c0 = 0
    while c0 < N:
        c1 = min(c0 + _DEC_CHUNK, N)
        while c1 < N and solid[c1 - 1]:  # do not cut a token
            c1 += 1
        first = max(c0, 1)
        edges = np.flatnonzero(solid[first:c1] != solid[first - 1:c1 - 1]) + first
        if c0 == 0 and solid[0]:
            edges = np.insert(edges, 0, 0)
        if c1 == N and solid[N - 1]:
            edges = np.append(edges, N)
        s = edges[0::2]
        words = np.empty((len(s), 2), np.uint64)
        w16 = words.view("V16").reshape(len(s))
        k = int(np.searchsorted(s, N - 16, side="right"))  # tokens near the end read the tail copy
        w16[:k] = window[s[:k]]
        w16[k:] = tail[s[k:] - (N - 32)]
        length = (edges[1::2] - s).view(np.uint64)
        v, dot, bad = _decimals16(words[:, 0], words[:, 1], length)
        dots += int(dot.sum())
        if len(bad) > len(s) // 32:  # many long decimals: numpy converts the chunk
            try:
                v = np.array(arr[c0:c1].tobytes().split(), dtype=np.float64)
            except ValueError:
                return None
            if len(v) != len(s) or not np.isfinite(v).all():
                return None
            dots += np.count_nonzero(arr[c0:c1] == 46) - int(dot.sum())
        else:  # a few tokens outside the SWAR form (e.g. one value with 14 decimals)
            for i in bad.tolist():
                o = start + int(s[i])
                token = bytes(data[o:o + int(length[i])])  # (data may be a memoryview)
                try:
                    v[i] = float(token)
                except ValueError:
                    return None  # '-', '.', '-.': not a number
                if not np.isfinite(v[i]):
                    return None
                dots += token.count(b".") - int(dot[i])
        values.append(v)
        starts.append(s)
        c0 = c1
    if dots != np.count_nonzero(arr == 46):
        return None  # some token has a second '.'
    if not values:
        return np.zeros(0), np.zeros(0, np.intp)
    return np.concatenate(values), np.concatenate(starts)
