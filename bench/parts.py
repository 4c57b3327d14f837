"""The registry of the bench's parts: one line each.

A bench is the parts of this list that its configuration wants (``when``), wired by signal name
(``bench.wiring``). The list's order is the step order wherever the wiring leaves the order free,
and the order the parts are built in (a part may ask for another one while it is built:
``ctx.part(name)``).

A line also names the part's parameter tables: ``tables`` maps a table's dotted name (``brake``,
``catalyst.ecu_trim``) to its type (``"module:Class"``, a frozen dataclass of settings,
``bench.settings``; empty for a sub-table, whose type is its parent table's field); ``reads``
names tables (or single keys) another line declares that the part reads too. The bench's
parameter tree (``bench.params.BenchParams``) is assembled from these lines and :data:`TABLES`
(the tables no part owns), so a part's new setting needs no edit outside its folder, and a new
part is a folder with its Component and one line here. A key is moot -- an
error when set explicitly -- when no part the configuration has declares or reads it (``when``
says why, :meth:`When.reason`), or when the table's own ``unread(params)`` says the configuration
makes it so (a choice, a switch).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Callable


def load(ref: str) -> Any:
    """``"module:Name"`` -> the object."""
    mod, _, name = ref.partition(":")
    return getattr(importlib.import_module(mod), name)


@dataclass(frozen=True)
class When:
    """The configurations that want a part: ``test(params)``, and ``reason(params, table)``: why a
    configuration without it never reads ``table`` (``switch``: a key that switches the part on,
    read whatever its value)."""

    test: Callable[[Any], bool]
    reason: Callable[[Any, str], str]
    switch: str = ""

    def __call__(self, params) -> bool:
        return self.test(params)


def kind_is(kind: str, absent: str) -> When:
    """The experiments of kind ``kind``; ``absent``: what another kind lacks."""
    return When(lambda p: p.experiment.kind == kind,
                lambda p, t: f"experiment.kind = {p.experiment.kind!r} {absent} ({t}.* is read by kind {kind!r})")


def kind_is_not(kind: str) -> When:
    return When(lambda p: p.experiment.kind != kind,
                lambda p, t: f"experiment.kind = {kind!r} does not use {t}.*")


def switched_on(key: str, what: str) -> When:
    """A part switched on by the bool setting ``key``; off, ``what`` says what the bench lacks."""
    table, _, name = key.rpartition(".")

    def test(p) -> bool:
        obj = p
        for n in key.split("."):
            obj = getattr(obj, n)
        return bool(obj)

    return When(test, lambda p, t: f"{key} = false: {what} (set it true)", switch=key)


def engine_kind(kind: str, reason: Callable[[Any, str], str]) -> When:
    return When(lambda p: p.engine.kind == kind, reason)


_SI = engine_kind("si", lambda p, t: {
    "engine": "engine.kind = 'diesel' does not use the SI engine's parameters (the Diesel's are diesel.*)",
    "exhaust_temperature": "engine.kind = 'diesel' has its own exhaust temperature (eq. 4.15, diesel.exhaust.*)",
}.get(t, f"engine.kind = 'diesel' does not use {t}.*"))
_DIESEL = engine_kind("diesel", lambda p, t: "engine.kind = 'si' does not use the Diesel's parameters (engine.kind = "
                      "'diesel' does)")
_TES = kind_is("tes", "has no sampling valve or bag")
_CYCLE = kind_is("cycle", "drives no vehicle")
_NOT_CYCLE = kind_is_not("cycle")


@dataclass(frozen=True, eq=False)  # (hashed by identity: a registry is a cache key)
class Part:
    name: str
    component: str  # "module:Class"
    when: Callable[[object], bool] | None = None  # the parameters want this part (default: always)
    tables: dict[str, str] = field(default_factory=dict)  # table -> "module:ParamsType" it declares
    reads: tuple[str, ...] = ()  # tables or keys another line declares that it reads too

    def cls(self):
        return load(self.component)


@dataclass(frozen=True)
class Table:
    """A parameter table no part owns (the experiment, the logger)."""

    name: str
    params: str  # "module:ParamsType"


TABLES: tuple[Table, ...] = (
    Table("experiment", "bench.experiments:ExperimentParams"),
    Table("daq", "bench.daq:LoggerParams"),
)

PARTS: tuple[Part, ...] = (
    Part("faults", "bench.faults.schedule:FaultSchedule", tables={"faults": "bench.faults:FaultParams"}),
    Part("signal_generator", "bench.servo.signal_generator:SignalGenerator",
         tables={"signal_generator": "bench.servo:SignalGeneratorParams"}),
    Part("hybrid", "bench.hybrid.model:HybridVehicle", when=_CYCLE,
         tables={"hybrid": "bench.hybrid.params:HybridParams", "vehicle": "bench.hybrid.params:VehicleParams",
                 "cycle": "bench.hybrid.params:CycleParams"}),
    Part("throttle_command", "bench.control.throttle_command:ThrottleCommand", when=_NOT_CYCLE),
    Part("throttle_command", "bench.hybrid.bench_parts:CycleThrottleCommand", when=_CYCLE),
    Part("servo", "bench.servo.servo:ThrottleServo", tables={"servo": "bench.servo:ServoParams"}),
    Part("brake", "bench.brake.model:EddyCurrentBrake", when=_NOT_CYCLE, tables={"brake": "bench.brake:BrakeParams"}),
    Part("brake", "bench.hybrid.bench_parts:CycleBrake", when=_CYCLE, reads=("brake",)),
    Part("engine", "bench.engine.model:SIEngine", when=_SI, tables={"engine": "bench.engine.params:EngineParams"}),
    Part("engine", "bench.engine.diesel.model:DieselEngine", when=_DIESEL,
         tables={"diesel": "bench.engine.diesel.params:DieselParams"},
         reads=("engine.kind", "engine.ambient", "engine.crank")),
    Part("lambda_meter", "bench.instruments.lambda_meter:BroadbandLambdaMeter",
         tables={"lambda_meter": "bench.instruments.lambda_meter:LambdaMeterParams"}),
    Part("torque_calc", "bench.instruments.torque_calc:EngineTorqueCalc",
         tables={"torque_calc": "bench.instruments.torque_calc:TorqueCalcParams"}),
    Part("exhaust_temperature", "bench.engine.exhaust_temperature:ExhaustTemperature", when=_SI,
         tables={"exhaust_temperature": "bench.engine.exhaust_temperature:ExhaustTemperatureParams"}),
    Part("catalyst", "bench.catalyst.twc:Catalyst", when=switched_on("catalyst.enabled", "the bench has no catalyst"),
         tables={"catalyst": "bench.catalyst:CatalystParams"}),
    Part("post_cat_trim", "bench.catalyst.trim:PostCatTrim",
         when=switched_on("catalyst.ecu_trim.enabled", "the ECU has no post-catalyst trim"),
         tables={"catalyst.ecu_trim": ""}),  # (a sub-table: its type is the catalyst table's field)
    Part("transport", "bench.tes_valve.transport:ExhaustTransport", when=_TES,
         tables={"tes": "bench.tes_valve:TesParams"}),
    Part("trigger", "bench.tes_valve.trigger:ValveTrigger", when=_TES, reads=("tes",)),
    Part("valve", "bench.tes_valve.valve:ValveActuator", when=_TES, reads=("tes",)),
    Part("bag", "bench.tes_valve.bag:Bag", when=_TES, reads=("tes",)),
    Part("analyzer", "bench.instruments.analyzer:Analyzer", tables={"analyzer": "bench.instruments.analyzer:AnalyzerParams"}),
    Part("summary", "bench.instruments.summary:RunSummary"),
)


def active(params, registry: tuple[Part, ...] = PARTS) -> list[Part]:
    """The lines of ``registry`` that ``params`` wants, in registry order."""
    return [p for p in registry if p.when is None or p.when(params)]


def crank_inertia_kgm2(params, registry: tuple[Part, ...] = PARTS) -> float:
    """The rotating inertia on the crank: the sum of what each part ``params`` wants puts there
    (``Component.crank_inertia_kgm2``: the engine's, the brake's)."""
    return sum(p.cls().crank_inertia_kgm2(params) for p in active(params, registry))
