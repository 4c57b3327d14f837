"""Loading a foreign CSV log: pandas' C reader against the former cell-by-cell loop.

Writes a Megasquirt-style log (the 28 columns of ../shared/data/msqdev_vw16v/rtdata-*.csv,
50 Hz, --rows rows, default 100,000) into a temporary folder, then times, best of --repeat:

* ``cell loop``: the reader bench used before pandas' (csv.reader, then float() per cell;
  copied below as it was on main at f53e831), the table only;
* ``pandas``: ``bench.review.logs.read_csv_table`` (pandas.read_csv, C engine), the table only;
* ``load_log``: the whole ``bench.review.logs.load_log(path, "megasquirt")`` (read, the column
  map, unit conversion, time and value checks).

pandas is imported before the timing (a one-off per process, printed separately). Prints the
machine, the file size and the speed-up of the table read.

    python benchmarks/review_load.py [--rows 100000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.review import column_map as cm  # noqa: E402

COLUMNS = ("localtime,seconds,pulseWidth1,pulseWidth2,rpm,advance,afrtgt1,afrtgt2,barometer,map,mat,coolant,tps,"
           "batteryVoltage,afr1,egoCorrection1,veCurr1,iacstep,idleDC,tpsDOT,mapDOT,dwell,mafmap,fuelload,"
           "fuelCorrection,looptime,synccnt,deltaT").split(",")


def cell_loop_table(path: Path, opts: cm.FileOptions = cm.FileOptions()) -> dict[str, np.ndarray]:
    """bench.review.logs.read_csv_table as it was with the cell loop (main f53e831)."""

    def _float(cell: str) -> float:
        try:
            return float(cell)
        except ValueError:
            return math.nan

    text = Path(path).read_text(encoding="utf-8", errors="replace")
    lines = text.splitlines()
    if opts.comment:
        lines = [ln for ln in lines if not ln.lstrip().startswith(opts.comment)]
    rows = list(csv.reader(lines[opts.header_row:], delimiter=opts.delimiter))
    header = [h.strip() for h in rows[0]]
    data = [r for r in rows[1 + opts.skip_rows_after_header:] if any(c.strip() for c in r)]
    ncol = len(header)
    cols: dict[str, list[float]] = {h: [] for h in header}
    for r in data:
        r = (r + [""] * ncol)[:ncol]
        for h, c in zip(header, r):
            cols[h].append(_float(c) if c.strip() else math.nan)
    return {h: np.asarray(v, dtype=float) for h, v in cols.items()}


def write_log(path: Path, rows: int, seed: int = 1) -> None:
    """A plausible 50 Hz Megasquirt log: smooth drive-cycle signals with sensor noise."""
    rng = np.random.default_rng(seed)
    t = 0.48 + np.arange(rows) / 50.0
    tps = np.clip(30 + 30 * np.sin(t / 7.0) + rng.normal(0, 0.3, rows), -0.4, 100)
    rpm = np.round(800 + 1500 * (1 + np.sin(t / 11.0)) + rng.normal(0, 5, rows))
    mp = np.round(20 + 0.7 * tps + rng.normal(0, 0.3, rows), 1)
    cols = {c: np.round(rng.normal(50, 10, rows), 3) for c in COLUMNS}
    cols.update(localtime=np.round(t, 6), seconds=np.floor(t), rpm=rpm, map=mp, tps=np.round(tps, 1),
                pulseWidth1=np.round(1.0 + 0.08 * mp, 5), afr1=np.round(14.0 + rng.normal(0, 0.5, rows), 1),
                veCurr1=np.round(40 + 0.5 * mp), mat=np.round(40 + rng.normal(0, 0.2, rows), 4))
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        w.writerows(np.column_stack([cols[c] for c in COLUMNS]).tolist())


def best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    print(f"machine: {platform.machine()} {platform.processor() or ''} cpus={os.cpu_count()} "
          f"python {platform.python_version()}")
    t0 = time.perf_counter()
    import pandas as pd

    t_import = time.perf_counter() - t0
    from bench.review.logs import load_log, read_csv_table

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rtdata-synthetic.csv"
        write_log(path, args.rows)
        print(f"log: {args.rows} rows x {len(COLUMNS)} columns, {path.stat().st_size / 1e6:.1f} MB; "
              f"pandas {pd.__version__} (import {t_import * 1e3:.0f} ms, once per process)")
        old = cell_loop_table(path)
        new = read_csv_table(path).columns
        for c in COLUMNS:  # the same numbers either way
            np.testing.assert_array_equal(old[c], new[c])
        t_old = best(lambda: cell_loop_table(path), args.repeat)
        t_new = best(lambda: read_csv_table(path), args.repeat)
        t_log = best(lambda: load_log(path, "megasquirt"), args.repeat)
    print(f"table, cell loop (the former reader): {t_old * 1e3:8.1f} ms")
    print(f"table, pandas.read_csv:             {t_new * 1e3:8.1f} ms   speed-up {t_old / t_new:.1f}x")
    print(f"load_log(..., 'megasquirt') whole:  {t_log * 1e3:8.1f} ms   ({args.rows / t_log / 1e6:.2f} M rows/s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
