"""Variable transport delays as plug flow (thesis eq. 5.16-5.18).

A parcel keeps its properties until it arrives. The delay is expressed on a
monotone *coordinate* instead of time: crank angle for the engine-cycle delay
(gas leaves the cylinder 4*pi rad after it was inducted, eq. 5.16) and cumulative
exhaust volume for the plug flow in a pipe (the gas at the end of a pipe of
volume V is the gas that entered when the cumulative volume was V less than now,
eq. 5.17). With constant flow this equals t = V rho / m_dot (eq. 5.18); with
varying flow it is exact, which a fixed delay is not.

Storage is a ring buffer of rows ``[coordinate, value_0, value_1, ...]``. A row is
pushed only when the coordinate has advanced by at least ``min_step`` since the
last push (otherwise the newest row is overwritten), so the buffer covers a
fixed stretch of coordinate whatever the flow; when the flow stops nothing
moves. The functions are plain loops over arrays (numba-compatible), wrapped by
:class:`PlugFlowDelay` for Python callers.
"""

from __future__ import annotations

import numpy as np

from bench._jit import njit

# header slots in the int state array
_HEAD = 0  # index of the newest row
_COUNT = 1  # rows in use


@njit(cache=True)
def delay_push(buf: np.ndarray, meta: np.ndarray, coord: float, values: np.ndarray, min_step: float) -> None:
    """Append a parcel at ``coord``. The newest row is a live row: it is overwritten
    until it lies ``min_step`` beyond the row before it, then a new row starts."""
    n = buf.shape[0]
    head = meta[_HEAD]
    count = meta[_COUNT]
    if count >= 2 and coord - buf[(head - 1) % n, 0] < min_step:
        pass  # overwrite the live row
    else:
        head = (head + 1) % n
        meta[_HEAD] = head
        if count < n:
            meta[_COUNT] = count + 1
    buf[head, 0] = coord
    for j in range(values.shape[0]):
        buf[head, j + 1] = values[j]


@njit(cache=True)
def delay_read(buf: np.ndarray, meta: np.ndarray, coord: float, out: np.ndarray) -> int:
    """Values at ``coord`` by linear interpolation between stored rows.

    Returns 0 when ``coord`` lies inside the stored history, -1 when it is older than
    the oldest row (the oldest row is returned), +1 when newer than the newest.
    """
    n = buf.shape[0]
    head = meta[_HEAD]
    count = meta[_COUNT]
    m = out.shape[0]
    if count == 0:
        for j in range(m):
            out[j] = np.nan
        return -1
    if coord >= buf[head, 0]:
        for j in range(m):
            out[j] = buf[head, j + 1]
        return 1 if coord > buf[head, 0] else 0
    oldest = (head - count + 1) % n
    if coord <= buf[oldest, 0]:
        for j in range(m):
            out[j] = buf[oldest, j + 1]
        return -1 if coord < buf[oldest, 0] else 0
    # binary search over logical indices 0 (oldest) .. count-1 (newest)
    lo = 0
    hi = count - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if buf[(oldest + mid) % n, 0] <= coord:
            lo = mid
        else:
            hi = mid
    a = (oldest + lo) % n
    b = (oldest + hi) % n
    c0 = buf[a, 0]
    c1 = buf[b, 0]
    w = 0.0 if c1 <= c0 else (coord - c0) / (c1 - c0)
    for j in range(m):
        out[j] = buf[a, j + 1] + w * (buf[b, j + 1] - buf[a, j + 1])
    return 0


@njit(cache=True)
def delay_fill(buf: np.ndarray, meta: np.ndarray, coord: float, span: float, values: np.ndarray) -> None:
    """Fill the history with a steady state: ``values`` everywhere over ``[coord - span, coord]``."""
    n = buf.shape[0]
    meta[_HEAD] = 1
    meta[_COUNT] = 2
    buf[0, 0] = coord - span
    buf[1, 0] = coord
    for j in range(values.shape[0]):
        buf[0, j + 1] = values[j]
        buf[1, j + 1] = values[j]
    for i in range(2, n):
        buf[i, 0] = np.nan


class PlugFlowDelay:
    """A plug-flow (coordinate) delay line carrying ``width`` values per parcel.

    ``span`` is the largest delay that will be asked for, in coordinate units
    (radians, m3); ``resolution`` the number of rows that span is stored in.
    """

    def __init__(self, width: int, span: float, resolution: int = 2000) -> None:
        if width < 1:
            raise ValueError(f"width must be >= 1, got {width}")
        if not span > 0:
            raise ValueError(f"span must be > 0, got {span}")
        self.width = width
        self.span = float(span)
        self.min_step = self.span / resolution
        self.buf = np.zeros((2 * resolution + 16, width + 1))
        self.meta = np.zeros(2, dtype=np.int64)
        self._out = np.zeros(width)

    def fill(self, coord: float, values) -> None:
        delay_fill(self.buf, self.meta, float(coord), self.span * 1.5, np.asarray(values, dtype=float))

    def push(self, coord: float, values) -> None:
        delay_push(self.buf, self.meta, float(coord), np.asarray(values, dtype=float), self.min_step)

    def read(self, coord: float) -> np.ndarray:
        delay_read(self.buf, self.meta, float(coord), self._out)
        return self._out.copy()
