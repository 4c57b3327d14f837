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
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np
from scipy.special import gammaincinv

from bench.plugflow import PlugFlowDelay
from bench.tes_valve.bag import dry_pct_ppm
from bench.tes_valve.params import AnalyzerParams

if TYPE_CHECKING:
    from bench.tes_valve.bag import Bag
    from bench.tes_valve.transport import PortGas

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


class Analyzer:
    def __init__(self, params: AnalyzerParams, rng: np.random.Generator | int | None = 0) -> None:
        self.p = params
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self._tau = np.array([stage_tau_s(getattr(params, _T90[g]), params.order) for g in GASES])
        self._noise = np.array([getattr(params, "noise_" + g) for g in GASES])
        self._res = np.array([getattr(params, "resolution_" + g) for g in GASES])
        self._line = PlugFlowDelay(len(GASES), max(params.sample_delay_s, 1e-3), resolution=3000)
        self._stages = np.zeros((params.order, len(GASES)))
        self._t_s = 0.0
        self._k = 0
        self._new: list[tuple[float, dict[str, float]]] = []
        self._last: dict[str, float] = {}

    def reset(self, dry: Mapping[str, float], t_s: float = 0.0) -> None:
        """Steady state on ``dry`` composition; the first output sample is the first t_k after t_s."""
        u = np.array([dry[g] for g in GASES], dtype=float)
        self._line.fill(t_s, u)
        self._stages[:] = u
        self._t_s = t_s
        period = 1.0 / self.p.output_rate_Hz
        self._k = max(0, math.ceil((t_s - self.p.clock_offset_s) / period - 1e-9))
        self._new = []
        self._last = {}

    def _sample_time(self, k: int) -> float:
        return self.p.clock_offset_s + k / self.p.output_rate_Hz

    def step(self, t_s: float, dt_s: float, dry: Mapping[str, float]) -> None:
        """Advance one step with ``dry`` composition at the sample point (at the end of the step)."""
        t1 = t_s + dt_s
        u = np.array([dry[g] for g in GASES], dtype=float)
        self._line.push(t1, u)
        x_in = self._line.read(t1 - self.p.sample_delay_s) if self.p.sample_delay_s > 0 else u
        before = self._stages[-1].copy()
        a = -np.expm1(-dt_s / self._tau)  # exact first-order update for an input held over the step
        for i in range(self.p.order):
            self._stages[i] += a * (x_in - self._stages[i])
            x_in = self._stages[i]
        after = self._stages[-1]
        while (tk := self._sample_time(self._k)) <= t1 + 1e-12:
            w = 1.0 if dt_s <= 0 else min(max((tk - t_s) / dt_s, 0.0), 1.0)
            self._emit(tk, before + w * (after - before))
            self._k += 1
        self._t_s = t1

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
