"""The AK device: the emulated analyser and the TES sampler (valve, bag) as one AK system unit.

:data:`COMMANDS` declares every function code once (what it does, the channels it takes, whether
it needs remote control, whether it is allowed while a zero/span runs); ``docs/ak.md`` is its user
page. :class:`AkDevice` answers one parsed request at a time, called from the run's loop between
two physics steps (bench.ak.server), so it reads the bench's signals of that step and applies its
writes before the next one.

Control: the unit starts in manual (``SMAN``); control (``S``) and write (``E``) commands other
than ``SREM`` are refused with the word ``SMAN`` until ``SREM`` gives the automation system
control. Read (``A``) commands always answer.

Zero and span (``SNGA``, ``SEGA``): the calibration gas flows through the sample line and the
analyser settles on it; the procedure takes ``sample_delay_s + 2 T90_max`` of simulated time
(two T90 of one first-order stage is 99 % of the step, 1 - 10^-2; an estimate for the bench's
procedure), during which control and write commands other than ``STBY``/``SMAN`` and the
concentrations answer ``BS`` (busy). The emulated analyser reads x * gain (gain = 1 + span error
+ drift, its faults) and has no zero offset, so a zero reads 0; a span with gas of concentration
c reads c * gain (noise-free: the analyser's noise stream, seeded, stays that of the run). An
accepted span (deviation within ``SPAN_TOLERANCE``) sets the correction 1 / gain that AK
readings (``AKON``, ``ABAG``) carry from then on; the logged ``analyzer.*`` signals stay the
instrument's raw readings. A span outside the tolerance is not accepted and sets the error
status digit to 1 until a span is accepted.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

from bench.ak.telegram import UNKNOWN, Request, answer
from bench.config import ConfigError, build, rng
from bench.instruments.analyzer import GASES
from bench.tes_valve.params import TesParams, validate_tes

SPAN_TOLERANCE = 0.10  # E: a span deviating more than 10 % from the nominal is rejected (a failed calibration)

# the answer words of the bench's AK unit (docs/ak.md); "ok" is a normal answer
VERDICTS = ("ok", "unknown", "bad_channel", "bad_data", "manual", "busy", "standby", "no_value", "offline")
WORD = {"bad_channel": "NA", "bad_data": "DF", "manual": "SMAN", "busy": "BS", "standby": "STBY", "no_value": "NV",
        "offline": "OF"}


@dataclass(frozen=True)
class SpanGas:
    """The span gas concentrations (dry) the analyser is spanned with (``AKAK`` reads, ``EKAK`` writes)."""

    co_pct: float = field(default=8.0, metadata=rng(gt=0.0, hi=20.0))  # E: a typical bottle
    co2_pct: float = field(default=14.0, metadata=rng(gt=0.0, hi=20.0))  # E
    hc_ppm: float = field(default=3000.0, metadata=rng(gt=0.0, hi=100000.0))  # E: ppm C3 (propane)
    nox_ppm: float = field(default=3000.0, metadata=rng(gt=0.0, hi=10000.0))  # E
    o2_pct: float = field(default=20.9, metadata=rng(gt=0.0, hi=25.0))  # E: air


@dataclass(frozen=True)
class AkCommand:
    code: str
    summary: str
    channels: tuple[int, ...] = (0,)
    remote: bool = False  # needs SREM (control and write commands)
    while_busy: bool = False  # allowed while a zero/span runs
    device: str = "analyzer"  # "analyzer" or "sampler" (the TES valve and bag): NA when the bench has none


_GAS_CHANNELS = tuple(range(len(GASES) + 1))  # K0: every gas, K1..K5: one gas in GASES order

COMMANDS: tuple[AkCommand, ...] = (
    AkCommand("SREM", "remote: the automation system takes control", while_busy=True),
    AkCommand("SMAN", "manual: control back to the bench (a zero/span running is stopped)", while_busy=True),
    AkCommand("STBY", "standby: the analyser stops measuring (a zero/span running is stopped)", remote=True,
              while_busy=True),
    AkCommand("SMGA", "measure sample gas", remote=True),
    AkCommand("SNGA", "zero: zero gas through the analyser, then the zero adjusted", remote=True),
    AkCommand("SEGA", "span: span gas through the analyser, then the span adjusted", remote=True),
    AkCommand("ASTZ", "status: control mode (SREM/SMAN) and operating mode (SMGA/STBY/SNGA/SEGA)", while_busy=True),
    AkCommand("AKON", "concentrations: K0 all (CO %, CO2 %, HC ppm C3, NOx ppm, O2 %), K1..K5 one gas",
              channels=_GAS_CHANNELS),
    AkCommand("AKAL", "last zero readings and span deviations in %, per gas", while_busy=True),
    AkCommand("AKAK", "span gas concentrations, per gas", while_busy=True),
    AkCommand("EKAK", "set the span gas concentrations: five values in AKON's order", remote=True),
    AkCommand("SVOP", "open the sampling valve now (one opening of the set duration)", remote=True, device="sampler"),
    AkCommand("SVCL", "close the sampling valve now", remote=True, device="sampler"),
    AkCommand("STRG", "trigger on (1) or off (0): whether manifold-pressure crossings open the valve", remote=True,
              device="sampler"),
    AkCommand("SBRS", "empty the bag (a new bag)", remote=True, device="sampler"),
    AkCommand("EVAL", "set the valve: open duration in s and trigger edge (rising, falling, both)", remote=True,
              device="sampler"),
    AkCommand("AVAL", "valve: command, position, openings into the bag, trigger on, open duration s, edge",
              while_busy=True, device="sampler"),
    AkCommand("ABAG", "bag: volume l, fill, overfilled, openings, then its concentrations as AKON (- when empty)",
              while_busy=True, device="sampler"),
)
BY_CODE: dict[str, AkCommand] = {c.code: c for c in COMMANDS}


def _num(v: float) -> str:
    return "-" if v != v else f"{v:.6g}"


class AkDevice:
    """The analyser and sampler's AK state and answers (module docstring)."""

    def __init__(self, bench) -> None:
        self.bench = bench
        self.analyzer = bench.parts.get("analyzer")
        self.tes = bench.tes_sampler
        self.control = "SMAN"
        self.mode = "SMGA"
        self.busy_until_s: float | None = None
        self.span_gas = SpanGas()
        self.correction = 1.0  # 1 / gain at the last accepted span
        self.zero_readings: tuple[float, ...] | None = None
        self.span_deviation_pct: tuple[float, ...] | None = None
        self.error_status = 0
        self.calibrations: list[dict[str, Any]] = []  # what run.json keeps (t_s, kind, result)
        self._handlers: dict[str, Callable[[Request, float, Mapping[str, float]], tuple[str, tuple[str, ...]]]] = {
            c.code: getattr(self, "_" + c.code.lower()) for c in COMMANDS}

    # ------------------------------------------------------------------ the one entry point
    def handle(self, req: Request, t_s: float, signals: Mapping[str, float]) -> tuple[str, bytes]:
        """(verdict, answer telegram) for one request at simulated time ``t_s`` (after a step)."""
        self.tick(t_s)
        cmd = BY_CODE.get(req.code)
        if cmd is None:
            return "unknown", answer(UNKNOWN, self.error_status)
        if req.channel is None or req.channel not in cmd.channels:
            return self._say(cmd.code, "bad_channel")
        if (cmd.device == "sampler" and self.tes is None) or (cmd.device == "analyzer" and self.analyzer is None):
            return self._say(cmd.code, "bad_channel")
        if cmd.remote and self.control != "SREM":
            return self._say(cmd.code, "manual")
        if self.busy_until_s is not None and not cmd.while_busy:
            return self._say(cmd.code, "busy")
        verdict, data = self._handlers[cmd.code](req, t_s, signals)
        return verdict, answer(cmd.code, self.error_status, *(data if verdict == "ok" else (WORD[verdict], *data)))

    def _say(self, code: str, verdict: str) -> tuple[str, bytes]:
        return verdict, answer(code, self.error_status, WORD[verdict])

    def tick(self, t_s: float) -> None:
        """End a zero/span whose time is up (called each step and before each answer)."""
        if self.busy_until_s is not None and t_s >= self.busy_until_s - 1e-12:
            self._finish(t_s)

    # ------------------------------------------------------------------ zero and span
    def procedure_s(self) -> float:
        """How long a zero or span takes: the sample line's delay and two T90 of the slowest gas (docstring)."""
        p = self.analyzer.p
        return p.sample_delay_s + 2.0 * max(p.t90_co_s, p.t90_co2_s, p.t90_hc_s, p.t90_nox_s, p.t90_o2_s)

    def _start(self, mode: str, t_s: float):
        self.mode = mode
        self.busy_until_s = t_s + self.procedure_s()
        return "ok", ()

    def _finish(self, t_s: float) -> None:
        gain = float(self.analyzer.state.gain)  # the reading over the truth now (span error + drift)
        if self.mode == "SNGA":
            self.zero_readings = tuple(0.0 * gain for _ in GASES)  # no zero offset in the model
            self.calibrations.append({"t_s": t_s, "kind": "zero", "readings": list(self.zero_readings)})
        else:
            span = dataclasses.astuple(self.span_gas)
            readings = [c * gain for c in span]
            dev = tuple(100.0 * (r / c - 1.0) for r, c in zip(readings, span))
            self.span_deviation_pct = dev
            accepted = max(abs(d) for d in dev) <= 100.0 * SPAN_TOLERANCE
            if accepted:
                self.correction = 1.0 / gain
                self.error_status = 0
            else:
                self.error_status = 1
            self.calibrations.append({"t_s": t_s, "kind": "span", "deviation_pct": list(dev), "accepted": accepted})
        self.mode = "SMGA"
        self.busy_until_s = None

    # ------------------------------------------------------------------ the commands
    def _srem(self, req, t_s, s):
        self.control = "SREM"
        return "ok", ()

    def _sman(self, req, t_s, s):
        self.control = "SMAN"
        self._abort()
        return "ok", ()

    def _stby(self, req, t_s, s):
        self._abort()
        self.mode = "STBY"
        return "ok", ()

    def _abort(self) -> None:
        if self.busy_until_s is not None:
            self.busy_until_s = None
            self.mode = "SMGA"

    def _smga(self, req, t_s, s):
        self.mode = "SMGA"
        return "ok", ()

    def _snga(self, req, t_s, s):
        return self._start("SNGA", t_s)

    def _sega(self, req, t_s, s):
        return self._start("SEGA", t_s)

    def _astz(self, req, t_s, s):
        return "ok", (self.control, self.mode)

    def _akon(self, req, t_s, s):
        if self.mode == "STBY":
            return "standby", ()
        if self.busy_until_s is not None:
            return "busy", ()
        keys = [f"analyzer.{g}" for g in GASES]
        if not all(k in s for k in keys):
            return "no_value", ()  # before the analyser's first serial sample
        values = [float(s[k]) * self.correction for k in keys]
        return "ok", tuple(_num(v) for v in (values if req.channel == 0 else values[req.channel - 1:req.channel]))

    def _akal(self, req, t_s, s):
        if self.zero_readings is None and self.span_deviation_pct is None:
            return "no_value", ()
        z = self.zero_readings or (math.nan,) * len(GASES)
        d = self.span_deviation_pct or (math.nan,) * len(GASES)
        return "ok", tuple(_num(v) for v in (*z, *d))

    def _akak(self, req, t_s, s):
        return "ok", tuple(_num(v) for v in dataclasses.astuple(self.span_gas))

    def _ekak(self, req, t_s, s):
        names = [f.name for f in dataclasses.fields(SpanGas)]
        if len(req.data) != len(names):
            return "bad_data", (f"{len(names)}_values",)
        try:
            values = {n: float(w) for n, w in zip(names, req.data)}
            self.span_gas = build(SpanGas, values, "EKAK", "span_gas.")
        except (ValueError, ConfigError) as e:
            return "bad_data", (_field_named(e, names),)
        return "ok", ()

    def _svop(self, req, t_s, s):
        self.tes.manual_open()  # opens at the next step (the trigger's manual request)
        return "ok", ()

    def _svcl(self, req, t_s, s):
        self.tes.valve.close(t_s)
        return "ok", ()

    def _strg(self, req, t_s, s):
        if req.data not in (("0",), ("1",)):
            return "bad_data", ("0_or_1",)
        self.tes.configure(trigger_enabled=req.data == ("1",))
        return "ok", ()

    def _sbrs(self, req, t_s, s):
        self.tes.reset_bag()
        return "ok", ()

    def _eval(self, req, t_s, s):
        if len(req.data) != 2:
            return "bad_data", ("duration_s_and_edge",)
        try:  # the declared ranges and checks of tes.open_duration_s and tes.edge
            p = build(TesParams, {"open_duration_s": float(req.data[0]), "edge": req.data[1]}, "EVAL", "tes.",
                      base=self.tes.p)
            validate_tes(p, self.tes.trigger.given_period_s)
        except (ValueError, ConfigError) as e:
            return "bad_data", (_field_named(e, ["open_duration_s", "edge", "holdoff_s"]),)
        self.tes.configure(edge=p.edge, open_duration_s=p.open_duration_s)
        return "ok", ()

    def _aval(self, req, t_s, s):
        tr = self.tes.trigger
        return "ok", (_num(s.get("valve.command", math.nan)), _num(s.get("valve.position", math.nan)),
                      _num(s.get("valve.openings", math.nan)), "1" if tr.enabled else "0",
                      _num(self.tes.valve.open_duration_s), tr.edge)

    def _abag(self, req, t_s, s):
        bag = self.tes.bag
        gain = float(self.analyzer.state.gain) if self.analyzer is not None else 1.0
        comp = bag.composition()  # the settled, noise-free reading of the bag through the analyser
        return "ok", (_num(bag.volume_l), _num(bag.fill), "1" if bag.overfilled else "0",
                      _num(s.get("valve.openings", math.nan)),
                      *(_num(comp[g] * gain * self.correction) for g in GASES))

    def report(self) -> dict[str, Any]:
        return {"control": self.control, "mode": self.mode, "error_status": self.error_status,
                "span_correction": self.correction, "calibrations": self.calibrations}


def _field_named(e: Exception, names: list[str]) -> str:
    """The field an error is about (one word for the answer telegram), else 'value'."""
    text = str(e)
    return next((n for n in names if n in text), "value")
