"""The lab's engine torque, M_ICE = M_brake + J dω/dt (thesis eq. 6.1), computed as the lab would.

Inputs are what the lab had: the *measured* speed (optionally quantised like an encoder/counter
reading and with noise) and the load-cell brake torque. dω/dt comes from a causal second-order
low-pass differentiator H(s) = s wc^2 / (s^2 + 2 zeta wc s + wc^2) (Butterworth for zeta = 0.707).
The brake torque passes through the same low-pass wc^2 / (s^2 + 2 zeta wc s + wc^2), so both
terms of eq. 6.1 carry the same delay and, the equation being linear, the result is the low-passed
true engine torque whenever the inputs are exact. Both filters use the exact ZOH discretisation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bench.config import rng
from bench.servo.servo import second_order_zoh

RPM_TO_RAD_S = math.pi / 30.0


@dataclass(frozen=True)
class TorqueCalcParams:
    inertia_kgm2: float = field(default=0.30, metadata=rng(gt=0.0))  # E: engine + brake (SPEC 16)
    derivative_cutoff_Hz: float = field(default=5.0, metadata=rng(gt=0.0, hi=500.0))  # E: estimate
    derivative_damping: float = field(default=0.7071, metadata=rng(gt=0.0, hi=5.0))  # Butterworth
    speed_resolution_rpm: float = field(default=0.0, metadata=rng(0.0, 100.0))  # E: 0 = unquantised
    speed_noise_rpm: float = field(default=0.0, metadata=rng(0.0, 100.0))  # E: std per sample (needs rng)


class EngineTorqueCalc:
    def __init__(self, params: TorqueCalcParams | None = None, rng: np.random.Generator | None = None) -> None:
        """``rng`` drives the speed-measurement noise; ``None`` gives none."""
        self.params = params or TorqueCalcParams()
        self._rng = rng
        self.reset(0.0, 0.0)

    def measured_speed_rpm(self, speed_rpm: float) -> float:
        """The speed as the lab's counter would read it: noise, then quantisation."""
        p = self.params
        n = float(speed_rpm)
        if self._rng is not None and p.speed_noise_rpm > 0.0:
            n += p.speed_noise_rpm * float(self._rng.standard_normal())
        if p.speed_resolution_rpm > 0.0:
            n = round(n / p.speed_resolution_rpm) * p.speed_resolution_rpm
        return n

    def reset(self, speed_rpm: float, brake_torque_Nm: float) -> None:
        """Steady state: constant speed and brake torque, so M_ICE = M_brake."""
        self._w = [float(speed_rpm) * RPM_TO_RAD_S, 0.0]  # filtered omega, its derivative
        self._m = [float(brake_torque_Nm), 0.0]  # filtered brake torque, its derivative
        self._calc = float(brake_torque_Nm)

    def step(self, t_s: float, dt_s: float, speed_rpm: float, brake_torque_Nm: float) -> None:
        p = self.params
        f11, f12, f21, f22, g1, g2 = second_order_zoh(2.0 * math.pi * p.derivative_cutoff_Hz, p.derivative_damping, dt_s)
        w = self.measured_speed_rpm(speed_rpm) * RPM_TO_RAD_S
        for s, u in ((self._w, w), (self._m, float(brake_torque_Nm))):
            x, v = s
            s[0] = f11 * x + f12 * v + g1 * u
            s[1] = f21 * x + f22 * v + g2 * u
        self._calc = self._m[0] + p.inertia_kgm2 * self._w[1]  # eq. 6.1

    @property
    def engine_torque_Nm(self) -> float:
        return self._calc

    @property
    def domega_dt_rad_s2(self) -> float:
        return self._w[1]

    def outputs(self) -> dict[str, float]:
        return {"dyno.engine_torque_calc_Nm": self._calc}
