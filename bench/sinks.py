"""The sink interface: where the loop's outputs go (python-can's bus/listener split).

A sink receives samples ``(t_s, values)`` from the loop's sink thread. It never
sees the physics step directly and must not assume it runs on the loop thread.

Optional hooks a sink may have (``bench.loop.SinkRunner`` calls them when present):

* ``tick()`` - called on the sink thread at least every ``SinkRunner.TICK_S`` of wall time,
  also while no samples arrive, so a sink can flush its files on time;
* ``failure`` - a text naming what failed, once a write error made the sink unusable.

A write error that loses data (a full disk, a file-size limit, an I/O error) is raised as
:class:`SinkWriteError`: the runner stops the run with outcome ``failed`` and this reason.
Other exceptions from a sink are recorded and the run goes on without that sink.
"""

from __future__ import annotations

import errno as _errno
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Protocol, Sequence, runtime_checkable

import numpy as np

# errors of the storage itself: no sink can go on writing after one of these
STORAGE_ERRNOS = frozenset(
    e for e in (getattr(_errno, n, None) for n in ("ENOSPC", "EFBIG", "EDQUOT", "EIO", "EROFS")) if e
)


class SinkWriteError(OSError):
    """Writing a file failed: ``str(error)`` names the file and the errno (``[Errno 28] ENOSPC ...``)."""

    def __init__(self, path: Path | str, cause: OSError | None = None, message: str | None = None,
                 *, reason: str | None = None):
        code = getattr(cause, "errno", None)
        name = _errno.errorcode.get(code, "") if code else ""
        text = message or (cause.strerror if cause is not None and cause.strerror else str(cause))
        super().__init__(code, text)
        self.path = str(path)
        self.filename = str(path)
        self.cause = cause
        # reason: given whole (an error passed on), else "write error on PATH: [Errno N] NAME: text"
        self.reason = reason or f"write error on {path}: " + (f"[Errno {code}] {name}: {text}" if code else text)

    def __str__(self) -> str:
        return self.reason


def is_write_error(exc: BaseException) -> bool:
    """True for an exception that means data could not be stored (see the module docstring)."""
    return isinstance(exc, SinkWriteError) or (isinstance(exc, OSError) and exc.errno in STORAGE_ERRNOS)


@dataclass
class RunInfo:
    """What a sink needs to know about the run it records."""

    run_dir: Path | None  # None: nothing is written to disk
    experiment: str
    seed: int
    dt_s: float
    rate_Hz: float  # logging rate of the measurement sinks
    channels: tuple[str, ...]  # signal names this run has (bench.signals names)
    config: Mapping[str, Any] = field(default_factory=dict)  # configuration after overrides
    meta: dict[str, Any] = field(default_factory=dict)  # free-form extras (start time, ...)

    @property
    def duration_s(self) -> float | None:
        """The run's planned simulated duration (``config["run"]["requested_duration_s"]``), if known."""
        run = self.config.get("run") if isinstance(self.config, Mapping) else None
        d = run.get("requested_duration_s", run.get("duration_s")) if isinstance(run, Mapping) else None
        return float(d) if isinstance(d, (int, float)) else None


@runtime_checkable
class Sink(Protocol):
    name: str

    def open(self, run: RunInfo) -> None: ...

    def write(self, t_s: float, values: Mapping[str, float]) -> None: ...

    def close(self, outcome: str) -> None: ...


class SampleCollector:
    """A sink keeping the logged samples of a few signals in memory (with ``write_block``, the
    compiled loop's blocks); ``arrays()`` -> times, {signal: values} (the sweeps' metrics, the
    drive cycle's plot)."""

    name = "sweep-samples"  # (its entry in run.json's "sinks", as the sweeps first named it)

    def __init__(self, signals: Sequence[str]) -> None:
        self.signals = tuple(dict.fromkeys(signals))
        self._t: list[np.ndarray] = []
        self._cols: list[np.ndarray] = []

    def open(self, run) -> None:
        self._t, self._cols = [], []

    def write(self, t_s: float, values: Mapping[str, float]) -> None:
        self._t.append(np.array([t_s]))
        self._cols.append(np.array([[values.get(s, math.nan) for s in self.signals]], dtype=float))

    def write_block(self, times, names, rows) -> None:
        idx = {n: i for i, n in enumerate(names)}
        take = [idx.get(s) for s in self.signals]
        out = np.full((len(times), len(take)), math.nan)
        for j, i in enumerate(take):
            if i is not None:
                out[:, j] = rows[:, i]
        self._t.append(np.asarray(times, dtype=float))
        self._cols.append(out)

    def close(self, outcome: str) -> None:
        pass

    def arrays(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        if not self._t:
            return np.zeros(0), {s: np.zeros(0) for s in self.signals}
        t = np.concatenate(self._t)
        cols = np.concatenate(self._cols)
        return t, {s: cols[:, j] for j, s in enumerate(self.signals)}
