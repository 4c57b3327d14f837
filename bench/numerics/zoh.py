"""Exact zero-order-hold (ZOH) discretisation of a second-order section.

    x'' = wn^2 (u - x) - 2 zeta wn x'

over a step of ``dt`` with the input ``u`` held: ``[x, v]`` (v = x') advance as
``x1 = f11 x + f12 v + g1 u``, ``v1 = f21 x + f22 v + g2 u`` with the coefficients of the matrix
exponential of the augmented system (exact for any dt, so stable for any dt). Used by the throttle
servo's position loop and return spring (SPEC 5) and by the eq. 6.1 torque calculation's
low-pass differentiator (thesis 6.1).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from bench._jit import njit

ZOH2 = np.dtype([("f11", "f8"), ("f12", "f8"), ("f21", "f8"), ("f22", "f8"), ("g1", "f8"), ("g2", "f8")])


@lru_cache(maxsize=64)
def second_order_zoh(wn_rad_s: float, zeta: float, dt_s: float) -> tuple[float, float, float, float, float, float]:
    """(f11, f12, f21, f22, g1, g2) of x'' = wn^2 (u - x) - 2 zeta wn x' over ``dt_s`` (expm)."""
    from scipy.linalg import expm  # scipy.linalg costs ~0.15 s to import: only where used

    a = np.array([[0.0, 1.0, 0.0], [-wn_rad_s**2, -2.0 * zeta * wn_rad_s, wn_rad_s**2], [0.0, 0.0, 0.0]])
    m = expm(a * dt_s)
    return (m[0, 0], m[0, 1], m[1, 0], m[1, 1], m[0, 2], m[1, 2])


def zoh2_into(rec, wn_rad_s: float, zeta: float, dt_s: float) -> None:
    """Write :func:`second_order_zoh`'s coefficients into a :data:`ZOH2` record."""
    rec.f11, rec.f12, rec.f21, rec.f22, rec.g1, rec.g2 = second_order_zoh(float(wn_rad_s), float(zeta), float(dt_s))


@njit(cache=True, inline="always")
def zoh2_step(c, x: float, v: float, u: float):
    """One step of the section: (x1, v1) from (x, v) with ``u`` held (``c``: a ZOH2 record)."""
    return c.f11 * x + c.f12 * v + c.g1 * u, c.f21 * x + c.f22 * v + c.g2 * u
