"""The DAQ logger (SPEC 8): the lab PC with its AD card, 20 Hz, analyser merged by time stamp.

:class:`DaqLogger` is a :class:`bench.sinks.Sink` (name ``"daq"``). Feed it through a
:class:`bench.loop.SinkRunner` from a loop task with period ``1 / rate_Hz``. Every write is
one logger row. The analyser channels (``analyzer.*``) form their own 1 Hz group: a
reading is taken at the writes whose time stamp is a multiple of ``1 / analyzer_rate_Hz``
(so ``rate_Hz`` must be a whole multiple of ``analyzer_rate_Hz``).

The AD card's optional effects apply to the logger channels only, not to the analyser
(it reports digitally over a serial line, with its own noise and resolution) nor to the
loop's own ``loop.*`` statistics: first noise (Gaussian, std = ``noise_fraction`` of the
signal's range from ``bench.signals``, or a per-channel std in the signal's unit), then
quantisation to ``quantisation_bits`` over the signal's range (clamped to it). Noise
comes from ``numpy.random.default_rng(seed)``, drawn in a fixed channel order, so the same
seed gives identical files.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import datetime
from typing import Literal, Mapping, Optional

import numpy as np

from bench.config import ConfigError, rng
from bench.signals import BY_NAME
from bench.sinks import RunInfo

from .writers import Channel, Layout, Mdf4Writer, Writer, utc, writer_for

# SPEC 8: the lab logger's 20 Hz channels and the analyser's 1 Hz channels
DEFAULT_CHANNELS: tuple[str, ...] = (
    "engine.speed_rpm",
    "brake.torque_Nm",
    "dyno.engine_torque_calc_Nm",
    "engine.map_kPa",
    "throttle.angle_deg",
    "lambda_meter.lambda",
    "valve.command",
    "valve.position",
    "valve.trigger_level_kPa",
    "valve.trigger_armed",
)
ANALYZER_CHANNELS: tuple[str, ...] = (
    "analyzer.co_pct",
    "analyzer.co2_pct",
    "analyzer.hc_ppm",
    "analyzer.nox_ppm",
    "analyzer.o2_pct",
)
ANALYZER_PREFIX = "analyzer."
AD_EXEMPT_PREFIXES = (ANALYZER_PREFIX, "loop.")


@dataclass(frozen=True)
class LoggerParams:
    rate_Hz: float = field(default=20.0, metadata=rng(gt=0.0))  # thesis 6.2
    # "all": every signal the run has (RunInfo.channels); "list": only `channels` (those the run has)
    select: Literal["all", "list"] = "all"
    channels: tuple[str, ...] = DEFAULT_CHANNELS + ANALYZER_CHANNELS
    analyzer_rate_Hz: float = field(default=1.0, metadata=rng(gt=0.0))  # AMA 2000 serial output
    files: tuple[str, ...] = ("measurement.mf4", "measurement.csv")
    quantisation: bool = False
    quantisation_bits: int = field(default=16, metadata=rng(1, 32))  # E: estimate (SPEC 16)
    noise: bool = False
    noise_fraction: float = field(default=1e-4, metadata=rng(0.0, 1.0))  # E: std / signal range
    noise_std_channels: tuple[str, ...] = ()  # per-channel std overrides: names ...
    noise_std_values: tuple[float, ...] = ()  # ... and std in the signal's own unit
    seed: Optional[int] = None  # None: the run's seed
    checkpoint_s: float = field(default=10.0, metadata=rng(0.0))  # MDF4 rewrite interval (wall), 0 = off

    def __post_init__(self) -> None:
        for name in self.channels + self.noise_std_channels:
            if name not in BY_NAME:
                import difflib

                near = difflib.get_close_matches(name, BY_NAME, n=3)
                raise ConfigError(f"daq.channels: unknown signal {name!r}; nearest: {', '.join(near) or 'none'}")
        if len(self.noise_std_channels) != len(self.noise_std_values):
            raise ConfigError("daq.noise_std_channels and daq.noise_std_values must have the same length")
        if any(v < 0 for v in self.noise_std_values):
            raise ConfigError("daq.noise_std_values: a standard deviation must be >= 0")
        ratio = self.rate_Hz / self.analyzer_rate_Hz
        if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise ConfigError(
                f"daq.rate_Hz={self.rate_Hz:g} must be a whole multiple of analyzer_rate_Hz={self.analyzer_rate_Hz:g}"
            )
        for f in self.files:
            if "/" in f or "\\" in f or f.startswith("."):
                raise ConfigError(f"daq.files: {f!r} must be a plain file name inside the run folder")
            writer_for(f)  # suffix check


def _channel(name: str) -> Channel:
    s = BY_NAME.get(name)
    return Channel(name, s.unit, s.description) if s else Channel(name, "", "")


class DaqLogger:
    """Sink ``"daq"``: logger rows at ``rate_Hz`` and the analyser group, to MDF4 + CSV."""

    name = "daq"

    def __init__(self, params: LoggerParams = LoggerParams()):
        self.params = params
        self.writers: list[Writer] = []
        self.errors: list[str] = []  # OSErrors from writers (e.g. full disk); the run goes on
        self.rows = 0
        self.analyzer_rows = 0
        self.logger_channels: tuple[str, ...] = ()
        self.analyzer_channels: tuple[str, ...] = ()
        self._run: RunInfo | None = None
        self._start: datetime | None = None

    # -- Sink -------------------------------------------------------------------------
    def open(self, run: RunInfo) -> None:
        self._run = run
        self._start = utc(run.meta.get("start_time_utc"))
        p = self.params
        self._rng = np.random.default_rng(run.seed if p.seed is None else p.seed)
        self.writers, self.errors, self.rows, self.analyzer_rows = [], [], 0, 0
        self._failed: set[int] = set()
        self.logger_channels = self.analyzer_channels = ()
        if run.channels:
            self._layout(run.channels)
        else:
            self._opened = False  # channels decided by the first sample's keys

    def write(self, t_s: float, values: Mapping[str, float]) -> None:
        if not self._opened:
            self._layout(tuple(values))
        p = self.params
        if self.analyzer_channels:
            n = t_s * p.analyzer_rate_Hz
            if abs(n - round(n)) < 1e-6:
                row = [float(values.get(c, math.nan)) for c in self.analyzer_channels]
                self.analyzer_rows += 1
                self._each("write_analyzer", t_s, row)
        get, nan = values.get, math.nan
        if self._noise_std is None and self._q_idx is None:  # no AD effects: the values as floats
            self.rows += 1
            self._each("write_logger", t_s, [float(get(c, nan)) for c in self.logger_channels])
            return
        row = np.array([get(c, nan) for c in self.logger_channels], dtype=float)
        if self._noise_std is not None:
            row += self._rng.standard_normal(row.size) * self._noise_std
        if self._q_idx is not None:
            i, lo, step = self._q_idx, self._lo, self._q_step
            row[i] = np.round((np.clip(row[i], lo, self._hi) - lo) / step) * step + lo
        self.rows += 1
        self._each("write_logger", t_s, row.tolist())

    def close(self, outcome: str) -> None:
        for i, w in enumerate(self.writers):
            try:
                w.close(outcome)
            except OSError as e:
                self._record(i, e)
            self.errors.extend(f"{w.path.name}: {m}" for m in getattr(w, "errors", ()))

    # -- internals --------------------------------------------------------------------
    def _layout(self, available: tuple[str, ...]) -> None:
        p, run = self.params, self._run
        assert run is not None
        names = available if p.select == "all" else tuple(c for c in p.channels if c in set(available))
        names = tuple(dict.fromkeys(names))
        self.analyzer_channels = tuple(c for c in names if c.startswith(ANALYZER_PREFIX))
        self.logger_channels = tuple(c for c in names if not c.startswith(ANALYZER_PREFIX))
        rate = run.rate_Hz or p.rate_Hz
        layout = Layout(
            logger=tuple(map(_channel, self.logger_channels)),
            analyzer=tuple(map(_channel, self.analyzer_channels)),
            rate_Hz=rate,
            analyzer_rate_Hz=p.analyzer_rate_Hz,
            start_time_utc=self._start or utc(None),
            comment=f"experiment: {run.experiment}; seed: {run.seed}; dt_s: {run.dt_s:g}",
        )
        # AD effects: per logger channel, over the signal's range; exempt channels unaffected
        ad = np.array([not c.startswith(AD_EXEMPT_PREFIXES) and c in BY_NAME for c in self.logger_channels], bool)
        lo = np.array([BY_NAME[c].minimum if c in BY_NAME else 0.0 for c in self.logger_channels])
        hi = np.array([BY_NAME[c].maximum if c in BY_NAME else 0.0 for c in self.logger_channels])
        self._noise_std = self._q_idx = None
        if p.noise:
            std = np.where(ad, p.noise_fraction * (hi - lo), 0.0)
            for c, v in zip(p.noise_std_channels, p.noise_std_values):
                if c in self.logger_channels:
                    std[self.logger_channels.index(c)] = v
            self._noise_std = std
        if p.quantisation:  # 2**bits levels over [minimum, maximum] of the signal
            self._q_idx = np.flatnonzero(ad)
            self._lo, self._hi = lo[ad], hi[ad]
            self._q_step = (self._hi - self._lo) / (2.0**p.quantisation_bits - 1)
        if run.run_dir is not None:
            for i, f in enumerate(p.files):
                w = writer_for(run.run_dir / f)
                if isinstance(w, Mdf4Writer):
                    w.checkpoint_s = p.checkpoint_s
                self.writers.append(w)
                try:
                    w.open(layout)
                except OSError as e:
                    self._record(i, e)
        self._opened = True

    def _each(self, method: str, t_s: float, row: list[float]) -> None:
        for i, w in enumerate(self.writers):
            if i in self._failed:
                continue
            try:
                getattr(w, method)(t_s, row)
            except OSError as e:
                self._record(i, e)

    def _record(self, i: int, e: OSError) -> None:
        self._failed.add(i)
        self.errors.append(f"{self.writers[i].path.name}: {type(e).__name__}: {e}")

