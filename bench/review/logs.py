"""Loading logs into one common shape: :class:`Log` = a time base + named channel arrays.

Sources:

* a run folder (``measurement.csv``, else ``measurement.mf4``) with bench signal names;
* an MDF4 file (asammdf): the longest channel group is the time base, channels of other
  groups (e.g. the 1 Hz analyser) are held at their last reading at or before each time
  stamp and NaN before their first one (the same rule as the run folder's CSV twin);
* a bench CSV (first column ``time_s``);
* a foreign CSV (or an MDF4 with foreign names) through a column map
  (:mod:`bench.review.column_map`, docs/column_map.md); with no ``--map``, the shipped map
  whose time column and channels the CSV's header names;
* an ECU or logger's own format, chosen by content (:mod:`bench.review.formats`: Haltech,
  ECUMaster, RomRaider, MegaLogViewer MLG/MSL, Link, Emerald, parquet, and CAN bus logs --
  BLF, ASC, MDF4 bus logging -- decoded with a DBC), through its family's shipped column map
  (docs/log-formats.md).

CSV files are parsed by pandas' C reader (``pandas.read_csv``); comment lines, the header row,
a units row and ragged rows are handled as the column map says.

Channel names are bench signal names; units are the bench units (``bench.signals``).
Missing cells are NaN. Nothing is zero-filled: a channel a log lacks is absent.

What a log cannot mean is left out and counted (``Log.rejected``, printed by ``bench review``,
``compare`` and ``validate``):

* rows whose time stamp is not a number, is the logger's invalid-value code, or lies beyond
  +-1e12 s; rows that repeat the previous row's time stamp (the first row of a stamp is kept);
* values that are text, infinite, one of the logger's invalid-value codes (the map's
  ``invalid_values``, e.g. -2147483637), or outside the channel's valid range (the map's
  ``valid_min``/``valid_max``, by default the signal catalogue's range, ``bench.signals``).

A log that has nothing left (an empty or header-only file, every time stamp unusable, one
constant time stamp), time that goes backwards, a binary file or text that is not in the
declared encoding is a :class:`~bench.config.ConfigError` naming the file.
"""

from __future__ import annotations

import codecs
import csv
import difflib
import io
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench.config import ConfigError
from bench.daq.run_folder import run_status
from bench.review import column_map as cm
from bench.review import formats
from bench.signals import BY_NAME

#: key of the time base in :attr:`Log.rejected`
TIME = "time"
#: time stamps beyond this (in s, after the map's conversion) are not a clock (e.g. a +-1e308 fill value)
MAX_ABS_TIME_S = 1e12
#: a time column that repeats its value in more than this share of rows is probably a coarse clock
COARSE_CLOCK_SHARE = 0.1

TEXT = "that are text, not numbers"
INFINITE = "that are infinite"
REPEATED_TIME = "with a repeated time stamp (the first row of each stamp is kept)"


@dataclass
class Log:
    name: str
    time_s: np.ndarray
    channels: dict[str, np.ndarray]
    units: dict[str, str] = field(default_factory=dict)
    source: str = ""
    #: what the loader left out: ``TIME`` (rows) or a channel name (values) -> reason -> count
    rejected: dict[str, dict[str, int]] = field(default_factory=dict)
    #: remarks on the log for the reader (e.g. a coarse clock)
    notes: list[str] = field(default_factory=list)
    #: the file's format (a native reader's name, e.g. "Link LLG"; "" for bench files and mapped CSV)
    format: str = ""
    #: what the file says about itself (ECU, software, date, ...), and the column map used
    metadata: dict[str, str] = field(default_factory=dict)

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


@dataclass
class Table:
    """Every column of a file as float arrays; ``text[name]``: where a cell held text, not a number."""

    columns: dict[str, np.ndarray]
    text: dict[str, np.ndarray] = field(default_factory=dict)
    example: dict[str, str] = field(default_factory=dict)  # the first text cell of each column with text
    notes: list[str] = field(default_factory=list)  # what the reader left out (a last row cut off)

    def __len__(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0


# the largest text log read (its bytes are held while it is parsed): a bigger one is refused before
# it is read, with a message; a binary file is found from its head before the rest is read
MAX_TEXT_LOG_BYTES = 4 << 30
HEAD_BYTES = 1 << 16
BIG_LOG_BYTES = 64 << 20  # above this, a binary head is refused before the whole file is read


def _read_bytes(path: Path) -> bytes:
    try:
        size = path.stat().st_size
        if not path.is_dir() and size > BIG_LOG_BYTES:  # (a small file: the text checks below say it all)
            with open(path, "rb") as fh:
                head = fh.read(HEAD_BYTES)
            nul = head.find(b"\x00")
            if nul >= 0 and not head.startswith((b"\xff\xfe", b"\xfe\xff")):
                what = " (it starts like an MDF file: name it .mf4)" if head[:3] == b"MDF" else ""
                raise ConfigError(f"{path}: not a text file: binary data (a NUL byte at offset {nul}){what}; "
                                  "bench reads delimited text logs (CSV), MDF4 files and the ECU formats of "
                                  "docs/log-formats.md")
            if size > MAX_TEXT_LOG_BYTES:
                raise ConfigError(f"{path}: {size / 2**30:.1f} GiB of text; bench reads text logs up to "
                                  f"{MAX_TEXT_LOG_BYTES >> 30} GiB (split the log, or convert it to MDF4 or parquet)")
        return path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a log file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None


#: bytes decoded at a time to check a log's encoding
CHECK_SLICE = 1 << 24
#: rows parsed at a time: a longer log is read in chunks of this many rows, each turned into its
#: float columns before the next is parsed (so pandas' frame of the whole file is never held)
CSV_CHUNK_ROWS = 250_000


def _blank(data: bytes | memoryview) -> bool:
    """Nothing but white space (checked without copying the bytes, as ``strip`` would)."""
    return not len(data) or (data if isinstance(data, bytes) else bytes(data)).isspace()


def _check_text(path: Path, data: bytes, encoding: str) -> str:
    """The file's text where it is UTF-16/32 ("" for another encoding, checked slice by slice);
    errors for an empty, binary or wrongly encoded file."""
    if _blank(data):
        raise ConfigError(f"{path}: empty file ({len(data)} bytes); a log needs a header row and data rows")
    wide = codecs_name(encoding).startswith(("utf-16", "utf-32"))
    if not wide:
        if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
            raise ConfigError(f"{path}: UTF-16 text; say so in a column map: [file] encoding = \"utf-16\"")
        nul = data.find(b"\x00", 0, 1 << 16)
        if nul >= 0:
            what = " (it starts like an MDF file: name it .mf4)" if data[:3] == b"MDF" else ""
            raise ConfigError(f"{path}: not a text file: binary data (a NUL byte at offset {nul}){what}; "
                              "bench reads delimited text logs (CSV) and MDF4 files (.mf4)")
    elif data[:2] not in (b"\xff\xfe", b"\xfe\xff") and b"\x00" not in data[:1 << 16]:
        # ASCII text in UTF-16/32 has a NUL in every character; none in 64 KB: the file is not wide
        raise ConfigError(f"{path}: the column map says [file] encoding = {encoding!r}, but the file has no byte-order "
                          "mark and no NUL byte in its first 64 KB: it is not UTF-16/32 text (probably UTF-8 or a "
                          "one-byte encoding such as cp1252; set [file] encoding to that)")
    enc = "utf-8-sig" if codecs_name(encoding) == "utf-8" else encoding
    try:
        if wide:
            return data.decode(enc)
        # checked slice by slice (an incremental decoder: a character across a slice's end is whole),
        # so a large log is not held twice; the text itself is not needed of a one-byte-wide encoding
        try:
            dec, view = codecs.getincrementaldecoder(enc)(), memoryview(data)
            for at in range(0, len(data), CHECK_SLICE):
                dec.decode(view[at:at + CHECK_SLICE], final=at + CHECK_SLICE >= len(data))
        except UnicodeDecodeError:
            data.decode(enc)  # the same error, its offset in the whole file
        return ""
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise ConfigError(
            f"{path}: not {encoding} text: byte {data[exc.start:exc.start + 1]!r} at offset {exc.start} (line {line}); "
            "if the logger writes another encoding, name it in a column map: [file] encoding = \"cp1252\" "
            "(or \"latin-1\"; docs/column_map.md)") from None


def codecs_name(encoding: str) -> str:
    import codecs

    try:
        return codecs.lookup(encoding).name
    except LookupError:
        return encoding.lower()


def _split_fields(line: str, opts: cm.FileOptions) -> list[str]:
    if opts.delimiter == "whitespace":
        return line.split()
    try:
        return next(csv.reader([line], delimiter=opts.delimiter), [])
    except csv.Error as exc:  # (e.g. a field over csv's 128 KiB limit: no log's column name or cell)
        raise ConfigError(f"a line is not a row of delimited text ({exc}; the line starts {line[:40]!r})") from None


def _unique(names: list[str]) -> list[str]:
    seen: dict[str, int] = {}
    out = []
    for h in names:
        k = seen.get(h, 0) + 1
        seen[h] = k
        out.append(h if k == 1 else f"{h} ({k})")
    return out


class _ViewReader(io.RawIOBase):
    """A file object over a part of a file's bytes (pandas reads it without a copy being made)."""

    def __init__(self, view: memoryview):
        self.view, self.pos = view, 0

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:
        n = min(len(b), len(self.view) - self.pos)
        b[:n] = self.view[self.pos:self.pos + n]
        self.pos += n
        return n


def _float_columns(df, header: list[str]) -> tuple[dict, dict, dict, np.ndarray]:
    """One chunk of rows as float columns: (columns, where text stood, an example of that text,
    rows with every cell empty)."""
    import pandas as pd  # noqa: PLC0415 - see read_csv_table

    cols: dict[str, np.ndarray] = {}
    texts: dict[str, np.ndarray] = {}
    examples: dict[str, str] = {}
    empty = np.ones(len(df), bool)
    for i, h in enumerate(header):
        if i not in df.columns:
            continue
        s = df[i]
        if s.dtype.kind in "fiub":
            v = s.to_numpy(dtype=float, copy=True)
        else:  # text in the column: numbers where they parse, NaN elsewhere; blank cells are empty
            num = pd.to_numeric(s, errors="coerce")
            v = num.to_numpy(dtype=float, copy=True)
            was_text = (s.notna() & num.isna()).to_numpy(dtype=bool, copy=True)
            if was_text.any():
                blank = s[was_text].astype(str).str.strip().eq("").to_numpy()
                was_text[np.flatnonzero(was_text)[blank]] = False
            if was_text.any():
                texts[h] = was_text
                examples[h] = str(s[was_text].iloc[0])[:40]
            empty &= ~was_text
        empty &= np.isnan(v)
        cols[h] = v
    return cols, texts, examples, empty


def read_csv_table(path: Path, opts: cm.FileOptions = cm.FileOptions(), rows_end_lines: bool = False,
                   columns: set[str] | None = None) -> Table:
    """:func:`_read_csv_table`, with every error naming the file."""
    try:
        return _read_csv_table(path, opts, rows_end_lines, columns)
    except ConfigError as exc:
        if str(exc).startswith(str(path)):
            raise
        raise ConfigError(f"{path}: {exc}") from None


def _read_csv_table(path: Path, opts: cm.FileOptions, rows_end_lines: bool, columns: set[str] | None) -> Table:
    """Every column of a delimited text file as float arrays (empty and text cells -> NaN;
    where text stood is kept in ``Table.text``). Rows with every cell empty are dropped.
    A last line without its line end that has fewer cells than the header -- or any, with
    ``rows_end_lines`` (a file whose writer ends every row with one: a bench run's) -- was cut off
    while it was written (SPEC 8): it is left out and ``Table.notes`` says so.

    The rows are parsed by ``pandas.read_csv`` (C engine) from the file's bytes; comment lines,
    the header row and the rows after it (``skip_rows_after_header``) are taken off first.
    ``columns``: parse only these (a column map's; the others are not held in memory)."""
    import warnings

    import pandas as pd

    path = Path(path)
    data = _read_bytes(path)
    text = _check_text(path, data, opts.encoding)
    enc = codecs_name(opts.encoding)
    if data.startswith(b"\xef\xbb\xbf") and enc == "utf-8":
        data = data[3:]
    if enc.startswith(("utf-16", "utf-32")):  # not ASCII-compatible: work on its UTF-8 twin
        data, enc = text.encode("utf-8"), "utf-8"
    del text
    if b"\r" in data and b"\n" not in data:  # classic Mac line ends
        data = data.replace(b"\r", b"\n")
    cb = opts.comment.encode(enc) if opts.comment else b""
    if cb and cb in data:
        lines = data.split(b"\n")
        kept = [ln for ln in lines if not ln.lstrip().startswith(cb)]
        if len(kept) < len(lines):
            data = b"\n".join(kept)
        del lines, kept
    if _blank(data):
        raise ConfigError(f"{path}: no header row {opts.header_row}: the file holds only comment lines "
                          f"(starting with {opts.comment!r})")
    n_head = opts.header_row + 1 + opts.skip_rows_after_header
    head, off = [], 0
    for _ in range(n_head):  # the header lines; the body stays where it is in ``data`` (not copied)
        j = data.find(b"\n", off)
        head.append(data[off:j if j >= 0 else len(data)].decode(enc, errors="replace").rstrip("\r"))
        off = j + 1 if j >= 0 else len(data)
        if j < 0:
            break
    body = memoryview(data)[off:]
    c = opts.comment
    if len(head) <= opts.header_row:
        raise ConfigError(f"{path}: no header row {opts.header_row} (the file has {len(head)} lines that are not "
                          f"comments{' (' + repr(c) + ')' if c else ''})")
    header = _unique([h.strip() for h in _split_fields(head[opts.header_row], opts)])
    if not any(header):
        raise ConfigError(f"{path}: header row {opts.header_row} names no columns")
    ncol = len(header)
    header_only = ConfigError(f"{path}: header only: {ncol} columns ({', '.join(header[:8])}"
                              f"{', ...' if ncol > 8 else ''}) but no data rows")
    first = next((ln for ln in bytes(body[:1 << 16]).split(b"\n") if ln.strip()), None)
    if first is None and _blank(body[1 << 16:]):
        raise header_only
    if first is not None:
        nfirst = len(_split_fields(first.decode(enc, errors="replace").rstrip("\r"), opts))
        if ncol < 2 and nfirst > 1:
            raise ConfigError(f"{path}: header has one column {header!r} but rows have {nfirst}; wrong delimiter?")
    notes: list[str] = []
    if len(body) and body[-1:] != b"\n":
        nl = data.rfind(b"\n", off)
        cut = nl + 1 - off if nl >= 0 else 0
        last = bytes(body[cut:]).decode(enc, errors="replace").rstrip("\r")
        if last.strip() and (rows_end_lines or len(_split_fields(last, opts)) < ncol):
            notes.append(f"its last row was cut off while it was written ({len(_split_fields(last, opts))} of {ncol} "
                         "cells, no line end): left out, the complete rows before it are read")
            body = body[:cut]
    use = [i for i, h in enumerate(header) if columns is None or h in columns] or list(range(ncol))
    parts: list[tuple[dict, dict, dict, np.ndarray]] = []
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", pd.errors.DtypeWarning)  # mixed columns are coerced below
            reader = pd.read_csv(io.BufferedReader(_ViewReader(body)),
                                 sep=r"\s+" if opts.delimiter == "whitespace" else opts.delimiter,
                                 header=None, names=list(range(ncol)), usecols=use, index_col=False,
                                 decimal=opts.decimal, encoding=enc, skip_blank_lines=True, engine="c",
                                 chunksize=CSV_CHUNK_ROWS)
            with reader:
                parts = [_float_columns(df, header) for df in reader]
    except pd.errors.ParserError as exc:
        raise ConfigError(f"{path}: cannot split the rows into columns: {exc}") from None
    except pd.errors.EmptyDataError:
        raise header_only from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not {opts.encoding} text: {exc}") from None
    del body, data
    if not parts:
        raise header_only
    if len(parts) == 1:
        cols, texts, examples, empty = parts[0]
    else:  # the chunks joined: a column with text in some of them has False in the others
        names = list(parts[0][0])
        lens = [len(p[3]) for p in parts]
        cols = {h: np.concatenate([p[0][h] for p in parts]) for h in names}
        texts = {h: np.concatenate([p[1].get(h, np.zeros(n, bool)) for p, n in zip(parts, lens, strict=True)])
                 for h in names if any(h in p[1] for p in parts)}
        examples = {h: next(p[2][h] for p in parts if h in p[2]) for h in texts}
        empty = np.concatenate([p[3] for p in parts])
    del parts
    if empty.all():
        raise header_only
    if empty.any():
        cols = {h: v[~empty] for h, v in cols.items()}
        texts = {h: m[~empty] for h, m in texts.items()}
    return Table(cols, texts, examples, notes)


def _is_mdf(path: Path) -> bool:
    """An MDF file by its name (.mf4, .mdf) or by its identification block; a ``.dat`` (a name many
    loggers give text logs too) only by its content."""
    if path.suffix.lower() in (".mf4", ".mdf"):
        return True
    try:
        with open(path, "rb") as fh:
            return fh.read(8) == b"MDF     "
    except OSError:
        return False


def mdf_damage(mdf, path: Path | str) -> list[str]:
    """What of an open MDF4 file (asammdf ``MDF``) could not be read: one note per channel group
    that holds fewer records than its header counts (``cycles_nr``). asammdf stops reading a data
    block at the first record it cannot parse (garbage in the file, a record id it does not
    know), so the rest of the group is silently missing; the note names the file, the group, how
    many records and how many seconds were readable. (A file a killed run left is whole up to its
    last flush: the bench's writer counts records only after writing them.)"""
    notes = []
    for gi, grp in enumerate(mdf.groups):
        declared = int(getattr(grp.channel_group, "cycles_nr", 0) or 0)
        if declared <= 0:
            continue
        try:
            t = np.asarray(mdf.get_master(gi), dtype=float)
        except Exception as e:  # noqa: BLE001 - asammdf raises many kinds for a damaged block
            notes.append(f"{path}: damaged MDF4 data: channel group {gi} ({grp.channel_group.acq_name or 'unnamed'}) "
                         f"cannot be read ({type(e).__name__}: {e}); its {declared} records are missing")
            continue
        if len(t) >= declared:
            continue
        name = grp.channel_group.acq_name or grp.channel_group.comment or "unnamed"
        span = f", {t[-1] - t[0]:.2f} s (from {t[0]:.6g} s to {t[-1]:.6g} s)" if len(t) > 1 else ""
        est = (f"; evenly sampled, the whole group would span about {(t[-1] - t[0]) * (declared - 1) / (len(t) - 1):.2f} "
               "s (an estimate)" if len(t) > 1 else "")
        notes.append(f"{path}: damaged MDF4 data: channel group {gi} ({name}) holds {declared} records by its "
                     f"header but only the first {len(t)} could be read{span}{est}; the rest of its data block is "
                     "unreadable (garbage in the file?), so this log is incomplete")
    return notes


def read_mdf_table(path: Path) -> Table:
    """Every numeric channel of an MDF4 file on the time base of its longest group (``time_s`` key)."""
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
        notes = mdf_damage(mdf, path)  # (review and validate print a log's notes)
        _, _, t = max(groups, key=lambda g: len(g[2]))
        t = np.asarray(t, dtype=float)
        out: dict[str, np.ndarray] = {"time_s": t}
        for gi, names, tg in groups:
            tg = np.asarray(tg, dtype=float)
            for n in names:
                try:
                    sig = mdf.get(n, group=gi)
                    if sig.samples.dtype.kind in "SUO":  # a value-to-text channel (an enum, a flag): its numbers
                        sig = mdf.get(n, group=gi, raw=True)
                    v = np.asarray(sig.samples, dtype=float)
                except (TypeError, ValueError):  # text, byte arrays, structures: not a signal
                    continue
                if v.ndim != 1:
                    continue
                if n == "time_s":  # a data channel of that name is not the time base: the master is
                    n = "time_s (channel)"
                if len(tg) == len(t) and np.array_equal(tg, t):
                    out[n] = v
                else:  # hold the last reading at or before t; NaN before the first
                    idx = np.searchsorted(tg, t, side="right") - 1
                    out[n] = np.where(idx >= 0, v[np.clip(idx, 0, None)], np.nan) if len(v) else np.full(len(t), np.nan)
        if not len(t):
            raise ConfigError(f"{path}: MDF file holds no samples (channels: {', '.join(list(out)[1:9])})")
        return Table(out, notes=notes)
    finally:
        mdf.close()


# ---------------------------------------------------------------- tables -> Log


def _missing_column(path: Path, m: cm.ColumnMap, key: str, column: str, table: Table) -> ConfigError:
    cols = list(table.columns)
    near = difflib.get_close_matches(column, cols, n=3, cutoff=0.5)
    return ConfigError(
        f"{path}: column {column!r} (map {m.source}, {key}) is not in the log"
        + (f"; did you mean {', '.join(repr(n) for n in near)}?" if near else "")
        + f"; columns in the log: {', '.join(cols)}"
    )


def code_text(c: float) -> str:
    """An invalid-value code as the logger writes it (-2147483637, not -2.14748e+09)."""
    return str(int(c)) if float(c).is_integer() and abs(c) < 1e18 else repr(float(c))


def _count(out: dict[str, int], why: str, mask: np.ndarray) -> None:
    n = int(np.count_nonzero(mask))
    if n:
        out[why] = out.get(why, 0) + n


def screen_time(path: Path, t: np.ndarray, raw: np.ndarray, codes: tuple[float, ...], column: str,
                text: np.ndarray | None = None, example: str | None = None,
                ) -> tuple[np.ndarray, np.ndarray, dict[str, int], list[str]]:
    """(time stamps kept, row mask into ``t``, rows left out by reason, notes). Errors for what
    leaves no time base: nothing usable, one constant stamp, time going backwards."""
    why: dict[str, int] = {}
    bad = np.zeros(t.shape, bool)
    for c in codes:
        m = raw == c
        _count(why, f"with the logger's invalid-value code {code_text(c)} as time", m)
        bad |= m
    if text is not None:
        _count(why, "whose time is text, not a number", text & ~bad)
        bad |= text
    nan = ~np.isfinite(t) & ~bad
    _count(why, "with an empty or non-numeric time", nan)
    with np.errstate(invalid="ignore"):
        far = np.isfinite(t) & (np.abs(t) > MAX_ABS_TIME_S) & ~bad
    _count(why, f"with a time beyond +-{MAX_ABS_TIME_S:g} s", far)
    keep = ~(bad | nan | far)
    what = f"time column {column!r}" if column else "the time base"
    if not keep.any():
        raise ConfigError(f"{path}: no row has a usable time stamp ({len(t)} rows: "
                          + ", ".join(f"{n} {w}" for w, n in why.items()) + f"); {what} holds no clock"
                          + (f" (e.g. {example!r}; bench reads time as a number in s, ms, us or min, "
                             "or a fixed rate: [time] rate_Hz)" if example else ""))
    rows = np.flatnonzero(keep)
    tk = t[keep]
    d = np.diff(tk)
    if np.any(d < 0):
        i = int(np.argmax(d < 0)) + 1
        raise ConfigError(f"{path}: time goes backwards at data row {rows[i] + 1} ({tk[i - 1]:.6g} -> {tk[i]:.6g} s) "
                          f"in {what}; bench reads logs in time order (a logger restart? split the file there)")
    rep = np.r_[False, d == 0]
    notes: list[str] = []
    if rep.any():
        _count(why, REPEATED_TIME, rep)
        if (~rep).sum() < 2:
            raise ConfigError(f"{path}: {what} is constant ({tk[0]:.6g} s in all {len(tk)} usable rows): no time "
                              "base; give a column that advances, or (a column map) [time] rate_Hz = ... for a fixed rate")
        if rep.mean() > COARSE_CLOCK_SHARE:
            notes.append(f"{what} repeats its value in {int(rep.sum())} of {len(tk)} rows: a coarse clock? "
                         "a finer time column (or [time] rate_Hz) keeps those rows")
        keep[rows[rep]] = False
        tk = tk[~rep]
    if len(tk) < 2:
        raise ConfigError(f"{path}: one usable data row (t = {tk[0]:.6g} s); a log needs at least two time stamps")
    return tk, keep, why, notes


def screen_values(v: np.ndarray, raw: np.ndarray, codes: tuple[float, ...], lo: float | None, hi: float | None,
                  unit: str, text: np.ndarray | None = None) -> tuple[np.ndarray, dict[str, int]]:
    """``v`` with what cannot be a reading set to NaN, and the counts by reason."""
    why: dict[str, int] = {}
    bad = np.zeros(v.shape, bool)
    if text is not None:
        _count(why, TEXT, text)
        bad |= text
    for c in codes:
        m = (raw == c) & ~bad
        _count(why, f"equal to the logger's invalid-value code {code_text(c)}", m)
        bad |= m
    inf = np.isinf(v) & ~bad
    _count(why, INFINITE, inf)
    bad |= inf
    if lo is not None or hi is not None:
        lo = -np.inf if lo is None else lo
        hi = np.inf if hi is None else hi
        with np.errstate(invalid="ignore"):
            out = np.isfinite(v) & ~bad & ((v < lo) | (v > hi))
        _count(why, f"outside the valid range {lo:g} .. {hi:g}" + (f" {unit}" if unit and unit != "-" else ""), out)
        bad |= out
    return (np.where(bad, np.nan, v) if bad.any() else v), why


def apply_map(table: Table, m: cm.ColumnMap, path: Path, name: str, master: bool = False) -> Log:
    """``master``: the table's ``time_s`` is the file's own time base (MDF4); [time] is not used."""
    n = len(table)
    tm = m.time
    codes = tuple(m.file.invalid_values)
    t_text = None
    if master:
        t = table.columns["time_s"].copy()
        t_raw = t
    elif tm.column:
        if tm.column not in table.columns:
            raise _missing_column(path, m, "time.column", tm.column, table)
        t_raw = table.columns[tm.column]
        t_text = table.text.get(tm.column)
        t = (t_raw * tm.scale + tm.offset) * cm.UNIT_FACTORS[(tm.unit, "s")]
    elif tm.rate_Hz > 0:
        t = np.arange(n) / tm.rate_Hz
        t_raw = t
    else:
        raise ConfigError(f"{m.source}: [time]: give either column (a time column) or rate_Hz (> 0): a text log "
                          f"({path.name}) has no time base of its own (an MDF4 log's master channel needs no [time])")
    if tm.zero and not master:
        fin = np.flatnonzero(np.isfinite(t) & ~np.isin(t_raw, codes))
        if fin.size:
            t = t - t[fin[0]]
    for sig, ch in m.channels.items():
        if ch.column not in table.columns:
            raise _missing_column(path, m, f"channels.{sig}.column", ch.column, table)
    t, keep, t_why, notes = screen_time(path, t, t_raw, codes, "" if master else tm.column, t_text,
                                        table.example.get(tm.column))
    rejected: dict[str, dict[str, int]] = {TIME: t_why} if t_why else {}
    chans: dict[str, np.ndarray] = {}
    for sig, ch in m.channels.items():
        raw = table.columns[ch.column][keep]
        txt = table.text.get(ch.column)
        v = (raw * ch.scale + ch.offset) * m.factor(sig)
        lo, hi = ch.valid_range(sig)
        chans[sig], why = screen_values(v, raw, codes + tuple(ch.invalid_values), lo, hi, BY_NAME[sig].unit,
                                        None if txt is None else txt[keep])
        if why:
            rejected[sig] = why
    return Log(name, t, chans, {s: BY_NAME[s].unit for s in chans}, source=str(path), rejected=rejected,
               notes=table.notes + notes)


def _bench_table_to_log(table: Table, path: Path, name: str, option: str = "--map") -> Log:
    if "time_s" not in table.columns:
        raise ConfigError(f"{path}: no 'time_s' column, so not a bench measurement; columns: "
                          f"{', '.join(table.columns)}; give a column map with {option} (shipped: "
                          f"{', '.join(cm.shipped_maps())})")
    t, keep, t_why, notes = screen_time(path, table.columns["time_s"], table.columns["time_s"], (), "time_s",
                                        table.text.get("time_s"), table.example.get("time_s"))
    rejected: dict[str, dict[str, int]] = {TIME: t_why} if t_why else {}
    chans: dict[str, np.ndarray] = {}
    for k, v in table.columns.items():
        if k == "time_s" or np.all(np.isnan(v)):
            continue
        v = v[keep]
        sig = BY_NAME.get(k)
        txt = table.text.get(k)
        chans[k], why = screen_values(v, v, (), sig.minimum if sig else None, sig.maximum if sig else None,
                                      sig.unit if sig else "", None if txt is None else txt[keep])
        if why:
            rejected[k] = why
    if not chans:
        raise ConfigError(f"{path}: no column besides time_s holds a number (columns: {', '.join(table.columns)})")
    return Log(name, t, chans, source=str(path), rejected=rejected, notes=table.notes + notes)


def load_log(path: str | Path, map_arg: str | Path | None = None, map_option: str = "--map",
             dbc: str | Path | None = None) -> Log:
    """A run folder, an MDF4 file, a CSV file (with a column map for foreign names; ``map_option``:
    the command-line option that gives it, as the errors name it) or a log in a format of
    :mod:`bench.review.formats` (``dbc``: the DBC of a CAN bus log)."""
    path = Path(path)
    status = None
    if path.is_dir():
        name = path.name
        if (path / "run.json").is_file():
            status = run_status(path)  # a run left "running" by a dead process is "killed"
        for fname in ("measurement.csv", "measurement.mf4"):
            if (path / fname).is_file():
                path = path / fname
                break
        else:
            raise ConfigError(f"{path}: a folder that is not a run folder (it has neither measurement.csv nor "
                              "measurement.mf4); give a run folder or a log file")
    else:
        name = path.stem
    if not path.is_file():
        raise ConfigError(f"{path}: file not found" if not path.exists() else f"{path}: not a regular file")
    reader = (formats.detect(path, bus=dbc is not None) or formats.by_suffix(path)) if status is None else None
    if reader is not None:
        return native_log(read_native(reader, path, dbc), path, name, map_arg, map_option)
    if dbc is not None:
        raise ConfigError(f"{path}: --dbc decodes CAN bus logs (BLF, ASC, MDF4 bus logging); this file is not one")
    if map_arg is None and status is None and not _is_mdf(path):
        map_arg = guess_csv_map(path)
    m = cm.load(map_arg, map_option) if map_arg is not None else None
    if _is_mdf(path):
        table = read_mdf_table(path)
        log = (apply_map(table, m, path, name, master=True) if m is not None
               else _bench_table_to_log(table, path, name, map_option))
    elif m is not None:
        used = {m.time.column} | {ch.column for ch in m.channels.values()}
        log = apply_map(read_csv_table(path, m.file, rows_end_lines=status is not None, columns=used), m, path, name)
    else:
        log = _bench_table_to_log(read_csv_table(path, rows_end_lines=status is not None), path, name, map_option)
    if m is not None:
        log.metadata["column map"] = m.name
    if status is not None and status[0] != "completed":
        log.notes.insert(0, f"the run did not complete: {status[0]}" + (f" ({status[1]})" if status[1] else "")
                         + "; the log ends where it stopped")
    return log


# ---------------------------------------------------------------- native formats and map choice


def read_native(reader: formats.Reader, path: Path, dbc: str | Path | None = None) -> formats.NativeTable:
    """The table of a native-format file (``dbc`` for bus logs)."""
    return reader.read(path, dbc=dbc) if "dbc" in reader.options else reader.read(path)


#: unit spellings of the logs' own metadata -> the column maps' units (bench.review.column_map)
UNIT_ALIASES = {
    "kpa": "kPa", "pa": "Pa", "hpa": "hPa", "mbar": "mbar", "bar": "bar", "psi": "psi",
    "rpm": "rpm", "ms": "ms", "msec": "ms", "us": "us", "µs": "us", "s": "s", "sec": "s",
    "%": "%", "deg": "deg", "degrees": "deg", "°": "deg", "k": "K", "lambda": "-", "λ": "-", "la": "-", "-": "-",
    "afr": "AFR", "g/s": "g/s", "kg/h": "kg/h", "nm": "Nm", "mg": "mg",
}


def file_unit(text: str) -> str | None:
    """A unit of a log's metadata as a column map writes it, or None when bench does not know it."""
    return UNIT_ALIASES.get(text.strip().lower())


def _fit_map(m: cm.ColumnMap, nt: formats.NativeTable, strict: bool) -> tuple[cm.ColumnMap, list[str]]:
    """The map restricted to the channels the file has (a family map; ``strict``: a user's map,
    every column must be there), each channel in the unit the file declares where bench can
    convert it (the file's metadata wins over the map's)."""
    from dataclasses import replace

    notes: list[str] = []
    chans: dict[str, cm.ChannelMap] = {}
    absent = []
    for sig, ch in m.channels.items():
        if ch.column not in nt.columns:
            if strict:
                chans[sig] = ch  # apply_map names the missing column
            else:
                absent.append(f"{sig} ({ch.column!r})")
            continue
        u = file_unit(nt.units.get(ch.column, "") or "")
        target = BY_NAME[sig].unit
        if u and u != ch.unit and u != cm.AFR and ch.unit != cm.AFR and ch.offset == 0 \
                and (u, target) in cm.UNIT_FACTORS:
            notes.append(f"{ch.column!r}: the file's unit {u} used (the map says {ch.unit})")
            ch = replace(ch, unit=u)
        chans[sig] = ch
    if absent:
        notes.append(f"map {m.name}: not in this log: {', '.join(absent)}")
    if not chans:
        raise ConfigError(f"{m.source}: none of the map's columns is in the log (map columns: "
                          f"{', '.join(c.column for c in m.channels.values())}; the log's: "
                          f"{', '.join(list(nt.columns)[:20])}); give a column map with --map")
    return replace(m, channels=chans), notes


#: DBC/parquet spellings of bench signals (dots as underscores, as bench.can.dbc writes them)
_UNDERSCORED = {s.replace(".", "_"): s for s in BY_NAME}


def native_log(nt: formats.NativeTable, path: Path, name: str, map_arg: str | Path | None = None,
               map_option: str = "--map") -> Log:
    """A native table as a :class:`Log`: through ``map_arg`` (strict), else the format family's
    shipped map (its channels the file lacks are left out and noted), else (bus logs, parquet)
    the channels whose names are bench signals (also spelt with underscores)."""
    cols = {"time_s": nt.time_s, **{k: v for k, v in nt.columns.items() if k != "time_s"}}
    map_name = map_arg if map_arg is not None else nt.family_map
    meta = {"format": nt.format, **nt.metadata}
    if map_name is None:
        renamed = {"time_s": nt.time_s}
        units = {}
        for k, v in nt.columns.items():
            b = k if k in BY_NAME else _UNDERSCORED.get(k, k)
            if b in renamed:
                continue
            renamed[b] = v
            units[b] = nt.units.get(k, "")
        log = _bench_table_to_log(Table(renamed, notes=list(nt.notes)), path, name, map_option)
        for k in log.channels:
            if k not in BY_NAME and units.get(k):
                log.units[k] = units[k]
    else:
        m = cm.load(map_arg, map_option) if map_arg is not None else cm.load(best_family_map(nt))
        m, notes = _fit_map(m, nt, strict=map_arg is not None)
        log = apply_map(Table(cols, notes=list(nt.notes) + notes), m, path, name, master=True)
        meta["column map"] = m.name
    log.format = nt.format
    log.metadata = meta
    return log


def best_family_map(nt: formats.NativeTable) -> str | None:
    """Of the format family's shipped maps, the one that finds the most of its columns in the table."""
    names = (nt.family_map,) if isinstance(nt.family_map, str) else (nt.family_map or ())
    if len(names) < 2:
        return names[0] if names else None
    return max(names, key=lambda n: sum(c.column in nt.columns for c in cm.load(n).channels.values()))


def default_map(path: str | Path, dbc: str | Path | None = None) -> str | None:
    """The column map ``load_log`` uses for ``path`` when no ``--map`` is given (None: a bench file,
    or a bus log/parquet whose names are bench signals)."""
    path = Path(path)
    if not path.is_file():
        return None
    reader = formats.detect(path, bus=dbc is not None)
    if reader is not None:
        if len(reader.maps) < 2:
            return reader.maps[0] if reader.maps else None
        return best_family_map(read_native(reader, path, dbc))
    return None if _is_mdf(path) else guess_csv_map(path)


def guess_csv_map(path: Path) -> str | None:
    """The shipped map whose time column and at least three channels the CSV's header row names
    (the one naming the most), or None (then the file must be a bench CSV)."""
    head = formats.read_head(path, 1 << 14)
    if b"\x00" in head:
        return None
    best, score = None, 2
    native = {n for r in formats.readers() for n in r.maps}
    for name in cm.shipped_maps():
        if name in native:
            continue
        try:
            m = cm.load(name)
        except ConfigError:
            continue
        if m.file.encoding.lower().replace("-", "") not in ("utf8", "ascii", "latin1", "cp1252"):
            continue
        lines = head.decode("latin-1").splitlines()
        lines = [ln for ln in lines if not (m.file.comment and ln.lstrip().startswith(m.file.comment))]
        if len(lines) <= m.file.header_row:
            continue
        header = {h.strip() for h in _split_fields(lines[m.file.header_row], m.file)}
        if m.time.column and m.time.column not in header:
            continue
        n = sum(ch.column in header for ch in m.channels.values())
        if n > score:
            best, score = name, n
    return best


def list_channels(path: str | Path, dbc: str | Path | None = None) -> tuple[str, list[tuple[str, str, int, float, float]]]:
    """(format, [(channel, unit, finite samples, min, max)]) of what the file holds, before any map."""
    path = Path(path)
    if path.is_dir():
        return "bench run folder", _list_log(load_log(path))
    reader = (formats.detect(path, bus=dbc is not None) or formats.by_suffix(path)) if path.is_file() else None
    if reader is None:
        if _is_mdf(path):
            t = read_mdf_table(path)
            return "MDF4", _list_table(t.columns, {}, skip="time_s")
        t = read_csv_table(path)
        return "CSV", _list_table(t.columns, {}, skip=None)
    nt = read_native(reader, path, dbc)
    return nt.format, _list_table(nt.columns, nt.units, skip=None)


def _list_table(cols: dict[str, np.ndarray], units: dict[str, str], skip: str | None) -> list:
    out = []
    for k, v in cols.items():
        if k == skip:
            continue
        fin = v[np.isfinite(v)]
        out.append((k, units.get(k, ""), int(fin.size), float(fin.min()) if fin.size else float("nan"),
                    float(fin.max()) if fin.size else float("nan")))
    return out


def _list_log(log: Log) -> list:
    return _list_table(log.channels, log.units, skip=None)
