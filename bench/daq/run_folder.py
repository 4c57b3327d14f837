"""Run folders (SPEC 8, 14, 15): ``logs/<UTC stamp>-<experiment>/`` and ``run.json``.

The experiment part of a default run-folder name must be a plain name (letters, digits,
``_ - . +``, not starting with ``.``, at most 64 characters); anything that could leave
``logs/`` (``..``, ``/``, ``\\``, NUL, ``~``, absolute paths) is a ConfigError. ``--out``
is used as given (the user chose that path explicitly).

``run.json`` is written atomically (temp file + fsync + ``os.replace``): at the start with
``outcome: "running"`` and again at the end with ``completed`` / ``interrupted`` /
``failed`` and the reason, so a reader never sees half a file.
"""

from __future__ import annotations

import json
import os
import platform
import re
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any, Mapping

from bench.config import ConfigError

_NAME = re.compile(r"[A-Za-z0-9_+\-][A-Za-z0-9_.+\-]{0,63}")
OUTCOMES = ("running", "completed", "interrupted", "failed")
PACKAGES = ("bench", "numpy", "scipy", "python-can", "cantools", "asammdf", "rerun-sdk")


def check_experiment_name(experiment: str) -> str:
    if not isinstance(experiment, str) or not _NAME.fullmatch(experiment) or ".." in experiment:
        raise ConfigError(
            f"experiment name {experiment!r} cannot name a run folder: use letters, digits and _ - . + "
            "(not starting with '.', no '..', no slashes, at most 64 characters)"
        )
    return experiment


def stamp(now_utc: datetime) -> str:
    if now_utc.tzinfo is not None:
        now_utc = now_utc.astimezone(timezone.utc)
    return now_utc.strftime("%Y%m%dT%H%M%SZ")


def make_run_dir(
    out: Path | str | None,
    experiment: str,
    logs_root: Path | str = Path("logs"),
    now_utc: datetime | None = None,
) -> Path:
    """Create and return the run folder: ``out`` as given, else ``logs_root/<stamp>-<experiment>``.

    A default folder that already exists (two runs in one second) gets ``-2``, ``-3``, ...
    """
    if out is not None:
        path = Path(out)
        path.mkdir(parents=True, exist_ok=True)
        return path
    name = f"{stamp(now_utc or datetime.now(timezone.utc))}-{check_experiment_name(experiment)}"
    root = Path(logs_root)
    root.mkdir(parents=True, exist_ok=True)
    for i in range(1, 1000):
        path = root / (name if i == 1 else f"{name}-{i}")
        if path.resolve().parent != root.resolve():  # belt and braces: never outside logs_root
            raise ConfigError(f"run folder {path} would leave {root}")
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
    raise ConfigError(f"{root}: too many run folders named {name}-*")


def bench_version() -> str:
    try:
        return metadata.version("bench")
    except metadata.PackageNotFoundError:
        import bench

        return getattr(bench, "__version__", "unknown")


def package_versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for dist in PACKAGES:
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    out["bench"] = out["bench"] or bench_version()
    out["python"] = platform.python_version()
    return out


def _iso(t: datetime | str) -> str:
    if isinstance(t, str):
        return t
    if t.tzinfo is None:
        t = t.replace(tzinfo=timezone.utc)
    return t.astimezone(timezone.utc).isoformat().replace("+00:00", "Z")


def atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def write_run_json(
    run_dir: Path | str,
    *,
    experiment: str,
    config: Mapping[str, Any],
    seed: int | None,
    start_time_utc: datetime | str,
    outcome: str,
    reason: str | None = None,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``run_dir/run.json`` atomically; ``extra`` adds keys (e.g. ``loop``, ``sinks``)."""
    if outcome not in OUTCOMES:
        raise ValueError(f"outcome {outcome!r}: use one of {', '.join(OUTCOMES)}")
    doc: dict[str, Any] = {
        "experiment": experiment,
        "configuration": dict(config),
        "versions": package_versions(),
        "seed": seed,
        "start_time_utc": _iso(start_time_utc),
        "outcome": outcome,
        "reason": reason,
    }
    for k, v in (extra or {}).items():
        if k in doc:
            raise ValueError(f"run.json extra key {k!r} would overwrite a standard key")
        doc[k] = v
    path = Path(run_dir) / "run.json"
    atomic_write_text(path, json.dumps(doc, indent=2, default=str) + "\n")
    return path


def read_run_json(run_dir: Path | str) -> dict[str, Any]:
    with open(Path(run_dir) / "run.json", encoding="utf-8") as fh:
        return json.load(fh)
