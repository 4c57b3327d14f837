"""Apache Parquet table (pyarrow): one column per channel, the time in a column ``time_s`` (else
the first column whose name starts with "time", in s). Units from each field's ``unit``
metadata when the writer set one. Names that are bench signals are read as such; others need a
column map."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.review.formats import NativeTable, Reader, fail

FORMAT = "Parquet"
MAGIC = b"PAR1"


def sniff(path: Path, head: bytes) -> bool:
    return head.startswith(MAGIC)


def read(path: Path) -> NativeTable:
    import pyarrow.parquet as pq  # noqa: PLC0415 - loaded only for parquet files

    path = Path(path)
    try:
        table = pq.read_table(str(path))
    except Exception as exc:  # noqa: BLE001 - pyarrow raises ArrowInvalid/OSError for a damaged file
        raise fail(path, FORMAT, f"not a readable Parquet file: {type(exc).__name__}: {exc}") from None
    names = table.column_names
    tname = "time_s" if "time_s" in names else next((n for n in names if n.lower().startswith("time")), None)
    if tname is None:
        raise fail(path, FORMAT, f"no time column (time_s, or a name starting with 'time'); columns: {', '.join(names[:10])}")
    if table.num_rows == 0:
        raise fail(path, FORMAT, f"{len(names)} columns but no rows")
    cols, units = {}, {}
    for f in table.schema:
        if f.name == tname:
            continue
        try:
            cols[f.name] = table.column(f.name).to_numpy(zero_copy_only=False).astype(float)
        except (TypeError, ValueError):
            continue  # text columns are not signals
        units[f.name] = (f.metadata or {}).get(b"unit", b"").decode()
    t = table.column(tname).to_numpy(zero_copy_only=False).astype(float)
    return NativeTable(FORMAT, t, cols, units, {"rows": str(table.num_rows)}, family_map=None)


READER = Reader("parquet", "Apache Parquet table (time_s + channels)", sniff, read)
