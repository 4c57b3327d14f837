"""Broadband lambda meter (SPEC 7; thesis 6.3 "ETAS Broad band lambda sensor"), logged at 20 Hz.

Distinct from the ECU's switching sensor (that one lives in the engine). Model: the lambda at
the probe, clipped to the measuring range [lambda_min, lambda_max] (Bosch LSU 4.9: 0.65 .. air;
"air" — no fuel or very lean — reads lambda_max = 10, the catalogue's "no fuel" value), a pure
dead time (gas transport to the sensing cell and the meter's processing), then a first-order
lag (exact discretisation), and the display resolution.

Numerics: the state [y, held] and the dead-time line (a ring buffer of (start time, clipped
lambda) rows) are arrays advanced by :func:`lambda_step` (numba via ``bench._jit``; the bench's
compiled step loop calls it too). The line grows when full (:meth:`BroadbandLambdaMeter.make_room`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bench._jit import njit
from bench.config import ConfigError, rng


@dataclass(frozen=True)
class LambdaMeterParams:
    tau_s: float = field(default=0.1, metadata=rng(gt=0.0, hi=10.0))  # E: estimate (SPEC 16)
    dead_time_s: float = field(default=0.02, metadata=rng(0.0, 2.0))  # E: estimate
    lambda_min: float = field(default=0.65, metadata=rng(0.0, 1.0))  # E: LSU 4.9 range
    lambda_max: float = field(default=10.0, metadata=rng(1.0, 100.0))  # E: reading for "air"
    resolution: float = field(default=0.001, metadata=rng(0.0, 0.1))  # E: estimate, 0 = none

    def __post_init__(self) -> None:
        if self.lambda_max <= self.lambda_min:
            raise ConfigError(f"lambda_meter.lambda_max ({self.lambda_max}) must exceed lambda_min ({self.lambda_min})")


# ---- state slots (BroadbandLambdaMeter._s) ----
S_Y = 0  # filtered reading (before the display resolution)
S_HELD = 1  # delayed input older than the history
N_STATE = 2

# ---- parameter slots (BroadbandLambdaMeter._k) ----
K_MIN = 0
K_MAX = 1
K_DEAD = 2  # dead_time_s
N_PARAM = 3

# the dead-time line: rows (start time, clipped lambda) in hist[(m[0] + i) % len(hist)], i < m[1]
M_FIRST = 0
M_COUNT = 1


@njit(cache=True, inline="always")
def clip_lambda(k: np.ndarray, lam: float) -> float:
    if math.isnan(lam):  # no gas information: hold the air reading rather than propagate NaN
        return k[K_MAX]
    return min(max(lam, k[K_MIN]), k[K_MAX])


@njit(cache=True, _nrt=False)
def lambda_step(s: np.ndarray, k: np.ndarray, hist: np.ndarray, m: np.ndarray, lag: float, t_s: float,
                dt_s: float, lambda_at_probe: float) -> None:
    """Advance over [t, t+dt] with ``lambda_at_probe`` held over it; ``lag`` = 1 - exp(-dt/tau).
    The line must have room for one row (``m[M_COUNT] < len(hist)``)."""
    n = hist.shape[0]
    i = (m[M_FIRST] + m[M_COUNT]) % n
    hist[i, 0] = t_s
    hist[i, 1] = clip_lambda(k, lambda_at_probe)
    m[M_COUNT] += 1
    # delayed (zero-order-held) input at the step midpoint, t + dt/2 - dead time
    t_read = t_s + 0.5 * dt_s - k[K_DEAD]
    while m[M_COUNT] > 0 and hist[m[M_FIRST], 0] <= t_read:
        s[S_HELD] = hist[m[M_FIRST], 1]
        m[M_FIRST] = (m[M_FIRST] + 1) % n
        m[M_COUNT] -= 1
    s[S_Y] += (s[S_HELD] - s[S_Y]) * lag  # first order, exact


class BroadbandLambdaMeter:
    def __init__(self, params: LambdaMeterParams | None = None) -> None:
        self.params = p = params or LambdaMeterParams()
        self._k = np.array([p.lambda_min, p.lambda_max, p.dead_time_s], dtype=float)
        self._s = np.zeros(N_STATE)
        self._hist = np.zeros((64, 2))
        self._m = np.zeros(2, dtype=np.int64)
        self._lag_dt = math.nan
        self._lag = 0.0
        self.reset(1.0)

    def _clip(self, lam: float) -> float:
        return float(_py_clip(self._k, lam))

    def reset(self, lambda_: float) -> None:
        """Settled at ``lambda_`` (clipped to the range); the dead-time line is filled with it."""
        y = self._clip(float(lambda_))
        self._s[S_Y] = y
        self._s[S_HELD] = y  # delayed input older than the history
        self._m[:] = 0  # empty history

    def lag(self, dt_s: float) -> float:
        """1 - exp(-dt/tau) for a step of ``dt_s``."""
        if dt_s != self._lag_dt:
            self._lag = 1.0 - math.exp(-dt_s / self.params.tau_s)
            self._lag_dt = dt_s
        return self._lag

    def make_room(self) -> None:
        """Ensure the dead-time line has room for one more row (doubles it when full)."""
        h, m = self._hist, self._m
        n = h.shape[0]
        if m[M_COUNT] < n:
            return
        idx = (m[M_FIRST] + np.arange(m[M_COUNT])) % n
        new = np.zeros((2 * n, 2))
        new[: m[M_COUNT]] = h[idx]
        self._hist = new
        m[M_FIRST] = 0

    def step(self, t_s: float, dt_s: float, lambda_at_probe: float) -> None:
        """Advance over [t, t+dt] with ``lambda_at_probe`` held over the step."""
        self.make_room()
        lambda_step(self._s, self._k, self._hist, self._m, self.lag(dt_s), float(t_s), float(dt_s),
                    float(lambda_at_probe))

    @property
    def lambda_(self) -> float:
        r = self.params.resolution
        y = self._s[S_Y].item()
        return round(y / r) * r if r > 0.0 else y

    def outputs(self) -> dict[str, float]:
        return {"lambda_meter.lambda": self.lambda_}


_py_clip = getattr(clip_lambda, "py_func", clip_lambda)
