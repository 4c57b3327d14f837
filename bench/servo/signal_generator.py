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

Numerics: :func:`siggen_value` / :func:`phase_of` are plain functions of floats and arrays
(numba via ``bench._jit``) on the packed settings of :meth:`SignalGenerator.packed`; the
methods ``value``/``phase`` and the bench's compiled step loop call the same functions.
:func:`np_interp` is ``numpy.interp`` for one point, step for step (same bits).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from bench._jit import njit
from bench.config import ConfigError, build, rng, to_dict

Shape = Literal["sine", "triangle", "square", "saw", "constant", "arbitrary"]
SHAPE_CODE: dict[str, int] = {"sine": 0, "triangle": 1, "square": 2, "saw": 3, "constant": 4, "arbitrary": 5}

# packed settings (SignalGenerator.packed()[0])
G_SHAPE = 0  # SHAPE_CODE
G_PERIOD = 1  # period_s (inf: no cycle)
G_PHASE_DEG = 2
G_OFFSET = 3
G_AMPLITUDE = 4
N_PACKED = 5


@njit(cache=True, inline="always")
def np_interp(x: float, xp: np.ndarray, fp: np.ndarray) -> float:
    """``float(numpy.interp(x, xp, fp))`` for one point (xp increasing), as NumPy computes it."""
    n = xp.shape[0]
    if n == 1:
        return fp[0]
    if math.isnan(x):
        return x
    if x > xp[n - 1]:
        return fp[n - 1]
    if x < xp[0]:
        return fp[0]
    if x == xp[n - 1]:
        return fp[n - 1]
    lo = 0
    hi = n - 1  # xp[lo] <= x < xp[hi]
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if xp[mid] <= x:
            lo = mid
        else:
            hi = mid
    j = lo
    if xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    r = slope * (x - xp[j]) + fp[j]
    if math.isnan(r):
        r = slope * (x - xp[j + 1]) + fp[j + 1]
        if math.isnan(r) and fp[j] == fp[j + 1]:
            r = fp[j]
    return r


@njit(cache=True, inline="always")
def phase_of(t_s: float, period_s: float, phase_deg: float) -> float:
    """Fraction of the load cycle in [0, 1); 0 without a finite period."""
    if not math.isfinite(period_s):
        return 0.0
    p = t_s / period_s + phase_deg / 360.0
    p -= math.floor(p)
    return p if p < 1.0 else 0.0


@njit(cache=True, _nrt=False)
def siggen_value(g: np.ndarray, wave_t: np.ndarray, wave_v: np.ndarray, t_s: float) -> float:
    """offset + amplitude * w(phase) for the packed settings ``g`` (see ``G_*``)."""
    ph = phase_of(t_s, g[G_PERIOD], g[G_PHASE_DEG])
    shape = g[G_SHAPE]
    if shape == 0.0:
        w = math.sin(2.0 * math.pi * ph)
    elif shape == 1.0:
        w = 4.0 * ph if ph < 0.25 else (2.0 - 4.0 * ph if ph < 0.75 else 4.0 * ph - 4.0)
    elif shape == 2.0:
        w = 1.0 if ph < 0.5 else -1.0
    elif shape == 3.0:
        w = 2.0 * ph - 1.0
    elif shape == 4.0:
        w = 0.0
    else:
        n = wave_t.shape[0]
        w = np_interp(wave_t[0] + ph * (wave_t[n - 1] - wave_t[0]), wave_t, wave_v)
    return g[G_OFFSET] + g[G_AMPLITUDE] * w


@dataclass(frozen=True)
class SignalGeneratorParams:
    shape: Shape = "sine"
    frequency_Hz: float = field(default=0.5, metadata=rng(0.0, 100.0))  # E: estimate (TES load cycle)
    amplitude: float = field(default=5.0, metadata=rng(0.0, 90.0))  # E: estimate, deg for the throttle
    offset: float = field(default=15.0, metadata=rng(-90.0, 90.0))  # E: estimate, deg for the throttle
    phase_deg: float = field(default=0.0, metadata=rng(-360.0, 360.0))
    csv_path: str = ""  # waveform for shape "arbitrary": columns time_s,value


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


class SignalGenerator:
    def __init__(self, params: SignalGeneratorParams | None = None, base_dir: Path | None = None,
                 _waveform: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """``base_dir`` resolves a relative ``csv_path`` (e.g. the experiment file's folder)."""
        p = params or SignalGeneratorParams()
        self.params = build(SignalGeneratorParams, to_dict(p), source="signal_generator", prefix="signal_generator.")
        self._base_dir = base_dir
        self._wave = _waveform
        self._packed_key: tuple | None = None
        self._packed_val: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        if self.params.shape == "arbitrary":
            if not self.params.csv_path:
                raise ConfigError("signal_generator.csv_path: shape 'arbitrary' needs a CSV file with columns time_s,value")
            if self._wave is None:
                path = Path(self.params.csv_path)
                if base_dir is not None and not path.is_absolute():
                    path = base_dir / path
                self._wave = load_waveform_csv(path)

    def with_settings(self, **changes: Any) -> "SignalGenerator":
        """A generator with some settings changed (validated; unknown keys name the nearest)."""
        data = {**to_dict(self.params), **changes}
        new = build(SignalGeneratorParams, data, source="signal_generator", prefix="signal_generator.")
        keep = self._wave if new.csv_path == self.params.csv_path else None
        return SignalGenerator(new, self._base_dir, keep)

    def update(self, **changes: Any) -> None:
        """Change settings in place (run-time commands, e.g. CAN); same validation as with_settings."""
        new = self.with_settings(**changes)
        self.params, self._wave = new.params, new._wave

    @property
    def period_s(self) -> float:
        """Length of one load cycle (inf for a constant signal without frequency)."""
        p = self.params
        if p.frequency_Hz > 0.0:
            return 1.0 / p.frequency_Hz
        if p.shape == "arbitrary" and self._wave is not None:
            return float(self._wave[0][-1] - self._wave[0][0])
        return math.inf

    def packed(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(settings ``G_*``, waveform time, waveform value) for :func:`siggen_value`; rebuilt after
        ``update``. Without a waveform the two arrays are a dummy 2-point line."""
        if self._packed_key is None or self._packed_key[0] is not self.params or self._packed_key[1] is not self._wave:
            p = self.params
            g = np.zeros(N_PACKED)
            g[G_SHAPE] = SHAPE_CODE[p.shape]
            g[G_PERIOD] = self.period_s
            g[G_PHASE_DEG] = p.phase_deg
            g[G_OFFSET] = p.offset
            g[G_AMPLITUDE] = p.amplitude
            if self._wave is not None:
                wt, wv = (np.ascontiguousarray(a, dtype=float) for a in self._wave)
            else:
                wt, wv = np.array([0.0, 1.0]), np.array([0.0, 0.0])
            self._packed_val = (g, wt, wv)
            self._packed_key = (self.params, self._wave)
        return self._packed_val

    def phase(self, t_s: float) -> float:
        """Fraction of the load cycle in [0, 1); 0 at the start of the period."""
        g = self.packed()[0]
        return _py_phase(float(t_s), float(g[G_PERIOD]), float(g[G_PHASE_DEG]))

    def value(self, t_s: float) -> float:
        g, wt, wv = self.packed()
        return float(siggen_value(g, wt, wv, float(t_s)))


_py_phase = getattr(phase_of, "py_func", phase_of)

__all__ = ["SignalGenerator", "SignalGeneratorParams", "load_waveform_csv"]
