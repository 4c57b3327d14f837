"""Driving cycles: vehicle speed over time (SPEC 22).

Schema of a cycle CSV (``cycle.csv=PATH``; UTF-8, an optional BOM, ``#`` lines are comments):
a header row and two numeric columns, time then speed. The time column is ``time_s`` (or the
EPA schedule's ``Test Time, secs``); the speed column names its unit: ``speed_kmh``,
``speed_mps`` or ``speed_mph`` (or the EPA's ``Target Speed, mph``). Times start at 0, rise
strictly; speeds are 0..400 km/h (``MAX_SPEED_KMH``). The bench interpolates linearly between
the rows; an error names the file's line.

Named cycles (``cycle.name``) ship with the package (``bench/hybrid/data/cycles/``; its
SOURCES.md names the regulation each table comes from): the EPA dynamometer schedules FTP-75,
UDDS, US06, HWFET and the UNECE WLTC classes 1, 2, 3a, 3b and the NEDC. ``cycle.data_dir`` (or
``$BENCH_DRIVE_CYCLES``) reads the same file names from another folder instead. WLTC is class 3b.
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.config import ConfigError

MPH_TO_MPS = 0.44704
MAX_SPEED_KMH = 400.0  # the allowed range of a trace's speeds is 0..this (faster than any car's top speed)
NAMED: dict[str, str] = {
    "WLTC": "wltc_class3b.csv", "WLTC3B": "wltc_class3b.csv", "WLTC3A": "wltc_class3a.csv",
    "WLTC2": "wltc_class2.csv", "WLTC1": "wltc_class1.csv", "NEDC": "nedc.csv",
    "FTP75": "epa_ftp75.csv", "FTP-75": "epa_ftp75.csv", "US06": "epa_us06.csv", "UDDS": "epa_udds.csv",
    "HWFET": "epa_hwfet.csv",
}
SHIPPED_DIR = Path(__file__).resolve().parent / "data" / "cycles"  # the package's own copies
TIME_COLUMNS = ("time_s", "test time, secs")
SPEED_COLUMNS = {"speed_kmh": 1 / 3.6, "speed_mps": 1.0, "speed_mph": MPH_TO_MPS, "target speed, mph": MPH_TO_MPS}


@dataclass(frozen=True)
class Cycle:
    name: str
    source: str
    time_s: np.ndarray
    speed_mps: np.ndarray

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1])

    @property
    def distance_m(self) -> float:
        return float(np.trapezoid(self.speed_mps, self.time_s))


def default_data_dir() -> Path:
    """Where named cycles are read: ``$BENCH_DRIVE_CYCLES`` when set, else the shipped tables."""
    env = os.environ.get("BENCH_DRIVE_CYCLES")
    return Path(env) if env else SHIPPED_DIR


def load_csv(path: str | Path, name: str | None = None) -> Cycle:
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except FileNotFoundError:
        raise ConfigError(f"cycle.csv: {path}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"cycle.csv: {path}: is a directory; a cycle is a CSV file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"cycle.csv: {path}: not UTF-8 text (byte {exc.start})") from None
    # (file line number, fields) of each row that is not blank or a comment: messages name the line
    rows = [(n, next(csv.reader([line]))) for n, line in enumerate(text.splitlines(), start=1)
            if line.strip() and not line.startswith("#")]
    if len(rows) < 3:
        raise ConfigError(f"cycle.csv: {path}: needs a header row and at least two rows of time, speed")
    head_line, head = rows[0]
    header = [h.strip().lower() for h in head]
    if len(header) < 2 or header[0] not in TIME_COLUMNS or header[1] not in SPEED_COLUMNS:
        raise ConfigError(f"cycle.csv: {path}: line {head_line}: header {head!r}; expected time_s then one of "
                          "speed_kmh, speed_mps, speed_mph (or the EPA's \"Test Time, secs\",\"Target Speed, mph\")")
    scale = SPEED_COLUMNS[header[1]]
    t, v, lines = [], [], []
    for n, r in rows[1:]:
        try:
            t.append(float(r[0]))
            v.append(float(r[1]) * scale)
        except (ValueError, IndexError):
            raise ConfigError(f"cycle.csv: {path}: line {n}: {r!r} is not two numbers (time, speed)") from None
        lines.append(n)
    ta, va = np.array(t), np.array(v)
    bad = np.nonzero(~(np.isfinite(ta) & np.isfinite(va)))[0]
    if len(bad):
        raise ConfigError(f"cycle.csv: {path}: line {lines[bad[0]]}: times and speeds must be finite numbers")
    if ta[0] != 0.0:
        raise ConfigError(f"cycle.csv: {path}: line {lines[0]}: the first time is {ta[0]:g} s; a cycle starts at 0 s")
    bad = np.nonzero(np.diff(ta) <= 0.0)[0]
    if len(bad):
        raise ConfigError(f"cycle.csv: {path}: line {lines[bad[0] + 1]}: times must rise strictly ({ta[bad[0] + 1]:g} s "
                          f"after {ta[bad[0]]:g} s)")
    bad = np.nonzero((va < 0.0) | (va > MAX_SPEED_KMH / 3.6))[0]
    if len(bad):
        k = int(bad[0])
        why = "negative" if va[k] < 0.0 else f"above {MAX_SPEED_KMH:g} km/h"
        raise ConfigError(f"cycle.csv: {path}: line {lines[k]}: speed {va[k] / scale:g} {header[1]} at {ta[k]:g} s "
                          f"is {why}: the allowed range of a vehicle's speed is 0..{MAX_SPEED_KMH:g} km/h "
                          "(bench.hybrid.cycle.MAX_SPEED_KMH)")
    return Cycle(name or path.stem, str(path), ta, va)


def load_cycle(cp) -> Cycle:
    """The cycle of ``CycleParams`` (``csv`` when given, else ``name`` in the data folder)."""
    if cp.csv:
        return load_csv(cp.csv)
    key = cp.name.strip().upper()
    if key not in NAMED:
        raise ConfigError(f"cycle.name: {cp.name!r} is not a known cycle; known: {', '.join(sorted(NAMED))} "
                          "(or give cycle.csv=PATH)")
    folder = Path(cp.data_dir) if cp.data_dir else default_data_dir()
    path = folder / NAMED[key]
    if not path.is_file():
        raise ConfigError(f"cycle.name = {cp.name!r}: {path} not found; a named cycle is read from "
                          f"cycle.data_dir / $BENCH_DRIVE_CYCLES when set (files {', '.join(sorted(set(NAMED.values())))}),"
                          f" else from the shipped tables in {SHIPPED_DIR} (or give cycle.csv=PATH)")
    return load_csv(path, name=cp.name)
