"""Downsampling for plots that keeps what a reader looks for: the peaks.

* :func:`minmax` keeps, in each of ``n_buckets`` equal index buckets, the sample with the
  smallest and the one with the largest value (in time order), so every local extreme wider
  than a bucket survives and the global minimum and maximum always do.
* :func:`lttb` is Largest-Triangle-Three-Buckets (Steinarsson, "Downsampling Time Series for
  Visual Representation", MSc thesis, University of Iceland, 2013): one sample per bucket, the one
  that makes the largest triangle with the previous pick and the next bucket's mean.

NaN samples (holes, left-out values) are kept as NaN breaks where they fall in a bucket with
no finite value.
"""

from __future__ import annotations

import numpy as np


def minmax_indices(v: np.ndarray, max_points: int) -> np.ndarray:
    """The row indices :func:`minmax` keeps of ``v`` (all rows when there are ``max_points`` or fewer)."""
    n = len(v)
    if n <= max_points or max_points < 4:
        return np.arange(n)
    nb = max_points // 2
    edges = np.linspace(0, n, nb + 1).astype(np.int64)[:-1]  # each bucket's first row (none is empty: nb < n)
    vv = np.where(np.isfinite(v), v, np.nan)
    bucket = np.repeat(np.arange(nb), np.diff(np.r_[edges, n]))
    keep = [np.r_[0, n - 1]]
    with np.errstate(invalid="ignore"):
        for lo_hi in (np.fmin.reduceat(vv, edges), np.fmax.reduceat(vv, edges)):
            hit = np.flatnonzero(vv == lo_hi[bucket])  # the first hit of a bucket is its nanargmin / nanargmax
            keep.append(hit[np.unique(bucket[hit], return_index=True)[1]])
        keep.append(edges[np.isnan(np.fmin.reduceat(vv, edges))])  # a bucket with no finite value: a NaN break
    return np.unique(np.concatenate(keep))


def minmax(t: np.ndarray, v: np.ndarray, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """At most ``max_points`` samples of (t, v): the min and max of each bucket, first and last kept."""
    if len(t) <= max_points or max_points < 4:
        return t, v
    idx = minmax_indices(v, max_points)
    return t[idx], v[idx]


def lttb(t: np.ndarray, v: np.ndarray, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """At most ``max_points`` samples of (t, v) by LTTB (first and last kept; NaN taken as 0 in the areas)."""
    n = len(t)
    if n <= max_points or max_points < 3:
        return t, v
    y = np.nan_to_num(v, nan=0.0)
    edges = np.linspace(1, n - 1, max_points - 1).astype(np.int64)
    out = np.empty(max_points, dtype=np.int64)
    out[0], out[-1] = 0, n - 1
    a = 0
    for k in range(max_points - 2):
        lo, hi = edges[k], edges[k + 1]
        nlo, nhi = edges[k + 1], edges[k + 2] if k + 2 < len(edges) else n
        cx, cy = t[nlo:nhi].mean(), y[nlo:nhi].mean()
        area = np.abs((t[a] - cx) * (y[lo:hi] - y[a]) - (t[a] - t[lo:hi]) * (cy - y[a]))
        a = lo + int(np.argmax(area))
        out[k + 1] = a
    return t[out], v[out]
