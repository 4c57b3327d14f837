"""Queues of (time, value) rows in a ring buffer: a dead time and a sliding-window extreme.

The ring is a float array of rows ``(t, value)`` and a :data:`RING_HEADER` record: ``first`` (the
oldest row) and ``count`` (rows in use); row ``i`` of the queue is ``q[(first + i) % len(q)]``.
Both queues need room for one more row before they are pushed; :func:`ring_full` tells a part
to grow its ring (:func:`ring_grown`, in Python) before the next step.

* :func:`dead_time_push_read` -- a pure dead time with zero-order hold: the input of each step
  is queued at the step's start time; reading at ``t_read`` takes the newest input queued at or
  before ``t_read`` (older rows are dropped);
* :func:`window_push` -- the maximum (``sign = +1``) or minimum (``sign = -1``) over a sliding
  time window, with a monotonic queue (each row is pushed and dropped once).
"""

from __future__ import annotations

import numpy as np

from bench._jit import njit

RING_HEADER = np.dtype([("first", np.int64), ("count", np.int64)])


def new_ring(rows: int) -> tuple[np.ndarray, object]:
    """An empty ring of ``rows`` rows (t, value) and its header record."""
    return np.zeros((rows, 2)), np.zeros(1, RING_HEADER).view(np.recarray)[0]


@njit(cache=True, inline="always")
def ring_full(q: np.ndarray, hdr) -> bool:
    return hdr.count >= q.shape[0]


def ring_grown(q: np.ndarray, hdr) -> np.ndarray:
    """A ring twice the size holding the same queue from row 0 (``hdr`` updated)."""
    n = q.shape[0]
    idx = (hdr.first + np.arange(hdr.count)) % n
    new = np.zeros((2 * n, 2))
    new[: hdr.count] = q[idx]
    hdr.first = 0
    return new


@njit(cache=True, inline="always")
def dead_time_push_read(q: np.ndarray, hdr, held: float, t_s: float, value: float, t_read: float) -> float:
    """Queue ``value`` at ``t_s``, then return the input in force at ``t_read``: the newest queued
    at or before it, else ``held`` (the value in force before the queue's oldest row)."""
    n = q.shape[0]
    i = (hdr.first + hdr.count) % n
    q[i, 0] = t_s
    q[i, 1] = value
    hdr.count += 1
    while hdr.count > 0 and q[hdr.first, 0] <= t_read:
        held = q[hdr.first, 1]
        hdr.first = (hdr.first + 1) % n
        hdr.count -= 1
    return held


@njit(cache=True, inline="always")
def window_push(q: np.ndarray, hdr, sign: float, t_s: float, v: float, window_s: float) -> float:
    """Sliding-window maximum (``sign`` = +1) or minimum (-1) over ``(t_s - window_s, t_s]``."""
    n = q.shape[0]
    while hdr.count > 0 and sign * q[(hdr.first + hdr.count - 1) % n, 1] <= sign * v:
        hdr.count -= 1
    i = (hdr.first + hdr.count) % n
    q[i, 0] = t_s
    q[i, 1] = v
    hdr.count += 1
    while q[hdr.first, 0] < t_s - window_s:
        hdr.first = (hdr.first + 1) % n
        hdr.count -= 1
    return q[hdr.first, 1]
