"""Broadband lambda meter (SPEC 7; thesis 6.3 "ETAS Broad band lambda sensor"), logged at 20 Hz.

Distinct from the ECU's switching sensor (that one lives in the engine). Model: the lambda at
the probe, clipped to the measuring range [lambda_min, lambda_max] (Bosch LSU 4.9: 0.65 .. air;
"air" — no fuel or very lean — reads lambda_max = 10, the catalogue's "no fuel" value), a pure
dead time (gas transport to the sensing cell and the meter's processing), then a first-order
lag (exact discretisation), and the display resolution.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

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


class BroadbandLambdaMeter:
    def __init__(self, params: LambdaMeterParams | None = None) -> None:
        self.params = params or LambdaMeterParams()
        self.reset(1.0)

    def _clip(self, lam: float) -> float:
        p = self.params
        if math.isnan(lam):  # no gas information: hold the air reading rather than propagate NaN
            return p.lambda_max
        return min(max(lam, p.lambda_min), p.lambda_max)

    def reset(self, lambda_: float) -> None:
        """Settled at ``lambda_`` (clipped to the range); the dead-time line is filled with it."""
        self._y = self._clip(float(lambda_))
        self._hist: deque[tuple[float, float]] = deque()  # (time the sample starts, clipped lambda)
        self._held = self._y  # delayed input older than the history

    def step(self, t_s: float, dt_s: float, lambda_at_probe: float) -> None:
        """Advance over [t, t+dt] with ``lambda_at_probe`` held over the step."""
        p = self.params
        self._hist.append((t_s, self._clip(float(lambda_at_probe))))
        # delayed (zero-order-held) input at the step midpoint, t + dt/2 - dead time
        t_read = t_s + 0.5 * dt_s - p.dead_time_s
        while self._hist and self._hist[0][0] <= t_read:
            self._held = self._hist.popleft()[1]
        self._y += (self._held - self._y) * (1.0 - math.exp(-dt_s / p.tau_s))  # first order, exact

    @property
    def lambda_(self) -> float:
        r = self.params.resolution
        return round(self._y / r) * r if r > 0.0 else self._y

    def outputs(self) -> dict[str, float]:
        return {"lambda_meter.lambda": self.lambda_}
