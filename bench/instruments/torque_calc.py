"""The lab's engine torque, M_ICE = M_brake + J dω/dt (thesis eq. 6.1), computed as the lab would.

Inputs are what the lab had: the *measured* speed (optionally quantised like an encoder/counter
reading and with noise) and the load-cell brake torque. dω/dt comes from a causal second-order
low-pass differentiator H(s) = s wc^2 / (s^2 + 2 zeta wc s + wc^2) (Butterworth for zeta = 0.707).
The brake torque passes through the same low-pass wc^2 / (s^2 + 2 zeta wc s + wc^2), so both
terms of eq. 6.1 carry the same delay and, the equation being linear, the result is the low-passed
true engine torque whenever the inputs are exact. Both filters use the exact ZOH discretisation.

Numerics: the named state (filtered omega and its derivative, filtered brake torque and its
derivative, M_ICE) is advanced by :func:`torque_calc_step`, the one step function (the bench's
compiled loop and :meth:`EngineTorqueCalc.step` call it); both filters are the same ZOH section
(``bench.numerics.zoh``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bench._jit import njit
from bench.component import Component, Input, OperatingPoint, record
from bench.brake.model import BrakeParams
from bench.config import rng
from bench.engine.params import GeometryParams
from bench.numerics.zoh import ZOH2, zoh2_into, zoh2_step

RPM_TO_RAD_S = math.pi / 30.0


@dataclass(frozen=True)
class TorqueCalcParams:
    # J of eq. 6.1. None: the bench's own rotating inertia on the crank (engine + brake: the engine
    # part's, read where the part is built); a number: the lab's own estimate of it (it may be off)
    inertia_kgm2: float | None = field(default=None, metadata=rng(gt=0.0, hi=100.0))
    derivative_cutoff_Hz: float = field(default=5.0, metadata=rng(gt=0.0, hi=500.0))  # E: estimate
    derivative_damping: float = field(default=0.7071, metadata=rng(gt=0.0, hi=5.0))  # Butterworth
    speed_resolution_rpm: float = field(default=0.0, metadata=rng(0.0, 100.0))  # E: 0 = unquantised
    speed_noise_rpm: float = field(default=0.0, metadata=rng(0.0, 100.0))  # E: std per sample (needs rng)


State = np.dtype([
    ("omega_rad_s", "f8"),  # low-passed measured speed
    ("domega_rad_s2", "f8"),  # its derivative
    ("brake_torque_Nm", "f8"),  # low-passed load-cell torque
    ("dbrake_torque_Nm_s", "f8"),
    ("engine_torque_Nm", "f8"),  # M_ICE, eq. 6.1
])
Constants = np.dtype([
    ("inertia_kgm2", "f8"),
    ("speed_resolution_rpm", "f8"),  # 0: unquantised
    ("speed_noise_rpm", "f8"),
    ("noisy", np.int64),  # 1: a noise stream and speed_noise_rpm > 0
])
Outputs = np.dtype([("engine_torque_Nm", "f8")])


@njit(cache=True, _nrt=False)
def torque_calc_step(t_s: float, dt_s: float, s, k, c, y, speed_rpm: float, brake_torque_Nm: float,
                     z: float) -> int:
    """One step of eq. 6.1; ``c`` = the filters' ZOH coefficients for the step, ``z`` the speed
    noise's standard-normal draw (used only when ``k.noisy``). No events."""
    n = speed_rpm  # the speed as the lab's counter would read it: noise, then quantisation
    if k.noisy != 0:
        n += k.speed_noise_rpm * z
    if k.speed_resolution_rpm > 0.0:
        n = np.rint(n / k.speed_resolution_rpm) * k.speed_resolution_rpm  # == round(n / res) * res
    w = n * RPM_TO_RAD_S
    s.omega_rad_s, s.domega_rad_s2 = zoh2_step(c, s.omega_rad_s, s.domega_rad_s2, w)
    s.brake_torque_Nm, s.dbrake_torque_Nm_s = zoh2_step(c, s.brake_torque_Nm, s.dbrake_torque_Nm_s, brake_torque_Nm)
    s.engine_torque_Nm = s.brake_torque_Nm + k.inertia_kgm2 * s.domega_rad_s2  # eq. 6.1
    y.engine_torque_Nm = s.engine_torque_Nm
    return 0


class EngineTorqueCalc(Component):
    """The lab's M_ICE = M_brake + J dω/dt (eq. 6.1) from the measured speed and the load cell."""

    State, Outputs = State, Outputs
    signals = {"engine_torque_Nm": "dyno.engine_torque_calc_Nm"}
    inputs = (Input("speed_rpm", "engine.speed_rpm"), Input("brake_torque_Nm", "brake.torque_Nm"))
    data = ("state", "constants", "coeffs", "y")
    noise_stream = 1
    step_function = staticmethod(torque_calc_step)

    def __init__(self, params: TorqueCalcParams | None = None, rng: np.random.Generator | None = None,
                 bench_inertia_kgm2: float | None = None) -> None:
        """``rng`` drives the speed-measurement noise; ``None`` gives none. ``bench_inertia_kgm2``:
        the bench's rotating inertia, J of eq. 6.1 unless ``params.inertia_kgm2`` sets the lab's
        own (None: the default bench's, the SI engine's and the brake's default inertia)."""
        self.params = p = params or TorqueCalcParams()
        self.rng = rng
        self.noisy = rng is not None and p.speed_noise_rpm > 0.0
        j = p.inertia_kgm2
        if j is None:
            if bench_inertia_kgm2 is None:
                bench_inertia_kgm2 = GeometryParams().inertia_kgm2 + BrakeParams().inertia_kgm2
            j = bench_inertia_kgm2
        self.inertia_kgm2 = float(j)
        self.constants = record(Constants, inertia_kgm2=self.inertia_kgm2, speed_resolution_rpm=p.speed_resolution_rpm,
                                speed_noise_rpm=p.speed_noise_rpm, noisy=1 if self.noisy else 0)
        self.state = record(State)
        self.coeffs = record(ZOH2)
        self.y = record(Outputs)
        self._c_dt = math.nan
        self.reset(0.0, 0.0)

    @classmethod
    def build(cls, params, ctx) -> "EngineTorqueCalc":
        # the bench's J: the engine part's crank inertia (engine + brake, whichever engine)
        return cls(params.torque_calc, rng=ctx.rng(cls.noise_stream),
                   bench_inertia_kgm2=float(ctx.part("engine").constants.crank.inertia_kgm2))

    def measured_speed_rpm(self, speed_rpm: float) -> float:
        """The speed as the lab's counter would read it: noise, then quantisation."""
        p = self.params
        n = float(speed_rpm)
        if self.rng is not None and p.speed_noise_rpm > 0.0:
            n += p.speed_noise_rpm * float(self.rng.standard_normal())
        if p.speed_resolution_rpm > 0.0:
            n = round(n / p.speed_resolution_rpm) * p.speed_resolution_rpm
        return n

    def reset(self, speed_rpm: float, brake_torque_Nm: float) -> None:
        """Steady state: constant speed and brake torque, so M_ICE = M_brake."""
        s = self.state
        s.omega_rad_s, s.domega_rad_s2 = float(speed_rpm) * RPM_TO_RAD_S, 0.0
        s.brake_torque_Nm, s.dbrake_torque_Nm_s = float(brake_torque_Nm), 0.0
        s.engine_torque_Nm = float(brake_torque_Nm)
        self.y.engine_torque_Nm = s.engine_torque_Nm

    def settle(self, point: OperatingPoint, inputs: dict) -> None:
        self.reset(point.speed_rpm, max(point.torque_Nm, 0.0))

    def prepare(self, dt_s: float) -> None:
        """The filters' ZOH coefficients for a step of ``dt_s``."""
        if dt_s != self._c_dt:
            p = self.params
            zoh2_into(self.coeffs, 2.0 * math.pi * p.derivative_cutoff_Hz, p.derivative_damping, dt_s)
            self._c_dt = dt_s

    def step(self, t_s: float, dt_s: float, speed_rpm: float, brake_torque_Nm: float) -> None:
        self.call_step(t_s, dt_s, speed_rpm, brake_torque_Nm)

    @property
    def engine_torque_Nm(self) -> float:
        return float(self.state.engine_torque_Nm)

    @property
    def domega_dt_rad_s2(self) -> float:
        return float(self.state.domega_rad_s2)

    def outputs(self) -> dict[str, float]:
        return self.values()
