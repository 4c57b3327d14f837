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

from typing import Any, Callable, Iterable, Mapping, Sequence

from bench.sweep.execute import execute, open_runner
from bench.sweep.points import (OUTCOMES, RERUN_KEY, Point, PointEnvironmentError, PointTask, SweepInterrupted,
                                finite_or_none, run_one)

__all__ = ["OUTCOMES", "RERUN_KEY", "Point", "PointEnvironmentError", "PointTask", "SweepInterrupted",
           "finite_or_none", "run_one", "run_points", "workers"]


def run_points(task: PointTask, points: Sequence[Point], *, jobs: int | None = 1, scheduler: str | None = None,
               done: Iterable[Mapping[str, Any]] = (), on_row: Callable[[dict[str, Any]], None] | None = None,
               progress: bool = False, label: str = "sweep") -> list[dict[str, Any]]:
    """One row per point, in point order (see the module docstring). ``done``: rows of an earlier,
    interrupted run of the same sweep (``--resume``): their points are not run again. ``on_row``
    is called with each new row as it finishes (to append it to the output at once, so Ctrl-C
    keeps every finished point). ``jobs``: worker processes (None: all local cores).
    ``progress``: a progress bar with ETA on stderr (``label`` first). Ctrl-C raises
    :class:`SweepInterrupted` after every finished row went to ``on_row``."""
    return execute(task, list(points), jobs=jobs, scheduler=scheduler, done=list(done), on_row=on_row,
                   progress=progress, label=label)


def workers(task: PointTask, *, jobs: int | None = 1, scheduler: str | None = None):
    """Workers that stay set up between calls, for a sweep that runs its points in rounds (a
    bisection): ``with workers(task, jobs=N) as w: rows = w.run(points, done=, on_row=,
    progress=)``, as often as needed; the same rows as :func:`run_points`."""
    return open_runner(task, jobs=jobs, scheduler=scheduler)
