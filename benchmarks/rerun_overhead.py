"""Rerun sink overhead (SPEC 11, 13): what streaming to Rerun costs, and how big the .rrd gets.

Two modes:

* default: a fast-mode TES run (``tes_rising``) with and without the Rerun sink, in one
  process (each arm warmed up first, then the median of three alternating runs); prints the
  wall-time ratio and the .rrd size per simulated minute, through ``bench.runner.run_experiment``.
* ``--synthetic``: pushes N signals at a fixed rate (default 40 signals at 1 kHz) through
  ``RerunSink`` directly (no physics) and reports the sink's cost per sample and per value,
  its load at 1x real time (sink-thread seconds per simulated second), and the .rrd size.
  "off" is the same loop through ``RerunSink("off")``, the baseline of the sample loop.

Usage::

    python benchmarks/rerun_overhead.py --synthetic [--signals 40] [--rate 1000] [--duration 30]
    python benchmarks/rerun_overhead.py [--duration 60]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.rerun_sink import RerunSink  # noqa: E402
from bench.signals import SIGNALS  # noqa: E402
from bench.sinks import RunInfo  # noqa: E402


def machine() -> str:
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}"


def synthetic(n_signals: int, rate_Hz: float, duration_s: float) -> None:
    names = [s.name for s in SIGNALS][:n_signals]
    n = int(duration_s * rate_Hz)
    # precomputed samples: the benchmark times the sink, not the waveform generation
    rows = [{k: math.sin(0.001 * i + j) for j, k in enumerate(names)} for i in range(min(n, 2000))]
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for mode in ("off", "save"):
            run_dir = Path(tmp) / mode
            run_dir.mkdir()
            sink = RerunSink(mode)
            sink.open(RunInfo(run_dir=run_dir, experiment="synthetic", seed=0, dt_s=1 / rate_Hz,
                              rate_Hz=rate_Hz, channels=tuple(names)))
            t0 = time.perf_counter()
            for i in range(n):
                sink.write(i / rate_Hz, rows[i % len(rows)])
            sink.close("completed")
            wall = time.perf_counter() - t0
            rrd = run_dir / "run.rrd"
            results[mode] = (wall, rrd.stat().st_size if rrd.exists() else 0, sink.batches)
    w_off, _, _ = results["off"]
    w_on, size, batches = results["save"]
    print(f"machine: {machine()}")
    print(f"synthetic: {n_signals} signals at {rate_Hz:g} Hz for {duration_s:g} s simulated ({n} samples)")
    print(f"  off : {w_off * 1e6 / n:8.2f} us/sample (sample loop baseline)")
    print(f"  save: {w_on * 1e6 / n:8.2f} us/sample, {w_on * 1e9 / (n * n_signals):8.1f} ns/value, "
          f"{batches} batches (send_columns per entity per batch)")
    print(f"  sink load at 1x real time: {w_on / duration_s:.3f} s of sink thread per simulated s")
    print(f"  .rrd size: {size / 1e6:.2f} MB, {size / 1e6 / (duration_s / 60):.2f} MB per simulated minute")


def tes_run(duration_s: float, repeat: int = 3) -> None:
    # bench.runner.run_experiment(params, RunConfig(speed=, duration_s=, write_files=), sinks=) runs the
    # experiment in fast mode with extra sinks on their own threads (SinkRunner). With
    # write_files=False no DAQ files are written, so "without" is the bare bench + loop and "with"
    # adds only the Rerun sink (20 Hz logging rate, every signal the run has). A warm-up run of each
    # arm comes first (the compiled loop loads, Rerun starts its threads); then each arm runs
    # ``repeat`` times, alternating, and the median counts.
    from bench.params import load_params
    from bench.run_config import RunConfig
    from bench.runner import run_experiment

    params = load_params("tes_rising")
    times: dict[str, list[float]] = {"off": [], "save": [], "rows": []}
    sizes, stats = {}, {}

    class RowsOnly:  # the sink fed one sample at a time (a sink without write_block), for comparison
        def __init__(self, sink):
            self.sink, self.name = sink, sink.name
            self.open, self.write, self.close = sink.open, sink.write, sink.close

    with tempfile.TemporaryDirectory() as tmp:
        for k in range(repeat + 1):
            for mode in ("off", "save", "rows"):
                rrd = Path(tmp) / f"{mode}-{k}.rrd"
                extra = {"off": (), "save": (RerunSink("save", rrd),), "rows": (RowsOnly(RerunSink("save", rrd)),)}[mode]
                t0 = time.perf_counter()
                res = run_experiment(params, RunConfig(speed="fast", duration_s=duration_s, write_files=False), sinks=extra)
                if k > 0:  # k = 0: warm-up
                    times[mode].append(time.perf_counter() - t0)
                sizes[mode] = rrd.stat().st_size if rrd.exists() else 0
                stats[mode] = res.sink_stats
    times = {m: statistics.median(v) for m, v in times.items()}
    print(f"machine: {machine()}")
    print(f"tes_rising fast mode, {duration_s:g} s simulated, 1 ms step, 20 Hz to the sinks")
    print(f"  without Rerun: {times['off']:.3f} s wall ({duration_s / times['off']:.0f}x real time)")
    print(f"  with Rerun   : {times['save']:.3f} s wall ({duration_s / times['save']:.0f}x real time)"
          f"  sink stats {stats['save'].get('rerun')}")
    print(f"  rows one by one: {times['rows']:.3f} s wall ({duration_s / times['rows']:.0f}x real time)")
    print(f"  ratio with/without: {times['save'] / times['off']:.3f} (goal <= 1.05); fed one row at a time: "
          f"{times['rows'] / times['off']:.3f}")
    print(f"  .rrd: {sizes['save'] / 1e6:.2f} MB, {sizes['save'] / 1e6 / (duration_s / 60):.2f} MB per simulated minute")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--synthetic", action="store_true", help="sink throughput without physics")
    ap.add_argument("--signals", type=int, default=40)
    ap.add_argument("--rate", type=float, default=1000.0, help="samples per simulated second (synthetic)")
    ap.add_argument("--duration", type=float, default=30.0, help="simulated seconds")
    a = ap.parse_args()
    if a.synthetic:
        synthetic(a.signals, a.rate, a.duration)
    else:
        tes_run(a.duration)


if __name__ == "__main__":
    main()
