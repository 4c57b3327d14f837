"""Native readers for the log formats of ECUs and loggers, chosen by the file's content.

Each format is one module with one :class:`Reader`: ``sniff(path, head) -> bool`` looks at the
file's first bytes (magic bytes, a preamble, a header row), ``read(path, **options) ->
NativeTable`` returns every channel the file holds with the names, units and scalings the file
itself declares, on one time base in seconds (``NativeTable.time_s``). Readers do no mapping
to bench signals: ``bench.review.logs`` applies the format family's shipped column map
(``NativeTable.family_map``; ``--map`` overrides).

Every problem is a :class:`~bench.config.ConfigError` that names the file, the format and the
cause (a wrong magic, a file cut off inside a record, a preamble without data rows, a channel
list that disagrees with the rows).

The formats and how each is detected: docs/log-formats.md.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench.config import ConfigError

#: bytes of the file's start given to each ``sniff``
HEAD_BYTES = 1 << 16


@dataclass
class NativeTable:
    """What a native reader found: channels (raw name -> float array on ``time_s``) and their units."""

    format: str
    time_s: np.ndarray
    columns: dict[str, np.ndarray]
    units: dict[str, str] = field(default_factory=dict)
    metadata: dict[str, str] = field(default_factory=dict)
    #: shipped column map(s) (bench/review/maps/NAME.toml) for the format's family (of several, the
    #: one that finds the most of its columns in the file), or None
    family_map: str | tuple[str, ...] | None = None
    notes: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.time_s)


@dataclass(frozen=True)
class Reader:
    name: str  # short format name, as errors and --list-channels print it
    description: str
    sniff: Callable[[Path, bytes], bool]
    read: Callable[..., NativeTable]
    #: options of ``read`` beside the path that the command line gives (e.g. "dbc")
    options: tuple[str, ...] = ()
    #: the shipped column maps written for this format's tables (not tried on plain CSV files)
    maps: tuple[str, ...] = ()


def fail(path: Path, fmt: str, cause: str) -> ConfigError:
    """The error of a reader: the file, the format, the cause."""
    return ConfigError(f"{path}: {fmt}: {cause}")


def read_head(path: Path, n: int = HEAD_BYTES) -> bytes:
    try:
        with open(path, "rb") as fh:
            return fh.read(n)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None


def read_all(path: Path) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None


def hold_last(t: np.ndarray, tc: np.ndarray, vc: np.ndarray) -> np.ndarray:
    """Values sampled at ``tc`` on the time base ``t``: the last reading at or before each stamp,
    NaN before the first (the rule of bench's MDF4 reader for groups of other rates)."""
    idx = np.searchsorted(tc, t, side="right") - 1
    if not len(vc):
        return np.full(len(t), np.nan)
    return np.where(idx >= 0, vc[np.clip(idx, 0, None)], np.nan)


def readers() -> list[Reader]:
    """Every native reader, in the order they are tried (binary magics before text preambles)."""
    from bench.review.formats import (  # noqa: PLC0415 - the readers import this module (NativeTable, Reader): on first use
        buslog,
        ecumaster,
        emerald,
        haltech,
        link,
        mlg,
        motec,
        msl,
        parquet,
        romraider,
        xrk,
    )

    return [mlg.READER, link.READER, xrk.READER, motec.READER, parquet.READER, buslog.BLF, buslog.ASC, buslog.MF4_BUS, emerald.READER,
            haltech.READER, msl.READER, ecumaster.READER, romraider.READER]


def by_name(name: str) -> Reader:
    for r in readers():
        if r.name == name:
            return r
    raise KeyError(name)


def detect(path: Path, bus: bool = False) -> Reader | None:
    """The reader whose ``sniff`` accepts the file's content, or None (a bench CSV, an MDF4, a
    CSV for a column map). ``bus``: a DBC was given, so an MDF4 file is read as a bus log."""
    path = Path(path)
    head = read_head(path)
    for r in readers():
        if r.name == "mf4-bus" and not bus:
            continue
        if r.sniff(path, head):
            return r
    return None


#: file suffixes that name a format: a file with one of them that its reader does not recognise is
#: read by that reader anyway, so the error says what is wrong (a wrong magic, a damaged file)
SUFFIXES = {".mlg": "mlg", ".llg": "llg", ".lg1": "emerald", ".lg2": "emerald", ".blf": "blf", ".asc": "asc",
            ".parquet": "parquet", ".msl": "msl", ".ld": "motec", ".xrk": "xrk", ".xrz": "xrk", ".drk": "xrk"}


def by_suffix(path: Path) -> Reader | None:
    name = SUFFIXES.get(Path(path).suffix.lower())
    return by_name(name) if name else None
