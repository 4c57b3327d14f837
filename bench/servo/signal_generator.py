"""Signal generator for the throttle set point (SPEC 5; thesis 6.5: "control the shape, frequency
and amplitude of the throttle servo movement, in a repeatable fashion").

A pure function of time. The phase p(t) = frac(f t + phase_deg/360) is the fraction of the load
cycle in [0, 1); the value is offset + amplitude * w(p) with the unit shape w:

* sine      w = sin(2 pi p)                (0 rising at p = 0, +1 at 1/4, -1 at 3/4)
* triangle  w = 4p (p<1/4), 2-4p (p<3/4), 4p-4   (same zero crossings and peaks as the sine)
* square    w = +1 for p < 1/2, -1 otherwise (same sign as the sine)
* saw       w = 2p - 1                     (ramps up from -1, drops back at p = 0)
* constant  w = 0                          (value = offset; phase still runs if f > 0)
* arbitrary w = the CSV waveform (columns time_s,value) over one period, linearly interpolated
            and repeated; its period is t_last - t_first (the last row closes the cycle) and
            frequency_Hz = 0 plays it at that period, frequency_Hz > 0 time-scales it to 1/f.

``amplitude`` and ``offset`` carry the unit of the driven quantity (deg for the throttle).

Numerics: the settings are a record (``Constants``: shape, period, phase, offset, amplitude) beside
the waveform arrays; :func:`siggen_value` / :func:`phase_of` compute the value and the phase, and
:func:`siggen_step` (the bench's compiled loop) publishes the value at the start of each step as
``signal_generator.value_deg``; the methods ``value`` and ``phase`` call the same functions.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path
from typing import Any, Literal

import numpy as np

from bench._jit import njit, py
from bench.component import Component, OperatingPoint, record
from bench.config import ConfigError, build, rng, to_dict
from bench.settings import setting
from bench.numerics.interp import interp_np

Shape = Literal["sine", "triangle", "square", "saw", "constant", "arbitrary"]


class WaveShape(IntEnum):
    SINE = 0
    TRIANGLE = 1
    SQUARE = 2
    SAW = 3
    CONSTANT = 4
    ARBITRARY = 5


SHAPE_CODE: dict[str, int] = {w.name.lower(): int(w) for w in WaveShape}
SINE, TRIANGLE, SQUARE, SAW, CONSTANT, ARBITRARY = (int(w) for w in WaveShape)

Constants = np.dtype([
    ("wave_shape", np.int64),  # WaveShape
    ("period_s", "f8"),  # inf: no cycle
    ("phase_deg", "f8"),
    ("offset", "f8"),  # unit of the driven quantity (deg for the throttle)
    ("amplitude", "f8"),
])
Outputs = np.dtype([("value_deg", "f8")])


@njit(cache=True, inline="always")
def phase_of(t_s: float, period_s: float, phase_deg: float) -> float:
    """Fraction of the load cycle in [0, 1); 0 without a finite period."""
    if not math.isfinite(period_s):
        return 0.0
    p = t_s / period_s + phase_deg / 360.0
    p -= math.floor(p)
    return p if p < 1.0 else 0.0


@njit(cache=True, inline="always")
def siggen_value(g, wave_t: np.ndarray, wave_v: np.ndarray, t_s: float) -> float:
    """offset + amplitude * w(phase) for the settings ``g`` (a Constants record)."""
    ph = phase_of(t_s, g.period_s, g.phase_deg)
    shape = g.wave_shape
    if shape == SINE:
        w = math.sin(2.0 * math.pi * ph)
    elif shape == TRIANGLE:
        w = 4.0 * ph if ph < 0.25 else (2.0 - 4.0 * ph if ph < 0.75 else 4.0 * ph - 4.0)
    elif shape == SQUARE:
        w = 1.0 if ph < 0.5 else -1.0
    elif shape == SAW:
        w = 2.0 * ph - 1.0
    elif shape == CONSTANT:
        w = 0.0
    else:
        n = wave_t.shape[0]
        w = interp_np(wave_t[0] + ph * (wave_t[n - 1] - wave_t[0]), wave_t, wave_v)
    return g.offset + g.amplitude * w


@njit(cache=True, _nrt=False)
def siggen_step(t_s: float, dt_s: float, g, wave_t: np.ndarray, wave_v: np.ndarray, y) -> int:
    """The value at the start of the step. No state, no events."""
    y.value_deg = siggen_value(g, wave_t, wave_v, t_s)
    return 0


@dataclass(frozen=True)
class SignalGeneratorParams:
    shape: Shape = setting("sine", live=True, doc='waveform of the throttle signal')
    # E: estimate (TES load cycle)
    frequency_Hz: float = setting(0.5, lo=0.0, hi=100.0, live=True, source='estimate (TES load cycle)',
                                  doc='signal generator frequency')
    # E: estimate, deg for the throttle
    amplitude: float = setting(5.0, lo=0.0, hi=90.0, unit='deg', live=True, source='estimate',
                               doc='signal generator amplitude (throttle)')
    # E: estimate, deg for the throttle
    offset: float = setting(15.0, lo=-90.0, hi=90.0, unit='deg', live=True, source='estimate',
                            doc='signal generator offset (throttle)')
    phase_deg: float = setting(0.0, lo=-360.0, hi=360.0, live=True, doc='signal generator phase')
    csv_path: str = ""  # waveform for shape "arbitrary": columns time_s,value

    def unread(self, p) -> dict[str, str]:
        """Its keys this configuration never reads (``bench.params.unused_settings``): the signal
        generator drives the throttle of a TES run only (a CAN signal-generator command sets all its
        settings but the waveform file, which shape 'arbitrary' alone reads)."""
        kind = p.experiment.kind
        if kind != "tes":
            return {"signal_generator": (f"experiment.kind = {kind!r} does not drive the throttle from the signal "
                                         "generator (signal_generator.* is read by kind 'tes')")}
        out = {}
        if self.shape != "arbitrary":
            out["signal_generator.csv_path"] = (f"signal_generator.shape = {self.shape!r} reads no waveform file "
                                                "(shape = 'arbitrary' does)")
        if self.shape == "constant":
            out["signal_generator.amplitude"] = ("signal_generator.shape = 'constant' holds the offset (the other "
                                                 "shapes read the amplitude)")
        return out


def load_waveform_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read an arbitrary waveform (columns ``time_s``, ``value``); ConfigError names file/row/column."""
    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except FileNotFoundError:
        raise ConfigError(f"{path}: waveform file not found (signal_generator.csv_path)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read waveform file: {exc}") from None
    rows = [r for r in rows if r and any(c.strip() for c in r)]
    if not rows:
        raise ConfigError(f"{path}: empty waveform file; expected a header with columns time_s,value")
    header = [c.strip() for c in rows[0]]
    cols = {}
    for want in ("time_s", "value"):
        if want not in header:
            raise ConfigError(f"{path}: missing column {want!r}; found {header}, need columns time_s,value")
        cols[want] = header.index(want)
    t, v = [], []
    for i, r in enumerate(rows[1:], start=2):
        vals = []
        for name in ("time_s", "value"):
            j = cols[name]
            try:
                x = float(r[j])
            except (IndexError, ValueError):
                raise ConfigError(f"{path}: row {i}, column {name!r}: not a number: {r[j] if j < len(r) else ''!r}") from None
            if not math.isfinite(x):
                raise ConfigError(f"{path}: row {i}, column {name!r}: {x!r} is not a finite number (NaN/inf)")
            vals.append(x)
        if t and vals[0] <= t[-1]:
            raise ConfigError(f"{path}: row {i}, column 'time_s': {vals[0]!r} is not after {t[-1]!r}; time must increase strictly")
        t.append(vals[0])
        v.append(vals[1])
    if len(t) < 2:
        raise ConfigError(f"{path}: a waveform needs at least 2 rows of time_s,value, found {len(t)}")
    return np.asarray(t), np.asarray(v)


class SignalGenerator(Component):
    """Throttle set point source of the TES loop (a pure function of time)."""

    Outputs = Outputs
    signals = {"value_deg": "signal_generator.value_deg"}
    data = ("constants", "wave_t", "wave_v", "y")
    step_function = staticmethod(siggen_step)

    def __init__(self, params: SignalGeneratorParams | None = None, base_dir: Path | None = None,
                 _waveform: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """``base_dir`` resolves a relative ``csv_path`` (e.g. the experiment file's folder)."""
        p = params or SignalGeneratorParams()
        self.params = build(SignalGeneratorParams, to_dict(p), source="signal_generator", prefix="signal_generator.")
        self._base_dir = base_dir
        self._wave = _waveform
        if self.params.shape == "arbitrary":
            if not self.params.csv_path:
                raise ConfigError("signal_generator.csv_path: shape 'arbitrary' needs a CSV file with columns time_s,value")
            if self._wave is None:
                path = Path(self.params.csv_path)
                if base_dir is not None and not path.is_absolute():
                    path = base_dir / path
                self._wave = load_waveform_csv(path)
        self.constants = record(Constants)
        self.y = record(Outputs)
        self._pack()

    @classmethod
    def build(cls, params, ctx) -> "SignalGenerator":
        return cls(params.signal_generator)

    def _pack(self) -> None:
        p, g = self.params, self.constants
        g.wave_shape = SHAPE_CODE[p.shape]
        g.period_s = self.period_s
        g.phase_deg = p.phase_deg
        g.offset = p.offset
        g.amplitude = p.amplitude
        if self._wave is not None:
            self.wave_t, self.wave_v = (np.ascontiguousarray(a, dtype=float) for a in self._wave)
        else:  # no waveform: a dummy 2-point line
            self.wave_t, self.wave_v = np.array([0.0, 1.0]), np.array([0.0, 0.0])
        self.data_changed()

    def with_settings(self, **changes: Any) -> "SignalGenerator":
        """A generator with some settings changed (validated; unknown keys name the nearest)."""
        data = {**to_dict(self.params), **changes}
        new = build(SignalGeneratorParams, data, source="signal_generator", prefix="signal_generator.")
        keep = self._wave if new.csv_path == self.params.csv_path else None
        return SignalGenerator(new, self._base_dir, keep)

    def set_setting(self, key: str, value: Any, by: str = "") -> bool:
        """A live signal-generator setting (CAN, XCP): :meth:`update`."""
        if not key.startswith("signal_generator."):
            return False
        self.update(**{key.removeprefix("signal_generator."): value})
        return True

    def update(self, **changes: Any) -> None:
        """Change settings in place (run-time commands, e.g. CAN); same validation as with_settings."""
        new = self.with_settings(**changes)
        self.params, self._wave = new.params, new._wave
        self._pack()

    @property
    def period_s(self) -> float:
        """Length of one load cycle (inf for a constant signal without frequency)."""
        p = self.params
        if p.frequency_Hz > 0.0:
            return 1.0 / p.frequency_Hz
        if p.shape == "arbitrary" and self._wave is not None:
            return float(self._wave[0][-1] - self._wave[0][0])
        return math.inf

    def settle(self, point: OperatingPoint, inputs: dict) -> None:
        self.y.value_deg = self.value(point.t_s)

    def phase(self, t_s: float) -> float:
        """Fraction of the load cycle in [0, 1); 0 at the start of the period."""
        g = self.constants
        return _py_phase(float(t_s), float(g.period_s), float(g.phase_deg))

    def value(self, t_s: float) -> float:
        return float(siggen_value(self.constants, self.wave_t, self.wave_v, float(t_s)))


_py_phase = py(phase_of)

__all__ = ["SignalGenerator", "SignalGeneratorParams", "WaveShape", "load_waveform_csv", "siggen_value"]
