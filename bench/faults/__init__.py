"""Fault injection (SPEC 18): each fault a named, parameterised option with a start time and a
duration, or switched on and off by a CAN command.

``[faults.<name>]`` in an experiment or parameter file (or ``--set faults.<name>.enabled=true``)
configures one; :class:`bench.faults.schedule.FaultSchedule` is the bench part that switches
them and publishes, every step, each fault's *effective* value as a ``fault.*`` signal (its
magnitude while active, the healthy value otherwise): what the parts it afflicts read, and what
the measurement files log. ``run.json`` records the configuration and every switch.

=====================  ===============================  =====================================
fault                  signal(s)                        afflicts
=====================  ===============================  =====================================
intake_leak            fault.intake_leak_mm2            engine: unmetered air after the throttle
sample_line_leak       fault.bag_line_leak_fraction,    ambient air dilutes the sampled gas
                       fault.analyzer_line_leak_fraction  before the bag and/or the analyser
misfire                fault.misfire_fraction           engine: share of cycles that misfire
injector_scale         fault.injector_scale_error       engine: true / commanded fuel - 1
stuck_injector         fault.stuck_injector             engine: one injector ignores its command
air_meter_drift        fault.air_meter_error            ECU's hot-wire reading / true - 1
lambda_sensor_offset   fault.lambda_sensor_offset       ECU's switching sensor sees lambda + it
lambda_sensor_slow     fault.lambda_sensor_tau_factor   its time constant x factor
lambda_sensor_stuck    fault.lambda_sensor_stuck        its reading holds
map_sensor_offset      fault.map_sensor_offset_kPa      ECU's MAP reading - true
valve_sticking         fault.valve_delay_s              sampling valve moves this much later
analyzer_drift         fault.analyzer_drift_fraction    analyser span drifts (grows while on)
analyzer_span          fault.analyzer_span_error        analyser reads x (1 + error)
can_silence            fault.can_silence                the bench sends no CAN frames
=====================  ===============================  =====================================

Magnitudes are estimates of typical faults (E), chosen so each is visible; set your own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Literal

from bench.config import ConfigError, rng
from bench.settings import setting


@dataclass(frozen=True)
class Window:
    """When a fault acts: from ``start_s`` for ``duration_s`` (inf: to the end), if ``enabled``.
    A CAN fault command overrides the schedule until it is released."""

    enabled: bool = False
    start_s: float = field(default=0.0, metadata=rng(0.0, 86400.0))
    duration_s: float = field(default=math.inf, metadata=rng(gt=0.0))

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s


@dataclass(frozen=True)
class IntakeLeak(Window):
    # E: a cracked hose or loose clamp downstream of the throttle; 10 mm2 ~ a 3.6 mm hole
    area_mm2: float = setting(10.0, gt=0.0, hi=2000.0, const='intake_leak_mm2', source='estimate')


@dataclass(frozen=True)
class SampleLineLeak(Window):
    # E: the share of ambient air in the sampled gas (a leaking fitting upstream of the pump)
    fraction: float = setting(0.1, gt=0.0, hi=0.9, const='line_leak_fraction', source='estimate')
    where: Literal["bag", "analyzer", "both"] = "bag"


@dataclass(frozen=True)
class Misfire(Window):
    # E: one cylinder of four
    fraction: float = setting(0.25, gt=0.0, hi=1.0, const='misfire_fraction', source='estimate')


@dataclass(frozen=True)
class InjectorScale(Window):
    # E: +10 % fuel (worn or wrong injectors)
    error: float = setting(0.1, lo=-0.9, hi=2.0, const='injector_scale_error', source='estimate')


@dataclass(frozen=True)
class StuckInjector(Window):
    # the stuck injector's fuel flow; 0: stuck closed (its cylinder gets air only)
    flow_gps: float = setting(0.0, lo=0.0, hi=50.0, const='stuck_flow_kgps', scale=0.001)


@dataclass(frozen=True)
class AirMeterDrift(Window):
    # E: hot wire reads 10 % high (fouled)
    error: float = setting(0.1, lo=-0.9, hi=2.0, const='air_meter_error', source='estimate')


@dataclass(frozen=True)
class LambdaSensorOffset(Window):
    # E: an aged or contaminated sensor
    offset: float = setting(0.03, lo=-0.5, hi=0.5, const='lambda_offset', source='estimate')


@dataclass(frozen=True)
class LambdaSensorSlow(Window):
    # E: an aged sensor
    tau_factor: float = setting(5.0, gt=0.0, hi=1000.0, const='lambda_tau_factor', source='estimate')


@dataclass(frozen=True)
class LambdaSensorStuck(Window):
    pass


@dataclass(frozen=True)
class MapSensorOffset(Window):
    offset_kPa: float = setting(5.0, lo=-100.0, hi=100.0, const='map_offset_kPa', source='estimate')  # E


@dataclass(frozen=True)
class ValveSticking(Window):
    delay_s: float = setting(0.2, gt=0.0, hi=60.0, const='valve_delay_s', source='estimate')  # E: a sticking spool


@dataclass(frozen=True)
class AnalyzerDrift(Window):
    # E: span drift per minute while on (the reading is x (1 + rate x minutes since it began))
    rate_per_min: float = setting(0.01, lo=-1.0, hi=1.0, const='drift_per_min', source='estimate')


@dataclass(frozen=True)
class AnalyzerSpan(Window):
    # E: span gas bottle off by 5 %
    error: float = setting(0.05, lo=-0.9, hi=2.0, const='span_error', source='estimate')


@dataclass(frozen=True)
class CanSilence(Window):
    pass


@dataclass(frozen=True)
class FaultParams:
    intake_leak: IntakeLeak = IntakeLeak()
    sample_line_leak: SampleLineLeak = SampleLineLeak()
    misfire: Misfire = Misfire()
    injector_scale: InjectorScale = InjectorScale()
    stuck_injector: StuckInjector = StuckInjector()
    air_meter_drift: AirMeterDrift = AirMeterDrift()
    lambda_sensor_offset: LambdaSensorOffset = LambdaSensorOffset()
    lambda_sensor_slow: LambdaSensorSlow = LambdaSensorSlow()
    lambda_sensor_stuck: LambdaSensorStuck = LambdaSensorStuck()
    map_sensor_offset: MapSensorOffset = MapSensorOffset()
    valve_sticking: ValveSticking = ValveSticking()
    analyzer_drift: AnalyzerDrift = AnalyzerDrift()
    analyzer_span: AnalyzerSpan = AnalyzerSpan()
    can_silence: CanSilence = CanSilence()

    def unread(self, p) -> dict[str, str]:
        """The faults that cannot act on this configuration (``bench.params.unused_settings``; the
        fault part refuses a command forcing one on)."""
        out: dict[str, str] = {}
        kind = p.experiment.kind
        if kind != "tes":
            out["faults.valve_sticking"] = (f"experiment.kind = {kind!r} has no sampling valve (the fault is read "
                                            "by kind 'tes')")
            if self.sample_line_leak.where == "bag":
                out["faults.sample_line_leak"] = (f"experiment.kind = {kind!r} has no bag; faults.sample_line_leak."
                                                  "where = 'analyzer' leaks into the analyser's line")
        if p.engine.kind == "diesel":
            for name in SI_ENGINE:
                out[f"faults.{name}"] = "engine.kind = 'diesel': the engine faults of SPEC 18 act on the SI engine only"
        elif p.engine.ecu.air_estimate == "hot_wire":
            out["faults.map_sensor_offset"] = ("engine.ecu.air_estimate = 'hot_wire': the ECU meters the air with the "
                                               "hot wire and never reads the MAP sensor (speed_density does)")
        else:
            out["faults.air_meter_drift"] = ("engine.ecu.air_estimate = 'speed_density': the ECU has no air meter "
                                             "(air_estimate = 'hot_wire' reads it)")
        return out

    def configured(self) -> dict[str, Window]:
        """The enabled faults by name (those a CAN command may still switch on are all of them)."""
        return {n: w for n, w in self.items() if w.enabled}

    def items(self) -> list[tuple[str, Window]]:
        return [(f.name, getattr(self, f.name)) for f in fields(self)]


FAULT_NAMES: tuple[str, ...] = tuple(f.name for f in fields(FaultParams))
TES_ONLY = ("valve_sticking",)  # (the bag's half of sample_line_leak too: see FaultParams.unread)
# the faults that act on the SI engine (SPEC 18)
SI_ENGINE = ("intake_leak", "misfire", "injector_scale", "stuck_injector", "air_meter_drift", "lambda_sensor_offset",
             "lambda_sensor_slow", "lambda_sensor_stuck", "map_sensor_offset")


def fault_index(name: str) -> int:
    """The fault's number (its CAN code); a ConfigError names the faults there are."""
    if name not in FAULT_NAMES:
        raise ConfigError(f"fault {name!r}: unknown; the faults are {', '.join(FAULT_NAMES)}")
    return FAULT_NAMES.index(name)
