"""Throttle servo (SPEC 5): Heinzmann-type actuator with its own position loop (thesis 6.3).

Powered, the plate angle x follows the set point u as the second-order system
x/u = wn^2 / (s^2 + 2 zeta wn s + wn^2) (SPEC 16: 15 Hz, damping 0.7), with the plate rate
limited to +-rate_limit and the travel limited to [0, 90] deg (0 = the closed stop, i.e. the plate's
closed position as the engine defines it). Unpowered, the return spring pulls the plate to the
closed stop as a second-order spring-damper (its own wn, zeta), without the drive's rate limit.

Discretisation: the linear part is the exact zero-order-hold solution (matrix exponential) over
the step, so it is accurate and stable for any dt; a rate-saturated step moves at exactly the
rate limit; at a travel stop the plate stops (inelastic).

Numerics: the named state (angle, rate, set point, powered) is a record advanced by
:func:`servo_step`, the one step function (the bench's compiled loop and
:meth:`ThrottleServo.step` call it); the ZOH coefficients of both branches for a step of ``dt_s``
(``bench.numerics.zoh``) are records filled by :meth:`ThrottleServo.prepare`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bench._jit import njit
from bench.component import Component, Input, OperatingPoint, record
from bench.config import ConfigError, rng
from bench.settings import constant_fields, fill_constants, setting
from bench.numerics.zoh import ZOH2, second_order_zoh, zoh2_into, zoh2_step

__all__ = ["ServoParams", "ThrottleServo", "second_order_zoh", "servo_step"]


@dataclass(frozen=True)
class ServoParams:
    travel_min_deg: float = setting(0.0, lo=0.0, hi=90.0, const='travel_min_deg')  # closed stop
    travel_max_deg: float = setting(90.0, lo=0.0, hi=90.0, const='travel_max_deg')
    rate_limit_deg_per_s: float = setting(400.0, gt=0.0, const='rate_limit_deg_per_s', source='estimate')  # E: estimate
    # E: estimate
    natural_frequency_Hz: float = setting(15.0, gt=0.0, hi=200.0, const='wn_rad_s', scale=2.0 * math.pi,
                                          source='estimate')
    damping: float = setting(0.7, gt=0.0, hi=5.0, const='zeta', source='estimate')  # E: estimate
    # E: estimate
    spring_natural_frequency_Hz: float = setting(4.0, gt=0.0, hi=200.0, const='wn_spring_rad_s', scale=2.0 * math.pi,
                                                 source='estimate')
    spring_damping: float = setting(1.0, gt=0.0, hi=5.0, const='zeta_spring', source='estimate')  # E: estimate
    powered: bool = True

    @classmethod
    def bench_default(cls) -> "ServoParams":
        """The servo on the bench: its closed stop is the plate's closed angle of the engine's area
        law (``engine.throttle.closed_angle_deg``, 7 deg)."""
        return cls(travel_min_deg=7.0)

    def __post_init__(self) -> None:
        if self.travel_max_deg <= self.travel_min_deg:
            raise ConfigError(f"servo.travel_max_deg ({self.travel_max_deg}) must exceed travel_min_deg ({self.travel_min_deg})")


State = np.dtype([
    ("angle_deg", "f8"),  # plate angle
    ("rate_deg_per_s", "f8"),  # plate rate
    ("setpoint_deg", "f8"),  # set point, clipped to the travel
    ("powered", np.int64),  # 1: position loop; 0: the return spring pulls the plate closed
])
# the travel, the drive's rate limit, the position loop's and the return spring's natural frequency
# (rad/s) and damping: from the declarations (bench.settings)
Constants = np.dtype(constant_fields(ServoParams))
Outputs = np.dtype([("setpoint_deg", "f8"), ("angle_deg", "f8")])


@njit(cache=True, _nrt=False)
def servo_step(t_s: float, dt_s: float, s, k, drive, spring, y, setpoint_deg: float) -> int:
    """Advance the servo one step with the set point held over it (``drive``, ``spring``: the ZOH
    coefficients of the position loop and of the return spring for ``dt_s``). No events."""
    lo = k.travel_min_deg
    hi = k.travel_max_deg
    s.setpoint_deg = min(max(setpoint_deg, lo), hi)
    if s.powered != 0:
        wn, zeta, rate, target, c = k.wn_rad_s, k.zeta, k.rate_limit_deg_per_s, s.setpoint_deg, drive
    else:  # return spring pulls the plate to the closed stop
        wn, zeta, rate, target, c = k.wn_spring_rad_s, k.zeta_spring, math.inf, lo, spring
    x0 = s.angle_deg
    v0 = s.rate_deg_per_s
    accel = wn * wn * (target - x0) - 2.0 * zeta * wn * v0
    if abs(v0) >= rate and accel * v0 > 0.0:
        # saturated and still pushing: move at exactly the rate limit
        x1, v1 = x0 + math.copysign(rate * dt_s, v0), math.copysign(rate, v0)
    else:
        x1, v1 = zoh2_step(c, x0, v0, target)
        if abs(x1 - x0) > rate * dt_s or abs(v1) > rate:
            x1 = x0 + min(max(x1 - x0, -rate * dt_s), rate * dt_s)
            v1 = min(max(v1, -rate), rate)
    if x1 <= lo or x1 >= hi:  # travel stop: the plate stops there
        x1 = min(max(x1, lo), hi)
        v1 = 0.0
    s.angle_deg = x1
    s.rate_deg_per_s = v1
    y.setpoint_deg = s.setpoint_deg
    y.angle_deg = x1
    return 0


class ThrottleServo(Component):
    """The throttle actuator with its position loop; follows ``throttle.command_deg``."""

    State, Outputs = State, Outputs
    signals = {"setpoint_deg": "throttle.setpoint_deg", "angle_deg": "throttle.angle_deg"}
    inputs = (Input("setpoint_deg", "throttle.command_deg"),)
    data = ("state", "constants", "drive", "spring", "y")
    step_function = staticmethod(servo_step)

    def __init__(self, params: ServoParams | None = None) -> None:
        self.params = p = params or ServoParams()
        self.constants = fill_constants(record(Constants), p)
        self.state = record(State, powered=1 if p.powered else 0)
        self.drive, self.spring = record(ZOH2), record(ZOH2)
        self.y = record(Outputs)
        self._c_dt = math.nan
        self.reset(p.travel_min_deg)

    @classmethod
    def build(cls, params, ctx) -> "ThrottleServo":
        return cls(params.servo)

    def reset(self, angle_deg: float) -> None:
        """At rest at ``angle_deg`` (clipped to the travel), set point equal to it."""
        p, s = self.params, self.state
        s.angle_deg = min(max(float(angle_deg), p.travel_min_deg), p.travel_max_deg)
        s.rate_deg_per_s = 0.0
        s.setpoint_deg = s.angle_deg
        self.y.setpoint_deg, self.y.angle_deg = s.setpoint_deg, s.angle_deg

    def settle(self, point: OperatingPoint, inputs: dict) -> None:
        self.reset(point.throttle_deg)

    def set_powered(self, powered: bool) -> None:
        self.state.powered = 1 if powered else 0

    @property
    def powered(self) -> bool:
        return bool(self.state.powered)

    def prepare(self, dt_s: float) -> None:
        """ZOH coefficients of the drive and of the return spring for a step of ``dt_s``."""
        if dt_s != self._c_dt:
            k = self.constants
            zoh2_into(self.drive, k.wn_rad_s, k.zeta, dt_s)
            zoh2_into(self.spring, k.wn_spring_rad_s, k.zeta_spring, dt_s)
            self._c_dt = dt_s

    def step(self, t_s: float, dt_s: float, setpoint_deg: float) -> None:
        """Advance one step with the set point held over it."""
        self.call_step(t_s, dt_s, setpoint_deg)

    @property
    def angle_deg(self) -> float:
        return float(self.state.angle_deg)

    @property
    def rate_deg_per_s(self) -> float:
        return float(self.state.rate_deg_per_s)

    def outputs(self) -> dict[str, float]:
        return self.values()
