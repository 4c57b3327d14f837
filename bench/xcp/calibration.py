"""The calibratable parameters of a running bench (XCP CHARACTERISTICs) and how a new value reaches
the compiled step.

The characteristics are the parts' declared *live* settings (``bench.settings``: ``live=True``)
that are numbers with a bounded range, of the parts this configuration has: a
:class:`Characteristic` names a setting by its dotted ``--set`` key (``engine.wall_wetting.tau_s``)
and takes its unit, range and description from the declaration. A new value goes through the
bench's setting write (``Bench.write_setting`` -> the part's own ``set_setting``, which rebuilds
its constants in the records the compiled loop already holds): the next physics step reads it,
there is no second copy of any model and nothing outside the part writes its fields. A value
outside the declared range is refused (:class:`OutOfRange`), never clipped. The fault switches
(``faults.NAME.switch``: 0 schedule, 1 forced off, 2 forced on) are the fault part's declared
live switches.

Only what acts on the configured bench is offered: a characteristic whose key the run never reads
(``bench.params.unused_settings``: the Diesel's SI faults, the brake controller's gains under
``experiment.speed_control = 'ideal'``, the signal generator outside a TES run, ...) is left out
of the list, so the A2L does not name it and the slave has no address for it -- the same settings
``--set`` refuses.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from typing import Any

from bench.config import ConfigError
from bench.params import check_explicit, extra_settings, registry_of, table_settings, unused_settings
from bench.parts import active
from bench.settings import Setting
from bench.xcp.memory import CALIBRATION_BASE, SLOT


class OutOfRange(ConfigError):
    """A calibration value outside the characteristic's declared range (the XCP slave answers
    ERR_OUT_OF_RANGE)."""


SWITCH_TEXT = {0: "schedule", 1: "off", 2: "on"}  # fault switch values (COMPU_VTAB in the A2L)


@dataclass(frozen=True)
class Characteristic:
    name: str  # the dotted setting key (the A2L CHARACTERISTIC's name)
    unit: str
    lower: float  # inclusive, or exclusive when lower_open
    upper: float
    description: str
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

    def get(self, bench) -> float:
        """The value the step uses now."""
        return float(bench.read_setting(self.name))

    def set(self, bench, value: float) -> None:
        """Into the part's records (through its ``set_setting``)."""
        bench.write_setting(self.name, int(value) if self.kind == "u1" else float(value), by="XCP")

    @classmethod
    def of(cls, s: Setting) -> "Characteristic":
        lower = s.lower if s.lower is not None else -s.upper  # type: ignore[operator]
        return cls(s.key, s.unit, float(lower), float(s.upper), s.doc or s.key,  # type: ignore[arg-type]
                   lower_open=s.lower_open, kind=s.kind)


def calibratable(s: Setting) -> bool:
    """A live setting XCP can hold: a table's plain number (not optional, not a word) with an upper
    limit, or a part's switch (a command such as the CAN throttle set point is none)."""
    if not s.live or s.upper is None or s.type not in (float, int):
        return False
    return s.kind == "u1" or (s.kind == "f8" and s.default is not None)


def characteristics(source) -> list[Characteristic]:
    """The calibratable parameters of a bench (a ``bench.assembly.Bench``, or the ``BenchParams`` it is
    built from), in declaration order (their calibration addresses follow it): the same list for
    every bench of a build and configuration, less the characteristics the configuration never
    reads and those of parts it does not have."""
    params = source.p if hasattr(source, "p") else source
    registry = source.registry if hasattr(source, "registry") and hasattr(source, "p") else registry_of(params)
    lines = active(params, registry)
    names = {line.name for line in lines}
    tables = [t for line in lines for t in (*line.tables, *line.reads)]
    moot = unused_settings(params, registry)
    out = []
    for s in (*table_settings(registry), *extra_settings(lines)):
        if not calibratable(s):
            continue
        own = s.part in names or any(s.key == t or s.key.startswith(t + ".") for t in tables)
        if not own:
            continue
        try:  # the run reads its key (a fault switch: the fault's table)
            check_explicit(params, {s.key.removesuffix(".switch") if s.kind == "u1" else s.key: "XCP"}, moot)
        except ConfigError:
            continue
        out.append(Characteristic.of(s))
    return out


def bench_signals(source) -> tuple[str, ...]:
    """The catalogue signals a bench has (a ``bench.assembly.Bench``: its bus; its ``BenchParams``:
    the outputs its parts declare, as the bench's bus will hold them), and the loop's own
    (``loop.*``): what its A2L lists. A signal of a part the configuration has not (an SI bench's
    ``turbo.*``) is not among them."""
    if hasattr(source, "_bus_names"):
        bus = list(source._bus_names)
    else:
        bus = []
        for line in active(source, registry_of(source)):
            cls = line.cls()
            if cls.Outputs is not None:
                bus += [cls.signals[f] for f in cls.Outputs.names]
    return (*bus, *LOOP_SIGNALS)


LOOP_SIGNALS = ("loop.jitter_us", "loop.overruns")  # the loop's own signals (bench.xcp.memory fills them)


def by_name(bench) -> dict[str, Characteristic]:
    return {c.name: c for c in characteristics(bench)}


def characteristic_address(name: str, source) -> int:
    """The calibration address of ``name`` for benches of ``source`` (a Bench or its BenchParams),
    as the slave and the A2L lay them out."""
    names = [c.name for c in characteristics(source)]
    if name not in names:
        raise ConfigError(f"{name}: not a characteristic of this bench; nearest: "
                          f"{', '.join(difflib.get_close_matches(name, names, n=5)) or 'none'}")
    return CALIBRATION_BASE + SLOT * names.index(name)


__all__ = ["LOOP_SIGNALS", "bench_signals", "Characteristic", "OutOfRange", "SWITCH_TEXT", "by_name", "characteristic_address", "characteristics"]
