"""The bench part that switches the faults (SPEC 18) and publishes their effective values.

Each fault ``i`` is active in the step from ``t`` when a CAN command forces it on, or, with no
command in force, when it is enabled and ``start_s <= t < start_s + duration_s``. The part
writes every fault's effective value (its magnitude while active, the healthy value otherwise)
to its ``fault.*`` outputs and fills the engine's fault record ``fault.engine``
(``bench.engine.core.FAULTS``). A switch on or off is the event ``switched``: the switches are
kept (time, fault, on/off, by schedule or command) for run.json.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from bench._jit import njit
from bench.component import Component, OperatingPoint, record
from bench.config import to_dict
from bench.engine.core import FAULTS as ENGINE_FAULTS
from bench.faults import FAULT_NAMES, FaultParams, fault_index
from bench.settings import action, constant_fields, fill_constants

_FORCE = {0: None, 1: False, 2: True}  # a fault switch's value -> FaultSchedule.force's ``on``

log = logging.getLogger(__name__)

N = len(FAULT_NAMES)
(INTAKE_LEAK, SAMPLE_LINE_LEAK, MISFIRE, INJECTOR_SCALE, STUCK_INJECTOR, AIR_METER_DRIFT, LAMBDA_OFFSET, LAMBDA_SLOW,
 LAMBDA_STUCK, MAP_OFFSET, VALVE_STICKING, ANALYZER_DRIFT, ANALYZER_SPAN, CAN_SILENCE) = range(N)
assert FAULT_NAMES[CAN_SILENCE] == "can_silence" and FAULT_NAMES[MAP_OFFSET] == "map_sensor_offset"

Window = np.dtype([("start_s", "f8"), ("end_s", "f8"), ("enabled", np.int64)])
Switch = np.dtype([
    ("forced", np.int64),  # -1: the schedule decides; 0: forced off; 1: forced on (a CAN command)
    ("active", np.int64),
    ("since_s", "f8"),  # when it last became active
])
# the faults' magnitudes as the step reads them (from the declarations, bench.settings), then what is derived
Constants = np.dtype(constant_fields(FaultParams) + [
    ("leak_bag", np.int64), ("leak_analyzer", np.int64),  # sample_line_leak.where
    ("stuck_share", "f8"),  # the share of the fuel one injector meters (1 / cylinders)
])
Outputs = np.dtype([
    ("active", "f8"),  # how many faults are active
    ("intake_leak_mm2", "f8"), ("bag_line_leak_fraction", "f8"), ("analyzer_line_leak_fraction", "f8"),
    ("misfire_fraction", "f8"), ("injector_scale_error", "f8"), ("stuck_injector", "f8"), ("air_meter_error", "f8"),
    ("lambda_sensor_offset", "f8"), ("lambda_sensor_tau_factor", "f8"), ("lambda_sensor_stuck", "f8"),
    ("map_sensor_offset_kPa", "f8"), ("valve_delay_s", "f8"), ("analyzer_drift_fraction", "f8"),
    ("analyzer_span_error", "f8"), ("can_silence", "f8"),
])
SWITCHED = 1  # event: a fault went on or off in this step


@njit(cache=True, inline="always")
def _on(sw, i: int) -> bool:
    return sw[i].active != 0


@njit(cache=True, _nrt=False)
def faults_step(t_s: float, dt_s: float, windows: np.ndarray, sw: np.ndarray, k, y, eng) -> int:
    """Switch the faults for the step from ``t_s`` and write their effective values."""
    ev = 0
    n_on = 0
    for i in range(windows.shape[0]):
        w = windows[i]
        on = sw[i].forced == 1 or (sw[i].forced < 0 and w.enabled != 0 and w.start_s <= t_s < w.end_s)
        if on != (sw[i].active != 0):
            sw[i].active = 1 if on else 0
            if on:
                sw[i].since_s = t_s
            ev = SWITCHED
        if on:
            n_on += 1
    y.active = n_on
    y.intake_leak_mm2 = k.intake_leak_mm2 if _on(sw, INTAKE_LEAK) else 0.0
    leak = k.line_leak_fraction if _on(sw, SAMPLE_LINE_LEAK) else 0.0
    y.bag_line_leak_fraction = leak if k.leak_bag != 0 else 0.0
    y.analyzer_line_leak_fraction = leak if k.leak_analyzer != 0 else 0.0
    y.misfire_fraction = k.misfire_fraction if _on(sw, MISFIRE) else 0.0
    y.injector_scale_error = k.injector_scale_error if _on(sw, INJECTOR_SCALE) else 0.0
    y.stuck_injector = 1.0 if _on(sw, STUCK_INJECTOR) else 0.0
    y.air_meter_error = k.air_meter_error if _on(sw, AIR_METER_DRIFT) else 0.0
    y.lambda_sensor_offset = k.lambda_offset if _on(sw, LAMBDA_OFFSET) else 0.0
    y.lambda_sensor_tau_factor = k.lambda_tau_factor if _on(sw, LAMBDA_SLOW) else 1.0
    y.lambda_sensor_stuck = 1.0 if _on(sw, LAMBDA_STUCK) else 0.0
    y.map_sensor_offset_kPa = k.map_offset_kPa if _on(sw, MAP_OFFSET) else 0.0
    y.valve_delay_s = k.valve_delay_s if _on(sw, VALVE_STICKING) else 0.0
    y.analyzer_drift_fraction = (k.drift_per_min * (t_s - sw[ANALYZER_DRIFT].since_s) / 60.0
                                 if _on(sw, ANALYZER_DRIFT) else 0.0)
    y.analyzer_span_error = k.span_error if _on(sw, ANALYZER_SPAN) else 0.0
    y.can_silence = 1.0 if _on(sw, CAN_SILENCE) else 0.0
    # the engine's record (bench.engine.core.FAULTS)
    eng.intake_leak_area_m2 = y.intake_leak_mm2 * 1e-6
    eng.misfire_fraction = y.misfire_fraction
    eng.injector_scale_error = y.injector_scale_error
    eng.stuck_injector = 1 if _on(sw, STUCK_INJECTOR) else 0
    eng.stuck_injector_flow_kgps = k.stuck_flow_kgps
    eng.stuck_injector_share = k.stuck_share
    eng.air_meter_error = y.air_meter_error
    eng.map_sensor_offset_Pa = y.map_sensor_offset_kPa * 1000.0
    eng.lambda_sensor_offset = y.lambda_sensor_offset
    eng.lambda_sensor_tau_factor = y.lambda_sensor_tau_factor
    eng.lambda_sensor_stuck = 1 if _on(sw, LAMBDA_STUCK) else 0
    return ev


class FaultSchedule(Component):
    """Switches the configured faults by time and by command; publishes ``fault.*``."""

    Outputs = Outputs
    signals = {f: f"fault.{f}" for f in Outputs.names}
    bundles = {"engine": "fault.engine"}
    data = ("windows", "switches", "constants", "y", "engine")
    events = ("switched",)
    step_function = staticmethod(faults_step)

    def __init__(self, params: FaultParams | None = None, cylinders: int = 4,
                 inert: dict[str, str] | None = None) -> None:
        self.params = p = params or FaultParams()
        # faults that cannot act on this bench (name -> why; bench.params.unused_settings, the rule
        # --set and the XCP list follow): a command forcing one on is refused, not silently idle
        self.inert = dict(inert or {})
        self.windows = np.zeros(N, Window).view(np.recarray)
        for i, (name, w) in enumerate(p.items()):
            self.windows[i] = (w.start_s, w.end_s, 1 if w.enabled else 0)
        self.switches = np.zeros(N, Switch).view(np.recarray)
        leak = p.sample_line_leak
        self.constants = fill_constants(record(
            Constants, leak_bag=1 if leak.where in ("bag", "both") else 0,
            leak_analyzer=1 if leak.where in ("analyzer", "both") else 0, stuck_share=1.0 / cylinders), p)
        self.y = record(Outputs)
        self.engine = record(ENGINE_FAULTS)
        self.restart()

    @classmethod
    def build(cls, params, ctx) -> "FaultSchedule":
        moot = params.unused()
        inert = {n: moot[k] for n in FAULT_NAMES for k in ("faults", f"faults.{n}") if k in moot}
        return cls(params.faults, cylinders=params.engine.geometry.cylinders, inert=inert)

    def restart(self, t_s: float = 0.0) -> None:
        """No fault forced, none active (the first step switches the scheduled ones on)."""
        self.switches.forced[:] = -1
        self.switches.active[:] = 0
        self.switches.since_s[:] = math.nan
        self.log: list[dict] = []  # every switch: t_s, fault, on, by
        self.refused: list[dict] = []  # commands that forced an inert fault on: fault, by, reason
        self._forced_by: dict[int, str] = {}
        self._write_healthy()

    def _write_healthy(self) -> None:
        y, e = self.y, self.engine
        for f in Outputs.names:
            y[f] = 0.0
        y.lambda_sensor_tau_factor = 1.0
        for f in ENGINE_FAULTS.names:
            e[f] = 0
        e.lambda_sensor_tau_factor = 1.0
        e.stuck_injector_flow_kgps = self.constants.stuck_flow_kgps
        e.stuck_injector_share = self.constants.stuck_share

    def settle(self, point: OperatingPoint, inputs: dict) -> None:
        """The operating point is healthy: faults act from the first step on."""
        self.restart(point.t_s)

    def on_event(self, mask: int, t_s: float, dt_s: float) -> None:
        if mask & SWITCHED:
            logged = {e["fault"]: e["on"] for e in self.log}
            for i, name in enumerate(FAULT_NAMES):
                on = bool(self.switches[i].active)
                if logged.get(name, False) != on:
                    forced = int(self.switches[i].forced)
                    self.log.append({"t_s": float(t_s), "fault": name, "on": on,
                                     "by": self._forced_by.get(i, "command") if forced >= 0 else "schedule"})

    # ---- live settings: one switch per fault (CAN, XCP)
    @classmethod
    def extra_settings(cls) -> list:
        return [action(f"faults.{name}.switch", f"fault {name}: 0 its schedule, 1 forced off, 2 forced on", kind="u1",
                       lower=0.0, upper=2.0, type_=int) for name in FAULT_NAMES]

    def set_setting(self, key: str, value, by: str = "") -> bool:
        name = key.removeprefix("faults.").removesuffix(".switch")
        if name not in FAULT_NAMES or key != f"faults.{name}.switch":
            return False
        self.force(name, _FORCE[int(value)], by=by or "command")
        return True

    def get_setting(self, key: str):
        name = key.removeprefix("faults.").removesuffix(".switch")
        if name not in FAULT_NAMES or key != f"faults.{name}.switch":
            raise KeyError(key)
        forced = int(self.switches[FAULT_NAMES.index(name)].forced)
        return 0 if forced < 0 else (2 if forced else 1)

    # ---- commands (CAN)
    def force(self, name: str, on: bool | None, by: str = "command") -> None:
        """Switch a fault on or off by command from the next step on (``None``: back to its
        schedule)."""
        i = fault_index(name)
        if on and name in self.inert:
            if not any(r["fault"] == name and r["by"] == by for r in self.refused):  # (a level: said once)
                self.refused.append({"fault": name, "by": by, "reason": self.inert[name]})
                log.warning("fault %s forced on by %s: refused, it cannot act on this bench (%s)", name, by,
                            self.inert[name])
            return
        self.switches[i].forced = -1 if on is None else int(bool(on))
        self._forced_by[i] = by

    def active(self) -> list[str]:
        return [n for i, n in enumerate(FAULT_NAMES) if self.switches[i].active]

    def report(self) -> dict:
        """For run.json: the configured faults (with their windows and magnitudes) and every switch."""
        return {"configured": {n: to_dict(w) for n, w in self.params.configured().items()},
                "switches": list(self.log), "refused": list(self.refused)}
