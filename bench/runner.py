"""Running an experiment: the Bench in the real-time loop, sinks on their threads, the run folder.

``run_experiment`` is what ``bench run`` does, as a function: build the bench (bad
configuration fails here, before anything is written), make the run folder, write
``run.json`` (outcome ``running``), run the loop with the DAQ logger, the Rerun sink and
the CAN bridge as asked, then (TES) analyse the bag and the stationary reference, and
rewrite ``run.json`` with the outcome. Ctrl-C / SIGTERM / an exception still close every
sink, so the files are readable and ``run.json`` says how the run ended.
"""

from __future__ import annotations

import dataclasses
import math
import os
import threading
import warnings
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

import numpy as np

from bench import config
from bench.config import ConfigError
from bench.daq import DaqLogger, make_run_dir, write_run_json
from bench.daq.run_folder import RESERVE_NAME, foreign_files, read_run_json, run_status
from bench.dyno import Bench
from bench.loop import LoopResult, RealTimeLoop, SinkRunner, Task, _steps_per, check_catch_up, handle_stop_signals
from bench.params import BenchParams
from bench import signals as catalogue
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


class _Stats:
    """Running summary of a few signals (lambda excursion, torque reached) over the run's steps.

    The bench's step keeps the extremes (``Bench.summary``, since the bench's reset), so they
    cover every physics step whether the loop runs step by step or in runs of steps."""

    def __init__(self, bench: Bench) -> None:
        self.bench = bench

    def as_dict(self) -> dict[str, Any]:
        d = self.bench.summary
        if "hybrid" in self.bench.parts:  # issue 16: the drive cycle's figures
            d = {**d, "cycle": self.bench.parts["hybrid"].report()}
        return d


def stationary_reference(params: BenchParams, dt_s: float) -> dict[str, float]:
    """The TES stationary column: the mean operating point (signal generator offset) held still,
    read by the continuous analyser once settled (thesis Tables 6.1/6.2)."""
    exp = dataclasses.replace(params.experiment, kind="stationary", throttle_deg=params.signal_generator.offset,
                              duration_s=params.experiment.stationary_reference_s)
    b = Bench(dataclasses.replace(params, experiment=exp))
    n = int(round(exp.duration_s / dt_s))
    b.advance(0, n, dt_s)  # step k from t = k * dt_s
    readings = [r for _, r in b.analyzer.readings()]
    tail = readings[-5:] if readings else [b.analyzer.outputs()]
    keys = ("co_pct", "co2_pct", "hc_ppm", "nox_ppm", "o2_pct")
    return {k: float(np.mean([r[f"analyzer.{k}"] for r in tail])) for k in keys}


DT_MIN_S, DT_MAX_S = 1e-6, 0.05  # --dt: the physics step's allowed range


def _duration_limit_s() -> float:
    from bench.experiments import ExperimentParams

    return float(next(f for f in dataclasses.fields(ExperimentParams) if f.name == "duration_s").metadata["max"])


def check_run_options(params: BenchParams, *, speed, dt_s: float, rate_Hz: float | None, duration_s: float | None,
                      can: str | None, rerun: str, can_bitrate: int | None = None):
    """The run's options checked (ConfigError naming the option and what is allowed; a CAN
    interface is opened once and closed); returns the logging rate, the duration and the CAN
    configuration (None without ``can``)."""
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
    if rerun != "off":  # (bench.rerun_sink imports rerun: ~0.35 s a run without Rerun need not pay)
        from bench.rerun_sink import parse_mode

        parse_mode(rerun)
    can_config = None
    if can is not None:
        from bench.can.interfaces import open_check

        can_config = open_check(can, can_bitrate)  # bad spec, bit rate or an interface that cannot open
    elif can_bitrate is not None:
        raise ConfigError(f"--can-bitrate {can_bitrate}: needs --can (the interface it is the bit rate of)")
    return rate, duration, can_config


def check_out(out: Path | str | None, overwrite: bool) -> None:
    """``--out``: a new or empty folder; an earlier run folder only with ``overwrite``, and only one
    whose run has ended and that holds nothing but what that run wrote (then cleared)."""
    if out is None:
        return
    if not str(out).strip():
        raise ConfigError("--out '': an empty folder name; name the run folder (or leave --out out for "
                          "logs/<UTC time stamp>-<experiment>/)")
    path = Path(out)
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


def _empty_bag_warning(bench: Bench, params: BenchParams) -> str | None:
    """Why a TES run's bag stayed empty (the valve never opened), so an empty table is not read as a result."""
    trig = bench.parts.get("trigger")
    if bench.tes is None or trig is None or trig.fire_times_s:
        return None
    h = params.tes.hysteresis_kPa
    swing = trig.max_kPa - trig.min_kPa
    seen = f"{trig.min_kPa:.2f}-{trig.max_kPa:.2f} kPa, a swing of {swing:.2f} kPa"
    if not trig.enabled:
        why = "the trigger was switched off (CAN valve command) and no manual opening came"
    elif trig.period_s is None:
        why = f"the trigger never learned the load cycle's period (manifold pressure {seen})"
    elif not trig.armed:
        why = (f"the trigger never armed: the manifold pressure ({seen}) did not swing more than twice "
               f"tes.hysteresis_kPa ({2 * h:g} kPa)")
    else:
        why = (f"the manifold pressure never crossed the trigger level {trig.level_kPa:.2f} kPa on the {trig.edge} "
               f"edge while armed (pressure {seen}; a longer run may)")
    return f"the TES bag is empty: the valve never opened: {why}; the bag table holds no sample"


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


def _abandon(exc: BaseException, runners, bridge, xcp_server, realtime) -> None:
    """Close what a run that failed before its loop had opened."""
    from bench import rt as rt_opts

    for r in runners:
        try:
            r.close("failed")
        except Exception:  # noqa: BLE001 - the first error is the one to report
            pass
    for thing in (bridge, xcp_server):
        if thing is not None:
            try:
                thing.close()
            except Exception:  # noqa: BLE001
                pass
    if realtime is not None:
        rt_opts.restore(realtime)


def run_experiment(
    params: BenchParams,
    *,
    out: Path | str | None = None,
    logs_root: Path | str = "logs",
    speed: str | float = "fast",
    dt_s: float = 1e-3,
    rate_Hz: float | None = None,
    duration_s: float | None = None,
    can: str | None = None,
    can_bitrate: int | None = None,
    rerun: str = "off",
    write_files: bool = True,
    extra_sinks: tuple[Sink, ...] = (),
    stop_event: threading.Event | None = None,
    on_step: Callable[[float, dict[str, float]], None] | None = None,
    parts: tuple | None = None,
    overwrite: bool = False,
    status: bool = False,
    rt_priority: int | None = None,
    cpu: int | None = None,
    lock_memory: bool = False,
    xcp: str | None = None,
    xcp_seed_key=None,
    replay_calibration: Path | str | list | None = None,
    on_xcp: Callable[[Any], None] | None = None,
    xcp_allow_remote: bool = False,
    can_key: Path | str | None = None,
    catch_up: str = "burst",
) -> RunResult:
    """What ``bench run`` does (module docstring); ``parts``: a registry other than
    ``bench.parts.PARTS`` (a bench with parts of your own); ``overwrite``: an ``out`` folder that
    holds an earlier run is cleared first (else it is an error); ``status``: a status line on
    stderr (bench.status); ``rt_priority``, ``cpu``, ``lock_memory``: SCHED_FIFO priority, CPU
    affinity and mlockall for the loop's thread where permitted (bench.rt; recorded in run.json);
    ``xcp``: an XCP slave (``udp[:PORT]``, ``udp:HOST:PORT``, ``can`` on the ``can`` bus; bench.xcp)
    with ``xcp_seed_key`` (a bench.xcp.seedkey plug-in: calibration locked until UNLOCK) and
    ``on_xcp(server)`` called once it listens; ``replay_calibration``: a run folder (or its
    calibration events) whose recorded calibration changes are applied at their times;
    ``xcp_allow_remote``: an XCP address other than loopback is allowed; ``can_key``: a key file,
    CAN commands must carry its MAC (bench.can.secoc); ``catch_up``: what a late real-time loop
    does, ``burst`` or ``skip`` (bench.loop)."""
    exp = params.experiment
    from bench import rt as rt_opts

    rt_opts.check(rt_priority, cpu)
    # every option is checked before anything is written (SPEC 14)
    rate, duration, can_config = check_run_options(params, speed=speed, dt_s=dt_s, rate_Hz=rate_Hz,
                                                   duration_s=duration_s, can=can, rerun=rerun, can_bitrate=can_bitrate)
    try:
        params = dataclasses.replace(params, daq=dataclasses.replace(params.daq, rate_Hz=rate))
    except ConfigError as e:  # (the DAQ's own checks of its rate)
        raise ConfigError(f"--rate {rate:g} Hz: {e}" if rate_Hz is not None else str(e)) from None
    bench = Bench(params) if parts is None else Bench(params, parts)  # bad configuration fails here
    bench.check_step(dt_s)  # a step too large for the fastest time constant fails here
    xcp_server = replay = None
    if xcp is not None:  # (bad --xcp options fail here, before anything is written)
        from bench.xcp.server import XcpServer
        from bench.xcp.transport import parse_spec

        if parse_spec(xcp, xcp_allow_remote)[0] == "can":
            if can_config is None:
                raise ConfigError("--xcp can: needs --can (XCP on CAN travels on the bus the CAN bridge has open)")
        else:  # the UDP port is bound now: a port in use is an error before the run folder exists
            xcp_server = XcpServer(bench, xcp, dt_s=dt_s, log_rate_Hz=rate, seed_key=xcp_seed_key,
                                   allow_remote=xcp_allow_remote)
    elif xcp_seed_key is not None:
        raise ConfigError("--xcp-key: needs --xcp (it locks the XCP slave's calibration)")
    check_catch_up(catch_up)
    secoc = None
    if can_key is not None:
        from bench.can.secoc import load_key

        if can_config is None:
            raise ConfigError("--can-key: needs --can (it authenticates the CAN commands)")
        secoc = load_key(can_key)
    runners: list[SinkRunner] = []
    bridge = run_dir = realtime = None
    running = False  # run.json says "running"
    out_existed = out is not None and Path(out).exists()
    try:
        if replay_calibration is not None:
            from bench.xcp.record import Replay, check_same_configuration, load_run_calibration

            if isinstance(replay_calibration, list):
                events = replay_calibration
            else:  # (a run folder with a readable run.json and its record, else a ConfigError)
                events, recorded = load_run_calibration(replay_calibration)
                check_same_configuration(recorded, config.to_dict(params), dt_s, str(replay_calibration))
            replay = Replay(bench, events, dt_s)
        if write_files:
            check_out(out, overwrite)
            if not params.daq.files:
                warnings.warn("daq.files is empty: this run writes no measurement file (only run.json)",
                              UserWarning, stacklevel=2)
        start = datetime.now(timezone.utc)
        run_dir = _make_run_dir(out, exp.name, logs_root, start) if write_files else None
        cfg = config.to_dict(params)
        cfg["run"] = {"speed": str(speed), "dt_s": dt_s, "rate_Hz": rate, "requested_duration_s": duration,
                      "duration_from": "--duration" if duration_s is not None else "experiment.duration_s",
                      "can": can_config.describe() if can_config is not None else None, "rerun": rerun}
        if run_dir is not None:
            try:
                write_run_json(run_dir, experiment=exp.name, config=cfg, seed=params.seed, start_time_utc=start,
                               outcome="running")
            except OSError as e:  # (a full disk): nothing of this run is left behind
                _remove_unstarted(run_dir, created=out is None or not out_existed)
                raise RunFailed(f"cannot write {run_dir / 'run.json'}: {e.strerror or e}; the run did not start "
                                "and its folder was removed") from None
            running = True
        if can_config is not None:
            from bench.can.bridge import CanBridge

            bridge = CanBridge(can_config, blf_path=run_dir / "can.blf" if run_dir is not None else None, secoc=secoc)
        if xcp_server is None and xcp is not None:  # on the CAN bridge's bus
            from bench.xcp.server import XcpServer

            xcp_server = XcpServer(bench, xcp, dt_s=dt_s, log_rate_Hz=rate, bridge=bridge, seed_key=xcp_seed_key,
                                   allow_remote=xcp_allow_remote)
        if xcp is not None:
            cfg["run"]["xcp"] = xcp
        if replay is not None:
            cfg["run"]["replay_calibration"] = (str(replay_calibration) if not isinstance(replay_calibration, list)
                                                else "events")

        # the logged signals in catalogue order; the 1 Hz analyser ones appear after its first reading
        analyzer = tuple(s.name for s in catalogue.SIGNALS if s.name.startswith("analyzer."))
        channels = tuple(s.name for s in catalogue.SIGNALS if s.logged and s.name in bench.last
                         and s.name not in analyzer and not s.name.startswith("loop.")
                         ) + analyzer + ("loop.jitter_us", "loop.overruns")
        info = RunInfo(run_dir=run_dir, experiment=exp.name, seed=params.seed, dt_s=dt_s, rate_Hz=rate,
                       channels=channels, config=cfg, meta={"start_time_utc": start.isoformat()})
        sinks: list[Sink] = []
        if run_dir is not None:
            sinks.append(DaqLogger(params.daq))
            if rerun != "off":
                from bench.rerun_sink import RerunSink

                sinks.append(RerunSink(rerun, run_dir / "run.rrd" if rerun == "save" else None))
        sinks.extend(extra_sinks)
        cycle_samples = None  # issue 16: the drive cycle's PNG from the logged samples
        if run_dir is not None and "hybrid" in bench.parts:
            from bench.hybrid.report import PLOT_SIGNALS
            from bench.sweep.grid import SampleCollector

            cycle_samples = SampleCollector(PLOT_SIGNALS)
            sinks.append(cycle_samples)
        stop = stop_event or threading.Event()
        # fast mode waits for a sink (nothing dropped, memory bounded); real time never does. A
        # sink's write error (full disk) sets `stop`: the run ends "failed" (below)
        fast = str(speed) == "fast"
        runners = [SinkRunner(s, maxsize=2_000 if fast else 100_000, overflow="block" if fast else "drop",
                              stop_event=stop) for s in sinks]
        for r in runners:
            r.open(info)

        stats = _Stats(bench)

        speed_range = _SpeedRange(bench)

        def log_task(t_s: float, s: dict[str, float]) -> None:
            speed_range.sample(t_s, s.get("engine.speed_rpm", math.nan))
            for r in runners:
                r.put(t_s, s)

        def step(t_s: float, dt: float) -> dict[str, float]:
            if bridge is not None:
                for cmd in bridge.poll(t_s):
                    bench.apply_command(cmd, t_s)
            s = bench.step(t_s, dt)
            if on_step is not None:
                on_step(t_s, s)
            return s

        def advance(k_start: int, k_end: int, steps_per_s: float, dt: float, record=None) -> dict[str, float]:
            return bench.advance(k_start, k_end, dt, steps_per_s=steps_per_s, record=record)

        tasks = [Task("log", 1.0 / rate, log_task)]
        if bridge is not None:
            bridge.open()
            control = bench.control

            def publish(t: float, s: dict[str, float]) -> None:  # (the throttle's source is the CAN status too)
                bridge.publish(t, {**s, "throttle.source": float(control.state.source)})

            tasks.append(Task("can", dt_s, publish))
        if xcp_server is not None:
            tasks.append(xcp_server.task())
        if replay is not None:
            tasks.append(Task("replay_calibration", dt_s, replay.on_step))
        status_line = None
        if status:
            from bench.status import StatusLine

            extra = (lambda: {**bridge.health, "can.tx_frames": bridge.tx_frames}) if bridge is not None else None
            status_line = StatusLine(duration, extra=extra)
            # at the log rate, at most 10 Hz of simulated time (a multiple of the step)
            every_s = max(1.0 / rate, dt_s * max(1, round(0.1 / dt_s)))
            tasks.append(Task("status", every_s, status_line.update))
        # the initial sample (t = 0, the steady state of the first operating point)
        first = dict(bench.last)
        first["loop.jitter_us"] = 0.0
        first["loop.overruns"] = 0.0
        log_task(0.0, first)
        # fast mode without per-step hooks (CAN polling, on_step): the bench runs the steps between
        # two loop tasks in one call (same values, see Bench.advance)
        per_step = bridge is not None or on_step is not None or xcp_server is not None or replay is not None
        block = None
        if not per_step and str(speed) == "fast":
            # fast mode: the compiled loop records the logged samples itself, handed over in blocks
            from bench.dyno import Recorder
            from bench.loop import BLOCK_SEGMENT, BlockTask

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
        loop = RealTimeLoop(step, dt_s, speed=speed, tasks=tasks, duration_s=duration, stop_event=stop,
                            advance=None if per_step else advance, block=block, catch_up=catch_up,
                            inputs={k: v for k, v in (("can", bridge), ("xcp", xcp_server and xcp_server.slave)) if v})
        realtime = rt_opts.apply(rt_priority, cpu, lock_memory)
        if xcp_server is not None:
            xcp_server.start()
            if on_xcp is not None:
                on_xcp(xcp_server)
    except BaseException as exc:  # nothing may stay open, nor run.json say "running"
        _abandon(exc, runners, bridge, xcp_server, realtime)
        if running:
            try:
                write_run_json(run_dir, experiment=exp.name, config=cfg, seed=params.seed, start_time_utc=start,
                               outcome="interrupted" if isinstance(exc, KeyboardInterrupt) else "failed",
                               reason=f"before the loop started: {type(exc).__name__}: {exc}")
            except OSError:
                pass  # (the error being raised says what went wrong)
        raise
    signals = handle_stop_signals(stop)  # SIGINT/SIGTERM/SIGHUP: "interrupted"; kept until run.json is written
    try:
        result = loop.run()
    except BaseException:
        signals.restore()
        raise
    finally:
        signals.hold()  # a repeated signal while the files close is counted, not raised
        rt_opts.restore(realtime)
        if status_line is not None:
            status_line.close()

    # what the run covered (the configured experiment stays in configuration.experiment)
    cfg["run"]["duration_s"] = result.sim_time_s
    cfg["run"]["duration_note"] = ("simulated seconds this run covered; configuration.experiment.duration_s is the "
                                   "experiment as configured"
                                   + (f", which --duration {duration:g} s replaced" if duration_s is not None else ""))
    bag = None
    outcome, reason = result.outcome, result.reason
    if outcome == "interrupted" and signals.signal:
        reason = signals.reason
    fatal = next((r.fatal for r in runners if r.fatal), None)
    if fatal:
        outcome, reason = "failed", fatal
    try:
        if bench.tes is not None and outcome == "completed":
            from bench.tes_valve import write_bag_json

            transient = bench.analyzer.analyze_bag(bench.tes.bag)
            reference = stationary_reference(params, dt_s)
            extra = {"experiment": exp.name, "stationary_throttle_deg": params.signal_generator.offset,
                     "speed_rpm": exp.speed_rpm}
            if run_dir is not None:
                bag = write_bag_json(run_dir / "bag.json", bench.tes, transient=transient, stationary=reference,
                                     extra=extra)
            else:
                from bench.tes_valve.report import bag_report

                bag = bag_report(bench.tes, transient=transient, stationary=reference, extra=extra)
    except Exception as exc:  # the bag analysis failing must still leave the run described
        outcome, reason = "failed", f"bag analysis: {type(exc).__name__}: {exc}"
    finally:
        run_warnings = [w for w in (speed_range.warning(stats.as_dict()),
                                    _empty_bag_warning(bench, params) if outcome == "completed" else None) if w]
        sink_stats = {}
        for r in runners:
            r.close(outcome)
            sink_stats[r.sink.name] = r.stats()
        fatal = next((r.fatal for r in runners if r.fatal), None)
        if fatal and outcome != "failed":  # a write error while closing the files
            outcome, reason = "failed", fatal
        calibration = None
        if xcp_server is not None:
            xcp_server.close()
            sink_stats["xcp"] = xcp_server.report()
            calibration = xcp_server.calibration_log
        if replay is not None:
            calibration = (calibration or []) + replay.calibration_log
        if bridge is not None:
            bridge.close()
            sink_stats["can"] = {**bridge.health, "stats": bridge.stats()}
        if calibration and run_dir is not None and (run_dir / "measurement.mf4").is_file():
            from bench.xcp.calibration import characteristics
            from bench.xcp.record import write_mdf_group

            try:
                write_mdf_group(run_dir / "measurement.mf4", calibration, [c.name for c in characteristics(bench)])
            except Exception as exc:  # noqa: BLE001 - run.json still holds the record
                sink_stats.setdefault("xcp", {})["mdf_error"] = f"{type(exc).__name__}: {exc}"
        if cycle_samples is not None:  # issue 16
            from bench.hybrid.report import plot_cycle

            try:
                t_c, cols_c = cycle_samples.arrays()
                if len(t_c):
                    plot_cycle(run_dir / "cycle.png", t_c, cols_c, bench.parts["hybrid"].report())
            except Exception as exc:  # noqa: BLE001 - the run stays described without its plot
                sink_stats["cycle_plot"] = {"error": f"{type(exc).__name__}: {exc}"}
        if run_dir is not None:
            try:
                write_run_json(run_dir, experiment=exp.name, config=cfg, seed=params.seed, start_time_utc=start,
                               outcome=outcome, reason=reason,
                               extra={"loop": {**result.as_dict(), "realtime": realtime.as_dict()},
                                      "summary": stats.as_dict(), "sinks": sink_stats,
                                      "faults": bench.parts["faults"].report(),
                                      **({"catalyst": bench.parts["catalyst"].report()}
                                         if "catalyst" in bench.parts else {}),
                                      **({"calibration": calibration} if calibration is not None else {}),
                                      "warnings": run_warnings,
                                      "sink_status": {k: v for k, v in info.meta.items() if k != "start_time_utc"}})
            except OSError as e:  # (its reserve is gone: the disk filled otherwise): the run's end is unknown
                outcome, reason = "failed", (f"{reason}; " if reason else "") + f"run.json's end not written: {e}"
        signals.restore()
    code = 0 if outcome == "completed" else 1 if outcome == "failed" else (signals.exit_code or 130)
    return RunResult(run_dir=run_dir, loop=result, bench=bench, summary=stats.as_dict(), bag=bag,
                     sink_stats=sink_stats, outcome=outcome, reason=reason, exit_code=code, warnings=run_warnings)
