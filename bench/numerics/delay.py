"""Variable transport delays as plug flow on a monotone coordinate (thesis eq. 5.16-5.18).

A parcel keeps its properties until it arrives. The delay is expressed on a *coordinate* that
only grows, not on time: crank angle for the engine-cycle delay (a charge leaves the cylinder
4 pi rad after it was inducted, eq. 5.16), cumulative exhaust volume for plug flow in a pipe
(the gas at the end of a pipe of volume V entered when the cumulative volume was V less than
now, eq. 5.17; at constant flow t = V rho / m_dot, eq. 5.18), time for a sample line drawn at
constant flow. With varying flow this is exact, which a fixed delay is not.

Storage: a ring of ``coords`` (one float per row) beside the rows' values (a 2-D float array, or
a structured array of records such as the exhaust gas), and a :data:`DELAY_HEADER` record (``head``:
the newest row, ``count``: the rows in use). A row is started only when the coordinate has moved
``min_step`` beyond the row before the newest; until then the newest (live) row is overwritten, so
the ring covers a fixed stretch of coordinate whatever the flow, and nothing moves when the flow
stops. Readers interpolate linearly between the two rows around the asked coordinate and hold
the newest/oldest row outside the stored stretch.

Use: ``i = delay_push(coords, hdr, coord, min_step)`` then write row ``i``'s values;
``where = delay_locate(coords, hdr, coord)`` then :func:`delay_lerp` (float rows) or the
values' own interpolation (``bench.gas.gas_lerp``).
"""

from __future__ import annotations

import math

import numpy as np

from bench._jit import njit

DELAY_HEADER = np.dtype([("head", np.int64), ("count", np.int64)])


def new_header():
    """A fresh (empty) delay-line header record."""
    return np.zeros(1, DELAY_HEADER).view(np.recarray)[0]


@njit(cache=True, inline="always")
def delay_push(coords: np.ndarray, hdr, coord: float, min_step: float) -> int:
    """Append a parcel at ``coord``; returns the row its values go to. The newest row is a live
    row: it is overwritten until it lies ``min_step`` beyond the row before it."""
    n = coords.shape[0]
    head = hdr.head
    count = hdr.count
    prev = head - 1 if head > 0 else n - 1
    if not (count >= 2 and coord - coords[prev] < min_step):
        head = head + 1 if head + 1 < n else 0
        if count < n:
            count += 1
    hdr.head = head
    hdr.count = count
    coords[head] = coord
    return head


@njit(cache=True, inline="always")
def delay_locate(coords: np.ndarray, hdr, coord: float):
    """Where ``coord`` lies: rows ``a``, ``b`` and weight ``w`` with the values
    ``v[a] + w (v[b] - v[a])``, or just ``v[a]`` when ``inside`` is false (the newest or the oldest
    row, outside the stored stretch); ``a = -1`` for an empty line.

    The coordinates never decrease, so the pair of rows around ``coord`` is unique. The search
    starts where the spacing of the newest rows puts ``coord`` (exact in steady flow), widens the
    bracket in doubling steps and bisects it."""
    n = coords.shape[0]
    head = hdr.head
    count = hdr.count
    if count == 0:
        return -1, -1, 0.0, False
    if coord >= coords[head]:
        return head, head, 0.0, False
    oldest = head - count + 1
    if oldest < 0:
        oldest += n
    if coord <= coords[oldest]:
        return oldest, oldest, 0.0, False
    # logical rows 0 (oldest) .. count-1 (newest), ring row oldest + i (mod n);
    # bracket lo < hi with coord(lo) <= coord < coord(hi)
    lo = 0
    hi = count - 1
    k = min(count - 1, 8)  # newest rows that set the spacing
    ref = head - k if head >= k else head - k + n
    span = coords[head] - coords[ref]
    back = (coords[head] - coord) / span * k if span > 0.0 else -1.0  # rows back from the newest
    if 0.0 <= back < count - 1:  # (false for NaN)
        g = count - 1 - int(back)  # coord(g - 1) <= coord < coord(g) if the spacing holds
        i = oldest + g
        if i >= n:
            i -= n
        if coords[i] > coord:  # hi = g: step down for lo
            hi = g
            step = 1
            while g - step > lo:
                i = oldest + g - step
                if i >= n:
                    i -= n
                if coords[i] <= coord:
                    lo = g - step
                    break
                hi = g - step
                step *= 2
        else:  # lo = g: step up for hi
            lo = g
            step = 1
            while g + step < hi:
                i = oldest + g + step
                if i >= n:
                    i -= n
                if coords[i] > coord:
                    hi = g + step
                    break
                lo = g + step
                step *= 2
    while hi - lo > 1:
        mid = (lo + hi) // 2
        i = oldest + mid
        if i >= n:
            i -= n
        if coords[i] <= coord:
            lo = mid
        else:
            hi = mid
    a = oldest + lo
    if a >= n:
        a -= n
    b = oldest + hi
    if b >= n:
        b -= n
    c0 = coords[a]
    c1 = coords[b]
    w = 0.0 if c1 <= c0 else (coord - c0) / (c1 - c0)
    return a, b, w, True


@njit(cache=True, inline="always")
def delay_lerp(values: np.ndarray, where, out: np.ndarray) -> None:
    """The float row at a :func:`delay_locate` result into ``out`` (NaN for an empty line)."""
    a, b, w, inside = where
    for j in range(out.shape[0]):
        if a < 0:
            out[j] = np.nan
        elif inside:
            out[j] = values[a, j] + w * (values[b, j] - values[a, j])
        else:
            out[j] = values[a, j]


@njit(cache=True, inline="always")
def delay_lerp1(values: np.ndarray, where) -> float:
    """:func:`delay_lerp` for a line of one value per row (``values`` 1-D)."""
    a, b, w, inside = where
    if a < 0:
        return math.nan
    if inside:
        return values[a] + w * (values[b] - values[a])
    return values[a]


@njit(cache=True)
def delay_fill(coords: np.ndarray, hdr, coord: float, span: float) -> None:
    """A steady history over ``[coord - span, coord]`` in rows 0 and 1: the caller writes the same
    values into both rows."""
    hdr.head = 1
    hdr.count = 2
    coords[0] = coord - span
    coords[1] = coord
    for i in range(2, coords.shape[0]):
        coords[i] = np.nan


class DelayLine:
    """A delay line of ``width`` float values per parcel, for Python callers and float rows.

    ``span`` is the largest delay that will be asked for, in coordinate units (rad, m3, s);
    ``resolution`` the number of rows that span is stored in (the ring holds twice that)."""

    def __init__(self, width: int, span: float, resolution: int = 2000) -> None:
        if width < 1:
            raise ValueError(f"width must be >= 1, got {width}")
        if not span > 0:
            raise ValueError(f"span must be > 0, got {span}")
        self.width = width
        self.span = float(span)
        self.min_step = self.span / resolution
        n = 2 * resolution + 16
        self.coords = np.zeros(n)
        self.values = np.zeros((n, width))
        self.header = new_header()
        self._out = np.zeros(width)

    def fill(self, coord: float, values) -> None:
        """Steady history at ``values`` over 1.5 spans before ``coord``."""
        delay_fill(self.coords, self.header, float(coord), self.span * 1.5)
        self.values[0] = self.values[1] = np.asarray(values, dtype=float)

    def push(self, coord: float, values) -> None:
        i = delay_push(self.coords, self.header, float(coord), self.min_step)
        self.values[i] = np.asarray(values, dtype=float)

    def read(self, coord: float) -> np.ndarray:
        delay_lerp(self.values, delay_locate(self.coords, self.header, float(coord)), self._out)
        return self._out.copy()
