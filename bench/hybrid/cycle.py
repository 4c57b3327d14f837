"""Driving cycles: vehicle speed over time (SPEC 22).

Schema of a cycle CSV (``cycle.csv=PATH``; UTF-8, an optional BOM, ``#`` lines are comments):
a header row and two numeric columns, time then speed. The time column is ``time_s`` (or the
EPA schedule's ``Test Time, secs``); the speed column names its unit: ``speed_kmh``,
``speed_mps`` or ``speed_mph`` (or the EPA's ``Target Speed, mph``). Times start at 0, rise
strictly; speeds are >= 0. The bench interpolates linearly between the rows.

Named cycles (``cycle.name``) are read at run time from the shared data folder
(``../shared/data/drive_cycles/`` beside the checkout, or ``$BENCH_DRIVE_CYCLES``, or
``cycle.data_dir``); nothing of that data ships with the project (its README gives the sources and
licences). WLTC is the class 3b cycle of the wltp package's export.
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.config import ConfigError

MPH_TO_MPS = 0.44704
NAMED: dict[str, str] = {
    "WLTC": "wltp_pkg_class3_b.csv", "WLTC3B": "wltp_pkg_class3_b.csv", "WLTC3A": "wltp_pkg_class3_a.csv",
    "WLTC2": "wltp_pkg_class2.csv", "WLTC1": "wltp_pkg_class1.csv", "NEDC": "wltp_pkg_nedc.csv",
    "FTP75": "epa_ftp.csv", "FTP-75": "epa_ftp.csv", "US06": "epa_us06.csv", "UDDS": "epa_udds.csv",
    "HWFET": "epa_hwfet.csv",
}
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
    env = os.environ.get("BENCH_DRIVE_CYCLES")
    if env:
        return Path(env)
    root = Path(__file__).resolve().parents[2]  # the checkout
    for base in (root, *root.parents):
        cand = base / "shared" / "data" / "drive_cycles"
        if cand.is_dir():
            return cand
    return root.parent / "shared" / "data" / "drive_cycles"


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
    rows = [r for r in csv.reader(line for line in text.splitlines() if line.strip() and not line.startswith("#"))]
    if len(rows) < 3:
        raise ConfigError(f"cycle.csv: {path}: needs a header row and at least two rows of time, speed")
    header = [h.strip().lower() for h in rows[0]]
    if len(header) < 2 or header[0] not in TIME_COLUMNS or header[1] not in SPEED_COLUMNS:
        raise ConfigError(f"cycle.csv: {path}: header {rows[0]!r}; expected time_s then one of speed_kmh, speed_mps, "
                          "speed_mph (or the EPA's \"Test Time, secs\",\"Target Speed, mph\")")
    scale = SPEED_COLUMNS[header[1]]
    t, v = [], []
    for i, r in enumerate(rows[1:], start=2):
        try:
            t.append(float(r[0]))
            v.append(float(r[1]) * scale)
        except (ValueError, IndexError):
            raise ConfigError(f"cycle.csv: {path}: data row {i}: {r!r} is not two numbers (time, speed)") from None
    ta, va = np.array(t), np.array(v)
    if not (np.all(np.isfinite(ta)) and np.all(np.isfinite(va))):
        raise ConfigError(f"cycle.csv: {path}: times and speeds must be finite numbers")
    if ta[0] != 0.0:
        raise ConfigError(f"cycle.csv: {path}: the first time is {ta[0]:g} s; a cycle starts at 0 s")
    bad = np.nonzero(np.diff(ta) <= 0.0)[0]
    if len(bad):
        raise ConfigError(f"cycle.csv: {path}: times must rise strictly (data row {bad[0] + 3}: {ta[bad[0] + 1]:g} s "
                          f"after {ta[bad[0]]:g} s)")
    if np.any(va < 0.0):
        k = int(np.argmax(va < 0.0))
        raise ConfigError(f"cycle.csv: {path}: speed {va[k] / scale:g} at {ta[k]:g} s is negative")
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
        raise ConfigError(f"cycle.name = {cp.name!r}: {path} not found; the drive-cycle data live in "
                          "../shared/data/drive_cycles (set $BENCH_DRIVE_CYCLES or cycle.data_dir to their folder, or "
                          "give cycle.csv=PATH)")
    return load_csv(path, name=cp.name)
