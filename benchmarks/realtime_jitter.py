"""Real-time loop benchmark (SPEC 9, 13): 1 kHz paced loop with the DAQ logger on.

Prints the p50 / p99 / max step-start jitter (µs), the overrun count (steps that started
more than one period after their deadline), sink drops, and the machine.

    python benchmarks/realtime_jitter.py                 # 60 s, Bench if available, else noop
    python benchmarks/realtime_jitter.py --step-fn noop --duration 10
    python benchmarks/realtime_jitter.py --step-fn bench --config my.toml

``--step-fn bench`` uses ``bench.assembly.Bench`` (``Bench.from_config(...)``, ``bench.step(t_s,
dt_s) -> dict``); see :func:`bench_step`, the one place to adapt when the Bench's API
settles. ``noop`` measures the loop itself with a trivial step.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import shutil
import sys
import tempfile
import threading
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Mapping

from bench.daq import DEFAULT_CHANNELS, DaqLogger, LoggerParams
from bench.loop import RealTimeLoop, SinkRunner, Task, install_signal_handlers
from bench.sinks import RunInfo

Step = Callable[[float, float], Mapping[str, float]]


def noop_step() -> tuple[Step, tuple[str, ...]]:
    """A trivial step: a few cheap signals, so the logger has real rows to write."""
    names = DEFAULT_CHANNELS

    def step(t_s: float, dt_s: float) -> dict[str, float]:
        x = math.sin(t_s)
        return dict.fromkeys(names, x)

    return step, names + ("loop.jitter_us", "loop.overruns")


def bench_step(config: str | None) -> tuple[Step, tuple[str, ...]]:
    """HOOK: the lead's Bench (``Bench.from_config`` when it exists, else ``Bench(BenchParams)``)."""
    from bench.assembly import Bench

    if hasattr(Bench, "from_config"):
        b = Bench.from_config(config) if config else Bench.from_config()
    else:
        from bench.config import build, load_toml
        from bench.params import BenchParams

        params = build(BenchParams, load_toml(Path(config)), source=config) if config else BenchParams()
        b = Bench(params)
        b.reset(0.0)
    # the channel list up front, as bench run (bench/runner.py) gives it: the logger then opens its
    # files (and imports asammdf) before the loop starts, not in its thread during the first steps
    from bench.signals import BY_NAME

    analyzer = tuple(k for k in BY_NAME if k.startswith("analyzer."))
    last = getattr(b, "last", None) or {}
    channels = tuple(k for k in last if k in BY_NAME and BY_NAME[k].logged and k not in analyzer) + (
        analyzer if last else ())
    return b.step, channels + (("loop.jitter_us", "loop.overruns") if channels else ())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated (= wall) seconds, default 60")
    ap.add_argument("--dt", type=float, default=0.001, help="physics step in s, default 0.001 (1 kHz)")
    ap.add_argument("--speed", default="realtime", help="realtime, a factor, or fast")
    ap.add_argument("--step-fn", choices=("auto", "bench", "noop"), default="auto")
    ap.add_argument("--config", help="configuration for Bench.from_config")
    ap.add_argument("--rate", type=float, default=20.0, help="logging rate in Hz, default 20")
    ap.add_argument("--no-log", action="store_true", help="run without the DAQ logger")
    ap.add_argument("--out", type=Path, help="keep the measurement files here (default: a temp dir, removed)")
    args = ap.parse_args(argv)

    which = args.step_fn
    if which == "auto":
        try:
            import bench.assembly  # noqa: F401

            which = "bench"
        except ImportError:
            which = "noop"
    step, channels = bench_step(args.config) if which == "bench" else noop_step()

    run_dir = args.out or Path(tempfile.mkdtemp(prefix="rt_jitter_"))
    run_dir.mkdir(parents=True, exist_ok=True)
    tasks, runner = [], None
    if not args.no_log:
        runner = SinkRunner(DaqLogger(LoggerParams(rate_Hz=args.rate)), maxsize=10_000)
        runner.open(RunInfo(run_dir, "realtime_jitter", 0, args.dt, args.rate, channels,
                            meta={"start_time_utc": datetime.now(timezone.utc)}))
        tasks.append(Task("daq", 1.0 / args.rate, runner.put))
    stop = threading.Event()
    try:
        with install_signal_handlers(stop):
            res = RealTimeLoop(step, args.dt, args.speed, tasks, args.duration, stop).run()
    finally:
        if runner is not None:
            runner.close(res.outcome if "res" in locals() else "failed")
        if args.out is None:
            shutil.rmtree(run_dir, ignore_errors=True)

    print(f"machine: {platform.platform()}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, Python {platform.python_version()}")
    print(f"step: {which}; dt {args.dt * 1e3:g} ms ({1 / args.dt:g} Hz); speed {res.speed}; "
          f"logging: {'off' if runner is None else f'{args.rate:g} Hz, {len(runner.sink.logger_channels)} + {len(runner.sink.analyzer_channels)} channels'}")
    print(f"outcome: {res.outcome}{f' ({res.reason})' if res.reason else ''}; steps {res.steps}, "
          f"sim {res.sim_time_s:g} s in {res.wall_time_s:.2f} s wall")
    print(f"step-start jitter: p50 {res.jitter_p50_us:.1f} us, p99 {res.jitter_p99_us:.1f} us, "
          f"max {res.jitter_max_us:.1f} us")
    print(f"overruns (start > 1 period late): {res.overruns}")
    if runner is not None:
        print(f"logger: written {runner.written}, dropped {runner.dropped}, error {runner.error}")
    return 0 if res.outcome != "failed" else 1


if __name__ == "__main__":
    sys.exit(main())
