"""What putting the CAN frames and events into measurement.mf4 costs at the end of a --can run.

Runs ``bench run stationary --can virtual:...`` for ``--duration`` simulated seconds, then, on a
copy of that run's measurement file as the DAQ logger would have left it (the same run without
--can), times the rewrite (``bench.can.mdf.write_bus_logging``: asammdf reads the file, adds the
CAN_DataFrame group and saves it) for the run's frames, and prints frames, seconds and the file
sizes. Nothing here is asserted.

    .venv/bin/python benchmarks/mdf_bus_logging.py [--duration 60]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds of the run (default 60)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        runs = {}
        for name, extra in (("plain", []), ("can", ["--can", "virtual:mdf_bus_benchmark"])):
            d = Path(tmp) / name
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "bench.cli.__main__", "run", "stationary", *extra, "--duration",
                            str(a.duration), "--out", str(d), "--quiet", "--rerun", "off"], check=True)
            runs[name] = (d, time.perf_counter() - t0)
        import can

        from bench.can.bridge import FrameRecord
        from bench.can.dbc import DBC_PATH
        from bench.can.mdf import write_bus_logging

        d_can = runs["can"][0]
        frames = FrameRecord()
        start = None
        for m in can.BLFReader(str(d_can / "can.blf")):  # (the BLF's times: close enough for a size figure)
            start = m.timestamp if start is None else start
            frames.add(m, m.timestamp - start)
        copy = Path(tmp) / "copy.mf4"
        shutil.copy(runs["plain"][0] / "measurement.mf4", copy)
        before = copy.stat().st_size
        import asammdf  # noqa: F401  (imported before the clock starts: a --can run has python-can's import of it)

        t0 = time.perf_counter()
        write_bus_logging(copy, frames, DBC_PATH, [])
        dt = time.perf_counter() - t0
        after = copy.stat().st_size
        entry = json.loads((d_can / "run.json").read_text())["sinks"]["mdf_bus"]
    print(f"run of {a.duration:g} s: wall {runs['plain'][1]:.2f} s without --can, {runs['can'][1]:.2f} s with "
          f"(run.json sinks.mdf_bus: {entry['frames']} frames, error {entry['error']})")
    print(f"rewrite with {len(frames)} frames: {dt:.3f} s; measurement.mf4 {before / 1e6:.2f} MB -> "
          f"{after / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
