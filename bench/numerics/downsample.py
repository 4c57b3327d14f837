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


def minmax(t: np.ndarray, v: np.ndarray, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """At most ``max_points`` samples of (t, v): the min and max of each bucket, first and last kept."""
    n = len(t)
    if n <= max_points or max_points < 4:
        return t, v
    nb = max_points // 2
    edges = np.linspace(0, n, nb + 1).astype(np.int64)
    idx = []
    vv = np.where(np.isfinite(v), v, np.nan)
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        seg = vv[a:b]
        if not np.isfinite(seg).any():
            idx.append(a)  # a NaN break
            continue
        i, j = a + int(np.nanargmin(seg)), a + int(np.nanargmax(seg))
        idx.extend((i, j) if i <= j else (j, i))
    idx = np.unique(np.r_[0, np.asarray(idx, dtype=np.int64), n - 1])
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
