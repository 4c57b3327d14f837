"""Eddy-current dynamometer (SPEC 4): absorbs only, never motors.

Torque law (all estimates for a 130 kW / 400 Nm / 10 000 rpm class machine, e.g. the
rating of a Schenck W130-type eddy-current dyno):

* Capacity envelope at full excitation, M_env(n) = min(M_lim (n/n_knee)^2, M_lim, P/omega):
  eddy-current torque at constant excitation rises ~quadratically with speed from zero at
  standstill (SPEC 16 "eddy-current torque ~ quadratic in speed at constant excitation"; the
  low-speed branch of the eddy-current brake curve, Wouterse 1991, IEE Proc. B 138(4)), then the
  torque (shaft/load-cell) limit, then the power (cooling-water) limit P/omega.
* Absorbed torque M_b = min(M_drag(n) + x M_env(n), max(M_env(n), M_drag(n))) with excitation
  x in [0, 1] normalised so that torque is linear in x (the drive linearises the I^2 law) and
  M_drag = drag_fraction * M_lim * n / n_rated (viscous windage/bearing loss, zero at
  standstill), n_rated = P / M_lim (the corner speed). M_b >= 0 always: the brake cannot motor.
* Excitation follows its command with a first-order lag tau (exact discretisation
  x += (u - x)(1 - exp(-dt/tau))); the command is clipped to [0, 1].
* Control modes: "speed" (PI on n - n_set with anti-windup by conditional integration, the TES
  mode, thesis 6.5), "torque" (feed-forward inversion of the torque law, the controller knows
  its calibration), "excitation" (open loop).
* Load cell: true torque + white noise through a first-order filter; ``noise_Nm`` is the std of
  the *filtered* reading, so it does not depend on the step size.

The crank equation J dω/dt = M_engine − M_brake uses :attr:`EddyCurrentBrake.torque_Nm` (the
true absorbed torque); ``inertia_kgm2`` is the brake's share of J (the engine adds its own).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from bench.config import ConfigError, rng

Mode = Literal["speed", "torque", "excitation"]
MODE_CODE: dict[str, int] = {"excitation": 0, "speed": 1, "torque": 2}
RPM_TO_RAD_S = math.pi / 30.0


@dataclass(frozen=True)
class BrakeParams:
    rated_power_W: float = field(default=130e3, metadata=rng(gt=0.0))  # E: estimate (130 kW class)
    torque_limit_Nm: float = field(default=400.0, metadata=rng(gt=0.0))  # E: estimate
    max_speed_rpm: float = field(default=10000.0, metadata=rng(gt=0.0))  # E: estimate
    # speed where the quadratic low-speed branch reaches the torque limit
    knee_speed_rpm: float = field(default=1200.0, metadata=rng(gt=0.0))  # E: estimate
    excitation_tau_s: float = field(default=0.15, metadata=rng(gt=0.0, hi=5.0))  # E: estimate (SPEC 0.1-0.3 s)
    # drag torque as a fraction of the torque limit at the rated (corner) speed P/M_lim
    drag_fraction: float = field(default=0.01, metadata=rng(0.0, 0.2))  # E: estimate
    inertia_kgm2: float = field(default=0.15, metadata=rng(gt=0.0))  # E: estimate (brake share of 0.30)
    noise_Nm: float = field(default=0.5, metadata=rng(0.0, 50.0))  # E: estimate, std of filtered reading
    load_cell_tau_s: float = field(default=0.02, metadata=rng(gt=0.0, hi=5.0))  # E: estimate
    # speed PI: excitation per rpm of error (n - n_set), integral gain per rpm*s
    kp_per_rpm: float = field(default=5.0e-4, metadata=rng(0.0, 1.0))  # E: estimate (crossover ~6 rad/s at 2000 rpm)
    ki_per_rpm_s: float = field(default=5.0e-4, metadata=rng(0.0, 1.0))  # E: estimate (Ti = 1 s)
    mode: Mode = "speed"
    speed_setpoint_rpm: float = field(default=2000.0, metadata=rng(0.0, 10000.0))
    torque_setpoint_Nm: float = field(default=100.0, metadata=rng(0.0, 1000.0))
    excitation_setpoint: float = field(default=0.0, metadata=rng(0.0, 1.0))

    @property
    def rated_speed_rpm(self) -> float:
        """Corner speed where the torque limit meets the power limit."""
        return self.rated_power_W / self.torque_limit_Nm / RPM_TO_RAD_S


def envelope_Nm(p: BrakeParams, speed_rpm: float) -> float:
    """Full-excitation capacity min(M_lim (n/n_knee)^2, M_lim, P/omega); 0 at and below standstill."""
    n = max(speed_rpm, 0.0)
    omega = n * RPM_TO_RAD_S
    if omega <= 0.0:  # standstill, or a speed so small (subnormal) that omega underflows to 0
        return 0.0
    return min(p.torque_limit_Nm * (n / p.knee_speed_rpm) ** 2, p.torque_limit_Nm, p.rated_power_W / omega)


def drag_Nm(p: BrakeParams, speed_rpm: float) -> float:
    """Viscous drag loss, linear in speed, drag_fraction of M_lim at the rated speed; >= 0."""
    return p.drag_fraction * p.torque_limit_Nm * max(speed_rpm, 0.0) / p.rated_speed_rpm


def torque_law_Nm(p: BrakeParams, speed_rpm: float, excitation: float) -> float:
    """M_b = min(drag + x M_env, max(M_env, drag)), x clipped to [0, 1]; never negative."""
    x = min(max(excitation, 0.0), 1.0)
    env, drag = envelope_Nm(p, speed_rpm), drag_Nm(p, speed_rpm)
    return min(drag + x * env, max(env, drag))


def excitation_for_Nm(p: BrakeParams, speed_rpm: float, torque_Nm: float) -> float:
    """Inverse of :func:`torque_law_Nm`: the excitation in [0, 1] that absorbs ``torque_Nm``."""
    env = envelope_Nm(p, speed_rpm)
    if env <= 0.0:
        return 0.0
    return min(max((torque_Nm - drag_Nm(p, speed_rpm)) / env, 0.0), 1.0)


class EddyCurrentBrake:
    def __init__(self, params: BrakeParams | None = None, rng: np.random.Generator | None = None) -> None:
        """``rng`` drives the load-cell noise; ``None`` gives a noise-free load cell."""
        self.params = params or BrakeParams()
        self._rng = rng
        p = self.params
        if p.mode not in MODE_CODE:
            raise ConfigError(f"brake.mode: {p.mode!r} is not allowed; use one of 'speed', 'torque', 'excitation'")
        self._mode: str = p.mode
        self.reset(p.speed_setpoint_rpm, 0.0)  # idle brake at the set speed
        self.set_torque_setpoint(p.torque_setpoint_Nm)
        self.set_excitation(p.excitation_setpoint)

    # ---- commands (experiments, CAN) ----
    def set_mode(self, mode: str) -> None:
        if mode not in MODE_CODE:
            raise ConfigError(f"brake.mode: {mode!r} is not allowed; use one of 'speed', 'torque', 'excitation'")
        if mode == "speed" and self._mode != "speed":
            self._integ = self._x  # bumpless transfer: PI starts from the present excitation
        self._mode = mode

    def set_speed_setpoint(self, rpm: float) -> None:
        self._n_set = self._checked("brake.speed_setpoint_rpm", rpm, 0.0, self.params.max_speed_rpm)

    def set_torque_setpoint(self, torque_Nm: float) -> None:
        self._m_set = self._checked("brake.torque_setpoint_Nm", torque_Nm, 0.0, self.params.torque_limit_Nm)

    def set_excitation(self, x: float) -> None:
        self._x_set = self._checked("brake.excitation_setpoint", x, 0.0, 1.0)

    @staticmethod
    def _checked(key: str, v: float, lo: float, hi: float) -> float:
        v = float(v)
        if not (lo <= v <= hi):  # also rejects NaN
            raise ConfigError(f"{key}: {v!r} is outside the allowed range [{lo}, {hi}]")
        return v

    # ---- state ----
    def reset(self, speed_rpm: float, absorbed_torque_Nm: float) -> None:
        """Steady state absorbing ``absorbed_torque_Nm`` at ``speed_rpm`` (clipped to what the
        machine can absorb there). The set points of all modes adopt this operating point, so
        whichever mode is active starts steady (PI integrator = excitation, zero error)."""
        p = self.params
        n = max(float(speed_rpm), 0.0)
        self._x = excitation_for_Nm(p, n, absorbed_torque_Nm)
        self._integ = self._x
        self._n_set = min(n, p.max_speed_rpm)
        self._torque = torque_law_Nm(p, n, self._x)
        self._m_set = min(self._torque, p.torque_limit_Nm)
        self._x_set = self._x
        self._cell = self._torque

    def step(self, t_s: float, dt_s: float, speed_rpm: float) -> None:
        """Advance one step; ``speed_rpm`` is the speed at the start of the step."""
        p = self.params
        n = max(speed_rpm, 0.0)
        if self._mode == "speed":
            err = n - self._n_set  # too fast -> more excitation
            u = self._integ + p.kp_per_rpm * err
            # anti-windup (conditional integration): integrate unless saturated and pushing further
            if not ((u >= 1.0 and err > 0.0) or (u <= 0.0 and err < 0.0)):
                self._integ = min(max(self._integ + p.ki_per_rpm_s * err * dt_s, 0.0), 1.0)
            u = self._integ + p.kp_per_rpm * err
        elif self._mode == "torque":
            u = excitation_for_Nm(p, n, self._m_set)
        else:
            u = self._x_set
        u = min(max(u, 0.0), 1.0)
        self._x += (u - self._x) * (1.0 - math.exp(-dt_s / p.excitation_tau_s))  # first-order lag
        self._torque = torque_law_Nm(p, n, self._x)
        # load cell: white noise scaled so the filtered std is noise_Nm, first-order filter
        a = 1.0 - math.exp(-dt_s / p.load_cell_tau_s)
        raw = self._torque
        if self._rng is not None and p.noise_Nm > 0.0:
            raw += p.noise_Nm * math.sqrt((2.0 - a) / a) * float(self._rng.standard_normal())
        self._cell += (raw - self._cell) * a

    @property
    def torque_Nm(self) -> float:
        """True absorbed torque (>= 0): the M_brake of the crank equation."""
        return self._torque

    @property
    def excitation(self) -> float:
        return self._x

    @property
    def mode(self) -> str:
        return self._mode

    def outputs(self) -> dict[str, float]:
        return {
            "brake.torque_Nm": self._cell,
            "brake.speed_setpoint_rpm": self._n_set,
            "brake.excitation": self._x,
            "brake.mode": float(MODE_CODE[self._mode]),
        }

