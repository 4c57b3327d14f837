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

Numerics: the sample line and the stages are arrays advanced by :func:`analyzer_step` (numba via
``bench._jit``; the bench's compiled step loop calls it too); the 1 Hz samples (noise from the
seeded Generator, resolution) are taken in Python by :meth:`Analyzer.emit`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np
from scipy.special import gammaincinv

from bench._jit import njit
from bench.plugflow import PlugFlowDelay
from bench.plugflow import delay_push as _delay_push
from bench.plugflow import delay_read as _delay_read
from bench.tes_valve.bag import dry_pct_ppm
from bench.tes_valve.params import AnalyzerParams

if TYPE_CHECKING:
    from bench.tes_valve.bag import Bag
    from bench.tes_valve.transport import PortGas

# the plug-flow line's functions, inlined into this module's step function
delay_push = njit(inline="always")(getattr(_delay_push, "py_func", _delay_push))
delay_read = njit(inline="always")(getattr(_delay_read, "py_func", _delay_read))

GASES: tuple[str, ...] = ("co_pct", "co2_pct", "hc_ppm", "nox_ppm", "o2_pct")
_T90 = {"co_pct": "t90_co_s", "co2_pct": "t90_co2_s", "hc_ppm": "t90_hc_s", "nox_ppm": "t90_nox_s", "o2_pct": "t90_o2_s"}


def dry_composition(gas: PortGas) -> dict[str, float]:
    """Wet mole fractions of a PortGas -> dry co_pct, co2_pct, hc_ppm (C3), nox_ppm, o2_pct.

    x_dry = x_wet / (1 - x_H2O): the analyser's sample conditioning removes the water.
    """
    dry = 1.0 - gas.x_h2o
    x = {s: getattr(gas, f"x_{s}") / dry for s in ("co", "co2", "hc", "nox", "o2")}
    return dry_pct_ppm(x)


def stage_tau_s(t90_s: float, order: int) -> float:
    """Time constant of each of ``order`` equal first-order stages with overall T90 = ``t90_s``."""
    return t90_s / float(gammaincinv(order, 0.9))  # order 1: T90 / ln 10


# ---- state slots (Analyzer._s) ----
S_T = 0  # time at the end of the last step
S_K = 1  # index of the next output sample (its time stamp clock_offset_s + k / output_rate_Hz)
N_STATE = 2


@njit(cache=True, inline="always")
def dry_pct_ppm_into(x_co: float, x_co2: float, x_hc: float, x_nox: float, x_o2: float, x_h2o: float,
                     out: np.ndarray) -> None:
    """:func:`dry_composition` of wet fractions into ``out`` (GASES order)."""
    dry = 1.0 - x_h2o
    out[0] = 100.0 * (x_co / dry)
    out[1] = 100.0 * (x_co2 / dry)
    out[2] = 1e6 * (x_hc / dry) / 3.0
    out[3] = 1e6 * (x_nox / dry)
    out[4] = 100.0 * (x_o2 / dry)


# not cached: it inlines bench.plugflow's functions, and numba's cache would not see a change there
@njit(_nrt=False)
def analyzer_step(s: np.ndarray, stages: np.ndarray, a: np.ndarray, line_buf: np.ndarray, line_meta: np.ndarray,
                  line_min_step: float, x_in: np.ndarray, before: np.ndarray, t_s: float, dt_s: float,
                  u: np.ndarray, sample_delay_s: float, clock_offset_s: float, rate_Hz: float) -> bool:
    """Advance one step with the dry composition ``u`` at the sample point (at the end of the step);
    ``a`` = -expm1(-dt/tau) per gas. ``before`` gets the response at the start of the step. True
    when an output sample falls due within the step (:meth:`Analyzer.emit` takes it)."""
    t1 = t_s + dt_s
    delay_push(line_buf, line_meta, t1, u, line_min_step)
    if sample_delay_s > 0:
        delay_read(line_buf, line_meta, t1 - sample_delay_s, x_in)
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
    s[S_T] = t1
    return clock_offset_s + s[S_K] / rate_Hz <= t1 + 1e-12


class Analyzer:
    def __init__(self, params: AnalyzerParams, rng: np.random.Generator | int | None = 0) -> None:
        self.p = params
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self._tau = np.array([stage_tau_s(getattr(params, _T90[g]), params.order) for g in GASES])
        self._noise = np.array([getattr(params, "noise_" + g) for g in GASES])
        self._res = np.array([getattr(params, "resolution_" + g) for g in GASES])
        self._line = PlugFlowDelay(len(GASES), max(params.sample_delay_s, 1e-3), resolution=3000)
        self._stages = np.zeros((params.order, len(GASES)))
        self._s = np.zeros(N_STATE)
        self._u = np.zeros(len(GASES))
        self._x_in = np.zeros(len(GASES))
        self._before = np.zeros(len(GASES))
        self._a_dt = math.nan
        self._a = np.zeros(len(GASES))
        self._new: list[tuple[float, dict[str, float]]] = []
        self._last: dict[str, float] = {}

    def reset(self, dry: Mapping[str, float], t_s: float = 0.0) -> None:
        """Steady state on ``dry`` composition; the first output sample is the first t_k after t_s."""
        u = np.array([dry[g] for g in GASES], dtype=float)
        self._line.fill(t_s, u)
        self._stages[:] = u
        self._s[S_T] = t_s
        period = 1.0 / self.p.output_rate_Hz
        self._s[S_K] = max(0, math.ceil((t_s - self.p.clock_offset_s) / period - 1e-9))
        self._new = []
        self._last = {}

    def _sample_time(self, k: int) -> float:
        return self.p.clock_offset_s + k / self.p.output_rate_Hz

    def coeffs(self, dt_s: float) -> np.ndarray:
        """-expm1(-dt/tau) per gas: the stages' exact first-order update for a step of ``dt_s``."""
        if dt_s != self._a_dt:
            self._a[:] = -np.expm1(-dt_s / self._tau)
            self._a_dt = dt_s
        return self._a

    def step(self, t_s: float, dt_s: float, dry: Mapping[str, float]) -> None:
        """Advance one step with ``dry`` composition at the sample point (at the end of the step)."""
        u = self._u
        for i, g in enumerate(GASES):
            u[i] = dry[g]
        self.step_array(t_s, dt_s, u)

    def step_array(self, t_s: float, dt_s: float, u: np.ndarray) -> None:
        """:meth:`step` with the dry composition as an array in GASES order."""
        p, line = self.p, self._line
        if analyzer_step(self._s, self._stages, self.coeffs(dt_s), line.buf, line.meta, line.min_step, self._x_in,
                         self._before, float(t_s), float(dt_s), u, float(p.sample_delay_s),
                         float(p.clock_offset_s), float(p.output_rate_Hz)):
            self.emit(t_s, dt_s)

    def emit(self, t_s: float, dt_s: float) -> None:
        """Take the output samples due within the step [t_s, t_s + dt_s] just made (interpolated
        between the response before it, kept by :func:`analyzer_step`, and after it)."""
        t1 = t_s + dt_s
        before, after = self._before, self._stages[-1]
        k = int(self._s[S_K])
        while (tk := self._sample_time(k)) <= t1 + 1e-12:
            w = 1.0 if dt_s <= 0 else min(max((tk - t_s) / dt_s, 0.0), 1.0)
            self._emit(tk, before + w * (after - before))
            k += 1
        self._s[S_K] = k

    def _measure(self, v: np.ndarray) -> np.ndarray:
        v = v + self._noise * self.rng.standard_normal(len(GASES))
        v = np.where(self._res > 0, np.round(v / np.where(self._res > 0, self._res, 1.0)) * self._res, v)
        return np.maximum(v, 0.0)

    def _emit(self, tk: float, v: np.ndarray) -> None:
        m = self._measure(v)
        self._last = {f"analyzer.{g}": float(x) for g, x in zip(GASES, m)}
        self._new.append((tk, self._last))

    def readings(self) -> list[tuple[float, dict[str, float]]]:
        """New output samples since the last call: (analyser time stamp t_s, {analyzer.* signal: value})."""
        out, self._new = self._new, []
        return out

    def outputs(self) -> dict[str, float]:
        """The latest serial sample (held between samples); empty before the first one."""
        return dict(self._last)

    def continuous(self) -> dict[str, float]:
        """The noise-free response now (at the physics step), keyed by gas."""
        return {g: float(x) for g, x in zip(GASES, self._stages[-1])}

    def analyze_bag(self, bag: Bag) -> dict[str, float]:
        """The settled reading of the bag: its dry composition with this analyser's noise and resolution."""
        comp = bag.composition()
        if any(math.isnan(comp[g]) for g in GASES):
            return comp
        m = self._measure(np.array([comp[g] for g in GASES]))
        return {g: float(x) for g, x in zip(GASES, m)}
