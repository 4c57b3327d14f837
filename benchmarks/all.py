"""Every speed figure of the bench, each benchmark run briefly, in one table (figure, value, goal).

Runs the benchmarks of this folder as subprocesses with short settings (a few minutes in all on
two cores), reads the figure each prints and prints one table. A figure is what the benchmark
measured on this machine now: on a loaded machine wall times grow, so ratios (each taken inside
one benchmark run) are the steadier figures. Nothing here is a test: the goals are printed beside
the values, never asserted. ``--only NAME ...`` runs some of them; ``--list`` names them.

    .venv/bin/python benchmarks/all.py [--only startup bench_fast] [--list]

The slow ones are not run here: the real-time soak (``benchmarks/soak.py --short``, memory over
minutes) and the test suite (``.venv/bin/pytest -q``).
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def _out(args: list[str], timeout_s: float = 900) -> str:
    r = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout_s)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(args)}: exit {r.returncode}: {r.stderr[-500:]}")
    return r.stdout


def _find(pattern: str, text: str) -> str:
    m = re.search(pattern, text)
    if m is None:
        raise RuntimeError(f"no {pattern!r} in the output:\n{text[-1500:]}")
    return m.group(1)


def warm_run() -> list[tuple[str, str, str]]:
    exe = Path(sys.executable).with_name("bench")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "bench.cli"]
    walls = []
    with tempfile.TemporaryDirectory(prefix="bench_all_") as tmp:
        for k in range(5):  # two warm-ups, then three
            t0 = time.perf_counter()
            subprocess.run([*cmd, "run", "step_up", "--out", f"{tmp}/r{k}", "--quiet"], cwd=ROOT, check=True,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            walls.append(time.perf_counter() - t0)
    return [("warm `bench run step_up` process", f"{statistics.median(walls[2:]):.2f} s", "<= 1.0 s")]


def startup() -> list[tuple[str, str, str]]:
    out = _out([str(HERE / "startup.py"), "--split-only", "--repeat", "3"])
    line = _find(r"(split of a warm run.*)", out)
    return [("start-up split (python, imports, numba, build, run, files)",
             ", ".join(re.findall(r"(?:python|imports|numba|build|run|files) \d+\.\d+ s", line)), "-"),
            ("compiled functions loaded per run", _find(r"; (\d+) compiled functions loaded", line), "one or a few"),
            ("asammdf / pandas imported by a run", _find(r"asammdf imported: (\w+)", line) + " / "
             + _find(r"pandas imported: (\w+)", line), "False / False")]


def rerun() -> list[tuple[str, str, str]]:
    out = _out([str(HERE / "rerun_overhead.py"), "--duration", "30"])
    return [("Rerun sink, fast mode, tes_rising 30 s (with / without)",
             _find(r"ratio with/without: (\d+\.\d+)", out) + "x", "<= 1.05x")]


def bench_fast() -> list[tuple[str, str, str]]:
    out = _out([str(HERE / "bench_fast.py"), "--repeat", "1"])
    rows = []
    for name in ("tes_rising", "step_up"):
        line = _find(rf"({name}: median.*)", out)
        rows.append((f"whole-bench loop, fast mode, {name}", _find(r"= (\d+\.\d+)x real time;", line) + "x",
                     ">= 1000x"))
        rows.append((f"whole run_experiment with DAQ files, {name}", _find(r"(\d+\.\d+)x real time$", line) + "x",
                     ">= 600x"))
    return rows


def catalyst() -> list[tuple[str, str, str]]:
    out = _out([str(HERE / "bench_fast.py"), "--catalyst", "--experiments", "step_up", "sine_load"])
    return [(f"catalyst's share of a step, {name}", _find(rf"{name}:.*: ([+-]\d+\.\d+ %)", out), "<= +20 %")
            for name in ("step_up", "sine_load")]


def engine_step() -> list[tuple[str, str, str]]:
    out = _out([str(HERE / "engine_step.py"), "--steps", "500000"])
    return [("engine core, compiled loop", _find(r"engine core \(compiled loop\): (\S+ steps/s)", out), "-")]


BENCHMARKS = {"warm_run": warm_run, "startup": startup, "rerun": rerun, "bench_fast": bench_fast,
              "catalyst": catalyst, "engine_step": engine_step}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=list(BENCHMARKS), default=list(BENCHMARKS))
    ap.add_argument("--list", action="store_true", help="name the benchmarks and stop")
    args = ap.parse_args()
    if args.list:
        print("\n".join(BENCHMARKS))
        return 0
    rows: list[tuple[str, str, str]] = []
    for name in args.only:
        try:
            rows += BENCHMARKS[name]()
        except (RuntimeError, subprocess.SubprocessError) as e:
            rows.append((name, f"failed: {str(e).splitlines()[0][:60]}", "-"))
    load = " ".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "?"
    print(f"cpus={os.cpu_count()} load average {load}")
    w = max(len(r[0]) for r in rows)
    v = max(len(r[1]) for r in rows)
    print(f"{'figure':<{w}}  {'value':<{v}}  goal")
    for fig, val, goal in rows:
        print(f"{fig:<{w}}  {val:<{v}}  {goal}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
