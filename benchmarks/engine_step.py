"""Engine-core steps per second (a performance figure).

Runs the compiled engine step (``bench.engine.core.engine_step``, the one the bench's generated
loop calls) for N steps at 1 ms in one compiled loop (``core.run_steps``), after a warm-up that
includes the JIT compile (or the cache load), and prints steps per second on one core. Also
prints the rate through the Python wrapper (``SIEngine.step``, one call per step) for comparison.

    python benchmarks/engine_step.py [--steps 2000000]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._jit import JIT  # noqa: E402
from bench.engine import core  # noqa: E402
from bench.engine.model import SIEngine  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2_000_000)
    args = ap.parse_args()
    e = SIEngine()
    th = e.throttle_for_torque(75.0, 2000.0)
    e.reset(2000.0, throttle_deg=th)
    e.prepare(1e-3)

    def run(n):
        done = core.run_steps(n, 0.0, 1e-3, e.state, e.constants, e.coeffs, e.tables, e.cycle_coords, e.cycle_rows,
                              e.cycle_hdr, e.exhaust_coords, e.exhaust_lambda, e.exhaust_hdr, e.charge, e.port, e.y,
                              th, 0.0, 2000.0, e.healthy)
        assert done == n, "numerical fault"

    run(1000)  # compile / warm up
    t0 = time.perf_counter()
    run(args.steps)
    core_rate = args.steps / (time.perf_counter() - t0)
    n_py = 50_000
    e.step(0.0, 1e-3, th, speed_rpm=2000.0)  # warm-up: the Python entry is generated and loaded
    t0 = time.perf_counter()
    for k in range(n_py):
        e.step(k * 1e-3, 1e-3, th, speed_rpm=2000.0)
    py_rate = n_py / (time.perf_counter() - t0)
    print(f"machine: {platform.machine()} {platform.processor() or ''} cpus={os.cpu_count()} "
          f"python={platform.python_version()} numba={'on' if JIT else 'off'}")
    print(f"engine core (compiled loop): {core_rate:.3g} steps/s on one core")
    print(f"engine via SIEngine.step (Python call per step): {py_rate:.3g} steps/s")
    print("reference (SPEC 13): pure-Python scalar ~1.8e5, plain C -O2 ~1.8e7; later target >= 4.5e6 steps/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
