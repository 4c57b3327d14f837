"""The throttle command: the set point the servo follows, from the source in control.

Sources (``Source``): the experiment's torque demand (throttle from the inverse stationary map at
the experiment's speed, thesis 5.6; optionally trimmed by a PI on the lab's eq. 6.1 torque), a
fixed throttle (stationary experiments), the signal generator (TES loop, thesis 6.5), a CAN
client's set point, or the safe state (throttle closed). The command is clipped to the servo's
travel.

The PI trim reads the eq. 6.1 torque of the step before (the torque calculation steps after the
engine); its integrator is limited to +-15 deg (anti-windup). The inverse map is tabulated once
per bench (``torque -> plate angle``, 241 points over the experiment's torque range) from the
engine's own inverse (``Engine.throttle_for_torque``).
"""

from __future__ import annotations

import math
from enum import IntEnum

import numpy as np

from bench._jit import njit
from bench.component import Component, Input, OperatingPoint, record
from bench.config import ConfigError
from bench.settings import action
from bench.control.demand import demand_record, torque_demand_Nm
from bench.numerics.interp import interp_np


class Source(IntEnum):
    EXPERIMENT = 0
    SIGNAL_GENERATOR = 1
    CAN = 2
    SAFE = 3


SOURCES: tuple[str, ...] = tuple(s.name.lower() for s in Source)
EXPERIMENT, SIGNAL_GENERATOR, CAN, SAFE = (int(Source.EXPERIMENT), int(Source.SIGNAL_GENERATOR), int(Source.CAN),
                                           int(Source.SAFE))
PI_LIMIT_DEG = 15.0  # anti-windup limit of the PI trim's integrator (E)

State = np.dtype([
    ("source", np.int64),  # Source
    ("can_deg", "f8"),  # a CAN client's set point
    ("pi_integral_deg", "f8"),  # the torque PI's integrator
    # the safe state's ramp: from safe_from_deg at safe_t0_s down at safe_rate_deg_per_s
    ("safe_from_deg", "f8"), ("safe_t0_s", "f8"), ("safe_rate_deg_per_s", "f8"),
])
Constants = np.dtype([
    ("fixed", np.int64),  # 1: stationary at a fixed throttle_deg
    ("throttle_deg", "f8"),
    ("pi", np.int64),  # 1: PI trim on the eq. 6.1 torque
    ("kp_deg_per_Nm", "f8"), ("ki_deg_per_Nm_s", "f8"),
    ("travel_min_deg", "f8"), ("travel_max_deg", "f8"),
])
Outputs = np.dtype([
    ("command_deg", "f8"),
    ("torque_demand_Nm", "f8"),  # the experiment's torque demand while it sets the throttle, else NaN
])


@njit(cache=True, inline="always")
def setpoint_deg(s, k, d, t_s: float, dt_s: float, table_tq: np.ndarray, table_th: np.ndarray,
                 siggen_deg: float, calc_Nm: float, has_calc: bool) -> float:
    """The set point of the source in control (before the travel clip); the PI integrator
    advances. ``has_calc`` False: no eq. 6.1 torque yet (zero error)."""
    src = s.source
    if src == CAN:
        return s.can_deg
    if src == SAFE:  # ramped to the idle position (a snap closed floods the cylinders with wall film)
        return max(k.travel_min_deg, s.safe_from_deg - s.safe_rate_deg_per_s * max(t_s - s.safe_t0_s, 0.0))
    if src == SIGNAL_GENERATOR:
        return siggen_deg
    if k.fixed != 0:
        return k.throttle_deg
    demand = torque_demand_Nm(d, t_s)
    sp = interp_np(demand, table_tq, table_th)
    if k.pi != 0:
        err = demand - (calc_Nm if has_calc else demand)
        s.pi_integral_deg += k.ki_deg_per_Nm_s * err * dt_s
        s.pi_integral_deg = min(max(s.pi_integral_deg, -PI_LIMIT_DEG), PI_LIMIT_DEG)
        sp += k.kp_deg_per_Nm * err + s.pi_integral_deg
    return sp


@njit(cache=True, _nrt=False)
def throttle_command_step(t_s: float, dt_s: float, s, k, demand, table_torque_Nm: np.ndarray,
                          table_throttle_deg: np.ndarray, y, siggen_deg: float, torque_calc_Nm: float) -> int:
    sp = setpoint_deg(s, k, demand, t_s, dt_s, table_torque_Nm, table_throttle_deg, siggen_deg, torque_calc_Nm, True)
    y.command_deg = min(max(sp, k.travel_min_deg), k.travel_max_deg)
    y.torque_demand_Nm = torque_demand_Nm(demand, t_s) if (s.source == EXPERIMENT and k.fixed == 0) else math.nan
    return 0


_NO_TABLE = (np.array([0.0, 1.0]), np.array([0.0, 0.0]))


class ThrottleCommand(Component):
    roles = ("throttle_command",)
    Outputs, State = Outputs, State
    signals = {"command_deg": "throttle.command_deg", "torque_demand_Nm": "throttle.torque_demand_Nm"}
    inputs = (Input("siggen_deg", "signal_generator.value_deg"),
              Input("torque_calc_Nm", "dyno.engine_torque_calc_Nm", feedthrough=False))
    data = ("state", "constants", "demand", "table_torque_Nm", "table_throttle_deg", "y")
    step_function = staticmethod(throttle_command_step)

    def __init__(self, experiment, servo, engine=None, source: str = "experiment") -> None:
        """``experiment``: ExperimentParams; ``servo``: ServoParams (the travel); ``engine``: an
        Engine for the inverse map (needed when the experiment's torque demand sets the throttle)."""
        self.experiment = exp = experiment
        self.constants = record(
            Constants, fixed=1 if (exp.kind == "stationary" and exp.throttle_deg >= 0.0) else 0,
            throttle_deg=exp.throttle_deg, pi=1 if exp.torque_pi else 0, kp_deg_per_Nm=exp.torque_pi_kp_deg_per_Nm,
            ki_deg_per_Nm_s=exp.torque_pi_ki_deg_per_Nm_s, travel_min_deg=servo.travel_min_deg,
            travel_max_deg=servo.travel_max_deg)
        self.demand = demand_record(exp)
        self.state = record(State, source=SOURCES.index(source))
        self.y = record(Outputs)
        self._engine = engine
        self.own_source = source  # the source a client's release hands the throttle back to
        self.table_torque_Nm, self.table_throttle_deg = _NO_TABLE
        self._table_built = False
        if self.needs_table():
            self.build_table()

    @classmethod
    def build(cls, params, ctx) -> "ThrottleCommand":
        exp = params.experiment
        return cls(exp, params.servo, engine=ctx.part("engine"),
                   source="signal_generator" if exp.kind == "tes" else "experiment")

    # ---- live settings (CAN)
    @classmethod
    def extra_settings(cls) -> list:
        return [
            action("throttle_command.can_setpoint_deg", "the CAN client's throttle set point (it takes control)",
                   kind="f8", unit="deg", lower=0.0, upper=90.0, type_=float),
            action("throttle_command.source", "who sets the throttle: " + ", ".join(SOURCES), kind="word", type_=str),
            action("throttle_command.release", "control back to the configuration's own source"),
            action("throttle_command.safe", "the safe state: ramp from from_deg at t_s to the idle position at "
                   "rate_deg_per_s", type_=dict),  # (its value: those three numbers)
        ]

    def set_setting(self, key: str, value, by: str = "") -> bool:
        if key == "throttle_command.can_setpoint_deg":
            self.set_can(value)
        elif key == "throttle_command.source":
            self.set_source(value)
        elif key == "throttle_command.release":
            self.set_source(self.own_source)
        elif key == "throttle_command.safe":
            self.set_safe(value["t_s"], value["from_deg"], value["rate_deg_per_s"])
        else:
            return False
        return True

    # ---- the inverse stationary map
    def needs_table(self) -> bool:
        """True when the set point comes from the experiment's torque demand."""
        return self.state.source == int(Source.EXPERIMENT) and self.constants.fixed == 0

    def build_table(self) -> None:
        """Inverse stationary map at the experiment speed, tabulated once (torque -> plate angle)."""
        if self._table_built:
            return
        exp = self.experiment
        lo, hi = exp.torque_range_Nm()
        self._check_reachable(hi)
        tq = np.linspace(min(lo, 0.0) - 20.0, max(hi, 0.0) + 40.0, 241)
        th = np.array([self._engine.throttle_for_torque(float(t), exp.speed_rpm, flush=False) for t in tq])
        self._engine.flush_memo()
        self.table_torque_Nm, self.table_throttle_deg = tq, th
        self._table_built = True

    # a demand this much above full load is refused: the run would hold wide-open throttle and never
    # reach it (the tolerance covers the PI trim's and the map's own rounding)
    REACH_TOLERANCE_NM = 1.0

    def _check_reachable(self, hi_Nm: float) -> None:
        """ConfigError when the experiment asks for more torque than the engine gives at wide-open
        throttle at the experiment's speed (the run would clip the demand and report less, silently)."""
        exp = self.experiment
        wot_Nm = self._engine.max_torque_Nm(exp.speed_rpm)
        if hi_Nm <= wot_Nm + self.REACH_TOLERANCE_NM:
            return
        keys = {"torque_step": "experiment.torque_Nm / torque_to_Nm",
                "sine_load": "experiment.torque_Nm + amplitude_Nm"}.get(exp.kind, "experiment.torque_Nm")
        raise ConfigError(f"{keys}: the torque demand reaches {hi_Nm:g} Nm, but the engine gives at most "
                          f"{wot_Nm:.1f} Nm at {exp.speed_rpm:g} rpm (wide-open throttle on its stationary map): "
                          f"the run would hold full throttle and never reach it; ask for at most {wot_Nm:.0f} Nm "
                          "at this speed")

    def throttle_for_torque(self, torque_Nm: float) -> float:
        self.build_table()
        return float(np.interp(torque_Nm, self.table_torque_Nm, self.table_throttle_deg))

    # ---- sources
    @property
    def source(self) -> str:
        return SOURCES[int(self.state.source)]

    def set_source(self, src: str) -> None:
        if src not in SOURCES:
            raise ValueError(f"throttle source: {src!r} is not one of {', '.join(SOURCES)}")
        self.state.source = SOURCES.index(src)
        if self.needs_table():
            self.build_table()

    def set_safe(self, t_s: float, from_deg: float, rate_deg_per_s: float) -> None:
        """The safe state from ``t_s``: the set point ramps from ``from_deg`` down to the travel
        minimum (the idle position) at ``rate_deg_per_s`` (inf: at once)."""
        s = self.state
        s.safe_t0_s, s.safe_from_deg = float(t_s), float(from_deg)
        s.safe_rate_deg_per_s = float(rate_deg_per_s) if rate_deg_per_s > 0 else math.inf
        self.set_source("safe")

    def set_can(self, angle_deg: float) -> None:
        self.state.can_deg = float(angle_deg)
        self.set_source("can")

    # ---- protocol
    def setpoint(self, t_s: float, dt_s: float, siggen_deg: float, torque_calc_Nm: float | None) -> float:
        """The set point now (before the travel clip), as the step computes it."""
        return float(setpoint_deg(self.state, self.constants, self.demand, float(t_s), float(dt_s),
                                  self.table_torque_Nm, self.table_throttle_deg, float(siggen_deg),
                                  0.0 if torque_calc_Nm is None else float(torque_calc_Nm),
                                  torque_calc_Nm is not None))

    def settle(self, point: OperatingPoint, inputs: dict) -> None:
        """The first set point with the demand met (no torque error), clipped to the travel: the
        operating point's throttle."""
        self.state.pi_integral_deg = 0.0
        sp = self.setpoint(point.t_s, 0.0, inputs["siggen_deg"], None)
        k = self.constants
        self.y.command_deg = min(max(sp, k.travel_min_deg), k.travel_max_deg)
        self.y.torque_demand_Nm = (float(torque_demand_Nm(self.demand, float(point.t_s))) if self.needs_table()
                                   else math.nan)
        point.throttle_deg = float(self.y.command_deg)

    def step(self, t_s: float, dt_s: float, siggen_deg: float, torque_calc_Nm: float) -> None:
        self.call_step(t_s, dt_s, siggen_deg, torque_calc_Nm)
