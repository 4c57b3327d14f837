"""The lab's engine torque, M_ICE = M_brake + J dω/dt (thesis eq. 6.1), computed as the lab would.

Inputs are what the lab had: the *measured* speed (optionally quantised like an encoder/counter
reading and with noise) and the load-cell brake torque. dω/dt comes from a causal second-order
low-pass differentiator H(s) = s wc^2 / (s^2 + 2 zeta wc s + wc^2) (Butterworth for zeta = 0.707).
The brake torque passes through the same low-pass wc^2 / (s^2 + 2 zeta wc s + wc^2), so both
terms of eq. 6.1 carry the same delay and, the equation being linear, the result is the low-passed
true engine torque whenever the inputs are exact. Both filters use the exact ZOH discretisation.

Numerics: the state [omega, domega/dt, M_brake, dM/dt, M_ICE] is an array advanced by
:func:`torque_calc_step` (numba via ``bench._jit``; the bench's compiled step loop calls it too).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bench._jit import njit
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


# ---- state slots (EngineTorqueCalc._s) ----
S_W = 0  # filtered omega, rad/s
S_WDOT = 1  # its derivative, rad/s2
S_M = 2  # filtered brake torque, Nm
S_MDOT = 3
S_CALC = 4  # M_ICE, eq. 6.1
N_STATE = 5

# ---- parameter slots (EngineTorqueCalc._k) ----
K_INERTIA = 0
K_RES = 1  # speed_resolution_rpm
K_NOISE = 2  # speed_noise_rpm
K_NOISY = 3  # 1: an rng and speed_noise_rpm > 0
N_PARAM = 4


@njit(cache=True, _nrt=False)
def torque_calc_step(s: np.ndarray, k: np.ndarray, c: np.ndarray, speed_rpm: float, brake_torque_Nm: float,
                     z: float) -> None:
    """One step of eq. 6.1; ``c`` = the filters' ZOH coefficients for the step, ``z`` the speed
    noise's standard-normal draw (used only when ``k[K_NOISY]``)."""
    n = speed_rpm  # the speed as the lab's counter would read it: noise, then quantisation
    if k[K_NOISY] != 0.0:
        n += k[K_NOISE] * z
    if k[K_RES] > 0.0:
        n = np.rint(n / k[K_RES]) * k[K_RES]  # == round(n / res) * res
    w = n * RPM_TO_RAD_S
    x, v = s[S_W], s[S_WDOT]
    s[S_W] = c[0] * x + c[1] * v + c[4] * w
    s[S_WDOT] = c[2] * x + c[3] * v + c[5] * w
    x, v = s[S_M], s[S_MDOT]
    s[S_M] = c[0] * x + c[1] * v + c[4] * brake_torque_Nm
    s[S_MDOT] = c[2] * x + c[3] * v + c[5] * brake_torque_Nm
    s[S_CALC] = s[S_M] + k[K_INERTIA] * s[S_WDOT]  # eq. 6.1


class EngineTorqueCalc:
    def __init__(self, params: TorqueCalcParams | None = None, rng: np.random.Generator | None = None) -> None:
        """``rng`` drives the speed-measurement noise; ``None`` gives none."""
        self.params = p = params or TorqueCalcParams()
        self._rng = rng
        self.noisy = rng is not None and p.speed_noise_rpm > 0.0
        self._k = np.array([p.inertia_kgm2, p.speed_resolution_rpm, p.speed_noise_rpm, 1.0 if self.noisy else 0.0])
        self._s = np.zeros(N_STATE)
        self._c_dt = math.nan
        self._c = np.zeros(6)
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
        s = self._s
        s[S_W], s[S_WDOT] = float(speed_rpm) * RPM_TO_RAD_S, 0.0  # filtered omega, its derivative
        s[S_M], s[S_MDOT] = float(brake_torque_Nm), 0.0  # filtered brake torque, its derivative
        s[S_CALC] = float(brake_torque_Nm)

    def coeffs(self, dt_s: float) -> np.ndarray:
        """The filters' ZOH coefficients (f11, f12, f21, f22, g1, g2) for a step of ``dt_s``."""
        if dt_s != self._c_dt:
            p = self.params
            self._c[:] = second_order_zoh(2.0 * math.pi * p.derivative_cutoff_Hz, p.derivative_damping, dt_s)
            self._c_dt = dt_s
        return self._c

    def draw_noise(self, n: int) -> np.ndarray | None:
        """The speed noise's next ``n`` standard-normal draws (None without noise)."""
        return self._rng.standard_normal(n) if self.noisy else None

    def step(self, t_s: float, dt_s: float, speed_rpm: float, brake_torque_Nm: float) -> None:
        z = float(self._rng.standard_normal()) if self.noisy else 0.0
        torque_calc_step(self._s, self._k, self.coeffs(dt_s), float(speed_rpm), float(brake_torque_Nm), z)

    @property
    def engine_torque_Nm(self) -> float:
        return float(self._s[S_CALC])

    @property
    def domega_dt_rad_s2(self) -> float:
        return float(self._s[S_WDOT])

    def outputs(self) -> dict[str, float]:
        return {"dyno.engine_torque_calc_Nm": float(self._s[S_CALC])}
