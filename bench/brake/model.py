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

Numerics: the brake's state is a float array (slots ``S_*``) advanced by :func:`brake_step`, a
plain function of floats and arrays that numba compiles (``bench._jit``); the bench's compiled
step loop (``bench.dyno``) calls it too, so both paths run the same code. The per-step
constants that depend only on the parameters and ``dt_s`` (the lag factors ``1 - exp(-dt/tau)``,
the noise scale) are computed once per ``dt_s`` with the same expressions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from bench._jit import njit
from bench.brake.libm import libm_pow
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


# ---- brake state slots (EddyCurrentBrake._s) ----
S_MODE = 0  # MODE_CODE of the active control mode
S_X = 1  # excitation (fraction of full)
S_INTEG = 2  # speed-PI integrator (excitation)
S_NSET = 3  # speed set point, rpm
S_TORQUE = 4  # true absorbed torque, Nm
S_MSET = 5  # torque set point, Nm
S_XSET = 6  # excitation set point
S_CELL = 7  # load-cell reading (filtered), Nm
N_STATE = 8

# ---- parameter slots (EddyCurrentBrake._k) ----
K_LIM = 0  # torque_limit_Nm
K_KNEE = 1  # knee_speed_rpm
K_POWER = 2  # rated_power_W
K_DRAG = 3  # drag_fraction
K_RATED = 4  # rated_speed_rpm
K_KP = 5
K_KI = 6
K_NOISY = 7  # 1: the load cell adds noise (an rng and noise_Nm > 0)
N_PARAM = 8

# ---- per-dt constants (EddyCurrentBrake.coeffs(dt_s)) ----
C_LAG = 0  # 1 - exp(-dt / excitation_tau_s)
C_CELL = 1  # 1 - exp(-dt / load_cell_tau_s)
C_NOISE = 2  # noise_Nm * sqrt((2 - a) / a): white-noise std before the load-cell filter
N_COEFF = 3


def _py(f):
    """The plain-Python function behind a (possibly) compiled one."""
    return getattr(f, "py_func", f)


@njit(cache=True, inline="always")
def _envelope(lim: float, knee: float, power: float, speed_rpm: float) -> float:
    n = max(speed_rpm, 0.0)
    omega = n * RPM_TO_RAD_S
    if omega <= 0.0:  # standstill, or a speed so small (subnormal) that omega underflows to 0
        return 0.0
    return min(lim * libm_pow(n / knee, 2.0), lim, power / omega)


@njit(cache=True, inline="always")
def _drag(drag_fraction: float, lim: float, rated_rpm: float, speed_rpm: float) -> float:
    return drag_fraction * lim * max(speed_rpm, 0.0) / rated_rpm


@njit(cache=True, inline="always")
def _torque_law(k: np.ndarray, speed_rpm: float, excitation: float) -> float:
    x = min(max(excitation, 0.0), 1.0)
    env = _envelope(k[K_LIM], k[K_KNEE], k[K_POWER], speed_rpm)
    drag = _drag(k[K_DRAG], k[K_LIM], k[K_RATED], speed_rpm)
    return min(drag + x * env, max(env, drag))


@njit(cache=True, inline="always")
def _excitation_for(k: np.ndarray, speed_rpm: float, torque_Nm: float) -> float:
    env = _envelope(k[K_LIM], k[K_KNEE], k[K_POWER], speed_rpm)
    if env <= 0.0:
        return 0.0
    return min(max((torque_Nm - _drag(k[K_DRAG], k[K_LIM], k[K_RATED], speed_rpm)) / env, 0.0), 1.0)


def _packed(p: BrakeParams, noisy: bool) -> np.ndarray:
    k = np.zeros(N_PARAM)
    k[K_LIM], k[K_KNEE], k[K_POWER] = p.torque_limit_Nm, p.knee_speed_rpm, p.rated_power_W
    k[K_DRAG], k[K_RATED] = p.drag_fraction, p.rated_speed_rpm
    k[K_KP], k[K_KI] = p.kp_per_rpm, p.ki_per_rpm_s
    k[K_NOISY] = 1.0 if noisy else 0.0
    return k


def envelope_Nm(p: BrakeParams, speed_rpm: float) -> float:
    """Full-excitation capacity min(M_lim (n/n_knee)^2, M_lim, P/omega); 0 at and below standstill."""
    return _py(_envelope)(p.torque_limit_Nm, p.knee_speed_rpm, p.rated_power_W, speed_rpm)


def drag_Nm(p: BrakeParams, speed_rpm: float) -> float:
    """Viscous drag loss, linear in speed, drag_fraction of M_lim at the rated speed; >= 0."""
    return _py(_drag)(p.drag_fraction, p.torque_limit_Nm, p.rated_speed_rpm, speed_rpm)


def torque_law_Nm(p: BrakeParams, speed_rpm: float, excitation: float) -> float:
    """M_b = min(drag + x M_env, max(env, drag)), x clipped to [0, 1]; never negative."""
    return _py(_torque_law)(_packed(p, False), speed_rpm, excitation)


def excitation_for_Nm(p: BrakeParams, speed_rpm: float, torque_Nm: float) -> float:
    """Inverse of :func:`torque_law_Nm`: the excitation in [0, 1] that absorbs ``torque_Nm``."""
    return _py(_excitation_for)(_packed(p, False), speed_rpm, torque_Nm)


@njit(cache=True, _nrt=False)
def brake_step(s: np.ndarray, k: np.ndarray, c: np.ndarray, dt_s: float, speed_rpm: float, z: float) -> None:
    """Advance the brake state ``s`` one step; ``speed_rpm`` at the start of the step, ``z`` the
    load cell's standard-normal draw (used only when ``k[K_NOISY]``), ``c`` = coeffs(dt_s)."""
    n = max(speed_rpm, 0.0)
    mode = s[S_MODE]
    if mode == 1.0:  # speed
        err = n - s[S_NSET]  # too fast -> more excitation
        u = s[S_INTEG] + k[K_KP] * err
        # anti-windup (conditional integration): integrate unless saturated and pushing further
        if not ((u >= 1.0 and err > 0.0) or (u <= 0.0 and err < 0.0)):
            s[S_INTEG] = min(max(s[S_INTEG] + k[K_KI] * err * dt_s, 0.0), 1.0)
        u = s[S_INTEG] + k[K_KP] * err
    elif mode == 2.0:  # torque
        u = _excitation_for(k, n, s[S_MSET])
    else:
        u = s[S_XSET]
    u = min(max(u, 0.0), 1.0)
    s[S_X] += (u - s[S_X]) * c[C_LAG]  # first-order lag
    s[S_TORQUE] = _torque_law(k, n, s[S_X])
    # load cell: white noise scaled so the filtered std is noise_Nm, first-order filter
    raw = s[S_TORQUE]
    if k[K_NOISY] != 0.0:
        raw += c[C_NOISE] * z
    s[S_CELL] += (raw - s[S_CELL]) * c[C_CELL]


class EddyCurrentBrake:
    def __init__(self, params: BrakeParams | None = None, rng: np.random.Generator | None = None) -> None:
        """``rng`` drives the load-cell noise; ``None`` gives a noise-free load cell."""
        self.params = params or BrakeParams()
        self._rng = rng
        p = self.params
        if p.mode not in MODE_CODE:
            raise ConfigError(f"brake.mode: {p.mode!r} is not allowed; use one of 'speed', 'torque', 'excitation'")
        self.noisy = rng is not None and p.noise_Nm > 0.0
        self._k = _packed(p, self.noisy)
        self._s = np.zeros(N_STATE)
        self._s[S_MODE] = MODE_CODE[p.mode]
        self._c_dt = math.nan
        self._c = np.zeros(N_COEFF)
        self.reset(p.speed_setpoint_rpm, 0.0)  # idle brake at the set speed
        self.set_torque_setpoint(p.torque_setpoint_Nm)
        self.set_excitation(p.excitation_setpoint)

    # ---- commands (experiments, CAN) ----
    def set_mode(self, mode: str) -> None:
        if mode not in MODE_CODE:
            raise ConfigError(f"brake.mode: {mode!r} is not allowed; use one of 'speed', 'torque', 'excitation'")
        s = self._s
        if mode == "speed" and self.mode != "speed":
            s[S_INTEG] = s[S_X]  # bumpless transfer: PI starts from the present excitation
        s[S_MODE] = MODE_CODE[mode]

    def set_speed_setpoint(self, rpm: float) -> None:
        self._s[S_NSET] = self._checked("brake.speed_setpoint_rpm", rpm, 0.0, self.params.max_speed_rpm)

    def set_torque_setpoint(self, torque_Nm: float) -> None:
        self._s[S_MSET] = self._checked("brake.torque_setpoint_Nm", torque_Nm, 0.0, self.params.torque_limit_Nm)

    def set_excitation(self, x: float) -> None:
        self._s[S_XSET] = self._checked("brake.excitation_setpoint", x, 0.0, 1.0)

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
        p, s = self.params, self._s
        n = max(float(speed_rpm), 0.0)
        x = excitation_for_Nm(p, n, absorbed_torque_Nm)
        torque = torque_law_Nm(p, n, x)
        s[S_X] = x
        s[S_INTEG] = x
        s[S_NSET] = min(n, p.max_speed_rpm)
        s[S_TORQUE] = torque
        s[S_MSET] = min(torque, p.torque_limit_Nm)
        s[S_XSET] = x
        s[S_CELL] = torque

    def coeffs(self, dt_s: float) -> np.ndarray:
        """The per-step constants for a step of ``dt_s`` (see ``C_*``)."""
        if dt_s != self._c_dt:
            p, c = self.params, self._c
            c[C_LAG] = 1.0 - math.exp(-dt_s / p.excitation_tau_s)
            a = 1.0 - math.exp(-dt_s / p.load_cell_tau_s)
            c[C_CELL] = a
            c[C_NOISE] = p.noise_Nm * math.sqrt((2.0 - a) / a) if self.noisy else 0.0
            self._c_dt = dt_s
        return self._c

    def draw_noise(self, n: int) -> np.ndarray | None:
        """The load cell's next ``n`` standard-normal draws (None without noise)."""
        return self._rng.standard_normal(n) if self.noisy else None

    def step(self, t_s: float, dt_s: float, speed_rpm: float) -> None:
        """Advance one step; ``speed_rpm`` is the speed at the start of the step."""
        z = float(self._rng.standard_normal()) if self.noisy else 0.0
        brake_step(self._s, self._k, self.coeffs(dt_s), float(dt_s), float(speed_rpm), z)

    @property
    def torque_Nm(self) -> float:
        """True absorbed torque (>= 0): the M_brake of the crank equation."""
        return float(self._s[S_TORQUE])

    @property
    def excitation(self) -> float:
        return float(self._s[S_X])

    @property
    def mode(self) -> str:
        return _MODE_NAME[int(self._s[S_MODE])]

    def outputs(self) -> dict[str, float]:
        s = self._s.tolist()
        return {
            "brake.torque_Nm": s[S_CELL],
            "brake.speed_setpoint_rpm": s[S_NSET],
            "brake.excitation": s[S_X],
            "brake.mode": s[S_MODE],
        }


_MODE_NAME = {v: k for k, v in MODE_CODE.items()}
