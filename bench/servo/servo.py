"""Throttle servo (SPEC 5): Heinzmann-type actuator with its own position loop (thesis 6.3).

Powered, the plate angle x follows the set point u as the second-order system
x/u = wn^2 / (s^2 + 2 zeta wn s + wn^2) (SPEC 16: 15 Hz, damping 0.7), with the plate rate
limited to +-rate_limit and the travel limited to [0, 90] deg (0 = the closed stop, i.e. the plate's
closed position as the engine defines it). Unpowered, the return spring pulls the plate to the
closed stop as a second-order spring-damper (its own wn, zeta), without the drive's rate limit.

Discretisation: the linear part is the exact zero-order-hold solution (matrix exponential) over
the step, so it is accurate and stable for any dt; a rate-saturated step moves at exactly the
rate limit; at a travel stop the plate stops (inelastic).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.linalg import expm

from bench.config import ConfigError, rng


@lru_cache(maxsize=64)
def second_order_zoh(wn_rad_s: float, zeta: float, dt_s: float) -> tuple[float, float, float, float, float, float]:
    """Exact ZOH discretisation of x'' = wn^2 (u - x) - 2 zeta wn x'.

    Returns (f11, f12, f21, f22, g1, g2): [x, v]' = F [x, v] + G u over one step of dt_s.
    """
    a = np.array([[0.0, 1.0, 0.0], [-wn_rad_s**2, -2.0 * zeta * wn_rad_s, wn_rad_s**2], [0.0, 0.0, 0.0]])
    m = expm(a * dt_s)
    return (m[0, 0], m[0, 1], m[1, 0], m[1, 1], m[0, 2], m[1, 2])


@dataclass(frozen=True)
class ServoParams:
    travel_min_deg: float = field(default=0.0, metadata=rng(0.0, 90.0))  # closed stop
    travel_max_deg: float = field(default=90.0, metadata=rng(0.0, 90.0))
    rate_limit_deg_per_s: float = field(default=400.0, metadata=rng(gt=0.0))  # E: estimate
    natural_frequency_Hz: float = field(default=15.0, metadata=rng(gt=0.0, hi=200.0))  # E: estimate
    damping: float = field(default=0.7, metadata=rng(gt=0.0, hi=5.0))  # E: estimate
    spring_natural_frequency_Hz: float = field(default=4.0, metadata=rng(gt=0.0, hi=200.0))  # E: estimate
    spring_damping: float = field(default=1.0, metadata=rng(gt=0.0, hi=5.0))  # E: estimate
    powered: bool = True

    def __post_init__(self) -> None:
        if self.travel_max_deg <= self.travel_min_deg:
            raise ConfigError(f"servo.travel_max_deg ({self.travel_max_deg}) must exceed travel_min_deg ({self.travel_min_deg})")


class ThrottleServo:
    def __init__(self, params: ServoParams | None = None) -> None:
        self.params = params or ServoParams()
        self._powered = self.params.powered
        self.reset(self.params.travel_min_deg)

    def reset(self, angle_deg: float) -> None:
        """At rest at ``angle_deg`` (clipped to the travel), set point equal to it."""
        p = self.params
        self._x = min(max(float(angle_deg), p.travel_min_deg), p.travel_max_deg)
        self._v = 0.0
        self._u = self._x

    def set_powered(self, powered: bool) -> None:
        self._powered = bool(powered)

    @property
    def powered(self) -> bool:
        return self._powered

    def step(self, t_s: float, dt_s: float, setpoint_deg: float) -> None:
        """Advance one step with the set point held over it."""
        p = self.params
        lo, hi = p.travel_min_deg, p.travel_max_deg
        self._u = min(max(float(setpoint_deg), lo), hi)
        if self._powered:
            wn, zeta, rate, target = 2.0 * math.pi * p.natural_frequency_Hz, p.damping, p.rate_limit_deg_per_s, self._u
        else:  # return spring pulls the plate to the closed stop
            wn, zeta, rate, target = 2.0 * math.pi * p.spring_natural_frequency_Hz, p.spring_damping, math.inf, lo
        x0, v0 = self._x, self._v
        accel = wn * wn * (target - x0) - 2.0 * zeta * wn * v0
        if abs(v0) >= rate and accel * v0 > 0.0:
            # saturated and still pushing: move at exactly the rate limit
            x1, v1 = x0 + math.copysign(rate * dt_s, v0), math.copysign(rate, v0)
        else:
            f11, f12, f21, f22, g1, g2 = second_order_zoh(wn, zeta, dt_s)
            x1 = f11 * x0 + f12 * v0 + g1 * target
            v1 = f21 * x0 + f22 * v0 + g2 * target
            if abs(x1 - x0) > rate * dt_s or abs(v1) > rate:
                x1 = x0 + min(max(x1 - x0, -rate * dt_s), rate * dt_s)
                v1 = min(max(v1, -rate), rate)
        if x1 <= lo or x1 >= hi:  # travel stop: the plate stops there
            x1 = min(max(x1, lo), hi)
            v1 = 0.0
        self._x, self._v = x1, v1

    @property
    def angle_deg(self) -> float:
        return self._x

    @property
    def rate_deg_per_s(self) -> float:
        return self._v

    def outputs(self) -> dict[str, float]:
        return {"throttle.setpoint_deg": self._u, "throttle.angle_deg": self._x}
