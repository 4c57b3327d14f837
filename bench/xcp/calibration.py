"""The calibratable parameters of a running bench (XCP CHARACTERISTICs) and how a new value reaches
the compiled step.

A :class:`Characteristic` names a parameter by its dotted ``--set`` key
(``engine.wall_wetting.tau_s``), takes its unit and range from the parameter dataclass's field
metadata (``bench.config.rng``), and writes a new value *into the records the compiled loop already
holds* (``bench.component.copy_into`` of the part's own constants builder, or the part's own
run-time setter that CAN commands use): the next physics step reads it, there is no second copy of
any model. A value outside the declared range is refused (:class:`OutOfRange`), never clipped.

Which parameters (``characteristics(bench)``): the wall-wetting X and tau laws, the ECU's lambda
controller (ramp, jump, limit) and switching-sensor tau, the brake's speed-controller gains, the TES
trigger hysteresis, hold-off and valve open duration (TES runs; the trigger *level* is learned from
the load cycle, not a parameter), the signal generator's amplitude, frequency and offset (TES runs: only there does it drive the
throttle), and one switch per fault (0 schedule, 1 forced off, 2 forced on).

Only what acts on the configured bench is offered: a characteristic whose key the run never reads
(``bench.params.unused_settings``: the Diesel's SI faults, the brake controller's gains under
``experiment.speed_control = 'ideal'``, the sampling valve's fault without a valve, ...) is left
out of the list, so the A2L does not name it and the slave has no address for it -- the same
settings ``--set`` refuses.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable

from bench.config import ConfigError, describe_range


class OutOfRange(ConfigError):
    """A calibration value outside the characteristic's declared range (the XCP slave answers
    ERR_OUT_OF_RANGE)."""


SWITCH_TEXT = {0: "schedule", 1: "off", 2: "on"}  # fault switch values (COMPU_VTAB in the A2L)
_FORCE = {0: None, 1: False, 2: True}


@dataclass(frozen=True)
class Characteristic:
    name: str  # the dotted parameter key (the A2L CHARACTERISTIC's name)
    unit: str
    lower: float  # inclusive, or exclusive when lower_open
    upper: float
    description: str
    get: Callable[[Any], float]  # bench -> the value the step uses now
    set: Callable[[Any, float], None]  # (bench, value): into the step's records
    lower_open: bool = False
    kind: str = "f8"  # "f8" FLOAT64_IEEE, "u1" UBYTE (a switch with SWITCH_TEXT)

    def check(self, value: float) -> float:
        """``value`` as the step takes it; OutOfRange when it is outside the declared range."""
        v = float(value)
        bad = not math.isfinite(v) or v > self.upper or (v <= self.lower if self.lower_open else v < self.lower)
        if self.kind == "u1" and not bad:
            bad = v != int(v)
        if bad:
            lo = "(" if self.lower_open else "["
            raise OutOfRange(f"{self.name}: {value!r} is outside the allowed range {lo}{self.lower:g}, {self.upper:g}]"
                             + (f" (values {SWITCH_TEXT})" if self.kind == "u1" else ""))
        return v


def _field(cls: type, path: list[str]):
    """The dataclass field at ``path`` below ``cls`` (its metadata holds the range)."""
    import typing

    f = None
    for name in path:
        hints = typing.get_type_hints(cls)
        f = next(x for x in dataclasses.fields(cls) if x.name == name)
        cls = hints[name]
    return f


def _replace(obj: Any, path: list[str], value: Any) -> Any:
    if len(path) == 1:
        return dataclasses.replace(obj, **{path[0]: value})
    return dataclasses.replace(obj, **{path[0]: _replace(getattr(obj, path[0]), path[1:], value)})


def _get(obj: Any, path: list[str]) -> Any:
    for name in path:
        obj = getattr(obj, name)
    return obj


def _ranged(params_cls: type, key: str, unit: str, description: str, get, set_) -> Characteristic:
    f = _field(params_cls, key.split("."))
    meta = f.metadata
    lo, hi, gt = meta.get("min"), meta.get("max"), meta.get("gt")
    if hi is None:
        raise ValueError(f"{key}: a characteristic needs an upper limit ({describe_range(meta)})")
    if gt is not None:
        return Characteristic(key, unit, float(gt), float(hi), description, get, set_, lower_open=True)
    return Characteristic(key, unit, float(lo if lo is not None else -hi), float(hi), description, get, set_)


# ---------------------------------------------------------------- the parts' own builders
def _engine(key: str, unit: str, description: str, params_cls) -> Characteristic:
    """An engine parameter: the engine's constants record rebuilt by ``make_constants`` and copied
    into the record the compiled loop holds; the per-step coefficients are prepared again."""
    path = key.split(".")[1:]  # below BenchParams.engine

    def get(bench) -> float:
        return float(_get(bench.engine.params, path))

    def set_(bench, value: float) -> None:
        from bench.component import copy_into
        from bench.engine.model import make_constants

        eng = bench.engine
        new = _replace(eng.params, path, float(value))
        copy_into(eng.constants, make_constants(new, eng.afs, float(eng.constants.crank.inertia_kgm2)))
        eng.params = new
        eng._c_dt = math.nan  # (coefficients from the constants: prepare() fills them for the next step)

    return _ranged(params_cls, key, unit, description, get, set_)


def _brake(key: str, unit: str, description: str, params_cls) -> Characteristic:
    name = key.split(".")[-1]

    def get(bench) -> float:
        return float(getattr(bench.brake.params, name))

    def set_(bench, value: float) -> None:
        from bench.brake.model import _params
        from bench.component import copy_into

        b = bench.brake
        new = dataclasses.replace(b.params, **{name: float(value)})
        copy_into(b.constants, _params(new, b.noisy, float(b.constants.held_speed_rpm)))
        b.params = new
        b._c_dt = math.nan

    return _ranged(params_cls, key, unit, description, get, set_)


def _siggen(key: str, unit: str, description: str, params_cls) -> Characteristic:
    name = key.split(".")[-1]
    return _ranged(params_cls, key, unit, description,
                   lambda bench: float(getattr(bench.siggen.params, name)),
                   lambda bench, v: bench.siggen.update(**{name: float(v)}))


def characteristics(source) -> list[Characteristic]:
    """The calibratable parameters of a bench (a ``bench.assembly.Bench``, or the ``BenchParams`` it is
    built from), in a fixed order (their calibration addresses follow it): the same list for every
    bench of a build and configuration, less the characteristics the configuration never reads."""
    from bench.params import BenchParams, check_explicit

    tes = source.is_tes if hasattr(source, "is_tes") else source.experiment.kind == "tes"

    P = BenchParams
    # a Diesel bench (engine.kind = "diesel") has the Diesel's engine characteristics
    params = source.p if hasattr(source, "p") else source
    diesel = params.engine.kind == "diesel"
    if diesel:
        from bench.engine.diesel.model import xcp_characteristics

        out = xcp_characteristics(P)
    else:
        out = [
            _engine("engine.wall_wetting.x", "-", "wall-wetting fraction X at p_ref (eq. 5.12)", P),
            _engine("engine.wall_wetting.tau_s", "s",
                    "wall-wetting film time constant tau at p_ref, n_ref (eq. 5.12)", P),
            _engine("engine.wall_wetting.x_per_kPa", "1/kPa", "slope of X over manifold pressure", P),
            _engine("engine.wall_wetting.tau_map_exponent", "-", "tau ~ (p/p_ref)^a: exponent a", P),
            _engine("engine.wall_wetting.tau_speed_exponent", "-", "tau ~ (n_ref/n)^b: exponent b", P),
            _engine("engine.ecu.lambda_control.ramp_per_s", "1/s", "lambda controller ramp rate (app. E)", P),
            _engine("engine.ecu.lambda_control.jump", "-", "lambda controller jump at a sensor switch (app. E)", P),
            _engine("engine.ecu.lambda_control.limit", "-", "lambda controller correction limit", P),
            _engine("engine.lambda_path.sensor_tau_s", "s", "switching lambda sensor time constant (eq. 5.19)", P),
        ]
    out += [
        _brake("brake.kp_per_rpm", "1/rpm", "brake speed controller proportional gain", P),
        _brake("brake.ki_per_rpm_s", "1/(rpm s)", "brake speed controller integral gain", P),
        _brake("brake.kd_s_per_rpm", "s/rpm", "brake speed controller derivative gain", P),
    ]
    if tes:  # (another kind's throttle follows the experiment, not the signal generator)
        out += [
            _siggen("signal_generator.amplitude", "deg", "signal generator amplitude (throttle)", P),
            _siggen("signal_generator.frequency_Hz", "Hz", "signal generator frequency", P),
            _siggen("signal_generator.offset", "deg", "signal generator offset (throttle)", P),
            _ranged(P, "tes.hysteresis_kPa", "kPa", "TES trigger re-arm band about the learned level",
                    lambda b: float(b.trigger.constants.hysteresis_kPa),
                    lambda b, v: setattr(b.trigger.constants, "hysteresis_kPa", float(v))),
            _ranged(P, "tes.holdoff_s", "s", "TES trigger hold-off after an opening",
                    lambda b: float(b.trigger.constants.holdoff_s),
                    lambda b, v: setattr(b.trigger.constants, "holdoff_s", float(v))),
            _ranged(P, "tes.open_duration_s", "s", "TES sampling valve open duration",
                    lambda b: b.valve.open_duration_s, lambda b, v: b.valve.set_open_duration(float(v))),
        ]
    from bench.faults import FAULT_NAMES

    for name in FAULT_NAMES:
        def get(b, name=name) -> float:
            i = FAULT_NAMES.index(name)
            forced = int(b.parts["faults"].switches[i].forced)
            return 0.0 if forced < 0 else (2.0 if forced else 1.0)

        def set_(b, v, name=name) -> None:
            b.parts["faults"].force(name, _FORCE[int(v)], by="XCP")

        out.append(Characteristic(f"faults.{name}.switch", "-", 0.0, 2.0,
                                  f"fault {name}: 0 its schedule, 1 forced off, 2 forced on", get, set_, kind="u1"))

    def read(c: Characteristic) -> bool:  # the run reads its key (a fault switch: the fault's table)
        try:
            check_explicit(params, {c.name.removesuffix(".switch") if c.kind == "u1" else c.name: "XCP"})
        except ConfigError:
            return False
        return True

    return [c for c in out if read(c)]


def by_name(bench) -> dict[str, Characteristic]:
    return {c.name: c for c in characteristics(bench)}


def characteristic_address(name: str, source) -> int:
    """The calibration address of ``name`` for benches of ``source`` (a Bench or its BenchParams),
    as the slave and the A2L lay them out."""
    from bench.xcp.memory import CALIBRATION_BASE, SLOT

    names = [c.name for c in characteristics(source)]
    if name not in names:
        import difflib

        raise ConfigError(f"{name}: not a characteristic of this bench; nearest: "
                          f"{', '.join(difflib.get_close_matches(name, names, n=5)) or 'none'}")
    return CALIBRATION_BASE + SLOT * names.index(name)
