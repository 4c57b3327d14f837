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
* Control modes: "speed" (the TES mode, thesis 6.5), "torque" (feed-forward inversion of the
  torque law, the controller knows its calibration), "excitation" (open loop).
* Speed control as a dyno controller does it (e.g. the N/alpha mode of test-bed automation, where
  the dyno holds the speed while the throttle sets the load): the excitation command is
  (a) a feed-forward of the engine torque -- the bench's own estimate M_brake + J domega/dt
  (``dyno.engine_torque_calc_Nm``, the lab's eq. 6.1) or, where the test program knows it, the
  torque it demands (``throttle.torque_demand_Nm``) -- inverted through the torque law, and passed
  through a lead-lag (1 + tau_x s) / (1 + tau_f s) that cancels the field lag tau_x ("forcing": the
  excitation voltage is driven beyond the steady value while the field builds up, limited by
  the [0, 1] command range), plus (b) a PI on the speed error with anti-windup by conditional
  integration at both limits (0: the brake cannot motor; 1: full excitation current). The
  absorb-only limit stays: when the engine makes less torque than the brake's drag, the speed
  sags.
* Load cell: true torque + white noise through a first-order filter; ``noise_Nm`` is the std of
  the *filtered* reading, so it does not depend on the step size.

The crank equation J dω/dt = M_engine − M_brake uses :attr:`EddyCurrentBrake.torque_Nm` (the
true absorbed torque); ``inertia_kgm2`` is the brake's share of J (the engine adds its own).

Numerics: the named state (``State``), parameters (``Params``), per-step coefficients
(``Coeffs``: the lag factors ``1 - exp(-dt/tau)`` and the noise scale, computed once per ``dt_s``)
and outputs are records; :func:`brake_step` is the one step function (the bench's compiled loop
and :meth:`EddyCurrentBrake.step` both call it). An ideal dyno (``experiment.speed_control =
"ideal"``) holds the speed exactly: the brake then publishes the held speed
(``brake.held_speed_rpm``, NaN otherwise), which the engine's crank follows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Literal, Optional

import numpy as np

from bench._jit import njit, py
from bench.component import Component, Input, OperatingPoint, copy_into, record
from bench.config import ConfigError, rng
from bench.settings import constant_fields, fill_constants, replaced, setting
from bench.numerics.libm import libm_pow

Mode = Literal["speed", "torque", "excitation"]


class BrakeMode(IntEnum):
    EXCITATION = 0  # open loop
    SPEED = 1  # PI on the speed (the TES mode)
    TORQUE = 2  # feed-forward inversion of the torque law


MODE_CODE: dict[str, int] = {m.name.lower(): int(m) for m in BrakeMode}
SPEED, TORQUE = int(BrakeMode.SPEED), int(BrakeMode.TORQUE)
FEEDFORWARD = ("off", "measured", "demand")
FF_OFF, FF_MEASURED, FF_DEMAND = range(3)
RPM_TO_RAD_S = math.pi / 30.0


@dataclass(frozen=True)
class BrakeParams:
    # E: estimate (130 kW class)
    rated_power_W: float = setting(130e3, gt=0.0, const='rated_power_W', source='estimate (130 kW class)')
    # E: estimate
    torque_limit_Nm: float = setting(400.0, lo=1.0, hi=100000.0, const='torque_limit_Nm', source='estimate')
    max_speed_rpm: float = field(default=10000.0, metadata=rng(gt=0.0))  # E: estimate
    # speed where the quadratic low-speed branch reaches the torque limit
    knee_speed_rpm: float = setting(1200.0, gt=0.0, const='knee_speed_rpm', source='estimate')  # E: estimate
    excitation_tau_s: float = field(default=0.15, metadata=rng(gt=0.0, hi=5.0))  # E: estimate (SPEC 0.1-0.3 s)
    # drag torque as a fraction of the torque limit at the rated (corner) speed P/M_lim
    drag_fraction: float = setting(0.01, lo=0.0, hi=0.2, const='drag_fraction', source='estimate')  # E: estimate
    inertia_kgm2: float = field(default=0.15, metadata=rng(0.0, 100.0))  # E: estimate (brake share of 0.30)
    noise_Nm: float = field(default=0.5, metadata=rng(0.0, 50.0))  # E: estimate, std of filtered reading
    load_cell_tau_s: float = field(default=0.02, metadata=rng(gt=0.0, hi=5.0))  # E: estimate
    # speed PID around the feed-forward: excitation per rpm of error (n - n_set), integral gain per
    # rpm*s, derivative gain per rpm/s on the measured speed (not the error: a set-point change
    # gives no kick) through a first-order filter. E: estimates, chosen for the default inertia
    # (0.30 kg m2), field lag (0.15 s) and torque limit: the loop crosses over at ~27 rad/s
    # (4.3 Hz) with ~69 deg phase margin (PI alone: ~15 rad/s, ~16 deg); tests/test_brake.py and
    # tests/test_experiments.py hold the speed bands this gives
    kp_per_rpm: float = setting(3.0e-3, lo=0.0, hi=1.0, const='kp_per_rpm', live=True,
                                source='estimate (tuned for 0.30 kg m2)',
                                doc='brake speed controller proportional gain')
    ki_per_rpm_s: float = setting(6.0e-3, lo=0.0, hi=1.0, const='ki_per_rpm_s', live=True,
                                  source='estimate (tuned for 0.30 kg m2)', doc='brake speed controller integral gain')
    kd_s_per_rpm: float = setting(3.0e-4, lo=0.0, hi=1.0, const='kd_s_per_rpm', live=True,
                                  source='estimate (tuned for 0.30 kg m2)',
                                  doc='brake speed controller derivative gain')
    derivative_tau_s: float = field(default=0.01, metadata=rng(gt=0.0, hi=1.0))  # E: estimate
    # feed-forward of the engine torque: "measured" (eq. 6.1 estimate), "demand" (the experiment's
    # torque demand when the throttle follows one, else the estimate), "off" (PI only)
    feedforward: Literal["measured", "demand", "off"] = setting("demand", const='feedforward',
                                                                codes=('off', 'measured', 'demand'))
    # E: the lag the forcing leaves (the lead-lag's denominator time constant), about the engine's
    # own torque rise (manifold filling) so that the brake's torque follows the engine's
    forcing_tau_s: float = field(default=0.09, metadata=rng(gt=0.0, hi=5.0))
    # E: reverse field voltage of the excitation drive, as a fraction of the forward one (a fully
    # controlled thyristor bridge inverts to let the field decay faster; the field, and so the
    # torque, never reverses: the brake still only absorbs)
    reverse_forcing: float = setting(1.0, lo=0.0, hi=1.0, const='reverse_forcing', source='estimate')
    mode: Mode = setting("speed", live=True, doc='control mode (a CAN brake command sets it with its set point)')
    # set points; None: the first operating point's (its speed, the torque it absorbs there, the
    # excitation that takes). A set point given is kept (the speed one must then equal the experiment's)
    speed_setpoint_rpm: Optional[float] = setting(None, lo=0.0, hi=10000.0, live=True,
                                                  doc="speed set point (None: the first operating point's)")
    torque_setpoint_Nm: Optional[float] = setting(None, lo=0.0, hi=100000.0, live=True,
                                                  doc="torque set point in mode 'torque' (None: the operating point's)")
    excitation_setpoint: Optional[float] = setting(None, lo=0.0, hi=1.0, live=True,
                                                   doc="excitation in mode 'excitation' (None: the operating point's)")

    def unread(self, p) -> dict[str, str]:
        """The set points the mode does not hold, and the controller an ideal dyno does not use."""
        out = {}
        for mode, key in (("torque", "torque_setpoint_Nm"), ("excitation", "excitation_setpoint")):
            if self.mode != mode:  # (a CAN brake command brings its own set point with its mode)
                out[f"brake.{key}"] = (f"brake.mode = {self.mode!r} does not hold a {mode} set point (brake.mode = "
                                       f"{mode!r} reads it)")
        if p.experiment.speed_control == "ideal":
            for f in _CONTROL:
                out[f"brake.{f}"] = ("experiment.speed_control = 'ideal' holds the speed at experiment.speed_rpm: the "
                                     "brake's controller is not used (speed_control = 'brake' uses it)")
        return out

    @property
    def rated_speed_rpm(self) -> float:
        """Corner speed where the torque limit meets the power limit."""
        return self.rated_power_W / self.torque_limit_Nm / RPM_TO_RAD_S


# what the brake's speed controller reads (moot when an ideal dyno holds the speed)
_CONTROL = ("mode", "speed_setpoint_rpm", "torque_setpoint_Nm", "excitation_setpoint", "kp_per_rpm", "ki_per_rpm_s",
            "kd_s_per_rpm", "derivative_tau_s", "feedforward", "forcing_tau_s", "reverse_forcing")

State = np.dtype([
    ("mode", np.int64),  # BrakeMode
    ("excitation", "f8"),  # fraction of full
    ("integrator", "f8"),  # speed-PI integrator (excitation)
    ("speed_setpoint_rpm", "f8"),
    ("absorbed_torque_Nm", "f8"),  # true absorbed torque: the crank equation's M_brake
    ("torque_setpoint_Nm", "f8"),
    ("excitation_setpoint", "f8"),
    ("load_cell_Nm", "f8"),  # load-cell reading (filtered)
    ("ff_lowpass", "f8"),  # the lead-lag's state: the feed-forward excitation low-passed with forcing_tau_s
    ("speed_prev_rpm", "f8"),  # the speed the step before (the derivative's backward difference)
    ("speed_rate_rpm_s", "f8"),  # the filtered speed derivative (low-passed with derivative_tau_s)
])
# the step's parameters: the settings that declare a constant (bench.settings), then what is derived
Params = np.dtype(constant_fields(BrakeParams) + [
    ("rated_speed_rpm", "f8"),  # BrakeParams.rated_speed_rpm
    ("noisy", np.int64),  # 1: the load cell adds noise (a noise stream and noise_Nm > 0)
    ("held_speed_rpm", "f8"),  # NaN: the brake absorbs, the speed is free; else an ideal dyno holds it
    ("lead_gain", "f8"),  # tau_x / tau_f - 1: the lead-lag's gain on the high-passed feed-forward
])
Coeffs = np.dtype([
    ("lag", "f8"),  # 1 - exp(-dt / excitation_tau_s)
    ("forcing", "f8"),  # 1 - exp(-dt / forcing_tau_s)
    ("derivative", "f8"),  # 1 - exp(-dt / derivative_tau_s)
    ("cell", "f8"),  # 1 - exp(-dt / load_cell_tau_s)
    ("noise", "f8"),  # noise_Nm * sqrt((2 - a) / a): white-noise std before the load-cell filter
])
Outputs = np.dtype([
    ("load_cell_Nm", "f8"), ("speed_setpoint_rpm", "f8"), ("excitation", "f8"), ("mode", "f8"),
    ("absorbed_torque_Nm", "f8"), ("held_speed_rpm", "f8"),
])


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
def _torque_law(k, speed_rpm: float, excitation: float) -> float:
    x = min(max(excitation, 0.0), 1.0)
    env = _envelope(k.torque_limit_Nm, k.knee_speed_rpm, k.rated_power_W, speed_rpm)
    drag = _drag(k.drag_fraction, k.torque_limit_Nm, k.rated_speed_rpm, speed_rpm)
    return min(drag + x * env, max(env, drag))


@njit(cache=True, inline="always")
def _excitation_for(k, speed_rpm: float, torque_Nm: float) -> float:
    env = _envelope(k.torque_limit_Nm, k.knee_speed_rpm, k.rated_power_W, speed_rpm)
    if env <= 0.0:
        return 0.0
    return min(max((torque_Nm - _drag(k.drag_fraction, k.torque_limit_Nm, k.rated_speed_rpm, speed_rpm)) / env,
                   0.0), 1.0)


def _params(p: BrakeParams, noisy: bool, held_speed_rpm: float = math.nan):
    derived = record(Params, rated_speed_rpm=p.rated_speed_rpm, noisy=1 if noisy else 0, held_speed_rpm=held_speed_rpm,
                     lead_gain=p.excitation_tau_s / p.forcing_tau_s - 1.0)
    return fill_constants(derived, p)


def envelope_Nm(p: BrakeParams, speed_rpm: float) -> float:
    """Full-excitation capacity min(M_lim (n/n_knee)^2, M_lim, P/omega); 0 at and below standstill."""
    return py(_envelope)(p.torque_limit_Nm, p.knee_speed_rpm, p.rated_power_W, speed_rpm)


def drag_Nm(p: BrakeParams, speed_rpm: float) -> float:
    """Viscous drag loss, linear in speed, drag_fraction of M_lim at the rated speed; >= 0."""
    return py(_drag)(p.drag_fraction, p.torque_limit_Nm, p.rated_speed_rpm, speed_rpm)


def torque_law_Nm(p: BrakeParams, speed_rpm: float, excitation: float) -> float:
    """M_b = min(drag + x M_env, max(env, drag)), x clipped to [0, 1]; never negative."""
    return py(_torque_law)(_params(p, False), speed_rpm, excitation)


def excitation_for_Nm(p: BrakeParams, speed_rpm: float, torque_Nm: float) -> float:
    """Inverse of :func:`torque_law_Nm`: the excitation in [0, 1] that absorbs ``torque_Nm``."""
    return py(_excitation_for)(_params(p, False), speed_rpm, torque_Nm)


@njit(cache=True, _nrt=False)
def brake_step(t_s: float, dt_s: float, s, k, c, y, speed_rpm: float, engine_torque_Nm: float,
               demand_torque_Nm: float, z: float) -> int:
    """Advance the brake one step; ``speed_rpm`` and ``engine_torque_Nm`` (the eq. 6.1 estimate) are
    those at the start of the step, ``demand_torque_Nm`` the torque the test program demands now
    (NaN: none), ``z`` the load cell's standard-normal draw (used only when ``k.noisy``). No events."""
    n = max(speed_rpm, 0.0)
    # the speed derivative, s / (1 + T s): the backward difference low-passed (exact for a ramp at
    # any step); it follows the speed in every mode, so a switch to speed control finds it settled
    s.speed_rate_rpm_s += ((n - s.speed_prev_rpm) / dt_s - s.speed_rate_rpm_s) * c.derivative
    s.speed_prev_rpm = n
    if s.mode == SPEED:
        err = n - s.speed_setpoint_rpm  # too fast -> more excitation
        ff = _feedforward(s, k, c, n, engine_torque_Nm, demand_torque_Nm)
        pd = k.kp_per_rpm * err + k.kd_s_per_rpm * s.speed_rate_rpm_s
        u = ff + s.integrator + pd
        # anti-windup (conditional integration): integrate unless saturated and pushing further
        # (at full excitation current, or at no field: the brake cannot motor)
        if not ((u >= 1.0 and err > 0.0) or ((u <= 0.0 and s.excitation <= 0.0) and err < 0.0)):
            s.integrator = min(max(s.integrator + k.ki_per_rpm_s * err * dt_s, -1.0), 1.0)
        u = ff + s.integrator + pd
        u = min(max(u, -k.reverse_forcing), 1.0)  # the drive may reverse the field voltage
        s.excitation = max(s.excitation + (u - s.excitation) * c.lag, 0.0)  # the field decays to 0, no further
    elif s.mode == TORQUE:
        u = _excitation_for(k, n, s.torque_setpoint_Nm)
        s.excitation += (min(max(u, 0.0), 1.0) - s.excitation) * c.lag  # first-order lag
    else:
        s.excitation += (min(max(s.excitation_setpoint, 0.0), 1.0) - s.excitation) * c.lag
    s.absorbed_torque_Nm = _torque_law(k, n, s.excitation)

    # load cell: white noise scaled so the filtered std is noise_Nm, first-order filter
    raw = s.absorbed_torque_Nm
    if k.noisy != 0:
        raw += c.noise * z
    s.load_cell_Nm += (raw - s.load_cell_Nm) * c.cell
    _outputs(s, k, y)
    return 0


@njit(cache=True, inline="always")
def _feedforward(s, k, c, n: float, engine_torque_Nm: float, demand_torque_Nm: float) -> float:
    """The feed-forward excitation: the engine torque inverted through the torque law, through the
    lead-lag (1 + tau_x s) / (1 + tau_f s) (exact for a held input: the low-pass state advances
    first-order with tau_f, the output is x + (tau_x / tau_f - 1) (x - low-pass))."""
    if k.feedforward == FF_OFF:
        return 0.0
    m = demand_torque_Nm if (k.feedforward == FF_DEMAND and demand_torque_Nm == demand_torque_Nm) else engine_torque_Nm
    if not math.isfinite(m):
        return s.ff_lowpass  # no torque known (yet): the feed-forward holds where it is, the PI acts alone
    x = _excitation_for(k, n, max(m, 0.0))
    s.ff_lowpass += (x - s.ff_lowpass) * c.forcing
    return x + k.lead_gain * (x - s.ff_lowpass)


@njit(cache=True, inline="always")
def _outputs(s, k, y) -> None:
    y.load_cell_Nm = s.load_cell_Nm
    y.speed_setpoint_rpm = s.speed_setpoint_rpm
    y.excitation = s.excitation
    y.mode = s.mode
    y.absorbed_torque_Nm = s.absorbed_torque_Nm
    y.held_speed_rpm = k.held_speed_rpm


class EddyCurrentBrake(Component):
    """The dynamometer: absorbs the engine's torque on the crank, in speed, torque or open
    excitation control (an ideal dyno holds the speed instead)."""

    State, Outputs = State, Outputs
    signals = {"load_cell_Nm": "brake.torque_Nm", "speed_setpoint_rpm": "brake.speed_setpoint_rpm",
               "excitation": "brake.excitation", "mode": "brake.mode",
               "absorbed_torque_Nm": "brake.absorbed_torque_Nm", "held_speed_rpm": "brake.held_speed_rpm"}
    # the speed and the eq. 6.1 torque at the start of the step; the test program's torque demand now
    inputs = (Input("speed_rpm", "engine.speed_rpm", feedthrough=False),
              Input("engine_torque_Nm", "dyno.engine_torque_calc_Nm", feedthrough=False),
              Input("demand_torque_Nm", "throttle.torque_demand_Nm"))
    data = ("state", "constants", "coeffs", "y")
    noise_stream = 0
    step_function = staticmethod(brake_step)

    def __init__(self, params: BrakeParams | None = None, rng: np.random.Generator | None = None,
                 held_speed_rpm: float = math.nan) -> None:
        """``rng`` drives the load-cell noise (``None``: a noise-free load cell); ``held_speed_rpm``
        makes it an ideal dyno that holds that speed (NaN: the brake absorbs, the speed is free)."""
        self.params = p = params or BrakeParams()
        self.rng = rng
        if p.mode not in MODE_CODE:
            raise ConfigError(f"brake.mode: {p.mode!r} is not allowed; use one of 'speed', 'torque', 'excitation'")
        self.noisy = rng is not None and p.noise_Nm > 0.0
        self.constants = _params(p, self.noisy, held_speed_rpm)  # the step's parameters (a record)
        self.state = record(State, mode=MODE_CODE[p.mode])
        self.coeffs = record(Coeffs)
        self.y = record(Outputs)
        self._c_dt = math.nan
        self.crank_total_inertia_kgm2 = p.inertia_kgm2  # the crank's whole inertia (the bench sets it)
        if p.torque_setpoint_Nm is not None and p.torque_setpoint_Nm > p.torque_limit_Nm:
            raise ConfigError(f"brake.torque_setpoint_Nm ({p.torque_setpoint_Nm:g} Nm) exceeds brake.torque_limit_Nm "
                              f"({p.torque_limit_Nm:g} Nm)")
        self.reset(p.speed_setpoint_rpm if p.speed_setpoint_rpm is not None else 2000.0, 0.0)  # idle at the set speed

    @classmethod
    def build(cls, params, ctx) -> "EddyCurrentBrake":
        exp = params.experiment
        sp = params.brake.speed_setpoint_rpm
        if sp is not None and sp != exp.speed_rpm:
            raise ConfigError(f"brake.speed_setpoint_rpm = {sp:g} rpm and experiment.speed_rpm = {exp.speed_rpm:g} rpm "
                              "disagree: the experiment runs the brake at its speed; set one of them")
        part = cls(params.brake, rng=ctx.rng(cls.noise_stream),
                   held_speed_rpm=exp.speed_rpm if exp.speed_control == "ideal" else math.nan)
        part.crank_total_inertia_kgm2 = params.inertia_kgm2  # (its step limit: the whole crank's)
        return part

    # ---- settings ----
    @classmethod
    def crank_inertia_kgm2(cls, params) -> float:
        return params.brake.inertia_kgm2

    def set_setting(self, key: str, value, by: str = "") -> bool:
        """Live settings: the controller's gains (the constants record rebuilt in place), the mode
        and the set points (through the commands below, which check them against the machine)."""
        name = key.removeprefix("brake.")
        if name == key:
            return False
        if name == "mode":
            self.set_mode(value)
        elif name == "speed_setpoint_rpm":
            self.set_speed_setpoint(value)
        elif name == "torque_setpoint_Nm":
            self.set_torque_setpoint(value)
        elif name == "excitation_setpoint":
            self.set_excitation(value)
        else:
            self.params = replaced(self.params, name, value)
            copy_into(self.constants, _params(self.params, self.noisy, float(self.constants.held_speed_rpm)))
            self._c_dt = math.nan
        return True

    def get_setting(self, key: str):
        name = key.removeprefix("brake.")
        if name == key:
            raise KeyError(key)
        if name == "mode":
            return self.mode
        if name in ("speed_setpoint_rpm", "torque_setpoint_Nm", "excitation_setpoint"):
            return float(self.state[name])
        return getattr(self.params, name)

    def check_step(self, dt_s: float) -> None:
        """A ConfigError when ``dt_s`` is too large for the crank (explicit Euler) closed by the
        brake's speed loop. With the excitation lag tau, the loop's poles are those of tau J s^2 +
        J s + k = 0 (k: the brake's torque per rad/s of speed error, kp x 30/pi x the torque
        limit); explicit Euler is stable for dt < 2 zeta / omega_n, which is J / k; half of that is
        asked for. (Nothing to check when an ideal dyno holds the speed or the brake does not
        control it.)"""
        bp = self.params
        if not math.isnan(float(self.constants.held_speed_rpm)) or bp.mode != "speed" or bp.kp_per_rpm <= 0.0:
            return
        j = self.crank_total_inertia_kgm2
        k = bp.kp_per_rpm * 30.0 / math.pi * bp.torque_limit_Nm
        limit = 0.5 * j / k
        if dt_s > limit:
            raise ConfigError(
                f"--dt {dt_s:g} s is too large for the crank: with an inertia of {j:g} kg m2 (engine + brake) and "
                f"the brake's speed loop (brake.kp_per_rpm {bp.kp_per_rpm:g}, torque limit {bp.torque_limit_Nm:g} Nm) "
                f"the step must be at most {limit:.3g} s; use a smaller --dt, a larger inertia or a smaller "
                "brake.kp_per_rpm")

    # ---- commands (experiments, CAN) ----
    def set_mode(self, mode: str) -> None:
        if mode not in MODE_CODE:
            raise ConfigError(f"brake.mode: {mode!r} is not allowed; use one of 'speed', 'torque', 'excitation'")
        s = self.state
        if mode == "speed" and self.mode != "speed":
            # bumpless transfer: the feed-forward's low-pass and the integrator start where the
            # excitation is (the next step's feed-forward takes over from there)
            s.ff_lowpass = s.excitation if self.params.feedforward != "off" else 0.0
            s.integrator = s.excitation - s.ff_lowpass
        s.mode = MODE_CODE[mode]
        _py_outputs(s, self.constants, self.y)

    def set_speed_setpoint(self, rpm: float) -> None:
        self.state.speed_setpoint_rpm = self._checked("brake.speed_setpoint_rpm", rpm, 0.0, self.params.max_speed_rpm)
        _py_outputs(self.state, self.constants, self.y)

    def set_torque_setpoint(self, torque_Nm: float) -> None:
        self.state.torque_setpoint_Nm = self._checked("brake.torque_setpoint_Nm", torque_Nm, 0.0,
                                                      self.params.torque_limit_Nm)

    def set_excitation(self, x: float) -> None:
        self.state.excitation_setpoint = self._checked("brake.excitation_setpoint", x, 0.0, 1.0)

    @staticmethod
    def _checked(key: str, v: float, lo: float, hi: float) -> float:
        v = float(v)
        if not (lo <= v <= hi):  # also rejects NaN
            raise ConfigError(f"{key}: {v!r} is outside the allowed range [{lo}, {hi}]")
        return v

    # ---- state ----
    def reset(self, speed_rpm: float, absorbed_torque_Nm: float) -> None:
        """Steady state absorbing ``absorbed_torque_Nm`` at ``speed_rpm`` (clipped to what the
        machine can absorb there). The set points not given in the parameters adopt this operating
        point, so whichever mode is active starts steady (PI integrator = excitation, zero error)."""
        p, s = self.params, self.state
        n = max(float(speed_rpm), 0.0)
        x = excitation_for_Nm(p, n, absorbed_torque_Nm)
        torque = torque_law_Nm(p, n, x)
        s.excitation = x
        s.speed_setpoint_rpm = min(n, p.max_speed_rpm) if p.speed_setpoint_rpm is None else p.speed_setpoint_rpm
        s.absorbed_torque_Nm = torque
        s.torque_setpoint_Nm = min(torque, p.torque_limit_Nm) if p.torque_setpoint_Nm is None else p.torque_setpoint_Nm
        s.excitation_setpoint = x if p.excitation_setpoint is None else p.excitation_setpoint
        s.load_cell_Nm = torque
        # the feed-forward sees this operating point's torque: the PI integrator holds the rest
        ff = 0.0 if p.feedforward == "off" else x
        s.ff_lowpass = ff
        s.integrator = x - ff
        s.speed_prev_rpm = n
        s.speed_rate_rpm_s = 0.0
        _py_outputs(s, self.constants, self.y)

    def settle(self, point: OperatingPoint, inputs: dict) -> None:
        self.reset(point.speed_rpm, max(point.torque_Nm, 0.0))

    def prepare(self, dt_s: float) -> None:
        """The per-step constants for a step of ``dt_s`` (``coeffs``)."""
        if dt_s != self._c_dt:
            p, c = self.params, self.coeffs
            c.lag = 1.0 - math.exp(-dt_s / p.excitation_tau_s)
            c.forcing = 1.0 - math.exp(-dt_s / p.forcing_tau_s)
            c.derivative = 1.0 - math.exp(-dt_s / p.derivative_tau_s)
            a = 1.0 - math.exp(-dt_s / p.load_cell_tau_s)
            c.cell = a
            c.noise = p.noise_Nm * math.sqrt((2.0 - a) / a) if self.noisy else 0.0
            self._c_dt = dt_s

    def step(self, t_s: float, dt_s: float, speed_rpm: float, engine_torque_Nm: float = math.nan,
             demand_torque_Nm: float = math.nan) -> None:
        """Advance one step; ``speed_rpm`` and ``engine_torque_Nm`` (the torque feed-forward; NaN:
        none) are those at the start of the step, ``demand_torque_Nm`` a demanded torque (NaN: none)."""
        self.call_step(t_s, dt_s, speed_rpm, engine_torque_Nm, demand_torque_Nm)

    @property
    def torque_Nm(self) -> float:
        """True absorbed torque (>= 0): the M_brake of the crank equation."""
        return float(self.state.absorbed_torque_Nm)

    @property
    def excitation(self) -> float:
        return float(self.state.excitation)

    @property
    def mode(self) -> str:
        return BrakeMode(int(self.state.mode)).name.lower()

    def outputs(self) -> dict[str, float]:
        """The logged signals (load cell, set point, excitation, mode)."""
        v = self.values()
        return {k: v[k] for k in ("brake.torque_Nm", "brake.speed_setpoint_rpm", "brake.excitation", "brake.mode")}


_py_outputs = py(_outputs)
