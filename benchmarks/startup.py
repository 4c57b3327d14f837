"""Start-up cost of the bench as a user feels it: whole ``bench run`` processes (SPEC 13).

Prints, each a separate process against a compile cache in a fresh temporary folder
(``BENCH_CACHE_DIR`` and ``NUMBA_CACHE_DIR`` point there, so the user's own cache is left alone):

* cold: the first ``bench run EXPERIMENT`` (compiles everything and fills the cache);
* warm: the next ``--repeat`` runs (median, min, max), with the number of cache files and their
  size after each (the cache must not grow with the number of runs);
* ``python -c "import bench"`` (median of ``--repeat``) and ``import bench.runner`` (what
  ``bench run`` imports before it builds the bench);
* the split of a warm run (median of ``--repeat`` fresh processes, each doing what ``bench run``
  does, timed inside): *python* (the interpreter's own start, ``python -c pass``), *imports* (the
  modules ``bench run`` imports before it builds the bench), *numba* (loading the compiled
  functions from the cache: numba's import and every ``Dispatcher.compile``, wherever it falls),
  *build* (building the bench and its run folder, less numba), *run* (the loop), *files* (the
  rest of ``run_experiment``: the sinks drained and closed, the files written), with the count of
  compiled functions loaded and whether asammdf/pandas were imported.

    python benchmarks/startup.py [--experiment step_up] [--repeat 5] [--split-only]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _bench_cmd() -> list[str]:
    exe = Path(sys.executable).with_name("bench")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "bench.cli"]


def _timed(cmd: list[str], env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stderr[-2000:]}")
    return wall


# one warm `bench run EXPERIMENT --out OUT` done in-process with timers (see the module doc)
_SPLIT = r"""
import sys, time, json
t0 = time.perf_counter()
from bench.cli import run as cli_run
from bench.params import load_params
from bench.run_config import RunConfig
from bench.runner import run_experiment
t_imp = time.perf_counter() - t0
import numba.core.dispatcher as nd
t1 = time.perf_counter()
t_numba = [t1 - t0 - t_imp, 0]  # numba's own import (when the bench's imports had not done it)
orig = nd.Dispatcher.compile
def timed(self, sig):
    a = time.perf_counter()
    try:
        return orig(self, sig)
    finally:
        t_numba[0] += time.perf_counter() - a
        t_numba[1] += 1
nd.Dispatcher.compile = timed
import bench.assembly as dyno
init = dyno.Bench.__init__
t_bench = [0.0, 0.0]  # Bench.__init__, of which numba
def timed_init(self, *a, **k):
    b, n = time.perf_counter(), t_numba[0]
    try:
        return init(self, *a, **k)
    finally:
        t_bench[0] += time.perf_counter() - b
        t_bench[1] += t_numba[0] - n
dyno.Bench.__init__ = timed_init
t2, n0 = time.perf_counter(), t_numba[0]
res = run_experiment(load_params(sys.argv[1], [], []), RunConfig(out=sys.argv[2]))
total = time.perf_counter() - t2
loop = res.loop.wall_time_s
numba_elsewhere = t_numba[0] - n0 - t_bench[1]  # e.g. the CSV writer's formatter at its first flush
print(json.dumps(dict(imports=t_imp, numba=t_numba[0], loads=t_numba[1], build=t_bench[0] - t_bench[1], run=loop,
                      files=total - t_bench[0] - loop - numba_elsewhere,
                      asammdf="asammdf" in sys.modules, pandas="pandas" in sys.modules)))
"""


def split(experiment: str, repeat: int, env: dict[str, str], tmp: Path) -> None:
    """The split of a warm run (module doc), median over ``repeat`` processes."""
    import json

    rows = []
    py = statistics.median(_timed([sys.executable, "-c", "pass"], env) for _ in range(repeat))
    for k in range(repeat):
        r = subprocess.run([sys.executable, "-c", _SPLIT, experiment, str(tmp / f"split-{k}")], env=env, cwd=ROOT,
                           capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"split run failed ({r.returncode}):\n{r.stderr[-2000:]}")
        rows.append(json.loads(r.stdout.strip().splitlines()[-1]))
    med = {k: statistics.median(r[k] for r in rows) for k in ("imports", "numba", "build", "run", "files")}
    print(f"split of a warm run ({experiment}, median of {repeat} processes): python {py:.2f} s, "
          + ", ".join(f"{k} {v:.2f} s" for k, v in med.items())
          + f"; {rows[0]['loads']} compiled functions loaded; asammdf imported: {rows[0]['asammdf']}, "
            f"pandas imported: {rows[0]['pandas']}")


def _cache_size(folders: list[Path]) -> tuple[int, int]:
    files = [p for d in folders if d.exists() for p in d.rglob("*") if p.is_file() and p.suffix in (".nbi", ".nbc", ".py")]
    return len(files), sum(p.stat().st_size for p in files)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--experiment", default="step_up")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--split-only", action="store_true", help="only the split of a warm run (cache: the user's)")
    args = ap.parse_args()
    print(f"machine: {platform.machine()} cpus={os.cpu_count()} {platform.system()} {platform.release()} "
          f"python={platform.python_version()}")
    if args.split_only:
        with tempfile.TemporaryDirectory(prefix="bench_startup_") as tmp:
            _timed([*_bench_cmd(), "run", args.experiment, "--out", str(Path(tmp) / "warm-up")], dict(os.environ))
            split(args.experiment, args.repeat, dict(os.environ), Path(tmp))
        return 0
    with tempfile.TemporaryDirectory(prefix="bench_startup_") as tmp:
        cache = Path(tmp) / "cache"
        env = dict(os.environ, BENCH_CACHE_DIR=str(cache), NUMBA_CACHE_DIR=str(cache / "numba"))
        # files numba may still write beside the sources (a design that ignores NUMBA_CACHE_DIR)
        pkg_caches = [p for p in (ROOT / "bench").rglob("__pycache__")]
        before = _cache_size(pkg_caches)
        run = [*_bench_cmd(), "run", args.experiment]
        cold = _timed([*run, "--out", str(Path(tmp) / "run-cold")], env)
        n0, b0 = _cache_size([cache])
        print(f"cold first run  ({' '.join(run[-2:])}): {cold:.2f} s wall; cache {n0} files, {b0 / 1e6:.1f} MB")
        warm = []
        for k in range(args.repeat):
            warm.append(_timed([*run, "--out", str(Path(tmp) / f"run-{k}")], env))
            n, b = _cache_size([cache])
            print(f"warm run {k + 1}: {warm[-1]:.2f} s wall; cache {n} files, {b / 1e6:.1f} MB")
        after = _cache_size(pkg_caches)
        if after != before:
            print(f"  (numba files beside the sources: {before[0]} -> {after[0]})")
        print(f"warm run: median {statistics.median(warm):.2f} s (min {min(warm):.2f}, max {max(warm):.2f}) "
              f"over {args.repeat} runs; goal <= 1.0 s")
        split(args.experiment, args.repeat, env, Path(tmp))
        for mod, target in (("bench", 0.5), ("bench.runner", None)):
            ts = [_timed([sys.executable, "-c", f"import {mod}"], env) for _ in range(args.repeat)]
            print(f"python -c 'import {mod}': median {statistics.median(ts):.3f} s"
                  + (f"; target <= {target} s" if target else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
