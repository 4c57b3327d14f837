"""Running an experiment: the Bench in the real-time loop, its extensions, the run folder.

``run_experiment(params, config)`` is what ``bench run`` does, as a function: check the run's
options (``bench.run_config.RunConfig``), build the bench (bad configuration fails here, before
anything is written), check the run extensions it asks for (``bench.extensions``: the DAQ files,
CAN, XCP, Rerun, the reports ...), make the run folder, write ``run.json`` (outcome ``running``),
open the extensions (their loop tasks and sinks), run the loop, close the extensions in the
reverse order and rewrite ``run.json`` with the outcome and what they reported. Ctrl-C / SIGTERM
/ an exception still close every sink and extension, so the files are readable and ``run.json``
says how the run ended. The runner imports no extension's module: the registry names them.
"""

from __future__ import annotations

import dataclasses
import math
import os
import threading
from contextlib import ExitStack
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from bench import rt as rt_opts
from bench.claims import check_out_path, release_dir
from bench import signals as catalogue
from bench.config import ConfigError, to_dict
from bench.daq import make_run_dir, write_run_json
from bench.daq.run_folder import RESERVE_NAME, foreign_files, read_run_json, run_status
from bench.assembly import Bench, Recorder
from bench.experiments import ExperimentParams
from bench.extensions import asked
from bench.loop import BLOCK_SEGMENT, BlockTask, LoopResult, RealTimeLoop, SinkRunner, Task, _steps_per, \
    check_catch_up, handle_stop_signals
from bench.params import BenchParams
from bench.run_config import RunConfig
from bench.run_extension import ExtraSinks, Opened, Report, RunContext, RunExtension
from bench.sinks import RunInfo, Sink


@dataclass
class RunResult:
    run_dir: Path | None
    loop: LoopResult
    bench: Bench
    summary: dict[str, Any] = field(default_factory=dict)
    bag: dict[str, Any] | None = None
    sink_stats: dict[str, Any] = field(default_factory=dict)
    outcome: str = ""  # the run's (run.json's): the loop's, or "failed" for a sink write error / bag analysis
    reason: str | None = None
    warnings: list[str] = field(default_factory=list)  # what a reader of the results must know (also in run.json)
    exit_code: int = 0  # for the CLI: 0 completed, 1 failed, 128 + signal number (130 without a signal) interrupted
    lines: list[str] = field(default_factory=list)  # what the extensions give `bench run`'s summary to print
    reports: dict[str, Report] = field(default_factory=dict)  # each extension's report, by name


DT_MIN_S, DT_MAX_S = 1e-6, 0.05  # --dt: the physics step's allowed range


def _duration_limit_s() -> float:
    return float(next(f for f in dataclasses.fields(ExperimentParams) if f.name == "duration_s").metadata["max"])


def check_run_options(params: BenchParams, *, speed, dt_s: float, rate_Hz: float | None,
                      duration_s: float | None) -> tuple[float, float]:
    """The run's own options checked (ConfigError naming the option and what is allowed): the
    step, the logging rate, the duration, the pace; returns the logging rate and the duration.
    (The extensions check their own options: bench.run_extension.)"""
    if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and DT_MIN_S <= dt_s <= DT_MAX_S):
        raise ConfigError(f"--dt {dt_s!r}: must be at least {DT_MIN_S:g} s and at most {DT_MAX_S:g} s (1 ms default, "
                          "10 ms as in the thesis)")
    for name, v in (("--rate", rate_Hz), ("--duration", duration_s)):  # (the library passes anything)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
            raise ConfigError(f"{name} {v!r}: a number is expected")
    rate = float(rate_Hz if rate_Hz is not None else params.daq.rate_Hz)
    what = "--rate" if rate_Hz is not None else "daq.rate_Hz"
    if not (math.isfinite(rate) and rate > 0) or rate > 1.0 / dt_s * (1 + 1e-9):
        raise ConfigError(f"{what} {rate:g} Hz: must be > 0 and at most the physics rate {1 / dt_s:g} Hz")
    try:
        _steps_per(1.0 / rate, dt_s, what)
    except ConfigError:
        k = max(1, math.floor(1.0 / (rate * dt_s)))
        near = " or ".join(f"{1.0 / (n * dt_s):.12g}" for n in (k, k + 1))
        raise ConfigError(f"{what} {rate:g} Hz: the logging period must be a whole number k of physics steps "
                          f"(--dt {dt_s:g} s), so the rate must be 1/(k*dt) Hz: {1 / dt_s:.12g}, "
                          f"{1 / (2 * dt_s):.12g}, {1 / (3 * dt_s):.12g}, ... (nearest: {near})") from None
    duration = float(duration_s if duration_s is not None else params.experiment.duration_s)
    limit = _duration_limit_s()
    if not (math.isfinite(duration) and 0 < duration <= limit):
        raise ConfigError(f"--duration {duration!r}: must be > 0 s and at most {limit:g} s (experiment.duration_s "
                          "has the same limit)")
    RealTimeLoop._parse_speed(speed)
    return rate, duration


def check_out(out: Path | str | None, overwrite: bool) -> None:
    """``--out``: a new or empty folder; an earlier run folder only with ``overwrite``, and only one
    whose run has ended and that holds nothing but what that run wrote (then cleared)."""
    if out is None:
        return
    if not str(out).strip():
        raise ConfigError("--out '': an empty folder name; name the run folder (or leave --out out for "
                          "logs/<UTC time stamp>-<experiment>/)")
    path = check_out_path(out)  # (a name too long, a dangling link, a folder another process holds)
    if path.exists() and not path.is_dir():
        raise ConfigError(f"--out {path}: exists and is not a folder")
    if path.is_dir() and any(path.iterdir()):
        if not overwrite:
            raise ConfigError(f"--out {path}: the folder exists and is not empty; choose another folder, or "
                              "--overwrite to replace the run folder that is there")
        if not (path / "run.json").is_file():
            raise ConfigError(f"--out {path}: --overwrite only replaces a bench run folder (one with run.json); "
                              "this folder holds other files")
        status, _ = run_status(path)  # (an unreadable run.json: a ConfigError naming it)
        doc = read_run_json(path)
        if status == "running":
            proc = doc.get("process") if isinstance(doc.get("process"), dict) else {}
            raise ConfigError(f"--out {path}: --overwrite refused: the run in this folder is still going (pid "
                              f"{proc.get('pid')} on {proc.get('host')}, last heartbeat {doc.get('heartbeat_utc')}); "
                              "wait for it to end or stop it, or choose another folder")
        foreign = foreign_files(path, doc)
        if foreign:
            raise ConfigError(f"--out {path}: --overwrite refused: the folder holds files a bench run did not write "
                              f"({', '.join(foreign)}); move them away or choose another folder (nothing was removed)")
        for child in path.iterdir():
            child.unlink()
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise ConfigError(f"--out {path}: cannot create or write the run folder ({e.strerror or e})") from None


class _SpeedRange:
    """Where the engine ran beyond the speed range of its stationary map (SI engine: the map's
    torque and emissions are extrapolated there): the first logged time outside, and the warning."""

    def __init__(self, bench: Bench) -> None:
        am = getattr(bench.parts.get("engine"), "air_map", None)
        self.range_rpm = None if am is None else (float(am.omega_radps[0]) * 30.0 / math.pi,
                                                  float(am.omega_radps[-1]) * 30.0 / math.pi)
        self.left_s: float | None = None

    def sample(self, t_s: float, speed_rpm: float) -> None:
        """One logged row (the per-step path): a comparison, no arrays."""
        if self.left_s is None and self.range_rpm is not None and not (
                self.range_rpm[0] <= speed_rpm <= self.range_rpm[1]) and speed_rpm == speed_rpm:
            self.left_s = float(t_s)

    def block(self, times, speed_rpm) -> None:
        if self.left_s is None and self.range_rpm is not None and len(times):
            out = (speed_rpm < self.range_rpm[0]) | (speed_rpm > self.range_rpm[1])
            if out.any():
                self.left_s = float(times[int(np.argmax(out))])

    def warning(self, summary: dict[str, Any]) -> str | None:
        if self.range_rpm is None:
            return None
        lo, hi = self.range_rpm
        n_min, n_max = summary.get("speed_min_rpm"), summary.get("speed_max_rpm")
        beyond = ([f"down to {n_min:.0f} rpm"] if n_min is not None and n_min < lo else []) + \
                 ([f"up to {n_max:.0f} rpm"] if n_max is not None and n_max > hi else [])
        if not beyond:
            return None
        when = f"first at t = {self.left_s:.2f} s" if self.left_s is not None else "between two logged samples"
        return (f"the engine ran outside its stationary map's speed range {lo:.0f}-{hi:.0f} rpm "
                f"({' and '.join(beyond)}, {when}): torque and emissions there are extrapolated from the map, "
                "not measured")


class RunFailed(Exception):
    """The run could not start for a reason of the machine, not of its options (a full disk):
    ``bench run`` says so and exits 1."""


def _make_run_dir(out, experiment: str, logs_root, start: datetime) -> Path:
    try:
        return make_run_dir(out, experiment, Path(logs_root), start)
    except OSError as e:
        where = Path(out) if out is not None else Path(logs_root)
        raise ConfigError(f"cannot create the run folder in {where.absolute()}: {e.strerror or e}; run where you "
                          "may write, or name a folder with --out DIR") from None


def _remove_unstarted(run_dir: Path, created: bool) -> None:
    """A run folder whose run.json could not be written: its reserve (and the folder, if this run made it)."""
    release_dir(run_dir)
    for name in (RESERVE_NAME, "run.json.tmp"):
        try:
            (run_dir / name).unlink()
        except OSError:
            pass
    if created:
        try:
            run_dir.rmdir()
        except OSError:
            pass


def _close_quietly(close, *args) -> None:
    """Close what a run that failed before its loop had opened (the first error is the one raised)."""
    try:
        close(*args)
    except Exception:  # noqa: BLE001 - the first error is the one to report
        pass


def _merge(into: dict[str, Any], entries: dict[str, Any]) -> None:
    """An extension's entries into a run.json section (two reports on one entry: both, merged)."""
    for k, v in entries.items():
        if isinstance(into.get(k), dict) and isinstance(v, dict):
            into[k].update(v)
        else:
            into[k] = v


def run_experiment(params: BenchParams, config: RunConfig | None = None, *, parts: tuple | None = None,
                   extensions: Sequence[RunExtension] = (), sinks: Sequence[Sink] = (),
                   stop_event: threading.Event | None = None) -> RunResult:
    """What ``bench run`` does (module docstring), with the options of ``config`` (default:
    ``RunConfig()``, a fast run writing a run folder under logs/). ``parts``: a registry other
    than ``bench.parts.PARTS`` (a bench with parts of your own); ``extensions``: run extensions
    of the caller (bench.run_extension), composed after the registry's; ``sinks``: more sinks fed
    with the logged samples; ``stop_event``: set it to end the run early (outcome
    ``interrupted``)."""
    if config is None:
        config = RunConfig()
    elif not isinstance(config, RunConfig):
        raise ConfigError(f"run_experiment: config {config!r} is not a bench.run_config.RunConfig "
                          "(RunConfig.from_options(speed=..., duration_s=...) makes one from bench run's options)")
    check_catch_up(config.catch_up)
    exp = params.experiment
    dt_s, out = config.dt_s, config.out
    rt = config.realtime
    rt_opts.check(rt.priority, rt.cpu)
    # every option is checked before anything is written (SPEC 14)
    rate, duration = check_run_options(params, speed=config.speed, dt_s=dt_s, rate_Hz=config.rate_Hz,
                                       duration_s=config.duration_s)
    try:
        params = dataclasses.replace(params, daq=dataclasses.replace(params.daq, rate_Hz=rate))
    except ConfigError as e:  # (the DAQ's own checks of its rate)
        raise ConfigError(f"--rate {rate:g} Hz: {e}" if config.rate_Hz is not None else str(e)) from None
    bench = Bench(params) if parts is None else Bench(params, parts)  # bad configuration fails here
    bench.check_step(dt_s)  # a step too large for the fastest time constant fails here
    run = RunContext(params=params, config=config, bench=bench, rate_Hz=rate, duration_s=duration,
                     run_record=config.run_record(rate, duration), new_bench=Bench)
    exts: list[RunExtension] = [*asked(config, bench), *extensions, *([ExtraSinks(sinks)] if sinks else [])]
    abandon = ExitStack()  # what closes the run's pieces if it fails before its loop runs (last first)
    groups: list[list[SinkRunner]] = []  # each opened extension's sink runners
    opened: list[tuple[RunExtension, Opened]] = []
    run_dir = realtime = cfg = start = None
    running = False  # run.json says "running"
    out_existed = out is not None and os.path.lexists(out)  # (False for a path no file can have: checked below)
    try:
        for ext in exts:  # (bad options of an extension fail here, before anything is written)
            abandon.callback(_close_quietly, ext.close, run, "failed")  # (a check may hold a resource)
            ext.check(run)
            run.extensions[ext.name] = ext
        if config.write_files:
            check_out(out, config.overwrite)
        start = datetime.now(timezone.utc)
        run_dir = _make_run_dir(out, exp.name, config.logs_root, start) if config.write_files else None
        cfg = to_dict(params)
        cfg["run"] = run.run_record
        if run_dir is not None:
            try:
                write_run_json(run_dir, experiment=exp.name, config=cfg, seed=params.seed, start_time_utc=start,
                               outcome="running")
            except OSError as e:  # (a full disk): nothing of this run is left behind
                _remove_unstarted(run_dir, created=out is None or not out_existed)
                raise RunFailed(f"cannot write {run_dir / 'run.json'}: {e.strerror or e}; the run did not start "
                                "and its folder was removed") from None
            running = True

        # the logged signals in catalogue order; the 1 Hz analyser ones appear after its first reading
        analyzer = tuple(s.name for s in catalogue.SIGNALS if s.name.startswith("analyzer."))
        channels = tuple(s.name for s in catalogue.SIGNALS if s.logged and s.name in bench.last
                         and s.name not in analyzer and not s.name.startswith("loop.")
                         ) + analyzer + ("loop.jitter_us", "loop.overruns")
        info = RunInfo(run_dir=run_dir, experiment=exp.name, seed=params.seed, dt_s=dt_s, rate_Hz=rate,
                       channels=channels, config=cfg, meta={"start_time_utc": start.isoformat()})
        run.run_dir, run.info = run_dir, info
        for ext in exts:
            opened.append((ext, ext.open(run) or Opened()))
        stop = stop_event or threading.Event()
        # fast mode waits for a sink (nothing dropped, memory bounded); real time never does. A
        # sink's write error (full disk) sets `stop`: the run ends "failed" (below)
        fast = str(config.speed) == "fast"
        for _, o in opened:
            groups.append([SinkRunner(s, maxsize=2_000 if fast else 100_000, overflow="block" if fast else "drop",
                                      stop_event=stop) for s in o.sinks])
        runners = [r for g in groups for r in g]
        for r in runners:
            abandon.callback(_close_quietly, r.close, "failed")
            r.open(info)

        speed_range = _SpeedRange(bench)

        def log_task(t_s: float, s: dict[str, float]) -> None:
            speed_range.sample(t_s, s.get("engine.speed_rpm", math.nan))
            for r in runners:
                r.put(t_s, s)

        before = tuple(o.before_step for _, o in opened if o.before_step is not None)
        after = tuple(o.after_step for _, o in opened if o.after_step is not None)

        def step(t_s: float, dt: float) -> dict[str, float]:
            for hook in before:
                hook(t_s)
            s = bench.step(t_s, dt)
            for hook in after:
                hook(t_s, s)
            return s

        def advance(k_start: int, k_end: int, steps_per_s: float, dt: float, record=None) -> dict[str, float]:
            return bench.advance(k_start, k_end, dt, steps_per_s=steps_per_s, record=record)

        tasks = [Task("log", 1.0 / rate, log_task)] + [t for _, o in opened for t in o.tasks]
        # the initial sample (t = 0, the steady state of the first operating point)
        first = dict(bench.last)
        first["loop.jitter_us"] = 0.0
        first["loop.overruns"] = 0.0
        log_task(0.0, first)
        # fast mode without per-step hooks (CAN polling, XCP, on_step): the bench runs the steps
        # between two loop tasks in one call (same values, see Bench.advance)
        per_step = bool(before or after) or any(o.per_step for _, o in opened)
        block = None
        if not per_step and fast:
            # fast mode: the compiled loop records the logged samples itself, handed over in blocks
            every = tasks[0]
            n_every = max(1, round(1.0 / (rate * dt_s)))
            recorder = Recorder(bench, n_every, BLOCK_SEGMENT // n_every + 1)
            names = recorder.names
            speed_col = names.index("engine.speed_rpm") if "engine.speed_rpm" in names else None

            def log_block(times, rows) -> None:
                if speed_col is not None:
                    speed_range.block(times, rows[:, speed_col])
                for r in runners:
                    r.put_block(times, names, rows)

            tasks = tasks[1:]
            block = BlockTask(every.name, every.period_s, log_block, recorder)
        loop = RealTimeLoop(step, dt_s, speed=config.speed, tasks=tasks, duration_s=duration, stop_event=stop,
                            advance=None if per_step else advance, block=block, catch_up=config.catch_up,
                            inputs={k: v for _, o in opened for k, v in o.inputs.items()})
        realtime = rt_opts.apply(rt.priority, rt.cpu, rt.lock_memory)
        abandon.callback(_close_quietly, rt_opts.restore, realtime)
        for _, o in opened:
            if o.start is not None:
                o.start()
    except BaseException as exc:  # nothing may stay open, nor run.json say "running"
        abandon.close()
        if running:
            try:
                write_run_json(run_dir, experiment=exp.name, config=cfg, seed=params.seed, start_time_utc=start,
                               outcome="interrupted" if isinstance(exc, KeyboardInterrupt) else "failed",
                               reason=f"before the loop started: {type(exc).__name__}: {exc}")
            except OSError:
                pass  # (the error being raised says what went wrong)
        if run_dir is not None:
            release_dir(run_dir)
        raise
    abandon.pop_all()  # the loop runs: from here on the run closes its pieces itself (below)
    signals = handle_stop_signals(stop)  # SIGINT/SIGTERM/SIGHUP: "interrupted"; kept until run.json is written
    try:
        result = loop.run()
    except BaseException:
        signals.restore()
        raise
    finally:
        signals.hold()  # a repeated signal while the files close is counted, not raised
        rt_opts.restore(realtime)

    # what the run covered (the configured experiment stays in configuration.experiment)
    cfg["run"]["duration_s"] = result.sim_time_s
    cfg["run"]["duration_note"] = ("simulated seconds this run covered; configuration.experiment.duration_s is the "
                                   "experiment as configured"
                                   + (f", which --duration {duration:g} s replaced"
                                      if config.duration_s is not None else ""))
    outcome, reason = result.outcome, result.reason
    if outcome == "interrupted" and signals.signal:
        reason = signals.reason
    fatal = next((r.fatal for r in runners if r.fatal), None)
    if fatal:
        outcome, reason = "failed", fatal
    reports: list[tuple[str, Report]] = []
    try:
        # the extensions close last-opened first, each just after its sinks (they see the outcome so far)
        for (ext, _), group in reversed(list(zip(opened, groups))):
            for r in group:
                r.close(outcome)
            try:
                report = ext.close(run, outcome) or Report()
            except Exception as exc:  # noqa: BLE001 - one extension failing to report must leave the run described
                report = Report(sinks={ext.name: {"error": f"{type(exc).__name__}: {exc}"}})
            if report.failed:
                outcome, reason = "failed", report.failed
            reports.append((ext.name, report))
    finally:
        reports.reverse()  # (in the opening order)
        summary = dict(bench.summary)
        sink_stats = {r.sink.name: r.stats() for r in runners}
        extra_json: dict[str, Any] = {}
        run_warnings = [w for w in (speed_range.warning(summary),) if w]
        lines: list[str] = []
        results: dict[str, Any] = {}
        for _, report in reports:
            summary.update(report.summary)
            _merge(sink_stats, report.sinks)
            _merge(extra_json, report.run_json)
            run_warnings += report.warnings
            lines += report.lines
            results.update(report.results)
        fatal = next((r.fatal for r in runners if r.fatal), None)
        if fatal and outcome != "failed":  # a write error while closing the files
            outcome, reason = "failed", fatal
        if run_dir is not None:
            try:
                write_run_json(run_dir, experiment=exp.name, config=cfg, seed=params.seed, start_time_utc=start,
                               outcome=outcome, reason=reason,
                               extra={"loop": {**result.as_dict(), "realtime": realtime.as_dict()},
                                      "summary": summary, "sinks": sink_stats, **extra_json,
                                      "warnings": run_warnings,
                                      "sink_status": {k: v for k, v in info.meta.items() if k != "start_time_utc"}})
            except OSError as e:  # (its reserve is gone: the disk filled otherwise): the run's end is unknown
                outcome, reason = "failed", (f"{reason}; " if reason else "") + f"run.json's end not written: {e}"
        signals.restore()
    code = 0 if outcome == "completed" else 1 if outcome == "failed" else (signals.exit_code or 130)
    return RunResult(run_dir=run_dir, loop=result, bench=bench, summary=summary, bag=results.get("bag"),
                     sink_stats=sink_stats, outcome=outcome, reason=reason, exit_code=code, warnings=run_warnings,
                     lines=lines, reports=dict(reports))
