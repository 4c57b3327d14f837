"""Shared helpers of the text-log readers: the file's text and a delimited body parsed by pandas."""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np

from bench.review.formats import fail, read_all


def text_of(path: Path, fmt: str, encoding: str = "utf-8") -> str:
    d = read_all(path)
    if b"\x00" in d[:1 << 16]:
        raise fail(path, fmt, "binary data (a NUL byte) in a text format")
    for enc in (encoding + "-sig" if encoding == "utf-8" else encoding, "cp1252"):
        try:
            return d.decode(enc)
        except UnicodeDecodeError:
            continue
    return d.decode("latin-1")


def parse_body(path: Path, fmt: str, body: str, names: list[str], sep: str, decimal: str = ".",
               text_cols: tuple[int, ...] = ()) -> dict[str, np.ndarray]:
    """The rows of ``body`` as float columns (text cells -> NaN); ``text_cols``: kept as text.
    A row with more cells than ``names`` is an error naming the row (the channel list disagrees
    with the rows); fewer cells are empty."""
    import pandas as pd  # noqa: PLC0415 - pandas takes ~0.3 s to import; only text logs need it

    if not body.strip():
        raise fail(path, fmt, f"a header with {len(names)} channels ({', '.join(names[:6])}"
                              f"{', ...' if len(names) > 6 else ''}) but no data rows")
    try:
        df = pd.read_csv(io.StringIO(body), sep=sep, header=None, decimal=decimal, index_col=False,
                         dtype={i: str for i in text_cols}, skip_blank_lines=True, engine="c", low_memory=False)
    except pd.errors.ParserError as exc:
        m = re.search(r"Expected (\d+) fields in line (\d+), saw (\d+)", str(exc))
        if m:
            raise fail(path, fmt, f"data row {m.group(2)} has {m.group(3)} cells but the header lists {len(names)} "
                                  "channels: the channel list disagrees with the rows") from None
        raise fail(path, fmt, f"the rows do not match the channel list ({len(names)} channels): {exc}") from None
    if df.shape[1] > len(names):
        extra = df.iloc[:, len(names):].notna().any(axis=1).to_numpy()
        if extra.any():
            i = int(np.argmax(extra))
            raise fail(path, fmt, f"data row {i + 1} has {int(df.iloc[i].notna().sum())} cells but the header lists "
                                  f"{len(names)} channels: the channel list disagrees with the rows")
        df = df.iloc[:, :len(names)]
    out: dict[str, np.ndarray] = {}
    for i, n in enumerate(names):
        key = n if n not in out else f"{n} ({i})"
        if i >= df.shape[1]:
            out[key] = np.full(len(df), np.nan)
        elif i in text_cols:
            out[key] = df[df.columns[i]].astype(str).to_numpy()
        else:
            out[key] = pd.to_numeric(df[df.columns[i]], errors="coerce").to_numpy(dtype=float)
    return out
