"""Sweeps (SPEC 19): many runs of the bench over parameter points, in parallel.

The one execution API every sweep command uses (``bench sweep border``, ``bench sweep grid``,
``bench map``):

* a :class:`PointTask` -- picklable, built once per worker process (:meth:`PointTask.setup`: build
  the bench, compile, settle caches), then asked for many points (:meth:`PointTask.run`: a point's
  coordinates -> its metrics, a flat dict of numbers/strings);
* :func:`run_points` -- runs a task over points and returns one row per point, in point order:
  ``{"point": i, **coordinates, **metrics, "outcome": "completed" | "failed", "reason": ...}``. A
  point that raises is a row with ``outcome = "failed"`` and the reason, never a failed sweep.

Execution (``bench.sweep.execute``): ``jobs=1`` in this process; ``jobs > 1`` (default: all local
cores) on worker processes that each set the task up once; ``scheduler="tcp://HOST:PORT"`` on an
existing Dask distributed cluster (optional extra ``[cluster]``). The rows do not depend on where
a point ran.
"""

from __future__ import annotations

import math
import traceback
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, Protocol, Sequence, runtime_checkable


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
        row["outcome"], row["reason"] = "failed", f"{type(e).__name__}: {e}"
        if isinstance(e, OSError):
            row[RERUN_KEY] = True
        row["traceback"] = traceback.format_exc(limit=8)
    return row


def run_points(task: PointTask, points: Sequence[Point], *, jobs: int | None = 1, scheduler: str | None = None,
               done: Iterable[Mapping[str, Any]] = (), on_row: Callable[[dict[str, Any]], None] | None = None,
               progress: bool = False, label: str = "sweep") -> list[dict[str, Any]]:
    """One row per point, in point order (see the module docstring). ``done``: rows of an earlier,
    interrupted run of the same sweep (``--resume``): their points are not run again. ``on_row``
    is called with each new row as it finishes (to append it to the output at once, so Ctrl-C
    keeps every finished point). ``jobs``: worker processes (None: all local cores).
    ``progress``: a progress bar with ETA on stderr (``label`` first). Ctrl-C raises
    :class:`SweepInterrupted` after every finished row went to ``on_row``."""
    from bench.sweep.execute import execute

    return execute(task, list(points), jobs=jobs, scheduler=scheduler, done=list(done), on_row=on_row,
                   progress=progress, label=label)


def workers(task: PointTask, *, jobs: int | None = 1, scheduler: str | None = None):
    """Workers that stay set up between calls, for a sweep that runs its points in rounds (a
    bisection): ``with workers(task, jobs=N) as w: rows = w.run(points, done=, on_row=,
    progress=)``, as often as needed; the same rows as :func:`run_points`."""
    from bench.sweep.execute import open_runner

    return open_runner(task, jobs=jobs, scheduler=scheduler)


def finite_or_none(x: float) -> float | None:
    """A metric value for a table: NaN/inf -> None (an empty cell)."""
    return float(x) if x is not None and math.isfinite(x) else None
