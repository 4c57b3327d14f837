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

Files are streamed (``bench.daq.writers``): flushed at least every ``flush_s`` of wall time
(also while no rows arrive: the sink runner calls :meth:`DaqLogger.tick`), with a heartbeat
in ``run.json`` after each flush (``bench.daq.run_folder.heartbeat``), so memory stays flat
and a killed run keeps its rows. A write error (full disk, file-size limit) is raised as
``bench.sinks.SinkWriteError``: the runner ends the run ``failed`` with that reason; the
other files are still closed properly. Before the first row, the free space of the run
folder's file system (and ``RLIMIT_FSIZE``) is checked against the expected file sizes
(:func:`expected_bytes`) and a ``ResourceWarning`` is issued when they do not fit.

Enumerations and flags (:data:`VALUE_TABLES`) get value-to-text conversions in the MDF4;
its header names the author (the user), the project (``bench``) and the subject (the
experiment).
"""

from __future__ import annotations

import math
import os
import sys
import time
import warnings
from dataclasses import dataclass, field
from datetime import datetime
from operator import itemgetter
from typing import Literal, Mapping, Optional

import numpy as np

from bench.config import ConfigError, rng
from bench.signals import BY_NAME
from bench.sinks import RunInfo, SinkWriteError

from . import run_folder
from .writers import Channel, Layout, Writer, utc, writer_for
from bench.control.throttle_command import SOURCES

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

# value-to-text tables of the enumeration and flag signals (the MDF4's conversions; the CAN
# DBC's value tables say the same for the signals it carries)
VALUE_TABLES: dict[str, tuple[tuple[int, str], ...]] = {
    "brake.mode": ((0, "excitation"), (1, "speed"), (2, "torque")),
    "valve.command": ((0, "closed"), (1, "open")),
    "valve.trigger_armed": ((0, "learning"), (1, "armed")),
    "bag.overfill": ((0, "ok"), (1, "overfilled")),
    "engine.stalled": ((0, "running"), (1, "stalled")),
    "ecu.fuel_cut": ((0, "fuelling"), (1, "fuel cut")),
    "can.watchdog_state": ((0, "off"), (1, "armed"), (2, "tripped")),
    "can.control_owner": ((0, "local"), (1, "can")),
}


def value_table(name: str) -> tuple[tuple[int, str], ...]:
    """The value-to-text table of a signal (empty for a plain number)."""
    if name in VALUE_TABLES:
        return VALUE_TABLES[name]
    if name in ("throttle.source", "throttle_command.source"):  # who sets the throttle
        return tuple(enumerate(SOURCES))
    return ()


def _user() -> str:
    try:
        import getpass

        return getpass.getuser()
    except Exception:  # noqa: BLE001 - no passwd entry, no LOGNAME: not worth failing a run
        return "unknown"


# bytes a CSV cell takes on average (repr of a float64 is up to 24 characters, plus the comma)
CSV_BYTES_PER_CELL = 20
MDF_BYTES_PER_CELL = 8


def expected_bytes(n_rows: int, n_logger: int, n_analyzer: int, analyzer_rows: int) -> dict[str, int]:
    """Expected size of each file kind for a run (rows x channels x bytes per value)."""
    return {
        ".csv": n_rows * (1 + n_logger + n_analyzer) * CSV_BYTES_PER_CELL,
        ".mf4": n_rows * (1 + 8 * (1 + n_logger)) + analyzer_rows * (1 + 8 * (1 + n_analyzer)) + 64 * 1024,
    }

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
    flush_s: float = field(default=0.5, metadata=rng(gt=0.0, hi=1.0))  # wall time between file flushes

    def unread(self, p) -> dict[str, str]:
        """The logger's optional parts switched off (SPEC 8): their keys are moot."""
        out = {}
        if self.select != "list":
            out["daq.channels"] = (f"daq.select = {self.select!r} logs every signal the run has (set daq.select = "
                                   "'list' to log only daq.channels)")
        if not self.noise:
            for f in ("noise_fraction", "noise_std_channels", "noise_std_values", "seed"):
                out[f"daq.{f}"] = "daq.noise = false: the logger adds no noise (set daq.noise = true)"
        if not self.quantisation:
            out["daq.quantisation_bits"] = "daq.quantisation = false: the logger does not quantise (set it true)"
        return out

    def __post_init__(self) -> None:
        for key, names in (("channels", self.channels), ("noise_std_channels", self.noise_std_channels)):
            for name in names:
                if name not in BY_NAME:
                    raise ConfigError(f"daq.{key}: unknown signal {name!r}; {_near_signals(name)}")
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


def _near_signals(name: str) -> str:
    """The signals nearest an unknown name, else those of its part, else the parts there are."""
    import difflib

    near = difflib.get_close_matches(name, BY_NAME, n=3)
    if near:
        return f"nearest: {', '.join(near)}"
    part = name.split(".", 1)[0]
    same = [n for n in BY_NAME if n.split(".", 1)[0] == part]
    if same:
        return f"the signals of {part!r}: {', '.join(same)}"
    parts = sorted({n.split(".", 1)[0] for n in BY_NAME})
    return (f"no signal is near it; a signal is PART.QUANTITY with PART one of {', '.join(parts)} (e.g. "
            "engine.speed_rpm); `bench wiring EXPERIMENT` lists every signal a run has")


def _channel(name: str) -> Channel:
    s = BY_NAME.get(name)
    return Channel(name, s.unit, s.description, value_table(name)) if s else Channel(name, "", "", value_table(name))


class DaqLogger:
    """Sink ``"daq"``: logger rows at ``rate_Hz`` and the analyser group, to MDF4 + CSV."""

    name = "daq"
    HEARTBEAT_EVERY_S = 1.0

    def __init__(self, params: LoggerParams = LoggerParams()):
        self.params = params
        self.writers: list[Writer] = []
        self.errors: list[str] = []  # write errors (each also stops the run: see `failure`)
        self.warnings: list[str] = []  # e.g. the free-space check
        self.failure: str | None = None  # the first write error: the run must end "failed"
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
        self.writers, self.errors, self.warnings, self.rows, self.analyzer_rows = [], [], [], 0, 0
        self.failure = None
        self._failed: set[int] = set()
        self._beat = time.monotonic()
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
        try:
            raw = self._get(values)  # every logger channel present: one C call
        except KeyError:
            get, nan = values.get, math.nan
            raw = [get(c, nan) for c in self.logger_channels]
        if self._plain:  # no AD effects: the values as they are
            self.rows += 1
            done = 0
            try:
                for fn in self._write_logger:
                    fn(t_s, raw)
                    done += 1
            except OSError as e:
                self._after_error(done, e, t_s, raw)
            return
        row = np.array(raw, dtype=float)
        if self._noise_std is not None:
            row += self._rng.standard_normal(row.size) * self._noise_std
        if self._q_idx is not None:
            i, lo, step = self._q_idx, self._lo, self._q_step
            row[i] = np.round((np.clip(row[i], lo, self._hi) - lo) / step) * step + lo
        self.rows += 1
        self._each("write_logger", t_s, row.tolist())

    def write_block(self, times: np.ndarray, names: tuple[str, ...], rows: np.ndarray) -> None:
        """Many samples at once (``rows[i]`` over ``names`` at ``times[i]``; a missing channel is
        NaN, ``loop.*`` 0 as in fast mode): the same files as :meth:`write` for each sample."""
        if not self._opened:
            self._layout(tuple(names) + ("loop.jitter_us", "loop.overruns"))
        key = id(names)
        if getattr(self, "_block_key", None) != key:
            col = {n: i for i, n in enumerate(names)}
            self._block_cols = (np.array([col.get(c, -1) for c in self.logger_channels], dtype=np.int64),
                                np.array([col.get(c, -1) for c in self.analyzer_channels], dtype=np.int64))
            self._block_key = key
        lcols, acols = self._block_cols
        wide = np.empty((len(times), rows.shape[1] + 1))  # a last column for what the rows lack
        wide[:, :-1] = rows
        wide[:, -1] = math.nan
        block = wide[:, lcols]  # (-1: the last column)
        for j, c in enumerate(self.logger_channels):
            if lcols[j] < 0 and c.startswith("loop."):
                block[:, j] = 0.0  # fast mode: no jitter, no overruns
        p = self.params
        if not self._plain:
            if self._noise_std is not None:
                block += self._rng.standard_normal(block.shape) * self._noise_std
            if self._q_idx is not None:
                i, lo, step = self._q_idx, self._lo, self._q_step
                block[:, i] = np.round((np.clip(block[:, i], lo, self._hi) - lo) / step) * step + lo
        # the analyser's rows (at its rate) go in between, as write() puts them before a sample's row
        cuts = []
        if self.analyzer_channels:
            n = times * p.analyzer_rate_Hz
            cuts = np.flatnonzero(np.abs(n - np.round(n)) < 1e-6).tolist()
        start = 0
        for i in cuts + [len(times)]:
            if i > start:
                self.rows += i - start
                self._each_block(times[start:i], block[start:i])
            if i < len(times):
                self.analyzer_rows += 1
                self._each("write_analyzer", float(times[i]), wide[i, acols].tolist())
            start = i

    def _each_block(self, times: np.ndarray, block: np.ndarray) -> None:
        for i, w in enumerate(self.writers):
            if i in self._failed:
                continue
            try:
                w.write_logger_block(times, block)
            except OSError as e:
                self._record(i, e)
        self._write_logger = [self.writers[i].write_logger for i in self._live()]
        if self.failure is not None:
            raise SinkWriteError(self._failed_path(), reason=self.failure)

    def tick(self) -> None:
        """Flush the files whose ``flush_s`` has passed; a heartbeat into run.json about once a second."""
        for i, w in enumerate(self.writers):
            if i not in self._failed:
                try:
                    w.tick()
                except OSError as e:
                    self._record(i, e)
        now = time.monotonic()
        if now - self._beat >= self.HEARTBEAT_EVERY_S and self._run is not None and self._run.run_dir is not None:
            self._beat = now
            run_folder.heartbeat(self._run.run_dir, rows=self.rows, failure=self.failure)
        if self.failure is not None:
            raise SinkWriteError(self._failed_path(), reason=self.failure)

    def close(self, outcome: str) -> None:
        for i, w in enumerate(self.writers):
            try:
                w.close(outcome)
            except OSError as e:
                if i not in self._failed:
                    self._record(i, e)
        if self.failure is not None:
            raise SinkWriteError(self._failed_path(), reason=self.failure)

    # -- internals --------------------------------------------------------------------
    def _layout(self, available: tuple[str, ...]) -> None:
        p, run = self.params, self._run
        assert run is not None
        names = available if p.select == "all" else tuple(c for c in p.channels if c in set(available))
        names = tuple(dict.fromkeys(names))
        self.analyzer_channels = tuple(c for c in names if c.startswith(ANALYZER_PREFIX))
        self.logger_channels = tuple(c for c in names if not c.startswith(ANALYZER_PREFIX))
        lc = self.logger_channels
        self._get = (lambda v: [v[lc[0]]]) if len(lc) == 1 else ((lambda v: []) if not lc else itemgetter(*lc))
        rate = run.rate_Hz or p.rate_Hz
        layout = Layout(
            logger=tuple(map(_channel, self.logger_channels)),
            analyzer=tuple(map(_channel, self.analyzer_channels)),
            rate_Hz=rate,
            analyzer_rate_Hz=p.analyzer_rate_Hz,
            start_time_utc=self._start or utc(None),
            comment=f"experiment: {run.experiment}; seed: {run.seed}; dt_s: {run.dt_s:g}",
            author=_user(),
            project="bench",
            subject=run.experiment,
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
            self._check_space(run)
            for i, f in enumerate(p.files):
                w = writer_for(run.run_dir / f)
                w.flush_s = p.flush_s  # type: ignore[attr-defined]
                self.writers.append(w)
                try:
                    w.open(layout)
                except OSError as e:
                    self._record(i, e)
        self._plain = self._noise_std is None and self._q_idx is None
        self._write_logger = [self.writers[i].write_logger for i in self._live()]
        self._opened = True
        if self.failure is not None:
            raise SinkWriteError(self._failed_path(), reason=self.failure)

    def _check_space(self, run: RunInfo) -> None:
        """Warn when the expected files will not fit the free space or the file-size limit."""
        duration = run.duration_s
        if duration is None or not math.isfinite(duration) or run.run_dir is None:
            return
        rate = run.rate_Hz or self.params.rate_Hz
        rows = int(duration * rate) + 1
        ana = int(duration * self.params.analyzer_rate_Hz) if self.analyzer_channels else 0
        sizes = expected_bytes(rows, len(self.logger_channels), len(self.analyzer_channels), ana)
        files = [(f, sizes.get(os.path.splitext(f)[1].lower(), 0)) for f in self.params.files]
        total = sum(n for _, n in files)
        problems = []
        try:
            import shutil

            free = shutil.disk_usage(run.run_dir).free
            if total > free:
                problems.append(f"the measurement files need about {_mb(total)} for {duration:g} s at {rate:g} Hz, "
                                f"but {run.run_dir} has {_mb(free)} free: the run will fail when the disk is full")
        except OSError:
            pass
        try:
            import resource

            limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
            if limit != resource.RLIM_INFINITY:
                for f, n in files:
                    if n > limit:
                        problems.append(f"{f} needs about {_mb(n)} but the file-size limit (ulimit -f) is "
                                        f"{_mb(limit)}: the run will fail when the file reaches that limit")
        except (ImportError, OSError, ValueError):
            pass
        for msg in problems:
            text = f"daq: {msg}"
            self.warnings.append(text)
            warnings.warn(text, ResourceWarning, stacklevel=2)
            print(f"warning: {text}", file=sys.stderr)

    def _live(self) -> list[int]:
        return [i for i in range(len(self.writers)) if i not in self._failed]

    def _after_error(self, done: int, e: OSError, t_s: float, row) -> None:
        """The fast path's writer number ``done`` raised: record it, give the row to the rest."""
        live = self._live()
        self._record(live[done], e)
        for i in live[done + 1:]:
            try:
                self.writers[i].write_logger(t_s, row)
            except OSError as e2:
                self._record(i, e2)
        self._write_logger = [self.writers[i].write_logger for i in self._live()]
        if self.failure is not None:
            raise SinkWriteError(self._failed_path(), reason=self.failure)

    def _each(self, method: str, t_s: float, row) -> None:
        for i, w in enumerate(self.writers):
            if i in self._failed:
                continue
            try:
                getattr(w, method)(t_s, row)
            except OSError as e:
                self._record(i, e)
        self._write_logger = [self.writers[i].write_logger for i in self._live()]
        if self.failure is not None:
            raise SinkWriteError(self._failed_path(), reason=self.failure)

    def _record(self, i: int, e: OSError) -> None:
        self._failed.add(i)
        text = e.reason if isinstance(e, SinkWriteError) else f"write error on {self.writers[i].path}: {e}"
        self.errors.append(text)
        if self.failure is None:
            self.failure = text

    def _failed_path(self) -> str:
        return str(self.writers[min(self._failed)].path) if self._failed else "measurement"


def _mb(n: float) -> str:
    return f"{n / 1e6:.1f} MB" if n < 1e9 else f"{n / 1e9:.2f} GB"
