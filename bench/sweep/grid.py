"""``bench sweep grid``: any experiment over a parameter grid or a Latin hypercube (SPEC 19).

* Axes: ``KEY=v1,v2,...`` (listed values: numbers, true/false, words) or ``KEY=lo:hi:n`` (``n``
  evenly spaced values from ``lo`` to ``hi``, both included); KEY is any parameter or experiment
  field of ``--set``. The grid is every combination (the first axis varies slowest). With
  ``samples=N`` (``--samples``) every axis is a range ``KEY=lo:hi`` and the points are a Latin
  hypercube: each axis's range cut into N equal strata, each stratum sampled once, uniformly
  within it, the strata of the axes paired by independent random permutations (``seed``).
* Metrics (:func:`parse_metric`): the run summary's (:data:`SUMMARY_METRICS`) and any signal's
  statistic ``SIGNAL:STAT[@T0:T1]`` (:data:`STATS`; the window in simulated seconds, both ends
  included). Extremes (``lambda_min`` ...) cover every physics step; the RMS deviations,
  ``torque_mean_Nm`` and signal statistics are over the logged samples (``rate_Hz``, default the
  experiment's logging rate, the samples a run folder's measurement holds).
* Each point is :func:`bench.runner.run_experiment` (a ``RunConfig`` of the task's step, rate and
  duration) of the experiment with the point's values as
  ``--set`` overrides (``keep_runs``: its run folder, as ``bench run`` writes it, under
  ``runs/``). A run that does not complete is a ``failed`` row with the run's reason.
"""

from __future__ import annotations

import itertools
import json
import math
import re
import signal
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from bench import config, signals as catalogue
from bench.assembly import Bench
from bench.config import ConfigError
from bench.params import BenchParams, _dotted, all_keys, load_params
from bench.runner import RunFailed, run_experiment
from bench.run_config import RunConfig
from bench.sinks import SampleCollector
from bench.sweep.points import Point, PointEnvironmentError, finite_or_none
from bench.daq.run_folder import bench_version
from bench.sweep.execute import code_version

# name -> what it is (``bench sweep grid --help`` lists these)
SUMMARY_METRICS: dict[str, str] = {
    "lambda_min": "lowest in-cylinder lambda (every step)",
    "lambda_max": "highest in-cylinder lambda (every step)",
    "lambda_rms_dev": "RMS of engine.lambda - 1 (logged samples)",
    "torque_max_Nm": "highest engine torque (every step)",
    "torque_final_Nm": "engine torque at the end",
    "torque_mean_Nm": "mean engine torque (logged samples)",
    "speed_min_rpm": "lowest engine speed (every step)",
    "speed_max_rpm": "highest engine speed (every step)",
    "speed_dev_max_rpm": "largest |speed - experiment.speed_rpm| (every step)",
    "speed_rms_dev_rpm": "RMS of engine.speed_rpm - experiment.speed_rpm (logged samples)",
    "stalled": "1 if the engine stalled, else 0",
    "overruns": "loop overruns (deadlines missed; 0 in fast mode)",
    "bag_co_pct": "TES bag CO read by the analyser (TES experiments)",
    "bag_co2_pct": "TES bag CO2 read by the analyser (TES experiments)",
    "bag_hc_ppm": "TES bag HC read by the analyser (TES experiments)",
    "bag_nox_ppm": "TES bag NOx read by the analyser (TES experiments)",
    "bag_o2_pct": "TES bag O2 read by the analyser (TES experiments)",
    "bag_volume_l": "TES bag volume at the end (TES experiments)",
}
BAG_METRICS = tuple(k for k in SUMMARY_METRICS if k.startswith("bag_"))
STATS: dict[str, str] = {
    "min": "smallest sample", "max": "largest sample", "mean": "mean", "std": "standard deviation (population)",
    "rms": "root mean square", "first": "first sample", "final": "last sample", "range": "max - min",
    "integral": "trapezoidal integral over time (unit x s)",
}
SAMPLED_FOR_SUMMARY = ("engine.lambda", "engine.torque_Nm", "engine.speed_rpm")


# ---------------------------------------------------------------------------------- axes
@dataclass(frozen=True)
class Axis:
    """One swept parameter: listed ``values`` (a grid axis) or a range ``lo``..``hi`` (with ``n``
    values for a grid; ``n`` None: a Latin-hypercube range)."""

    key: str
    values: tuple[Any, ...] = ()
    lo: float | None = None
    hi: float | None = None
    n: int | None = None

    @property
    def is_range(self) -> bool:
        return self.lo is not None

    def grid_values(self) -> tuple[Any, ...]:
        if not self.is_range:
            return self.values
        if self.n is None:
            raise ConfigError(f"{self.key}={_g(self.lo)}:{_g(self.hi)}: a grid axis needs the number of values, "
                              f"{self.key}=lo:hi:n (or use --samples N for a Latin hypercube)")
        vals = np.linspace(self.lo, self.hi, self.n).tolist()
        if float(self.lo).is_integer() and float(self.hi).is_integer() and all(float(v).is_integer() for v in vals):
            return tuple(int(v) for v in vals)  # 0:10:11 -> 0, 1, ..., 10
        return tuple(round(v, 12) for v in vals)  # (linspace's last-bit noise off: 0.1:0.3:3 -> 0.2, not 0.20000000000000004)

    def describe(self) -> dict[str, Any]:
        if self.is_range:
            return {"key": self.key, "lo": self.lo, "hi": self.hi, **({"n": self.n} if self.n is not None else {})}
        return {"key": self.key, "values": list(self.values)}


def _g(x: float | None) -> str:
    return "?" if x is None else format(x, "g")


def _number(text: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ConfigError(f"{what}: {text!r} is not a number") from None
    if not math.isfinite(v):
        raise ConfigError(f"{what}: {text!r} must be a finite number")
    return v


def parse_axis(text: str, keys: Sequence[str] | None = None) -> Axis:
    """``KEY=v1,v2,...``, ``KEY=lo:hi:n`` or (Latin hypercube) ``KEY=lo:hi``; KEY must be a
    parameter (``keys``: the valid ones; default every key of ``--set``)."""
    if "=" not in text:
        raise ConfigError(f"axis {text!r}: expected KEY=v1,v2,... or KEY=lo:hi:n (e.g. "
                          "engine.wall_wetting.tau_s=0.25:1:4)")
    key, spec = (s.strip() for s in text.split("=", 1))
    keys = list(keys) if keys is not None else all_keys()
    if key not in keys:
        near = config.nearest(key, keys)
        raise ConfigError(f"axis {key}: not a parameter; nearest valid keys: {', '.join(near) or '(none)'} "
                          "(every key of --set, see bench run --help)")
    if not spec:
        raise ConfigError(f"axis {key}: no values; expected {key}=v1,v2,... or {key}=lo:hi:n")
    if ":" in spec and "," not in spec and not spec.startswith(("[", '"', "'")):
        parts = spec.split(":")
        if len(parts) not in (2, 3):
            raise ConfigError(f"axis {key}={spec}: a range is lo:hi:n (grid) or lo:hi (--samples)")
        lo, hi = (_number(p, f"axis {key}") for p in parts[:2])
        if not hi > lo:
            raise ConfigError(f"axis {key}={spec}: the range's hi must be greater than lo")
        n = None
        if len(parts) == 3:
            try:
                n = int(parts[2])
            except ValueError:
                n = 0
            if n < 2:
                raise ConfigError(f"axis {key}={spec}: n (the number of values) must be a whole number >= 2")
            if n > MAX_POINTS:
                raise ConfigError(f"axis {key}={spec}: n = {n:,} values; a sweep has at most {MAX_POINTS:,} points")
        return Axis(key, lo=lo, hi=hi, n=n)
    values = tuple(config.parse_value(v.strip()) for v in spec.split(","))
    if any(isinstance(v, str) and not v for v in values):
        raise ConfigError(f"axis {key}={spec}: an empty value")
    if len(set(map(repr, values))) != len(values):
        raise ConfigError(f"axis {key}={spec}: a value is listed twice")
    return Axis(key, values=values)


def check_axes(axes: Sequence[Axis]) -> None:
    if not axes:
        raise ConfigError("grid: no axis (KEY=VALUES); give at least one KEY=v1,v2,... or KEY=lo:hi:n")
    seen = set()
    for a in axes:
        if a.key in seen:
            raise ConfigError(f"axis {a.key}: given twice")
        seen.add(a.key)


def _field(key: str) -> tuple[Any, Mapping[str, Any]]:
    """The type and the metadata (range) of a parameter's dotted key."""
    import dataclasses

    cls: Any = BenchParams
    *tables, leaf = key.split(".")
    for name in tables:
        cls = config._hints(cls)[name]
    f = next(f for f in dataclasses.fields(cls) if f.name == leaf)
    return config._hints(cls)[leaf], f.metadata


def fixed_keys(sets: Sequence[str] = (), params_files: Sequence[str | Path] = ()) -> dict[str, str]:
    """The keys a sweep's ``--set`` and ``--params`` files set explicitly -> where (for the error
    when the sweep itself sets one of them per point: it would replace the value silently)."""
    out = {str(o).split("=", 1)[0].strip(): f"--set {o}" for o in sets}
    for f in params_files:
        for k in _dotted(config.load_toml(Path(f))):
            out.setdefault(k, f"--params {f}")
    return out


def check_axis_values(axes: Sequence[Axis], sets: Sequence[str] = (), params_files: Sequence[str] = ()) -> None:
    """Before any point runs: every axis value (a range's ends) is of its parameter's type and in
    its range (a ConfigError naming the key, the value and what is allowed), and no axis is also
    held fixed by ``--set`` or a ``--params`` file (the axis would replace it at every point)."""
    fixed = fixed_keys(sets, params_files)
    for a in axes:
        if a.key in fixed:
            raise ConfigError(f"axis {a.key} and {fixed[a.key]}: both set {a.key}; the axis would replace that "
                              "value at every point. Sweep it (the axis) or hold it fixed, not both")
        t, meta = _field(a.key)
        for v in ((a.lo, a.hi) if a.is_range else a.values):
            where = f"axis {a.key}"
            try:
                v = config._coerce(v, t, where)
            except ConfigError as e:
                allowed = f" (allowed: {config.describe_range(meta)})" if meta and t in (int, float) else ""
                raise ConfigError(f"{e}{allowed}") from None
            config._check_range(v, meta, where)


# the most points one sweep may have: at about 50 points/s on two cores, a day's work; a grid or a
# hypercube beyond it is refused before any list of points is built (a typo such as n = 100000 on
# two axes would otherwise exhaust memory)
MAX_POINTS = 1_000_000


def check_size(axes: Sequence[Axis], samples: int | None = None) -> None:
    """ConfigError when the grid (or the hypercube of ``samples``) has more than MAX_POINTS points."""
    if samples is not None:
        if isinstance(samples, int) and not isinstance(samples, bool) and samples > MAX_POINTS:
            raise ConfigError(f"--samples {samples}: at most {MAX_POINTS:,} points in one sweep")
        return
    total = 1
    for a in axes:
        total *= a.n if a.is_range else len(a.values)
        if total > MAX_POINTS:
            sizes = " x ".join(str(b.n if b.is_range else len(b.values)) for b in axes)
            raise ConfigError(f"the grid {sizes} has more than {MAX_POINTS:,} points (at most {MAX_POINTS:,} in one "
                              "sweep): fewer values per axis, or --samples N for a Latin hypercube")


def grid_points(axes: Sequence[Axis]) -> list[Point]:
    """Every combination of the axes' values, the first axis varying slowest."""
    check_axes(axes)
    check_size(axes)
    values = [a.grid_values() for a in axes]
    return [Point(i, dict(zip((a.key for a in axes), combo))) for i, combo in enumerate(itertools.product(*values))]


def lhs_points(axes: Sequence[Axis], samples: int, seed: int) -> list[Point]:
    """A Latin hypercube of ``samples`` points over the axes' ranges (module docstring)."""
    check_axes(axes)
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 2:
        raise ConfigError(f"--samples {samples!r}: must be a whole number >= 2")
    check_size(axes, samples)
    for a in axes:
        if not a.is_range or a.n is not None:
            raise ConfigError(f"axis {a.key}: with --samples every axis is a range {a.key}=lo:hi (no listed values, "
                              "no n)")
    rng = np.random.default_rng(seed)
    cols = []
    for a in axes:
        strata = rng.permutation(samples)
        u = rng.random(samples)
        cols.append((a.lo + (strata + u) / samples * (a.hi - a.lo)).tolist())
    return [Point(i, {a.key: float(c[i]) for a, c in zip(axes, cols)}) for i in range(samples)]


def set_text(key: str, value: Any) -> str:
    """``KEY=VALUE`` for ``load_params`` (TOML value syntax)."""
    if isinstance(value, bool):
        v = "true" if value else "false"
    elif isinstance(value, (int, float)):
        v = repr(value)
    elif isinstance(value, str):
        v = json.dumps(value)
    else:
        v = json.dumps(value)
    return f"{key}={v}"


# ---------------------------------------------------------------------------------- metrics
_METRIC = re.compile(r"^(?P<sig>[A-Za-z_][\w.]*):(?P<stat>\w+)(?:@(?P<t0>[^:]*):(?P<t1>[^:]*))?$")


@dataclass(frozen=True)
class Metric:
    """A summary metric (``signal`` None) or a signal statistic over ``t0``..``t1`` s."""

    name: str
    signal: str | None = None
    stat: str | None = None
    t0: float | None = None
    t1: float | None = None


def parse_metric(text: str) -> Metric:
    """A summary metric's name (:data:`SUMMARY_METRICS`) or ``SIGNAL:STAT[@T0:T1]`` (SIGNAL a
    catalogue signal, STAT one of :data:`STATS`; T0 or T1 may be left out: from the start, to
    the end). ConfigError naming what is allowed otherwise."""
    text = text.strip()
    if text in SUMMARY_METRICS:
        return Metric(text)
    m = _METRIC.match(text)
    if m is None:
        near = config.nearest(text, list(SUMMARY_METRICS))
        raise ConfigError(f"--metric {text!r}: neither a summary metric ({', '.join(SUMMARY_METRICS)}"
                          + (f"; nearest: {', '.join(near)}" if near and ":" not in text else "")
                          + ") nor a signal statistic SIGNAL:STAT[@T0:T1] (e.g. engine.lambda:min, "
                          "exhaust.co_pct:mean@10:20)")
    sig, stat = m["sig"], m["stat"]
    names = [s.name for s in catalogue.SIGNALS if not s.bundle]
    if sig not in names:
        near = config.nearest(sig, names)
        raise ConfigError(f"--metric {text}: unknown signal {sig!r}; nearest signals: {', '.join(near) or '(none)'}")
    if stat not in STATS:
        raise ConfigError(f"--metric {text}: unknown statistic {stat!r}; allowed: {', '.join(STATS)}")
    t0 = t1 = None
    if m["t0"] is not None:
        t0 = _number(m["t0"], f"--metric {text}: T0") if m["t0"].strip() else None
        t1 = _number(m["t1"], f"--metric {text}: T1") if m["t1"].strip() else None
        if t0 is not None and t0 < 0:
            raise ConfigError(f"--metric {text}: T0 must be >= 0 s")
        if t0 is not None and t1 is not None and not t1 > t0:
            raise ConfigError(f"--metric {text}: the window's T1 must be greater than T0 (seconds of simulated time)")
    return Metric(text, sig, stat, t0, t1)


def statistic(stat: str, t: np.ndarray, x: np.ndarray) -> float | None:
    """``stat`` of the samples ``x`` at times ``t`` (NaN samples -- a signal not yet published --
    left out); None without samples."""
    ok = np.isfinite(x)
    t, x = t[ok], x[ok]
    if len(x) == 0:
        return None
    if stat == "min":
        v = x.min()
    elif stat == "max":
        v = x.max()
    elif stat == "mean":
        v = x.mean()
    elif stat == "std":
        v = x.std()
    elif stat == "rms":
        v = math.sqrt(float(np.mean(x * x)))
    elif stat == "first":
        v = x[0]
    elif stat == "final":
        v = x[-1]
    elif stat == "range":
        v = x.max() - x.min()
    elif stat == "integral":
        v = float(np.sum(0.5 * (x[1:] + x[:-1]) * np.diff(t))) if len(x) > 1 else 0.0
    else:  # pragma: no cover - parse_metric checks
        raise ValueError(stat)
    return finite_or_none(float(v))


# ---------------------------------------------------------------------------------- the task
@dataclass
class GridTask:
    """One point = one run of ``experiment`` with ``sets`` and the point's values (picklable)."""

    experiment: str
    metrics: tuple[Metric, ...]
    sets: tuple[str, ...] = ()
    params_files: tuple[str, ...] = ()
    dt_s: float = 1e-3
    duration_s: float | None = None
    rate_Hz: float | None = None
    runs_dir: str | None = None  # keep_runs: each point's run folder under it
    _ready: bool = field(default=False, repr=False, compare=False)

    def params(self, values: Mapping[str, Any]):
        return load_params(self.experiment, [*self.sets, *(set_text(k, v) for k, v in values.items())],
                           [Path(f) for f in self.params_files])

    def setup(self) -> None:
        """Load the compiled step loop (a bench of the base configuration), so the first point pays
        no more than the others."""
        try:
            Bench(self.params({}))
        except ConfigError:
            pass  # (the base configuration alone may be invalid; the points say why)
        self._ready = True

    def run(self, point: Point) -> dict[str, Any]:
        params = self.params(point.values)
        signals = [m.signal for m in self.metrics if m.signal] + [s for s in SAMPLED_FOR_SUMMARY
                                                                   if self._needs_samples()]
        collector = SampleCollector(signals) if signals else None
        out = None if self.runs_dir is None else Path(self.runs_dir) / f"point-{point.index:05d}"
        config = RunConfig(out=out, write_files=out is not None, overwrite=True, dt_s=self.dt_s,
                           duration_s=self.duration_s, rate_Hz=self.rate_Hz)
        try:
            res = run_experiment(params, config, sinks=(collector,) if collector is not None else ())
        except RunFailed as e:  # (its run folder could not be written: the machine's fault, not the point's)
            raise PointEnvironmentError(str(e)) from None
        if res.outcome == "interrupted":  # Ctrl-C (SIGTERM, SIGHUP) while this process ran the point: stop the sweep
            if res.exit_code > 128:  # the signal again, to the sweep's own handler (bench.cli.sweep.stop_signals)
                signal.raise_signal(res.exit_code - 128)
            raise KeyboardInterrupt
        if res.outcome != "completed":
            if any(isinstance(st, dict) and st.get("fatal") for st in res.sink_stats.values()):
                # a measurement file could not be written (a full disk): --resume runs the point again
                raise PointEnvironmentError(f"the run {res.outcome}: {res.reason}")
            raise RuntimeError(f"the run {res.outcome}: {res.reason}")
        return self.metrics_of(params, res, collector)

    def _needs_samples(self) -> bool:
        return any(m.name in ("lambda_rms_dev", "torque_mean_Nm", "speed_rms_dev_rpm") for m in self.metrics)

    def metrics_of(self, params, res, collector: SampleCollector | None) -> dict[str, Any]:
        t, cols = collector.arrays() if collector is not None else (np.zeros(0), {})
        s = res.summary
        sp = float(params.experiment.speed_rpm)
        transient = (res.bag or {}).get("transient", {})
        out: dict[str, Any] = {}
        for m in self.metrics:
            if m.signal is not None:
                sel = np.ones(len(t), dtype=bool)
                if m.t0 is not None:
                    sel &= t >= m.t0 - 1e-9
                if m.t1 is not None:
                    sel &= t <= m.t1 + 1e-9
                out[m.name] = statistic(m.stat, t[sel], cols[m.signal][sel])
                continue
            n = m.name
            if n in ("lambda_min", "lambda_max", "torque_max_Nm", "torque_final_Nm", "speed_min_rpm", "speed_max_rpm"):
                v = finite_or_none(s[n])
            elif n == "lambda_rms_dev":
                v = statistic("rms", t, cols["engine.lambda"] - 1.0)
            elif n == "torque_mean_Nm":
                v = statistic("mean", t, cols["engine.torque_Nm"])
            elif n == "speed_dev_max_rpm":
                v = finite_or_none(max(abs(s["speed_min_rpm"] - sp), abs(s["speed_max_rpm"] - sp)))
            elif n == "speed_rms_dev_rpm":
                v = statistic("rms", t, cols["engine.speed_rpm"] - sp)
            elif n == "stalled":
                v = int(bool(s["stalled"]))
            elif n == "overruns":
                v = int(res.loop.overruns)
            elif n == "bag_volume_l":
                v = finite_or_none((res.bag or {}).get("bag", {}).get("volume_l", math.nan))
            elif n in BAG_METRICS:
                v = finite_or_none(transient.get(n[len("bag_"):], math.nan))
            else:  # pragma: no cover - parse_metric checks
                raise ValueError(n)
            out[n] = v
        return out


def default_metrics(is_tes: bool) -> tuple[Metric, ...]:
    return tuple(Metric(n) for n in SUMMARY_METRICS if is_tes or n not in BAG_METRICS)


def check_task(task: GridTask, first: Point, duration_s: float) -> None:
    """What can be checked before any point runs: the first point's configuration builds (a key
    that the experiment never reads, a bad --set), the signals asked for are in this
    experiment's run, the bag metrics need a TES experiment, the windows lie in the run."""
    params = task.params(first.values)
    b = Bench(params)
    have = set(b.last) | set(b._bus_names)
    for m in task.metrics:
        if m.signal is not None and m.signal not in have:
            raise ConfigError(f"--metric {m.name}: the runs of {task.experiment} have no signal {m.signal} "
                              f"(signals this experiment has: {', '.join(sorted(have))})")
        if m.name in BAG_METRICS and params.experiment.kind != "tes":
            raise ConfigError(f"--metric {m.name}: {task.experiment} is not a TES experiment (kind "
                              f"{params.experiment.kind!r}); the bag metrics need kind 'tes'")
        if m.t0 is not None and m.t0 >= duration_s:
            raise ConfigError(f"--metric {m.name}: the window starts at {m.t0:g} s, after the run's end "
                              f"({duration_s:g} s)")
        if m.signal is not None and m.t0 is not None:
            check_window_has_samples(m, task.rate_Hz or params.daq.rate_Hz, duration_s)


def check_window_has_samples(m: "Metric", rate_Hz: float, duration_s: float) -> None:
    """A signal statistic's window must hold a logged sample (the samples are at k / rate_Hz), else
    the metric would be blank at every point."""
    t0 = m.t0 if m.t0 is not None else 0.0
    t1 = min(m.t1 if m.t1 is not None else duration_s, duration_s)
    first = math.ceil(t0 * rate_Hz - 1e-9)
    if first / rate_Hz > t1 + 1e-9:
        raise ConfigError(f"--metric {m.name}: the window {t0:g}..{t1:g} s holds no logged sample (the runs log at "
                          f"{rate_Hz:g} Hz: samples every {1 / rate_Hz:g} s); widen the window or raise --rate")


def first_valid(task: GridTask, points: Sequence[Point], tries: int = 50):
    """The first point (of the first ``tries``) whose configuration builds, and its parameters;
    the first point's ConfigError when none does (a key the experiment never reads, a bad --set)."""
    first_error = None
    for p in points[:tries]:
        try:
            return p, task.params(p.values)
        except ConfigError as e:
            first_error = first_error or e
    raise first_error


def task_duration_s(task: GridTask, first: Point) -> float:
    return float(task.duration_s if task.duration_s is not None else task.params(first.values).experiment.duration_s)


# ---------------------------------------------------------------------------------- output
def columns(axes: Sequence[Axis], metrics: Sequence[Metric]) -> list[str]:
    return ["point", *(a.key for a in axes), *(m.name for m in metrics), "outcome", "reason"]


# the catalogue signal each summary metric is a figure of (its unit); stalled is a 0/1 flag
_SUMMARY_SIGNAL = {"lambda": "engine.lambda", "torque": "engine.torque_Nm", "speed": "engine.speed_rpm",
                   "overruns": "loop.overruns", "bag_volume_l": "bag.volume_l"}
# the unit a parameter's name ends in (the project names every parameter with its unit)
_SUFFIX_UNIT = {"s": "s", "ms": "ms", "us": "us", "Hz": "Hz", "deg": "deg", "rpm": "rpm", "Nm": "Nm", "kPa": "kPa",
                "Pa": "Pa", "K": "K", "l": "l", "pct": "%", "ppm": "ppm", "kg": "kg", "g": "g", "kgm2": "kg m2",
                "gps": "g/s", "kgps": "kg/s", "W": "W", "kW": "kW", "m": "m", "mm": "mm", "m3": "m3", "V": "V"}


def column_units(cols: Sequence[str]) -> dict[str, str]:
    """The unit of each column whose unit is known: a metric's from the signal catalogue
    (bench.signals; ``integral``: unit x s), an axis's from the unit its parameter's name ends in."""
    unit_of = {s.name: s.unit for s in catalogue.SIGNALS}
    out = {}
    for c in cols:
        if c in SUMMARY_METRICS:
            sig = _SUMMARY_SIGNAL.get(c) or (f"analyzer.{c[4:]}" if c.startswith("bag_") else
                                             _SUMMARY_SIGNAL.get(c.split("_")[0]))
            unit = "-" if c == "stalled" else unit_of.get(sig)
        elif ":" in c:
            m = parse_metric(c)
            unit = unit_of.get(m.signal)
            unit = f"{unit} s" if unit and m.stat == "integral" else unit
        else:
            unit = _SUFFIX_UNIT.get(c.rsplit("_", 1)[-1]) if "_" in c else None
        if unit:
            out[c] = unit
    return out


def write_tables(folder: Path, rows: Sequence[Mapping[str, Any]], cols: Sequence[str]) -> dict[str, Path]:
    """sweep.csv and sweep.parquet (pyarrow), one row per point in point order; the parquet's
    schema metadata holds ``units`` (:func:`column_units`, JSON), ``bench_version`` and
    ``code_version`` (:func:`bench.sweep.execute.code_version`: the sources and library versions)."""
    import csv

    import pyarrow as pa
    import pyarrow.parquet as pq

    folder.mkdir(parents=True, exist_ok=True)
    data = {c: [_cell(r.get(c)) for r in rows] for c in cols}
    arrays = {}
    for c, vals in data.items():
        try:
            arrays[c] = pa.array(vals)
        except (pa.ArrowInvalid, pa.ArrowTypeError):  # mixed kinds: as text
            arrays[c] = pa.array([None if v is None else str(v) for v in vals], type=pa.string())
        if arrays[c].type == pa.null():
            arrays[c] = pa.array(vals, type=pa.float64() if c not in ("reason", "outcome") else pa.string())
    meta = {"units": json.dumps(column_units(cols)), "bench_version": bench_version(), "code_version": code_version()}
    pq.write_table(pa.table(arrays).replace_schema_metadata(meta), folder / "sweep.parquet")
    with open(folder / "sweep.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            w.writerow(["" if _cell(r.get(c)) is None else _csv(_cell(r.get(c))) for c in cols])
    return {"parquet": folder / "sweep.parquet", "csv": folder / "sweep.csv"}


def _cell(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if hasattr(v, "item") and not isinstance(v, (str, bytes)):
        return v.item()
    return v


def _csv(v: Any) -> Any:
    return repr(v) if isinstance(v, float) else ("true" if v is True else "false" if v is False else v)


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_")


def _numeric(values: Sequence[Any]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def plot_metrics(folder: Path, rows: Sequence[Mapping[str, Any]], axes: Sequence[Axis],
                 metrics: Sequence[Metric], design: str) -> list[Path]:
    """One PNG per metric: over one parameter a line; over two grid parameters a heat map
    (both numeric, the second with more than 6 values) or one line per value of the second;
    otherwise (a Latin hypercube, more axes) one scatter panel per parameter. Failed points are
    left out (gaps)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    ok = [r for r in rows if r.get("outcome") == "completed"]
    for m in metrics:
        vals = [r.get(m.name) for r in ok]
        if not any(isinstance(v, (int, float)) and v is not None for v in vals):
            continue
        fig = None
        if design == "grid" and len(axes) == 1:
            a = axes[0]
            fig, ax = plt.subplots(figsize=(6, 4))
            xs = list(a.grid_values())
            by = {_key(r[a.key]): r.get(m.name) for r in ok}
            ys = [_y(by.get(_key(x))) for x in xs]
            if _numeric(xs):
                ax.plot(xs, ys, "o-")
            else:
                ax.plot(range(len(xs)), ys, "o-")
                ax.set_xticks(range(len(xs)), [str(x) for x in xs])
            ax.set_xlabel(a.key)
            ax.set_ylabel(m.name)
        elif design == "grid" and len(axes) == 2:
            a, b = axes
            xa, xb = list(a.grid_values()), list(b.grid_values())
            by = {(_key(r[a.key]), _key(r[b.key])): r.get(m.name) for r in ok}
            z = np.array([[_y(by.get((_key(u), _key(v)))) for u in xa] for v in xb], dtype=float)
            fig, ax = plt.subplots(figsize=(6.5, 4.5))
            if _numeric(xa) and _numeric(xb) and len(xb) > 6:
                mesh = ax.pcolormesh(_edges(xa), _edges(xb), np.ma.masked_invalid(z), shading="flat")
                fig.colorbar(mesh, ax=ax, label=m.name)
                ax.set_xlabel(a.key)
                ax.set_ylabel(b.key)
            else:
                xpos = xa if _numeric(xa) else list(range(len(xa)))
                for j, v in enumerate(xb):
                    ax.plot(xpos, z[j], "o-", label=f"{b.key} = {v}")
                if not _numeric(xa):
                    ax.set_xticks(xpos, [str(x) for x in xa])
                ax.set_xlabel(a.key)
                ax.set_ylabel(m.name)
                ax.legend(fontsize=7)
        else:
            fig, axs = plt.subplots(1, len(axes), figsize=(4 * len(axes), 3.6), squeeze=False)
            for ax, a in zip(axs[0], axes):
                xs = [r[a.key] for r in ok]
                if _numeric(xs):
                    ax.plot(xs, [_y(r.get(m.name)) for r in ok], "o", ms=4)
                else:
                    cats = list(dict.fromkeys(map(str, xs)))
                    ax.plot([cats.index(str(x)) for x in xs], [_y(r.get(m.name)) for r in ok], "o", ms=4)
                    ax.set_xticks(range(len(cats)), cats)
                ax.set_xlabel(a.key)
            axs[0][0].set_ylabel(m.name)
        fig.suptitle(m.name, fontsize=10)
        fig.tight_layout()
        path = folder / f"{_slug(m.name)}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        paths.append(path)
    return paths


def _key(v: Any) -> Any:
    return round(v, 9) if isinstance(v, float) else v


def _y(v: Any) -> float:
    return float(v) if isinstance(v, (int, float)) and v is not None else math.nan


def _edges(xs: Sequence[float]) -> np.ndarray:
    x = np.asarray(xs, dtype=float)
    mid = (x[1:] + x[:-1]) / 2
    return np.concatenate([[x[0] - (mid[0] - x[0])], mid, [x[-1] + (x[-1] - mid[-1])]])


def asked(experiment: str, axes: Sequence[Axis], metrics: Sequence[Metric], *, design: str, samples: int | None,
          seed: int | None, sets: Sequence[str], params_files: Sequence[str], dt_s: float,
          duration_s: float | None, rate_Hz: float | None, keep_runs: bool) -> dict[str, Any]:
    """What the sweep was asked (sweep.json; --resume checks it is the same)."""
    return {"kind": "grid", "experiment": experiment, "design": design, "axes": [a.describe() for a in axes],
            "samples": samples, "seed": seed, "metrics": [m.name for m in metrics], "set": list(sets),
            "params": list(params_files), "dt_s": dt_s, "duration_s": duration_s, "rate_Hz": rate_Hz,
            "keep_runs": keep_runs}


def metric_help() -> str:
    width = max(map(len, SUMMARY_METRICS))
    lines = [f"  {k:<{width}}  {v}" for k, v in SUMMARY_METRICS.items()]
    return ("summary metrics (--metric NAME; default: all, the bag_* ones for TES experiments):\n" + "\n".join(lines)
            + "\nsignal statistics: --metric SIGNAL:STAT[@T0:T1], e.g. engine.lambda:min, exhaust.co_pct:mean@10:20;"
            + "\n  STAT: " + ", ".join(f"{k} ({v})" for k, v in STATS.items())
            + "\n  T0, T1: seconds of simulated time (either may be left out); over the logged samples (--rate)")


__all__ = ["Axis", "Metric", "GridTask", "SUMMARY_METRICS", "STATS", "parse_axis", "parse_metric", "grid_points",
           "lhs_points", "statistic", "write_tables", "plot_metrics", "asked", "check_task", "default_metrics",
           "columns"]
