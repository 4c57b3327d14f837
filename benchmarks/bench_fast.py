"""Whole-bench throughput in fast (non-real-time) mode: steps/s and real-time factor.

Runs ``run_experiment`` (what ``bench run`` does: the Bench, the loop, the DAQ logger writing
measurement.mf4 + measurement.csv, run.json, and for TES the bag analysis with its
stationary reference) for each experiment, in fast mode, with the run folder in a temporary
directory, ``--repeat`` times, and prints per experiment the median of

* loop: steps / the loop's wall time (``LoopResult.wall_time_s``: the physics steps plus the
  loop tasks that hand samples to the sink threads) and its real-time factor
  (simulated s / wall s);
* total: steps / the wall time of the whole ``run_experiment`` call (sinks drained and
  closed, files written; for TES also the stationary reference run of the bag report).

Optionally (``--bare``) also ``Bench.step`` alone in a Python loop (no loop, no sinks).
The first run of the process pays the numba compile/cache load; a warm-up run comes first.

    .venv/bin/python benchmarks/bench_fast.py [--repeat 3] [--experiments tes_rising step_up] [--bare]
    .venv/bin/python benchmarks/bench_fast.py --catalyst     # also: the step time with and without it

``--catalyst`` (the catalyst may add at most 30 % to the whole-bench step time) times
the whole bench's compiled step (``Bench.advance`` over the experiment, no sinks) for each
experiment with ``catalyst.enabled`` false and true, alternating, and prints both step times
and the catalyst's share.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._jit import JIT  # noqa: E402
from bench.assembly import Bench  # noqa: E402
from bench.params import load_params  # noqa: E402
from bench.run_config import RunConfig  # noqa: E402
from bench.runner import run_experiment  # noqa: E402


def run_once(name: str, dt_s: float, root: Path, k: int) -> tuple[int, float, float, float]:
    params = load_params(name, [], [])
    t0 = time.perf_counter()
    res = run_experiment(params, RunConfig(out=root / f"{name}-{k}", speed="fast", dt_s=dt_s))
    total = time.perf_counter() - t0
    if res.loop.outcome != "completed":
        raise RuntimeError(f"{name}: {res.loop.outcome} ({res.loop.reason})")
    return res.loop.steps, res.loop.sim_time_s, res.loop.wall_time_s, total


def bare_once(name: str, dt_s: float) -> tuple[int, float, float]:
    params = load_params(name, [], [])
    b = Bench(params)
    n = int(round(params.experiment.duration_s / dt_s))
    inv = round(1.0 / dt_s)
    step = b.step
    t0 = time.perf_counter()
    for k in range(n):
        step(k / inv, dt_s)
    return n, n * dt_s, time.perf_counter() - t0


def step_time_us(name: str, dt_s: float, sets: list[str], chunk: int = 1000) -> float:
    """Microseconds per whole-bench step (the compiled loop, no sinks) over the experiment."""
    b = Bench(load_params(name, sets, []))
    n = int(round(b.p.experiment.duration_s / dt_s))
    t0 = time.perf_counter()
    for k in range(0, n - chunk + 1, chunk):
        b.advance(k, k + chunk, dt_s)
    return (time.perf_counter() - t0) / (n - n % chunk) * 1e6


def catalyst_cost(names: list[str], dt_s: float, repeat: int) -> None:
    for name in names:
        step_time_us(name, dt_s, ["catalyst.enabled=true"])  # warm-up (compile / cache load)
        step_time_us(name, dt_s, [])
        off, on = [], []
        for _ in range(repeat):
            off.append(step_time_us(name, dt_s, []))
            on.append(step_time_us(name, dt_s, ["catalyst.enabled=true"]))
        a, b = statistics.median(off), statistics.median(on)
        print(f"{name}: whole-bench step, median of {repeat}: without catalyst {a:.3f} us, with catalyst "
              f"{b:.3f} us: {100 * (b / a - 1):+.1f} % (goal <= +20 %)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--experiments", nargs="+", default=["tes_rising", "step_up"])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--bare", action="store_true", help="also time Bench.step alone in a Python loop")
    ap.add_argument("--catalyst", action="store_true",
                    help="only the whole-bench step time with and without the catalyst")
    args = ap.parse_args()
    print(f"machine: {platform.machine()} {platform.processor() or ''} cpus={os.cpu_count()} "
          f"{platform.system()} {platform.release()} python={platform.python_version()} "
          f"numba={'on' if JIT else 'off'}")
    if args.catalyst:
        catalyst_cost(args.experiments, args.dt, max(args.repeat, 5))
        return 0
    with tempfile.TemporaryDirectory(prefix="bench_fast_") as tmp:
        root = Path(tmp)
        run_once(args.experiments[0], args.dt, root, -1)  # warm-up: numba cache, imports, map tables
        for name in args.experiments:
            loop_rates, loop_rtf, tot_rates, tot_rtf = [], [], [], []
            for k in range(args.repeat):
                steps, sim, wall, total = run_once(name, args.dt, root, k)
                loop_rates.append(steps / wall)
                loop_rtf.append(sim / wall)
                tot_rates.append(steps / total)
                tot_rtf.append(sim / total)
                print(f"  {name} run {k + 1}: {steps} steps, loop {wall:.3f} s ({steps / wall:,.0f} steps/s, "
                      f"{sim / wall:.1f}x), total {total:.3f} s ({steps / total:,.0f} steps/s, {sim / total:.1f}x)")
            med = statistics.median
            print(f"{name}: median of {args.repeat}: loop {med(loop_rates):,.0f} steps/s = {med(loop_rtf):.1f}x "
                  f"real time; whole run_experiment {med(tot_rates):,.0f} steps/s = {med(tot_rtf):.1f}x real time")
            if args.bare:
                rates = []
                for _ in range(args.repeat):
                    n, sim, wall = bare_once(name, args.dt)
                    rates.append(n / wall)
                print(f"{name}: Bench.step alone, median of {args.repeat}: {med(rates):,.0f} steps/s = "
                      f"{med(rates) * args.dt:.1f}x real time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
