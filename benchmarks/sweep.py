"""Sweep throughput (SPEC 13/19): points/s and bench-steps/s of ``bench sweep
grid``'s task on 1 job and on all cores, the parallel efficiency, and the per-point overhead
beyond the simulated steps.

* step time: one long run (``run_experiment`` of the experiment for ``--long-s`` simulated
  seconds, in this process, compiled code warm): wall time / steps;
* 1 job: the sweep's points in this process (the task set up once), wall / points;
  overhead per point = that time - steps per point x the step time (building the point's bench
  from its parameters, the run's set-up, the summary and metrics);
* inside a point: the wall and CPU time a point took where it ran (1 job / N jobs), which tells
  a point that waited for a core (another process's load) from one that cost more;
* N jobs (all cores by default): ``cold``, one ``run_points`` call from nothing (the worker
  processes start and set the task up: what a short sweep pays), and ``warm``, a second
  round on the same workers (``bench.sweep.workers``: what each further point costs);
  speed-up = rate N / rate 1, efficiency = speed-up / N.

Each timing is the fastest of ``--repeat`` rounds (the cold one: a single round). The points are
a grid over ``engine.wall_wetting.tau_s`` (every point the same number of steps). The machine may
be shared: the load average before and after is printed with the figures.

    python benchmarks/sweep.py [--experiment step_up] [--points 40] [--duration-s 8] [--jobs N]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from dataclasses import dataclass

from bench.sweep import run_points, workers
from bench.sweep.execute import local_cores
from bench.sweep.grid import GridTask, default_metrics, grid_points, parse_axis


def _load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:  # pragma: no cover
        return "n/a"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--experiment", default="step_up")
    ap.add_argument("--points", type=int, default=40)
    ap.add_argument("--duration-s", type=float, default=8.0, help="simulated seconds per point")
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--long-s", type=float, default=400.0, help="simulated seconds of the step-time run")
    ap.add_argument("--jobs", type=int, default=None, help="the parallel run's workers (default: all cores)")
    ap.add_argument("--repeat", type=int, default=3, help="rounds of each timing; the fastest is reported")
    args = ap.parse_args()
    jobs = args.jobs or local_cores()
    print(f"command: {' '.join([os.path.basename(sys.executable), *sys.argv])}")
    print(f"machine: {platform.machine()} {platform.processor() or ''} cores={os.cpu_count()} (usable {local_cores()}) "
          f"{platform.system()} {platform.release()} python={platform.python_version()}")
    print(f"load average before: {_load()}")
    steps = int(round(args.duration_s / args.dt))
    grid = GridTask(args.experiment, default_metrics(False), duration_s=args.duration_s, dt_s=args.dt)
    task = Timed(grid)
    pts = grid_points([parse_axis(f"engine.wall_wetting.tau_s=0.3:1.2:{args.points}")])

    # the step time of one long run (warm)
    from bench.run_config import RunConfig
    from bench.runner import run_experiment

    task.setup()
    base = grid.params({})
    run_experiment(base, RunConfig(write_files=False, duration_s=1.0, dt_s=args.dt))
    n_long = int(round(args.long_s / args.dt))
    step_s = _best(args.repeat, lambda: run_experiment(base, RunConfig(write_files=False, duration_s=args.long_s,
                                                                       dt_s=args.dt))) / n_long
    print(f"step time, one run of {args.long_s:g} s simulated ({n_long} steps): {step_s * 1e6:.2f} us/step "
          f"= {1 / step_s:.3g} steps/s")

    # 1 job, in this process, set up once
    run_points(task, pts[:2], jobs=1)  # (first points: caches)
    rows1 = run_points(task, pts, jobs=1)
    wall1 = _best(args.repeat, lambda: run_points(task, pts, jobs=1))
    warm1 = _best.last  # (a round after the first: for the times inside a point)
    per_point = wall1 / len(pts)
    overhead = per_point - steps * step_s
    rate1 = len(pts) / wall1
    bad = sum(r["outcome"] != "completed" for r in rows1)
    print(f"\n{len(pts)} points of {args.experiment}, {args.duration_s:g} s simulated each ({steps} steps of "
          f"{args.dt * 1e3:g} ms){f', {bad} FAILED' if bad else ''}")
    print(f"  1 job:  {rate1:7.2f} points/s  {rate1 * steps:10.3g} bench-steps/s   {per_point * 1e3:.1f} ms/point, "
          f"of which {steps * step_s * 1e3:.1f} ms steps and {overhead * 1e3:.1f} ms overhead (goal <= 50 ms)")

    # all cores: cold (workers start) and warm (a second round on the same workers)
    t0 = time.perf_counter()
    rows_cold = run_points(task, pts, jobs=jobs)
    wall_cold = time.perf_counter() - t0
    with workers(task, jobs=jobs) as w:
        w.run(pts[:jobs])  # every worker started and set up
        rows_warm = w.run(pts)
        wall_warm = _best(args.repeat, lambda: w.run(pts))
        warm_n = _best.last
    same = all(_same(a, b) and _same(a, c) for a, b, c in zip(rows1, rows_cold, rows_warm))
    for name, wall in (("cold", wall_cold), ("warm", wall_warm)):
        rate = len(pts) / wall
        speedup = rate / rate1
        print(f"  {jobs} jobs, {name}: {rate:7.2f} points/s  {rate * steps:10.3g} bench-steps/s   speed-up "
              f"{speedup:.2f}x, parallel efficiency {100 * speedup / jobs:.0f} %"
              + (" (goal >= 1.8x on 2 cores)" if name == "warm" else " (worker start-up included)"))
    print(f"  rows identical on 1 and {jobs} jobs: {same}")
    for name, rows in (("1 job", warm1), (f"{jobs} jobs", warm_n)):
        wall = sum(r["_wall_s"] for r in rows) / len(rows)
        cpu = sum(r["_cpu_s"] for r in rows) / len(rows)
        print(f"  inside a point, {name}: {wall * 1e3:.1f} ms wall, {cpu * 1e3:.1f} ms CPU")
    print("  (wall > CPU inside a point: it waited for a core that another process had; the same CPU on 1 and "
          f"{jobs} jobs: no cost of running in parallel)")
    in_wall = sum(r["_wall_s"] for r in warm_n) / len(warm_n)
    print(f"  {jobs} workers busy all the time at that wall time per point would give {jobs / in_wall:.1f} points/s "
          f"(measured {len(pts) / wall_warm:.1f})")
    print(f"load average after: {_load()}")
    return 0 if same else 1


@dataclass
class Timed:
    """The grid task, each row with the wall and CPU time the point took where it ran."""

    task: GridTask

    def setup(self) -> None:
        self.task.setup()

    def run(self, point) -> dict:
        c0, w0 = time.process_time(), time.perf_counter()
        m = self.task.run(point)
        return {**m, "_wall_s": time.perf_counter() - w0, "_cpu_s": time.process_time() - c0}


def _best(n: int, fn) -> float:
    """The fastest of ``n`` timed calls of ``fn`` (the machine may be shared); ``_best.last``: what
    the last call returned."""
    best = float("inf")
    for _ in range(max(1, n)):
        t0 = time.perf_counter()
        _best.last = fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _same(a: dict, b: dict) -> bool:
    def keep(r: dict) -> dict:
        return {k: v for k, v in r.items() if k != "traceback" and not k.startswith("_")}

    return keep(a) == keep(b)


if __name__ == "__main__":
    sys.exit(main())
