"""Exhaust gas analyser, Pierburg AMA 2000 style (thesis 6.3, SPEC 7, 16).

Continuous pre-catalyst sample of the engine-out exhaust: a sample line with a fixed transport
delay (the analyser's pump draws a constant flow, so the delay is a time, not a volume), then per
gas ``order`` equal first-order stages whose 0-90 % step-response time (after the line delay)
is the configured T90. For one stage T90 = tau ln 10; for n stages the step response is the
Erlang CDF P(n, t/tau), so tau = T90 / P^-1(n, 0.9). Output: a serial stream at
``output_rate_Hz`` (1 Hz) with its own time stamps t_k = clock_offset_s + k / rate, interpolated
inside the physics step, plus noise (seeded Generator) and display resolution.

Units: CO, CO2, O2 in % dry; HC in ppm C3 (propane equivalent; the FID counts carbon atoms: x3 for ppm C1,
x2 for ppm C6 hexane equivalents); NOx in ppm dry.

Numerics: the sample line (``bench.numerics.delay`` on time) and the stages are advanced by
:func:`analyzer_step` (the bench's compiled loop: from the exhaust gas at the port) and
:func:`analyzer_step_dry` (Python callers with a dry composition), both through the one
:func:`_advance`. When an output sample falls due the step says so (event ``sample``) and
:meth:`Analyzer.emit` takes it in Python (noise from the seeded Generator, resolution).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from bench._jit import njit
from bench.component import Component, Input, OperatingPoint, record
from bench.config import rng
from bench.engine.chemistry import dilute_with_air
from bench.gas import PortGas, Species, dry_pct_ppm, from_record, gas_copy, new_gas, to_record
from bench.numerics.delay import DelayLine, delay_lerp, delay_locate, delay_push
from bench.tes_valve.bag import Bag
from bench.tes_valve.params import sample_gas_signal

GASES: tuple[str, ...] = ("co_pct", "co2_pct", "hc_ppm", "nox_ppm", "o2_pct")  # the measured gases, display order
MEASURED: tuple[Species, ...] = (Species.CO, Species.CO2, Species.HC, Species.NOX, Species.O2)  # the same
_T90 = {"co_pct": "t90_co_s", "co2_pct": "t90_co2_s", "hc_ppm": "t90_hc_s", "nox_ppm": "t90_nox_s", "o2_pct": "t90_o2_s"}


@dataclass(frozen=True)
class AnalyzerParams:
    """Pierburg AMA 2000 style analyser: sample line, per-gas response, 1 Hz serial output."""

    sample_delay_s: float = field(default=3.0, metadata=rng(lo=0.0, hi=60.0))  # E: SPEC 16
    t90_co_s: float = field(default=2.0, metadata=rng(lo=1.0, hi=30.0))  # E: NDIR
    t90_co2_s: float = field(default=2.0, metadata=rng(lo=1.0, hi=30.0))  # E: NDIR
    t90_hc_s: float = field(default=1.5, metadata=rng(lo=1.0, hi=30.0))  # E: FID
    t90_nox_s: float = field(default=2.0, metadata=rng(lo=1.0, hi=30.0))  # E: CLD
    t90_o2_s: float = field(default=3.0, metadata=rng(lo=1.0, hi=30.0))  # E: paramagnetic
    order: int = field(default=1, metadata=rng(lo=1, hi=4))  # equal first-order stages per gas
    output_rate_Hz: float = field(default=1.0, metadata=rng(gt=0.0, hi=100.0))  # serial line, SPEC 2
    clock_offset_s: float = field(default=0.0, metadata=rng(lo=0.0, hi=1.0))  # E: first sample after start
    noise_co_pct: float = field(default=0.01, metadata=rng(lo=0.0, hi=1.0))  # E: 1-sigma
    noise_co2_pct: float = field(default=0.02, metadata=rng(lo=0.0, hi=1.0))  # E
    noise_hc_ppm: float = field(default=2.0, metadata=rng(lo=0.0, hi=1000.0))  # E
    noise_nox_ppm: float = field(default=5.0, metadata=rng(lo=0.0, hi=1000.0))  # E
    noise_o2_pct: float = field(default=0.02, metadata=rng(lo=0.0, hi=1.0))  # E
    resolution_co_pct: float = field(default=0.01, metadata=rng(lo=0.0, hi=1.0))  # E: display digit
    resolution_co2_pct: float = field(default=0.01, metadata=rng(lo=0.0, hi=1.0))  # E
    resolution_hc_ppm: float = field(default=1.0, metadata=rng(lo=0.0, hi=100.0))  # E
    resolution_nox_ppm: float = field(default=1.0, metadata=rng(lo=0.0, hi=100.0))  # E
    resolution_o2_pct: float = field(default=0.01, metadata=rng(lo=0.0, hi=1.0))  # E
    sample_point: Literal["pre_cat", "post_cat"] = "pre_cat"  # the analyser's probe (SPEC 20)


def dry_composition(gas: PortGas) -> dict[str, float]:
    """Wet mole fractions of a PortGas -> dry co_pct, co2_pct, hc_ppm (C3), nox_ppm, o2_pct
    (``bench.gas.dry_pct_ppm``: x_dry = x_wet / (1 - x_H2O))."""
    out = np.zeros(len(GASES))
    dry_pct_ppm(to_record(gas).x, out)
    return dict(zip(GASES, out.tolist()))


def stage_tau_s(t90_s: float, order: int) -> float:
    """Time constant of each of ``order`` equal first-order stages with overall T90 = ``t90_s``:
    the step response of n equal stages is the regularised gamma function P(n, t / tau), so
    T90 = tau * P^-1(n, 0.9); one stage: 1 - exp(-t / tau) = 0.9, T90 = tau ln 10."""
    if order == 1:
        return t90_s / math.log(10.0)  # (no scipy import, ~0.1 s, for the default single stage)
    from scipy.special import gammaincinv  # (scipy.special: imported where used)

    return t90_s / float(gammaincinv(order, 0.9))


State = np.dtype([
    ("t_s", "f8"),  # time at the end of the last step
    ("k", np.int64),  # index of the next output sample (time stamp clock_offset_s + k / output_rate_Hz)
    ("gain", "f8"),  # 1 + span error + span drift (faults): the reading over the truth
])
Constants = np.dtype([("sample_delay_s", "f8"), ("clock_offset_s", "f8"), ("output_rate_Hz", "f8"),
                      ("line_min_step_s", "f8")])
Outputs = np.dtype([(g, "f8") for g in GASES])  # the latest serial sample
SAMPLE = 1  # event: an output sample falls due within the step


@njit(cache=True, inline="always")
def _advance(s, k, a: np.ndarray, stages: np.ndarray, line_t: np.ndarray, line_v: np.ndarray, line_hdr,
             x_in: np.ndarray, before: np.ndarray, t_s: float, dt_s: float, u: np.ndarray) -> int:
    """One step with the dry composition ``u`` (GASES order) at the sample point at the end of the
    step; ``a`` = -expm1(-dt/tau) per gas; ``before`` gets the response at the start of the step."""
    t1 = t_s + dt_s
    i = delay_push(line_t, line_hdr, t1, k.line_min_step_s)
    for g in range(u.shape[0]):
        line_v[i, g] = u[g]
    if k.sample_delay_s > 0:
        delay_lerp(line_v, delay_locate(line_t, line_hdr, t1 - k.sample_delay_s), x_in)
    else:
        for g in range(u.shape[0]):
            x_in[g] = u[g]
    order, ng = stages.shape
    for g in range(ng):
        before[g] = stages[order - 1, g]
    for g in range(ng):  # exact first-order update for an input held over the step
        stages[0, g] += a[g] * (x_in[g] - stages[0, g])
    for i in range(1, order):
        for g in range(ng):
            stages[i, g] += a[g] * (stages[i - 1, g] - stages[i, g])
    s.t_s = t1
    return SAMPLE if k.clock_offset_s + s.k / k.output_rate_Hz <= t1 + 1e-12 else 0


@njit(cache=True, _nrt=False)
def analyzer_step(t_s: float, dt_s: float, s, k, coeffs: np.ndarray, stages: np.ndarray, line_t: np.ndarray,
                  line_v: np.ndarray, line_hdr, x_in: np.ndarray, before: np.ndarray, u: np.ndarray, y, sample,
                  gas, leak_fraction: float, span_error: float, drift_fraction: float) -> int:
    """The analyser samples pre-catalyst at the Y-coupling: the exhaust gas at the port (SPEC 7),
    with ``leak_fraction`` of ambient air leaked into its line and its span off by
    ``span_error + drift_fraction`` (faults, SPEC 18: the reading is x (1 + both))."""
    if leak_fraction > 0.0:
        gas_copy(sample, gas)
        dilute_with_air(sample, leak_fraction)
        dry_pct_ppm(sample.x, u)
    else:
        dry_pct_ppm(gas.x, u)
    gain = 1.0 + span_error + drift_fraction
    s.gain = gain
    if gain != 1.0:
        for g in range(u.shape[0]):
            u[g] *= gain
    return _advance(s, k, coeffs, stages, line_t, line_v, line_hdr, x_in, before, t_s, dt_s, u)


@njit(cache=True, _nrt=False)
def analyzer_step_dry(t_s: float, dt_s: float, s, k, coeffs: np.ndarray, stages: np.ndarray, line_t: np.ndarray,
                      line_v: np.ndarray, line_hdr, x_in: np.ndarray, before: np.ndarray, u: np.ndarray) -> int:
    """:func:`analyzer_step` with the dry composition ``u`` given."""
    return _advance(s, k, coeffs, stages, line_t, line_v, line_hdr, x_in, before, t_s, dt_s, u)


class Analyzer(Component):
    """Pierburg AMA 2000 style analyser on the engine-out exhaust: 1 Hz ``analyzer.*`` samples."""

    State, Outputs = State, Outputs
    signals = {g: f"analyzer.{g}" for g in GASES}
    inputs = (Input("gas", "engine.port_gas"), Input("leak_fraction", "fault.analyzer_line_leak_fraction"),
              Input("span_error", "fault.analyzer_span_error"), Input("drift_fraction", "fault.analyzer_drift_fraction"))
    data = ("state", "constants", "coeffs", "stages", "line_t", "line_v", "line_hdr", "x_in", "before", "u", "y",
            "sample")
    events = ("sample",)
    step_function = staticmethod(analyzer_step)

    def __init__(self, params: AnalyzerParams, rng: np.random.Generator | int | None = 0) -> None:
        self.p = params
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self._tau = np.array([stage_tau_s(getattr(params, _T90[g]), params.order) for g in GASES])
        self._noise = np.array([getattr(params, "noise_" + g) for g in GASES])
        self._res = np.array([getattr(params, "resolution_" + g) for g in GASES])
        line = DelayLine(len(GASES), max(params.sample_delay_s, 1e-3), resolution=3000)
        self._line = line
        self.line_t, self.line_v, self.line_hdr = line.coords, line.values, line.header
        self.constants = record(Constants, sample_delay_s=params.sample_delay_s, clock_offset_s=params.clock_offset_s,
                                output_rate_Hz=params.output_rate_Hz, line_min_step_s=line.min_step)
        self.stages = np.zeros((params.order, len(GASES)))
        self.state = record(State)
        self.u = np.zeros(len(GASES))
        self.x_in = np.zeros(len(GASES))
        self.before = np.zeros(len(GASES))
        self.coeffs = np.zeros(len(GASES))
        self.y = record(Outputs)
        self.sample = new_gas()  # the gas in the analyser's line (a leak dilutes it)
        self.state.gain = 1.0
        self._a_dt = math.nan
        self._new: list[tuple[float, dict[str, float]]] = []
        self._last: dict[str, float] = {}

    @classmethod
    def build(cls, params, ctx) -> "Analyzer":
        part = cls(params.analyzer, rng=ctx.rng(2))
        sig = sample_gas_signal(params.analyzer.sample_point, params.catalyst.enabled, "analyzer.sample_point")
        if sig != "engine.port_gas":  # post_cat: the probe sits after the catalyst
            part.inputs = (Input("gas", sig),) + tuple(cls.inputs[1:])
        return part

    def reset(self, dry: Mapping[str, float], t_s: float = 0.0) -> None:
        """Steady state on ``dry`` composition; the first output sample is the first t_k after t_s."""
        u = np.array([dry[g] for g in GASES], dtype=float)
        self._line.fill(t_s, u)
        self.stages[:] = u
        self.state.t_s = t_s
        period = 1.0 / self.p.output_rate_Hz
        self.state.k = max(0, math.ceil((t_s - self.p.clock_offset_s) / period - 1e-9))
        self._new = []
        self._last = {}

    def settle(self, point: OperatingPoint, inputs: dict) -> None:
        self.reset(dry_composition(from_record(inputs["gas"])), point.t_s)

    def _sample_time(self, k: int) -> float:
        return self.p.clock_offset_s + k / self.p.output_rate_Hz

    def prepare(self, dt_s: float) -> None:
        """-expm1(-dt/tau) per gas: the stages' exact first-order update for a step of ``dt_s``."""
        if dt_s != self._a_dt:
            self.coeffs[:] = -np.expm1(-dt_s / self._tau)
            self._a_dt = dt_s

    def step(self, t_s: float, dt_s: float, dry: Mapping[str, float]) -> None:
        """Advance one step with ``dry`` composition at the sample point (at the end of the step)."""
        u = self.u
        for i, g in enumerate(GASES):
            u[i] = dry[g]
        self.step_array(t_s, dt_s, u)

    def step_array(self, t_s: float, dt_s: float, u: np.ndarray) -> None:
        """:meth:`step` with the dry composition as an array in GASES order."""
        self.prepare(float(dt_s))
        if analyzer_step_dry(float(t_s), float(dt_s), self.state, self.constants, self.coeffs, self.stages,
                             self.line_t, self.line_v, self.line_hdr, self.x_in, self.before, u):
            self.emit(t_s, dt_s)

    def on_event(self, mask: int, t_s: float, dt_s: float) -> None:
        if mask & SAMPLE:
            self.emit(t_s, dt_s)

    def emit(self, t_s: float, dt_s: float) -> None:
        """Take the output samples due within the step [t_s, t_s + dt_s] just made (interpolated
        between the response before it, kept by the step, and after it)."""
        t1 = t_s + dt_s
        before, after = self.before, self.stages[-1]
        k = int(self.state.k)
        while (tk := self._sample_time(k)) <= t1 + 1e-12:
            w = 1.0 if dt_s <= 0 else min(max((tk - t_s) / dt_s, 0.0), 1.0)
            self._emit(tk, before + w * (after - before))
            k += 1
        self.state.k = k

    def _measure(self, v: np.ndarray) -> np.ndarray:
        v = v + self._noise * self.rng.standard_normal(len(GASES))
        v = np.where(self._res > 0, np.round(v / np.where(self._res > 0, self._res, 1.0)) * self._res, v)
        return np.maximum(v, 0.0)

    def _emit(self, tk: float, v: np.ndarray) -> None:
        m = self._measure(v)
        self._last = {f"analyzer.{g}": float(x) for g, x in zip(GASES, m)}
        for g, x in zip(GASES, m):
            self.y[g] = x
        self._new.append((tk, self._last))

    def readings(self) -> list[tuple[float, dict[str, float]]]:
        """New output samples since the last call: (analyser time stamp t_s, {analyzer.* signal: value})."""
        out, self._new = self._new, []
        return out

    def publishes(self) -> bool:
        return bool(self._last)

    def values(self) -> dict[str, float]:
        """The latest serial sample (held between samples); empty before the first one."""
        return dict(self._last)

    outputs = values

    def continuous(self) -> dict[str, float]:
        """The noise-free response now (at the physics step), keyed by gas."""
        return {g: float(x) for g, x in zip(GASES, self.stages[-1])}

    def analyze_bag(self, bag: Bag) -> dict[str, float]:
        """The settled reading of the bag: its dry composition with this analyser's noise and resolution."""
        comp = bag.composition()
        if any(math.isnan(comp[g]) for g in GASES):
            return comp
        # (read with the span the analyser has now: a span fault reads the bag off too)
        m = self._measure(np.array([comp[g] for g in GASES]) * float(self.state.gain))
        return {g: float(x) for g, x in zip(GASES, m)}
