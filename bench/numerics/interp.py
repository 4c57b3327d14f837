"""Table interpolation.

Two one-dimensional formulas are kept because the bench's results depend on their last bits:

* :func:`interp_np` is ``numpy.interp`` for one point, step for step (the slope form
  ``slope (x - xp[j]) + fp[j]`` with NumPy's edge cases): the throttle table and arbitrary
  waveforms, which Python code builds and reads with ``numpy.interp`` too;
* :func:`interp_w` is the weight form ``y[i] + w (y[i+1] - y[i])``, clamped at both ends: the
  engine's tables over speed.

:func:`grid_point` and :func:`grid_value` are the bilinear lookup on the engine's air map (an
evenly spaced first axis, any second axis): the weights are found once per point and used for
every table on the same grid.
"""

from __future__ import annotations

import math

import numpy as np

from bench._jit import njit


@njit(cache=True, inline="always")
def interp_np(x: float, xp: np.ndarray, fp: np.ndarray) -> float:
    """``float(numpy.interp(x, xp, fp))`` for one point (xp increasing), as NumPy computes it."""
    n = xp.shape[0]
    if n == 1:
        return fp[0]
    if math.isnan(x):
        return x
    if x > xp[n - 1]:
        return fp[n - 1]
    if x < xp[0]:
        return fp[0]
    if x == xp[n - 1]:
        return fp[n - 1]
    lo = 0
    hi = n - 1  # xp[lo] <= x < xp[hi]
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if xp[mid] <= x:
            lo = mid
        else:
            hi = mid
    j = lo
    if xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    r = slope * (x - xp[j]) + fp[j]
    if math.isnan(r):
        r = slope * (x - xp[j + 1]) + fp[j + 1]
        if math.isnan(r) and fp[j] == fp[j + 1]:
            r = fp[j]
    return r


@njit(cache=True)
def interp_w(xa: np.ndarray, ya: np.ndarray, x: float) -> float:
    """Linear interpolation ``y[i] + w (y[i+1] - y[i])``, held at the first/last value outside."""
    n = xa.shape[0]
    if x <= xa[0]:
        return ya[0]
    if x >= xa[n - 1]:
        return ya[n - 1]
    i = np.searchsorted(xa, x) - 1
    w = (x - xa[i]) / (xa[i + 1] - xa[i])
    return ya[i] + w * (ya[i + 1] - ya[i])


@njit(cache=True)
def grid_point(axis0: np.ndarray, axis1: np.ndarray, x0: float, x1: float):
    """Cell and weights (i0, w0, i1, w1) of (x0, x1) on a grid whose first axis is evenly spaced
    from 0 (clamped to the grid, both axes)."""
    na = axis0.shape[0]
    da = axis0[1] - axis0[0]
    fa = min(max(x0 / da, 0.0), na - 1.000001)
    ia = int(fa)
    wa = fa - ia
    nw = axis1.shape[0]
    if x1 <= axis1[0]:
        iw, ww = 0, 0.0
    elif x1 >= axis1[nw - 1]:
        iw, ww = nw - 2, 1.0
    else:
        iw = np.searchsorted(axis1, x1) - 1
        ww = (x1 - axis1[iw]) / (axis1[iw + 1] - axis1[iw])
    return ia, wa, iw, ww


@njit(cache=True)
def grid_value(t: np.ndarray, ia: int, wa: float, iw: int, ww: float) -> float:
    """The bilinear value of table ``t`` at a :func:`grid_point`."""
    a = t[ia, iw] + wa * (t[ia + 1, iw] - t[ia, iw])
    b = t[ia, iw + 1] + wa * (t[ia + 1, iw + 1] - t[ia, iw + 1])
    return a + ww * (b - a)


@njit(cache=True, inline="always")
def bilinear(x0: float, x1: float, axis0: np.ndarray, axis1: np.ndarray, t: np.ndarray) -> float:
    """The bilinear value of table ``t`` [axis0, axis1] at (x0, x1), both axes rising (any spacing),
    clamped to the grid."""
    i = min(max(np.searchsorted(axis0, x0) - 1, 0), axis0.shape[0] - 2)
    fi = min(max((x0 - axis0[i]) / (axis0[i + 1] - axis0[i]), 0.0), 1.0)
    j = min(max(np.searchsorted(axis1, x1) - 1, 0), axis1.shape[0] - 2)
    fj = min(max((x1 - axis1[j]) / (axis1[j + 1] - axis1[j]), 0.0), 1.0)
    a = t[i, j] + (t[i, j + 1] - t[i, j]) * fj
    b = t[i + 1, j] + (t[i + 1, j + 1] - t[i + 1, j]) * fj
    return a + (b - a) * fi
