"""The registry of the bench's parts: one line each.

A bench is the parts of this list that its configuration wants (``when``), wired by signal name
(``bench.wiring``). The list's order is the step order wherever the wiring leaves the order free,
and the order the parts are built in (a part may ask for another one while it is built:
``ctx.part(name)``). A new part is a folder with its Component and one line here.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable


def _tes(params) -> bool:
    return params.experiment.kind == "tes"


def _catalyst(params) -> bool:
    return params.catalyst.enabled


def _trim(params) -> bool:
    return params.catalyst.ecu_trim.enabled


# ---- the hybrid drive cycle (SPEC 22) replaces the brake and the throttle command
def _cycle(params) -> bool:
    return params.experiment.kind == "cycle"


def _not_cycle(params) -> bool:
    return params.experiment.kind != "cycle"
# ---- the engine type (engine.kind, SPEC 21)
def _si(params) -> bool:
    return params.engine.kind == "si"


def _diesel(params) -> bool:
    return params.engine.kind == "diesel"


@dataclass(frozen=True)
class Part:
    name: str
    component: str  # "module:Class"
    when: Callable[[object], bool] | None = None  # the parameters want this part (default: always)

    def cls(self):
        mod, _, name = self.component.partition(":")
        return getattr(importlib.import_module(mod), name)


PARTS: tuple[Part, ...] = (
    Part("faults", "bench.faults.schedule:FaultSchedule"),
    Part("signal_generator", "bench.servo.signal_generator:SignalGenerator"),
    Part("hybrid", "bench.hybrid.model:HybridVehicle", when=_cycle),
    Part("throttle_command", "bench.control.throttle_command:ThrottleCommand", when=_not_cycle),
    Part("throttle_command", "bench.hybrid.bench_parts:CycleThrottleCommand", when=_cycle),
    Part("servo", "bench.servo.servo:ThrottleServo"),
    Part("brake", "bench.brake.model:EddyCurrentBrake", when=_not_cycle),
    Part("brake", "bench.hybrid.bench_parts:CycleBrake", when=_cycle),
    Part("engine", "bench.engine.model:SIEngine", when=_si),
    Part("engine", "bench.engine.diesel.model:DieselEngine", when=_diesel),
    Part("lambda_meter", "bench.instruments.lambda_meter:BroadbandLambdaMeter"),
    Part("torque_calc", "bench.instruments.torque_calc:EngineTorqueCalc"),
    Part("exhaust_temperature", "bench.engine.exhaust_temperature:ExhaustTemperature", when=_si),
    Part("catalyst", "bench.catalyst.twc:Catalyst", when=_catalyst),
    Part("post_cat_trim", "bench.catalyst.trim:PostCatTrim", when=_trim),
    Part("transport", "bench.tes_valve.transport:ExhaustTransport", when=_tes),
    Part("trigger", "bench.tes_valve.trigger:ValveTrigger", when=_tes),
    Part("valve", "bench.tes_valve.valve:ValveActuator", when=_tes),
    Part("bag", "bench.tes_valve.bag:Bag", when=_tes),
    Part("analyzer", "bench.instruments.analyzer:Analyzer"),
    Part("summary", "bench.instruments.summary:RunSummary"),
)
