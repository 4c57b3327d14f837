"""Start-up cost of the bench as a user feels it: whole ``bench run`` processes (SPEC 13).

Prints, each a separate process against a compile cache in a fresh temporary folder
(``BENCH_CACHE_DIR`` and ``NUMBA_CACHE_DIR`` point there, so the user's own cache is left alone):

* cold: the first ``bench run EXPERIMENT`` (compiles everything and fills the cache);
* warm: the next ``--repeat`` runs (median, min, max), with the number of cache files and their
  size after each (the cache must not grow with the number of runs);
* ``python -c "import bench"`` (median of ``--repeat``) and ``import bench.runner`` (what
  ``bench run`` imports before it builds the bench).

    python benchmarks/startup.py [--experiment step_up] [--repeat 5]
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


def _cache_size(folders: list[Path]) -> tuple[int, int]:
    files = [p for d in folders if d.exists() for p in d.rglob("*") if p.is_file() and p.suffix in (".nbi", ".nbc", ".py")]
    return len(files), sum(p.stat().st_size for p in files)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--experiment", default="step_up")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    print(f"machine: {platform.machine()} cpus={os.cpu_count()} {platform.system()} {platform.release()} "
          f"python={platform.python_version()}")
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
              f"over {args.repeat} runs; target <= 1.5 s")
        for mod, target in (("bench", 0.5), ("bench.runner", None)):
            ts = [_timed([sys.executable, "-c", f"import {mod}"], env) for _ in range(args.repeat)]
            print(f"python -c 'import {mod}': median {statistics.median(ts):.3f} s"
                  + (f"; target <= {target} s" if target else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
