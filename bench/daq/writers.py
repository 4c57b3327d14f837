"""Measurement-file writers, chosen by file suffix (python-can style): ``.csv`` and ``.mf4``.

A writer receives a :class:`Layout` (two groups on one clock: the logger channels at the
logger rate and the analyser channels at 1 Hz with their own time stamps) and rows:

* ``write_analyzer(t_s, row)`` - one analyser reading (called before the logger row of the
  same time stamp);
* ``write_logger(t_s, row)`` - one logger row.

**How the 1 Hz analyser channels appear** (both files agree):

* ``measurement.mf4``: a separate channel group ``analyzer 1 Hz`` with its own master
  channel (the analyser time stamps), next to the ``logger <rate> Hz`` group;
* ``measurement.csv``: one table, first column ``time_s``, the logger channels, then the
  analyser channels merged by time stamp: each row holds the *last analyser reading at or
  before* ``time_s`` and is empty before the first reading.

CSV numbers are written with ``repr`` (shortest exact round trip), so the CSV holds the
same float64 values as the MDF4; a missing value (NaN) is an empty cell.

Robustness: the CSV is appended and flushed at least every 0.1 s of wall time and on
close. The MDF4 is kept in memory and written to ``<name>.tmp`` then ``os.replace``-d
onto the final name at every checkpoint (default every 10 s of wall time) and on close,
so a reader never sees a half-written measurement.mf4. An ``OSError`` (e.g. a full disk)
propagates to the :class:`~bench.daq.logger.DaqLogger`, which records it; what was
written before stays readable (the last complete MDF4 checkpoint, the CSV rows flushed).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Protocol, Sequence

import numpy as np

from bench.config import ConfigError


@dataclass(frozen=True)
class Channel:
    name: str
    unit: str
    description: str


@dataclass(frozen=True)
class Layout:
    logger: tuple[Channel, ...]
    analyzer: tuple[Channel, ...]
    rate_Hz: float
    analyzer_rate_Hz: float
    start_time_utc: datetime
    comment: str = ""


class Writer(Protocol):
    path: Path

    def open(self, layout: Layout) -> None: ...

    def write_logger(self, t_s: float, row: Sequence[float]) -> None: ...

    def write_analyzer(self, t_s: float, row: Sequence[float]) -> None: ...

    def close(self, outcome: str) -> None: ...


def _cell(v: float) -> str:
    return "" if math.isnan(v) else repr(float(v))


class CsvWriter:
    """measurement.csv: ``time_s``, logger channels, analyser channels (last reading)."""

    FLUSH_EVERY_S = 0.1

    def __init__(self, path: Path):
        self.path = Path(path)
        self._fh = None
        self._last: list[str] = []
        self._flushed = 0.0

    def open(self, layout: Layout) -> None:
        self._fh = open(self.path, "w", encoding="utf-8", newline="")
        names = ["time_s"] + [c.name for c in layout.logger] + [c.name for c in layout.analyzer]
        self._last = [""] * len(layout.analyzer)
        self._fh.write(",".join(names) + "\n")
        self._fh.flush()
        self._flushed = time.monotonic()

    def write_analyzer(self, t_s: float, row: Sequence[float]) -> None:
        self._last = [_cell(v) for v in row]

    def write_logger(self, t_s: float, row: Sequence[float]) -> None:
        assert self._fh is not None
        f = float
        cells = [repr(f(v)) if v == v else "" for v in row]  # == map(_cell, row): NaN -> empty cell
        self._fh.write(",".join([repr(f(t_s)), *cells, *self._last]) + "\n")
        now = time.monotonic()
        if now - self._flushed >= self.FLUSH_EVERY_S:
            self._fh.flush()
            self._flushed = now

    def close(self, outcome: str) -> None:
        if self._fh is None:
            return
        fh, self._fh = self._fh, None
        try:
            fh.flush()
        finally:
            try:
                fh.close()
            except OSError:
                pass


class _Columns:
    """A growing float64 table (time + channels) without per-sample Python objects."""

    def __init__(self, width: int):
        self.data = np.empty((1024, width + 1))
        self.n = 0

    def append(self, t_s: float, row: Sequence[float]) -> None:
        if self.n == len(self.data):
            self.data = np.concatenate([self.data, np.empty_like(self.data)])
        self.data[self.n, 0] = t_s
        self.data[self.n, 1:] = row
        self.n += 1

    def view(self) -> np.ndarray:
        return self.data[: self.n]


class Mdf4Writer:
    """measurement.mf4 through asammdf: a logger group and a 1 Hz analyser group.

    Channel names are the signal names, units and comments (descriptions) from
    ``bench.signals``. The file header start time and the file-history time are the run's
    start time, so the same run gives byte-identical files.
    """

    def __init__(self, path: Path, checkpoint_s: float = 10.0):
        self.path = Path(path)
        self.tmp_path = self.path.with_name(self.path.name + ".tmp")
        self.checkpoint_s = checkpoint_s
        self._layout: Layout | None = None
        self._log: _Columns | None = None
        self._ana: _Columns | None = None
        self._saved = 0.0
        self.errors: list[str] = []  # failed checkpoints (kept in memory, retried)

    def open(self, layout: Layout) -> None:
        self._layout = layout
        self._log = _Columns(len(layout.logger))
        self._ana = _Columns(len(layout.analyzer))
        self._saved = time.monotonic()
        self.save("running")

    def write_analyzer(self, t_s: float, row: Sequence[float]) -> None:
        assert self._ana is not None
        self._ana.append(t_s, row)

    def write_logger(self, t_s: float, row: Sequence[float]) -> None:
        assert self._log is not None
        self._log.append(t_s, row)
        if self.checkpoint_s > 0 and time.monotonic() - self._saved >= self.checkpoint_s:
            try:
                self.save("running")
            except OSError as e:  # full disk: the previous checkpoint stays; retry later
                self.errors.append(f"checkpoint: {type(e).__name__}: {e}")

    def close(self, outcome: str) -> None:
        if self._layout is not None:
            self.save(outcome)
            self._layout = None

    def save(self, outcome: str) -> None:
        """Write everything so far to ``<name>.tmp`` and atomically replace the file."""
        from asammdf import MDF, Signal
        from asammdf.blocks.v4_blocks import FileHistory

        from .run_folder import bench_version

        lay = self._layout
        assert lay is not None and self._log is not None and self._ana is not None
        self._saved = time.monotonic()
        mdf = MDF(version="4.10")
        start = lay.start_time_utc
        mdf.header.start_time = start
        mdf.header.comment = f"bench measurement; outcome: {outcome}. {lay.comment}".strip()
        fh = FileHistory()
        fh.time_stamp = start
        fh.comment = (
            "<FHcomment><TX>written by bench (outcome: " + outcome + ")</TX>"
            f"<tool_id>bench</tool_id><tool_vendor>bench</tool_vendor>"
            f"<tool_version>{bench_version()}</tool_version></FHcomment>"
        )
        mdf.file_history.append(fh)
        for title, chans, cols in (
            (f"logger {lay.rate_Hz:g} Hz", lay.logger, self._log),
            (f"analyzer {lay.analyzer_rate_Hz:g} Hz", lay.analyzer, self._ana),
        ):
            if not chans:
                continue
            d = cols.view()
            t = np.ascontiguousarray(d[:, 0])
            sigs = [
                Signal(np.ascontiguousarray(d[:, i + 1]), t, name=c.name, unit=c.unit, comment=c.description)
                for i, c in enumerate(chans)
            ]
            mdf.append(sigs, acq_name=title, comment=title, common_timebase=True)
        try:
            with open(self.tmp_path, "wb+") as fh_out:  # file object: asammdf keeps our name
                mdf.save(fh_out, add_history_block=False)
                fh_out.flush()
                os.fsync(fh_out.fileno())
            os.replace(self.tmp_path, self.path)
        except BaseException:
            try:
                os.unlink(self.tmp_path)
            except OSError:
                pass
            raise
        finally:
            mdf.close()


WRITERS = {".csv": CsvWriter, ".mf4": Mdf4Writer}


def writer_for(path: Path | str) -> Writer:
    """The writer for a file name by its suffix: ``.csv`` -> CsvWriter, ``.mf4`` -> Mdf4Writer."""
    path = Path(path)
    cls = WRITERS.get(path.suffix.lower())
    if cls is None:
        raise ConfigError(
            f"measurement file {str(path)!r}: unknown suffix {path.suffix!r}; allowed: {', '.join(WRITERS)}"
        )
    return cls(path)


def utc(dt: datetime | str | None) -> datetime:
    """A timezone-aware UTC datetime from a datetime or an ISO string (``...Z`` allowed)."""
    if dt is None:
        return datetime.now(timezone.utc)
    if isinstance(dt, str):
        dt = datetime.fromisoformat(dt.replace("Z", "+00:00"))
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=timezone.utc)
    return dt.astimezone(timezone.utc)
