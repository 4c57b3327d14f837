"""How long a hybrid drive cycle takes on the bench: ``bench run cycle`` as a whole
process in fast mode (the command a user types: start-up, the bench, 1 kHz physics, the DAQ's
MDF4 + CSV at the experiment's 10 Hz, run.json, cycle.png), and the loop's own wall time.

A warm-up process first (it pays numba's compile when the cache is cold); then ``--repeat``
processes, the median printed with the machine.

    .venv/bin/python benchmarks/cycle.py [--cycle WLTC] [--repeat 3] [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def once(cycle: str, sets: list[str], out: Path) -> tuple[float, float, float]:
    cmd = [sys.executable, "-m", "bench.cli", "run", "cycle", "--set", f"cycle.name={cycle}", "--out", str(out),
           "--overwrite", "--quiet"]
    for s in sets:
        cmd += ["--set", s]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    run = json.loads((out / "run.json").read_text())
    return wall, float(run["loop"]["wall_time_s"]), float(run["loop"]["sim_time_s"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycle", default="WLTC")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--set", action="append", default=[])
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        once(a.cycle, a.set, out)  # warm-up
        rows = [once(a.cycle, a.set, out) for _ in range(a.repeat)]
    proc, loop = statistics.median(r[0] for r in rows), statistics.median(r[1] for r in rows)
    sim = rows[0][2]
    print(f"machine: {platform.machine()} {platform.processor() or ''} {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, load {os.getloadavg()[0]:.1f}")
    print(f"bench run cycle --set cycle.name={a.cycle} {' '.join('--set ' + s for s in a.set)} (fast): "
          f"{sim:.0f} s simulated; whole process {proc:.2f} s (median of {a.repeat}), loop {loop:.2f} s "
          f"({sim / loop:.0f}x real time)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
