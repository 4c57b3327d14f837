"""The points of a sweep and what is run at each (:class:`Point`, :class:`PointTask`, the row of one
point, :func:`run_one`); ``bench.sweep`` runs many (its module docstring)."""

from __future__ import annotations

import math
import traceback
from dataclasses import dataclass, field
from typing import Any, Mapping, Protocol, Sequence, runtime_checkable

from bench.config import ConfigError


@dataclass(frozen=True)
class Point:
    """One point of a sweep: its number and its coordinates (name -> value)."""

    index: int
    values: Mapping[str, Any] = field(default_factory=dict)


@runtime_checkable
class PointTask(Protocol):
    """What a sweep runs at each point (picklable; no open files or threads before setup)."""

    def setup(self) -> None:
        """Once per worker, before its first point (build and compile what all points share)."""

    def run(self, point: Point) -> Mapping[str, Any]:
        """The point's metrics (flat: numbers, strings, None)."""


OUTCOMES = ("completed", "failed")
# a failed row whose cause was the machine, not the point (an OSError: a full disk, a file that
# could not be written): True in the row, and --resume runs the point again (bench.sweep.store)
RERUN_KEY = "rerun_on_resume"


class PointEnvironmentError(OSError):
    """A point that could not run for a reason of the machine (its run folder could not be
    written), not of its coordinates: its row is ``failed`` with ``RERUN_KEY`` true."""


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM) stopped a sweep: ``finished`` of ``total`` points have rows (``new`` of
    them in this run; every one went to ``on_row`` as it finished), ``rows`` those rows in point
    order. A KeyboardInterrupt, so code that does not look for it still stops as on Ctrl-C."""

    def __init__(self, finished: int, total: int, new: int = 0, rows: Sequence[Mapping[str, Any]] = ()) -> None:
        super().__init__(f"sweep interrupted: {finished} of {total} points finished")
        self.finished, self.total, self.new, self.rows = finished, total, new, list(rows)

    def hint(self, out: Any = None) -> str:
        """What to tell the user: how many points finished, where they are, how to go on."""
        left = self.total - self.finished
        where = f" in {out}" if out is not None else ""
        return (f"interrupted: {self.finished} of {self.total} points finished ({self.new} in this run); their "
                f"rows are kept{where}. Run the same command again with --resume"
                + (f" --out {out}" if out is not None else "") + f" to run the other {left}.")


def run_one(task: PointTask, point: Point) -> dict[str, Any]:
    """The row of one point: its coordinates, the task's metrics and the outcome; an exception
    from the task is the row's ``failed`` outcome with the reason (the exception type and text)."""
    row: dict[str, Any] = {"point": point.index, **dict(point.values)}
    try:
        metrics = task.run(point)
        clash = set(metrics) & (set(row) | {"outcome", "reason"})
        if clash:
            raise ValueError(f"metric name(s) {', '.join(sorted(clash))} clash with the point's coordinates")
        row.update(metrics)
        row["outcome"], row["reason"] = "completed", None
    except Exception as e:  # noqa: BLE001 - a failed point is a row, not a failed sweep
        # a ConfigError is the point's own words for the user (a value the run cannot take); any other
        # exception names its type, as a fault of the bench, with the traceback kept in the row
        row["outcome"], row["reason"] = "failed", str(e) if isinstance(e, ConfigError) else f"{type(e).__name__}: {e}"
        if isinstance(e, OSError):
            row[RERUN_KEY] = True
        row["traceback"] = traceback.format_exc(limit=8)
    return row


def finite_or_none(x: float) -> float | None:
    """A metric value for a table: NaN/inf -> None (an empty cell)."""
    return float(x) if x is not None and math.isfinite(x) else None
