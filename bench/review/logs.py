"""Loading logs into one common shape: :class:`Log` = a time base + named channel arrays.

Sources:

* a run folder (``measurement.csv``, else ``measurement.mf4``) with bench signal names;
* an MDF4 file (asammdf): the longest channel group is the time base, channels of other
  groups (e.g. the 1 Hz analyser) are held at their last reading at or before each time
  stamp and NaN before their first one (the same rule as the run folder's CSV twin);
* a bench CSV (first column ``time_s``);
* a foreign CSV (or an MDF4 with foreign names) through a column map
  (:mod:`bench.review.column_map`, docs/column_map.md).

Channel names are bench signal names; units are the bench units (``bench.signals``).
Missing cells are NaN. Nothing is zero-filled: a channel a log lacks is absent.
"""

from __future__ import annotations

import csv
import difflib
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench.config import ConfigError
from bench.review import column_map as cm
from bench.signals import BY_NAME


@dataclass
class Log:
    name: str
    time_s: np.ndarray
    channels: dict[str, np.ndarray]
    units: dict[str, str] = field(default_factory=dict)
    source: str = ""

    def __post_init__(self) -> None:
        self.time_s = np.asarray(self.time_s, dtype=float)
        for k, v in self.channels.items():
            v = np.asarray(v, dtype=float)
            if v.shape != self.time_s.shape:
                raise ValueError(f"{self.source or self.name}: channel {k!r} has {v.shape} samples, time has {self.time_s.shape}")
            self.channels[k] = v
            self.units.setdefault(k, BY_NAME[k].unit if k in BY_NAME else "")

    def __len__(self) -> int:
        return len(self.time_s)

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1] - self.time_s[0]) if len(self) > 1 else 0.0

    @property
    def sample_rate_Hz(self) -> float:
        """1 / median time step (robust to gaps)."""
        if len(self) < 2:
            return 0.0
        dt = float(np.median(np.diff(self.time_s)))
        return 1.0 / dt if dt > 0 else 0.0


def safe_name(text: str) -> str:
    """A file-name-safe name (no path separators, no leading dots) for output folders."""
    s = re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("._")
    return s[:80] or "log"


# ---------------------------------------------------------------- tables (column name -> array)


def _float(cell: str) -> float:
    try:
        return float(cell)
    except ValueError:
        return math.nan


def read_csv_table(path: Path, opts: cm.FileOptions = cm.FileOptions()) -> dict[str, np.ndarray]:
    """Every column of a delimited text file as float arrays (non-numbers -> NaN)."""
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    lines = text.splitlines()
    if opts.comment:
        lines = [ln for ln in lines if not ln.lstrip().startswith(opts.comment)]
    if len(lines) <= opts.header_row:
        raise ConfigError(f"{path}: no header row {opts.header_row} (the file has {len(lines)} non-comment lines)")
    if opts.delimiter == "whitespace":
        rows = [ln.split() for ln in lines[opts.header_row:]]
    else:
        rows = list(csv.reader(lines[opts.header_row:], delimiter=opts.delimiter))
    header = [h.strip() for h in rows[0]]
    data = [r for r in rows[1 + opts.skip_rows_after_header:] if any(c.strip() for c in r)]
    if len(header) < 2 and data and len(data[0]) > 1:
        raise ConfigError(f"{path}: header has one column {header!r} but rows have {len(data[0])}; wrong delimiter?")
    ncol = len(header)
    cols: dict[str, list[float]] = {h: [] for h in header}
    for r in data:
        r = (r + [""] * ncol)[:ncol]
        for h, c in zip(header, r):
            cols[h].append(_float(c) if c.strip() else math.nan)
    return {h: np.asarray(v, dtype=float) for h, v in cols.items()}


def read_mdf_table(path: Path) -> dict[str, np.ndarray]:
    """Every channel of an MDF4 file on the time base of its longest group (``time_s`` key)."""
    from asammdf import MDF

    try:
        mdf = MDF(str(path))
    except Exception as e:  # noqa: BLE001 - asammdf raises many kinds for a bad file
        raise ConfigError(f"{path}: not a readable MDF file: {type(e).__name__}: {e}") from None
    try:
        groups = []
        for gi, grp in enumerate(mdf.groups):
            names = [ch.name for ci, ch in enumerate(grp.channels) if ci != mdf.masters_db.get(gi)]
            if names:
                groups.append((gi, names, mdf.get_master(gi)))
        if not groups:
            raise ConfigError(f"{path}: MDF file has no data channels")
        _, _, t = max(groups, key=lambda g: len(g[2]))
        t = np.asarray(t, dtype=float)
        out: dict[str, np.ndarray] = {"time_s": t}
        for gi, names, tg in groups:
            tg = np.asarray(tg, dtype=float)
            for n in names:
                sig = mdf.get(n, group=gi)
                if sig.samples.dtype.kind in "SUO":  # a value-to-text channel (an enum, a flag): its numbers
                    sig = mdf.get(n, group=gi, raw=True)
                v = np.asarray(sig.samples, dtype=float)
                if len(tg) == len(t) and np.array_equal(tg, t):
                    out[n] = v
                else:  # hold the last reading at or before t; NaN before the first
                    idx = np.searchsorted(tg, t, side="right") - 1
                    out[n] = np.where(idx >= 0, v[np.clip(idx, 0, None)], np.nan) if len(v) else np.full(len(t), np.nan)
        return out
    finally:
        mdf.close()


# ---------------------------------------------------------------- tables -> Log


def _missing_column(path: Path, m: cm.ColumnMap, key: str, column: str, table: dict) -> ConfigError:
    cols = [c for c in table]
    near = difflib.get_close_matches(column, cols, n=3, cutoff=0.5)
    return ConfigError(
        f"{path}: column {column!r} (map {m.source}, {key}) is not in the log"
        + (f"; did you mean {', '.join(repr(n) for n in near)}?" if near else "")
        + f"; columns in the log: {', '.join(cols)}"
    )


def apply_map(table: dict[str, np.ndarray], m: cm.ColumnMap, path: Path, name: str, master: bool = False) -> Log:
    """``master``: the table's ``time_s`` is the file's own time base (MDF4); [time] is not used."""
    n = len(next(iter(table.values()))) if table else 0
    tm = m.time
    if master:
        t = table["time_s"].copy()
    elif tm.column:
        if tm.column not in table:
            raise _missing_column(path, m, "time.column", tm.column, table)
        t = (table[tm.column] * tm.scale + tm.offset) * cm.UNIT_FACTORS[(tm.unit, "s")]
    else:
        t = np.arange(n) / tm.rate_Hz
    keep = np.isfinite(t)
    if n and not keep.any():
        raise ConfigError(f"{path}: time column {tm.column!r} holds no numbers")
    t = t[keep]
    if tm.zero and len(t) and not master:
        t = t - t[0]
    if len(t) > 1 and np.any(np.diff(t) < 0):
        bad = int(np.argmax(np.diff(t) < 0)) + 1
        raise ConfigError(f"{path}: time goes backwards at data row {bad} ({t[bad - 1]} -> {t[bad]} s)")
    chans: dict[str, np.ndarray] = {}
    for sig, ch in m.channels.items():
        if ch.column not in table:
            raise _missing_column(path, m, f"channels.{sig}.column", ch.column, table)
        chans[sig] = (table[ch.column][keep] * ch.scale + ch.offset) * m.factor(sig)
    return Log(name, t, chans, {s: BY_NAME[s].unit for s in chans}, source=str(path))


def _bench_table_to_log(table: dict[str, np.ndarray], path: Path, name: str) -> Log:
    if "time_s" not in table:
        raise ConfigError(f"{path}: no 'time_s' column, so not a bench measurement; columns: "
                          f"{', '.join(table)}; give a column map with --map (shipped: {', '.join(cm.shipped_maps())})")
    t = table["time_s"]
    chans = {k: v for k, v in table.items() if k != "time_s" and not np.all(np.isnan(v))}
    return Log(name, t, chans, source=str(path))


def load_log(path: str | Path, map_arg: str | Path | None = None) -> Log:
    """A run folder, an MDF4 file or a CSV file (with a column map for foreign names)."""
    path = Path(path)
    if path.is_dir():
        name = path.name
        for fname in ("measurement.csv", "measurement.mf4"):
            if (path / fname).is_file():
                path = path / fname
                break
        else:
            raise ConfigError(f"{path}: run folder has neither measurement.csv nor measurement.mf4")
    else:
        name = path.stem
    if not path.is_file():
        raise ConfigError(f"{path}: file not found")
    m = cm.load(map_arg) if map_arg is not None else None
    if path.suffix.lower() in (".mf4", ".mdf", ".dat"):
        table = read_mdf_table(path)
        if m is not None:
            return apply_map(table, m, path, name, master=True)
        return _bench_table_to_log(table, path, name)
    if m is not None:
        return apply_map(read_csv_table(path, m.file), m, path, name)
    return _bench_table_to_log(read_csv_table(path), path, name)
