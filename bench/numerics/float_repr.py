"""Python's ``repr(float)`` in compiled code: the shortest round-trip decimal of a float64.

:func:`format_rows` writes a table of floats as CSV text, every cell exactly as
``repr(float(x))`` would write it (a NaN cell empty), into a byte buffer, without the GIL:
the DAQ's CSV writer formats its rows on the sink thread while the physics runs on the
other core. ``repr`` itself costs ~0.4 us a number on the bench's reference machine, which
caps a 1 kHz CSV at ~60x real time; this is several times faster and runs in parallel.

The digits come from Ryu (Ulf Adams, "Ryu: fast float-to-string conversion", PLDI 2018): the
shortest digit string that reads back as the same float64, the nearest one to the exact value
when several are as short, which is what CPython's ``repr`` (David Gay's dtoa, mode 0) gives.
The layout follows CPython's ``format_float_short`` in ``'r'`` mode: positional notation for a
decimal point position ``decpt`` (value = 0.DIGITS x 10**decpt) in -3 .. 16, with ``.0`` added to
whole numbers, else ``d.ddde+XX`` (at least two exponent digits); ``-0.0``, ``inf``, ``-inf``.
``tests/test_float_repr.py`` checks it against ``repr`` on millions of floats.
"""

from __future__ import annotations

import numpy as np

from bench._jit import JIT, njit

__all__ = ["COMPILED", "MAX_CELL_BYTES", "format_rows", "shortest"]

COMPILED = JIT  # False with BENCH_NO_JIT=1: callers use repr() instead (the same text, in Python)
MAX_CELL_BYTES = 25  # "-2.2250738585072014e-308" is 24 characters, plus the separator

_POW5_INV_BITCOUNT = 125
_POW5_BITCOUNT = 125
_POW5_INV_TABLE_SIZE = 342
_POW5_TABLE_SIZE = 326
_M64 = (1 << 64) - 1


def _tables() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ryu's 128-bit tables, from exact integers: floor(2**(len(5**i) - 1 + 125) / 5**i) + 1
    and 5**i scaled to 125 bits, each as (low, high) 64-bit halves."""
    inv_lo, inv_hi, pos_lo, pos_hi = [], [], [], []
    for i in range(_POW5_INV_TABLE_SIZE):
        p = 5**i
        inv = (1 << (p.bit_length() - 1 + _POW5_INV_BITCOUNT)) // p + 1
        inv_lo.append(inv & _M64)
        inv_hi.append(inv >> 64)
    for i in range(_POW5_TABLE_SIZE):
        p = 5**i
        shift = p.bit_length() - _POW5_BITCOUNT
        v = p >> shift if shift >= 0 else p << -shift
        pos_lo.append(v & _M64)
        pos_hi.append(v >> 64)
    as_u64 = lambda xs: np.array(xs, dtype=np.uint64)  # noqa: E731
    return as_u64(inv_lo), as_u64(inv_hi), as_u64(pos_lo), as_u64(pos_hi)


POW5_INV_LO, POW5_INV_HI, POW5_LO, POW5_HI = _tables()

_U32 = np.uint64(0xFFFFFFFF)
_U0 = np.uint64(0)
_U1 = np.uint64(1)
_U2 = np.uint64(2)
_U4 = np.uint64(4)
_U5 = np.uint64(5)
_U10 = np.uint64(10)
_U32S = np.uint64(32)
_U64S = np.uint64(64)
_MANT_MASK = np.uint64((1 << 52) - 1)
_HIDDEN = np.uint64(1 << 52)
_SIGN = np.uint64(1 << 63)


@njit(cache=True)
def _umul128_hi_lo(a, b):
    """(low, high) 64-bit halves of the 128-bit product of two uint64."""
    a_lo = a & _U32
    a_hi = a >> _U32S
    b_lo = b & _U32
    b_hi = b >> _U32S
    b00 = a_lo * b_lo
    b01 = a_lo * b_hi
    b10 = a_hi * b_lo
    b11 = a_hi * b_hi
    mid1 = b10 + (b00 >> _U32S)
    mid2 = b01 + (mid1 & _U32)
    hi = b11 + (mid1 >> _U32S) + (mid2 >> _U32S)
    lo = (mid2 << _U32S) | (b00 & _U32)
    return lo, hi


@njit(cache=True)
def _mul_shift64(m, mul_lo, mul_hi, j):
    """(m * mul) >> j for a 128-bit mul and 64 < j < 128, as Ryu's mulShift64."""
    b0_lo, b0_hi = _umul128_hi_lo(m, mul_lo)
    b2_lo, b2_hi = _umul128_hi_lo(m, mul_hi)
    s = b0_hi + b2_lo
    if s < b0_hi:
        b2_hi += _U1
    d = np.uint64(j - 64)
    return (b2_hi << (_U64S - d)) | (s >> d)


@njit(cache=True)
def _pow5_factor(v):
    n = 0
    while v % _U5 == _U0:
        v = v // _U5
        n += 1
    return n


@njit(cache=True)
def _pow5bits(e):
    return ((e * 1217359) >> 19) + 1


@njit(cache=True)
def shortest(bits):
    """Ryu's d2d for a finite, non-zero float64 given as its uint64 bits: (digits, exponent),
    value = digits * 10**exponent with the fewest digits that read back as the same float."""
    mant = bits & _MANT_MASK
    ieee_exp = int((bits >> np.uint64(52)) & np.uint64(0x7FF))
    if ieee_exp == 0:
        e2 = 1 - 1023 - 52 - 2
        m2 = mant
    else:
        e2 = ieee_exp - 1023 - 52 - 2
        m2 = _HIDDEN | mant
    even = (m2 & _U1) == _U0
    accept_bounds = even
    mv = _U4 * m2
    mm_shift = np.uint64(1) if (mant != _U0 or ieee_exp <= 1) else _U0
    vm_trailing = False
    vr_trailing = False
    if e2 >= 0:
        q = ((e2 * 78913) >> 18) - (1 if e2 > 3 else 0)  # log10(2**e2), one less above 3
        e10 = q
        k = _POW5_INV_BITCOUNT + _pow5bits(q) - 1
        i = -e2 + q + k
        lo, hi = POW5_INV_LO[q], POW5_INV_HI[q]
        vr = _mul_shift64(_U4 * m2, lo, hi, i)
        vp = _mul_shift64(_U4 * m2 + _U2, lo, hi, i)
        vm = _mul_shift64(_U4 * m2 - _U1 - mm_shift, lo, hi, i)
        if q <= 21:
            if mv % _U5 == _U0:
                vr_trailing = _pow5_factor(mv) >= q
            elif accept_bounds:
                vm_trailing = _pow5_factor(mv - _U1 - mm_shift) >= q
            else:
                if _pow5_factor(mv + _U2) >= q:
                    vp -= _U1
    else:
        q = (((-e2) * 732923) >> 20) - (1 if -e2 > 1 else 0)  # log10(5**-e2), one less above 1
        e10 = q + e2
        i = -e2 - q
        k = _pow5bits(i) - _POW5_BITCOUNT
        j = q - k
        lo, hi = POW5_LO[i], POW5_HI[i]
        vr = _mul_shift64(_U4 * m2, lo, hi, j)
        vp = _mul_shift64(_U4 * m2 + _U2, lo, hi, j)
        vm = _mul_shift64(_U4 * m2 - _U1 - mm_shift, lo, hi, j)
        if q <= 1:
            vr_trailing = True
            if accept_bounds:
                vm_trailing = mm_shift == _U1
            else:
                vp -= _U1
        elif q < 63:
            vr_trailing = (mv & ((_U1 << np.uint64(q)) - _U1)) == _U0
    removed = 0
    last = _U0
    if vm_trailing or vr_trailing:
        while vp // _U10 > vm // _U10:
            vm_trailing = vm_trailing and (vm % _U10 == _U0)
            vr_trailing = vr_trailing and (last == _U0)
            last = vr % _U10
            vr //= _U10
            vp //= _U10
            vm //= _U10
            removed += 1
        if vm_trailing:
            while vm % _U10 == _U0:
                vr_trailing = vr_trailing and (last == _U0)
                last = vr % _U10
                vr //= _U10
                vp //= _U10
                vm //= _U10
                removed += 1
        if vr_trailing and last == _U5 and vr % _U2 == _U0:
            last = np.uint64(4)  # an exact half: round to even
        up = (vr == vm and (not accept_bounds or not vm_trailing)) or last >= _U5
        out = vr + (_U1 if up else _U0)
    else:
        round_up = False
        u100 = np.uint64(100)
        if vp // u100 > vm // u100:
            round_up = vr % u100 >= np.uint64(50)
            vr //= u100
            vp //= u100
            vm //= u100
            removed += 2
        while vp // _U10 > vm // _U10:
            round_up = vr % _U10 >= _U5
            vr //= _U10
            vp //= _U10
            vm //= _U10
            removed += 1
        out = vr + (_U1 if (vr == vm or round_up) else _U0)
    return out, e10 + removed


@njit(cache=True)
def _put_float(bits, buf, pos, digits):
    """Write repr(x) of a non-NaN float, given as its uint64 bits, at buf[pos:]; returns the new position."""
    if bits & _SIGN:
        buf[pos] = 45  # '-'
        pos += 1
        bits = bits & ~_SIGN
    if bits == _U0:
        buf[pos] = 48
        buf[pos + 1] = 46
        buf[pos + 2] = 48  # 0.0
        return pos + 3
    if (bits >> np.uint64(52)) == np.uint64(0x7FF):  # inf (NaN never comes here)
        buf[pos] = 105
        buf[pos + 1] = 110
        buf[pos + 2] = 102
        return pos + 3
    d, e = shortest(bits)
    n = 0
    while d > _U0:  # digits, last first
        digits[n] = 48 + int(d % _U10)
        d //= _U10
        n += 1
    decpt = n + e  # value = 0.DIGITS x 10**decpt
    if -4 < decpt <= 16:
        if decpt <= 0:
            buf[pos] = 48
            buf[pos + 1] = 46
            pos += 2
            for _ in range(-decpt):
                buf[pos] = 48
                pos += 1
            for i in range(n - 1, -1, -1):
                buf[pos] = digits[i]
                pos += 1
        elif decpt >= n:
            for i in range(n - 1, -1, -1):
                buf[pos] = digits[i]
                pos += 1
            for _ in range(decpt - n):
                buf[pos] = 48
                pos += 1
            buf[pos] = 46
            buf[pos + 1] = 48  # .0
            pos += 2
        else:
            for i in range(n - 1, n - 1 - decpt, -1):
                buf[pos] = digits[i]
                pos += 1
            buf[pos] = 46
            pos += 1
            for i in range(n - 1 - decpt, -1, -1):
                buf[pos] = digits[i]
                pos += 1
        return pos
    buf[pos] = digits[n - 1]
    pos += 1
    if n > 1:
        buf[pos] = 46
        pos += 1
        for i in range(n - 2, -1, -1):
            buf[pos] = digits[i]
            pos += 1
    x10 = decpt - 1
    buf[pos] = 101  # e
    buf[pos + 1] = 45 if x10 < 0 else 43
    pos += 2
    if x10 < 0:
        x10 = -x10
    if x10 >= 100:
        buf[pos] = 48 + x10 // 100
        pos += 1
    buf[pos] = 48 + (x10 // 10) % 10
    buf[pos + 1] = 48 + x10 % 10
    return pos + 2


@njit(cache=True, nogil=True)
def format_rows(bits, buf):
    """CSV lines of a 2-D float64 table, given as its uint64 view (``table.view(np.uint64)``),
    into ``buf`` (uint8, at least rows x cols x MAX_CELL_BYTES long): cells as repr(), NaN
    empty, ',' between, '\\n' after each row. Returns the number of bytes written."""
    digits = np.empty(20, np.uint8)
    pos = 0
    rows, cols = bits.shape
    nan_exp = np.uint64(0x7FF0000000000000)
    for r in range(rows):
        for c in range(cols):
            if c:
                buf[pos] = 44
                pos += 1
            b = bits[r, c]
            if (b & nan_exp) != nan_exp or (b & _MANT_MASK) == _U0:  # not a NaN
                pos = _put_float(b, buf, pos, digits)
        buf[pos] = 10
        pos += 1
    return pos
