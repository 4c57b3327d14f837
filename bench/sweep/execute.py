"""Where a sweep's points run: in this process (``jobs=1``). Parallel execution on local worker
processes and on a Dask cluster plugs in here (same rows, point by point)."""

from __future__ import annotations

from typing import Any, Callable, Mapping

from bench.config import ConfigError
from bench.sweep import Point, PointTask, run_one


def execute(task: PointTask, points: list[Point], *, jobs: int | None, scheduler: str | None,
            done: list[Mapping[str, Any]], on_row: Callable[[dict[str, Any]], None] | None,
            progress: bool) -> list[dict[str, Any]]:
    finished = {int(r["point"]): dict(r) for r in done}
    todo = [p for p in points if p.index not in finished]
    if scheduler is not None or (jobs is not None and jobs != 1):
        raise ConfigError("sweep: only --jobs 1 is available in this build")  # (parallel execution: SPEC 19)
    if todo:
        task.setup()
    for p in todo:
        row = run_one(task, p)
        finished[p.index] = row
        if on_row is not None:
            on_row(row)
    return [finished[p.index] for p in points]
