"""Throttle servo (SPEC 5): Heinzmann-type actuator with its own position loop (thesis 6.3).

Powered, the plate angle x follows the set point u as the second-order system
x/u = wn^2 / (s^2 + 2 zeta wn s + wn^2) (SPEC 16: 15 Hz, damping 0.7), with the plate rate
limited to +-rate_limit and the travel limited to [0, 90] deg (0 = the closed stop, i.e. the plate's
closed position as the engine defines it). Unpowered, the return spring pulls the plate to the
closed stop as a second-order spring-damper (its own wn, zeta), without the drive's rate limit.

Discretisation: the linear part is the exact zero-order-hold solution (matrix exponential) over
the step, so it is accurate and stable for any dt; a rate-saturated step moves at exactly the
rate limit; at a travel stop the plate stops (inelastic).

Numerics: the state [x, v, u, powered] is a float array advanced by :func:`servo_step` (numba
via ``bench._jit``, also called by the bench's compiled step loop); the ZOH coefficients of both
branches for a step of ``dt_s`` come from :meth:`ThrottleServo.coeffs`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.linalg import expm

from bench._jit import njit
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


# ---- state slots (ThrottleServo._s) ----
S_X = 0  # plate angle, deg
S_V = 1  # plate rate, deg/s
S_U = 2  # set point (clipped to the travel), deg
S_POWERED = 3  # 1 powered (position loop), 0 return spring
N_STATE = 4

# ---- parameter slots (ThrottleServo._k) ----
K_LO = 0
K_HI = 1
K_RATE = 2  # rate limit of the drive, deg/s
K_WN = 3  # 2 pi natural_frequency_Hz
K_ZETA = 4
K_WN_SPRING = 5  # 2 pi spring_natural_frequency_Hz
K_ZETA_SPRING = 6
N_PARAM = 7

# per-dt constants (ThrottleServo.coeffs): second_order_zoh of the drive (0..5), of the spring (6..11)
N_COEFF = 12


@njit(cache=True, _nrt=False)
def servo_step(s: np.ndarray, k: np.ndarray, c: np.ndarray, dt_s: float, setpoint_deg: float) -> None:
    """Advance the servo state ``s`` one step with the set point held over it (``c`` = coeffs(dt_s))."""
    lo = k[K_LO]
    hi = k[K_HI]
    s[S_U] = min(max(setpoint_deg, lo), hi)
    if s[S_POWERED] != 0.0:
        wn, zeta, rate, target, j = k[K_WN], k[K_ZETA], k[K_RATE], s[S_U], 0
    else:  # return spring pulls the plate to the closed stop
        wn, zeta, rate, target, j = k[K_WN_SPRING], k[K_ZETA_SPRING], math.inf, lo, 6
    x0 = s[S_X]
    v0 = s[S_V]
    accel = wn * wn * (target - x0) - 2.0 * zeta * wn * v0
    if abs(v0) >= rate and accel * v0 > 0.0:
        # saturated and still pushing: move at exactly the rate limit
        x1, v1 = x0 + math.copysign(rate * dt_s, v0), math.copysign(rate, v0)
    else:
        x1 = c[j] * x0 + c[j + 1] * v0 + c[j + 4] * target
        v1 = c[j + 2] * x0 + c[j + 3] * v0 + c[j + 5] * target
        if abs(x1 - x0) > rate * dt_s or abs(v1) > rate:
            x1 = x0 + min(max(x1 - x0, -rate * dt_s), rate * dt_s)
            v1 = min(max(v1, -rate), rate)
    if x1 <= lo or x1 >= hi:  # travel stop: the plate stops there
        x1 = min(max(x1, lo), hi)
        v1 = 0.0
    s[S_X] = x1
    s[S_V] = v1


class ThrottleServo:
    def __init__(self, params: ServoParams | None = None) -> None:
        self.params = p = params or ServoParams()
        self._k = np.zeros(N_PARAM)
        self._k[K_LO], self._k[K_HI], self._k[K_RATE] = p.travel_min_deg, p.travel_max_deg, p.rate_limit_deg_per_s
        self._k[K_WN], self._k[K_ZETA] = 2.0 * math.pi * p.natural_frequency_Hz, p.damping
        self._k[K_WN_SPRING], self._k[K_ZETA_SPRING] = 2.0 * math.pi * p.spring_natural_frequency_Hz, p.spring_damping
        self._s = np.zeros(N_STATE)
        self._s[S_POWERED] = 1.0 if p.powered else 0.0
        self._c_dt = math.nan
        self._c = np.zeros(N_COEFF)
        self.reset(p.travel_min_deg)

    def reset(self, angle_deg: float) -> None:
        """At rest at ``angle_deg`` (clipped to the travel), set point equal to it."""
        p, s = self.params, self._s
        s[S_X] = min(max(float(angle_deg), p.travel_min_deg), p.travel_max_deg)
        s[S_V] = 0.0
        s[S_U] = s[S_X]

    def set_powered(self, powered: bool) -> None:
        self._s[S_POWERED] = 1.0 if powered else 0.0

    @property
    def powered(self) -> bool:
        return bool(self._s[S_POWERED])

    def coeffs(self, dt_s: float) -> np.ndarray:
        """ZOH coefficients of the drive and of the return spring for a step of ``dt_s``."""
        if dt_s != self._c_dt:
            k = self._k
            self._c[:6] = second_order_zoh(float(k[K_WN]), float(k[K_ZETA]), dt_s)
            self._c[6:] = second_order_zoh(float(k[K_WN_SPRING]), float(k[K_ZETA_SPRING]), dt_s)
            self._c_dt = dt_s
        return self._c

    def step(self, t_s: float, dt_s: float, setpoint_deg: float) -> None:
        """Advance one step with the set point held over it."""
        servo_step(self._s, self._k, self.coeffs(dt_s), float(dt_s), float(setpoint_deg))

    @property
    def angle_deg(self) -> float:
        return float(self._s[S_X])

    @property
    def rate_deg_per_s(self) -> float:
        return float(self._s[S_V])

    def outputs(self) -> dict[str, float]:
        s = self._s.tolist()
        return {"throttle.setpoint_deg": s[S_U], "throttle.angle_deg": s[S_X]}
