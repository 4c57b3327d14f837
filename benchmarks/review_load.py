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

``--formats`` instead reads one synthetic file per native format (bench.review.formats; written
by the writers of tests/test_log_formats.py from the format descriptions, --rows rows, about
50 Hz), each in a fresh process, and prints per format the file size, the rows per second of
``load_log`` (read + the family map + checks) and the process's peak resident memory (its
baseline after the imports printed beside it):

    python benchmarks/review_load.py --formats [--rows 200000]

``--review [FILE]`` runs the whole ``bench review`` (HTML, PNG, .rrd, summary) of FILE, or of a
Megasquirt-style log of --rows rows written here, in a fresh process and prints its time, its
peak resident memory and the sizes of the CSV, review.rrd and review.html:

    python benchmarks/review_load.py --review [FILE] [--rows 2000000]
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


def write_format(fmt: str, d: Path, n: int) -> Path:
    """A synthetic ``n``-row log of format ``fmt`` in folder ``d`` (the tests' writers)."""
    sys.path.insert(0, str(ROOT / "tests"))
    import test_log_formats as w  # noqa: PLC0415 - the tests' writers, only for this mode

    i = np.arange(n)
    rpm = (2000 + 1000 * np.sin(i / 500)).astype(int)
    if fmt == "megasquirt csv":
        p = d / "ms.csv"
        write_log(p, n)
    elif fmt == "haltech":
        p = d / "h.csv"
        p.write_text(w.HALTECH + w.haltech_rows(n, start_s=3600.0))
    elif fmt == "ecumaster":
        p = d / "e.csv"
        p.write_text("TIME;engine/rpm;engine/map;sensors/lambda1;sensors/tps1\n" + "".join(
            f"{k * 0.02:.3f};{r};{40 + k % 50};{0.9 + 0.002 * (k % 100):.3f};{k % 90}\n" for k, r in zip(i, rpm)))
    elif fmt == "romraider":
        p = d / "r.csv"
        p.write_text("Time (msec);PLX Engine Speed (rpm);PLX Manifold Absolute Pressure (bar);PLX O2 - Wideband (Lambda)\n"
                     + "".join(f"{k * 20};{r};{0.4 + 0.001 * (k % 500):.3f}".replace(".", ",") + ";0,95\n"
                               for k, r in zip(i, rpm)))
    elif fmt == "msl":
        p = d / "l.msl"
        p.write_text(w.MSL + w.msl_rows(n))
    elif fmt == "mlg v2":
        p = d / "l.mlg"
        p.write_bytes(w.mlg_bytes(2, [(7, "Time", "s", 1.0, 0.0), (2, "RPM", "rpm", 1.0, 0.0), (0, "MAP", "kpa", 1.0, 0.0),
                                      (2, "Lambda", "", 0.001, 0.0), (2, "PW", "ms", 0.001, 0.0)],
                                  [[k * 0.02, r, 40 + k % 50, 950, 3000] for k, r in zip(i, rpm)]))
    elif fmt == "link llg":
        p = d / "l.llg"
        t = i * 0.02
        p.write_bytes(w.llg_bytes([("Engine Speed", "RPM", list(zip(t, rpm))), ("MAP", "Pressure", list(zip(t, 40 + i % 50))),
                                   ("Lambda 1", "Lambda", list(zip(t, np.full(n, 0.95)))),
                                   ("Inj Actual PW", "ms", list(zip(t, np.full(n, 3.0))))]))
    elif fmt == "emerald":
        p = w.emerald_files(d, [20, 32, 46, 2, 41, 22, 19, 17], np.column_stack(
            [rpm, np.full(n, 600), np.full(n, 147), np.full(n, 30), np.full(n, 125), np.full(n, 350), np.full(n, 90),
             np.full(n, 1400)]).tolist())
    elif fmt == "motec ld":
        p = d / "l.ld"
        p.write_bytes(w.ld_bytes([("Engine Speed", "rpm", 50, 0x05, 4, 0, 1, 1, 0, rpm),
                                  ("Inlet Manifold Pressure", "kPa", 50, 0x03, 2, 0, 1, 1, 1, 400 + i % 500),
                                  ("Exhaust Lambda", "LA", 50, 0x07, 4, 0, 1, 1, 0, np.full(n, 0.95))]))
    elif fmt == "parquet":
        import pyarrow as pa  # noqa: PLC0415
        import pyarrow.parquet as pq  # noqa: PLC0415

        p = d / "l.parquet"
        pq.write_table(pa.table({"time_s": i * 0.02, "engine.speed_rpm": rpm.astype(float),
                                 "engine.map_kPa": 40.0 + i % 50}), p)
    else:
        raise ValueError(fmt)
    return p


FORMATS = ("megasquirt csv", "haltech", "ecumaster", "romraider", "msl", "mlg v2", "link llg", "emerald",
           "motec ld", "parquet")
# the peak resident memory of the child itself (VmHWM, kB; ru_maxrss would carry the parent's over exec)
_CHILD = """
import sys, time
from bench.review.logs import load_log
import pandas, asammdf, cantools
def hwm():
    return next(int(ln.split()[1]) for ln in open("/proc/self/status") if ln.startswith("VmHWM"))
base = hwm()
t0 = time.perf_counter(); log = load_log(sys.argv[1]); dt = time.perf_counter() - t0
print(len(log), dt, base, hwm())
"""


def main_formats(rows: int, only: list[str] | None = None) -> int:
    import subprocess  # noqa: PLC0415

    print(f"machine: {platform.machine()} cpus={os.cpu_count()} python {platform.python_version()}; {rows} rows per file")
    print(f"{'format':16s} {'file MB':>8s} {'rows':>9s} {'load s':>8s} {'rows/s':>10s} {'peak MB':>8s} {'(after imports)':>16s}")
    for fmt in only or FORMATS:
        with tempfile.TemporaryDirectory() as tmp:
            p = write_format(fmt, Path(tmp), rows)
            size = sum(f.stat().st_size for f in Path(tmp).iterdir()) / 1e6
            r = subprocess.run([sys.executable, "-c", _CHILD, str(p)], capture_output=True, text=True)
            if r.returncode:
                print(f"{fmt:16s} failed: {r.stderr.strip().splitlines()[-1]}")
                continue
            n, dt, base, peak = r.stdout.split()
            n, dt = int(n), float(dt)
            print(f"{fmt:16s} {size:8.1f} {n:9d} {dt:8.2f} {n / dt:10.0f} {int(peak) / 1024:8.0f} {int(base) / 1024:16.0f}")
    return 0


# the whole review of a log in a child: its peak resident memory, the size of what it wrote
_REVIEW_CHILD = """
import sys, time
from bench.cli.__main__ import main
t0 = time.perf_counter(); rc = main(["review", sys.argv[1], "--out", sys.argv[2]]); dt = time.perf_counter() - t0
print(rc, dt, next(int(ln.split()[1]) for ln in open("/proc/self/status") if ln.startswith("VmHWM")), file=sys.stderr)
"""


def main_review(path: Path | None, rows: int) -> int:
    """``bench review`` of ``path`` (or of a Megasquirt-style log of ``rows`` rows written here):
    the time, the process's peak memory and the sizes of the CSV, review.rrd and review.html."""
    import subprocess  # noqa: PLC0415

    with tempfile.TemporaryDirectory() as tmp:
        if path is None:
            path = Path(tmp) / "rtdata-synthetic.csv"
            write_log(path, rows)
        out = Path(tmp) / "review"
        r = subprocess.run([sys.executable, "-c", _REVIEW_CHILD, str(path), str(out)], capture_output=True, text=True)
        rc, dt, peak = r.stderr.strip().splitlines()[-1].split()
        mb = {f: (out / f).stat().st_size / 1e6 for f in ("review.rrd", "review.html") if (out / f).exists()}
        print(f"machine: {platform.machine()} cpus={os.cpu_count()} python {platform.python_version()}")
        print(f"bench review {path.name}: rc {rc}, {float(dt):.1f} s, peak {int(peak) / 1024:.0f} MB; CSV "
              f"{path.stat().st_size / 1e6:.1f} MB, " + ", ".join(f"{f} {v:.1f} MB" for f, v in mb.items()))
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--review", nargs="?", const="", metavar="FILE",
                    help="the whole bench review of FILE (default: a Megasquirt-style log of --rows rows): time, "
                         "peak memory, the sizes of the CSV, review.rrd and review.html")
    ap.add_argument("--rows", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--formats", action="store_true", help="rows/s and peak memory per native log format")
    ap.add_argument("--only", action="append", choices=FORMATS, help="with --formats: just these (repeatable)")
    args = ap.parse_args()
    if args.formats:
        return main_formats(args.rows, args.only)
    if args.review is not None:
        return main_review(Path(args.review) if args.review else None, args.rows)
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
