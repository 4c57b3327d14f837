"""Run folders (SPEC 8, 14, 15): ``logs/<UTC stamp>-<experiment>/`` and ``run.json``.

The experiment part of a default run-folder name must be a plain name (letters, digits,
``_ - . +``, not starting with ``.``, at most 64 characters); anything that could leave
``logs/`` (``..``, ``/``, ``\\``, NUL, ``~``, absolute paths) is a ConfigError. ``--out``
is used as given (the user chose that path explicitly).

``run.json`` is written atomically (temp file + fsync + ``os.replace``): at the start with
``outcome: "running"`` and again at the end with ``completed`` / ``interrupted`` /
``failed`` and the reason, so a reader never sees half a file.

While a run is ``running`` its ``run.json`` names the process (``process``: pid, host, the
process's start time in clock ticks) and carries ``heartbeat_utc``, the wall time of the
last flush of the measurement files (:func:`heartbeat`, called by the DAQ logger about once
a second). A folder whose process died without writing the end (SIGKILL, power cut, OOM)
stays ``running`` on disk; :func:`run_status` reports it as ``killed`` (the PID is gone or
belongs to another process, or, for a folder from another host, the heartbeat is older than
``HEARTBEAT_STALE_S``). Every command that reads a run folder should ask ``run_status``.

A full disk must not keep the end from being written: while running, a small reserve file
(``.run.json.reserve``, ``RESERVE_BYTES``) holds space that the final write frees first.

A run folder is claimed (``bench.claims.claim_dir``: exclusive create plus a lock) from its
creation until its end is written in ``run.json``, so a second run into the same ``--out`` is
refused before it writes anything.
"""

from __future__ import annotations

import errno
import json
import math
import os
import platform
import re
import socket
import threading
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any, Mapping

from bench.claims import claim_dir, release_dir
from bench.config import ConfigError
from bench.version import __version__

_NAME = re.compile(r"[A-Za-z0-9_+\-][A-Za-z0-9_.+\-]{0,63}")
OUTCOMES = ("running", "completed", "interrupted", "failed")
STATUSES = OUTCOMES + ("killed",)  # what run_status reports: "killed" = left running by a dead process
HEARTBEAT_STALE_S = 60.0  # a heartbeat older than this, from a process we cannot check, is a dead run
RESERVE_BYTES = 64 * 1024
RESERVE_NAME = ".run.json.reserve"
_LOCK = threading.Lock()  # run.json writes: the end and the heartbeats never interleave
_RUNNING: dict[str, dict[str, Any]] = {}  # run folder -> its running run.json (for heartbeats)
DISTRIBUTION = "tes-bench"  # the bench's distribution name (pyproject.toml); the import package is bench
PACKAGES = ("numpy", "scipy", "python-can", "cantools", "asammdf", "rerun-sdk")


def check_experiment_name(experiment: str) -> str:
    if not isinstance(experiment, str) or not _NAME.fullmatch(experiment) or ".." in experiment:
        raise ConfigError(
            f"experiment name {experiment!r} cannot name a run folder: use letters, digits and _ - . + "
            "(not starting with '.', no '..', no slashes, at most 64 characters); the name comes from "
            "experiment.name, else the experiment file's name: name the run folder with --out DIR, or give the "
            "experiment a name (name = ... in its [experiment] table, or --set experiment.name=NAME)"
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
    The folder is claimed (:func:`claim_dir`) until the run's end is written (:func:`write_run_json`);
    a ``--out`` that another process wrote into since it was checked (an empty folder then) is a
    ConfigError, so two runs never mix their files.
    """
    if out is not None:
        path = Path(out)
        claim_dir(path)
        if any(c.name != RESERVE_NAME for c in path.iterdir()):
            release_dir(path)
            raise ConfigError(f"--out {path}: another process wrote into this folder while this run was starting; "
                              "choose another folder (nothing of this run was written)")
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
        except FileExistsError:
            continue
        claim_dir(path)
        return path
    raise ConfigError(f"{root}: too many run folders named {name}-*")


def bench_version() -> str:
    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        return __version__


def package_versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {"bench": bench_version()}
    for dist in PACKAGES:
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    out["python"] = platform.python_version()
    return out


def _iso(t: datetime | str) -> str:
    if isinstance(t, str):
        return t
    if t.tzinfo is None:
        t = t.replace(tzinfo=timezone.utc)
    return t.astimezone(timezone.utc).isoformat().replace("+00:00", "Z")


def atomic_write_text(path: Path, text: str, encoding: str = "utf-8") -> None:
    """Write ``path`` whole or not at all: a temp file beside it, fsync, ``os.replace``; on any
    error the temp file is removed and ``path`` is as it was."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w", encoding=encoding) as fh:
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


def _start_ticks(pid: int) -> int | None:
    """The process's start time in clock ticks since boot (/proc/PID/stat field 22), if readable."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            stat = fh.read().decode("ascii", "replace")
        return int(stat.rsplit(")", 1)[1].split()[19])
    except (OSError, ValueError, IndexError):
        return None


def process_info() -> dict[str, Any]:
    """This process, as run.json names it: pid, host, start time in clock ticks (PID reuse check)."""
    return {"pid": os.getpid(), "host": socket.gethostname(), "start_ticks": _start_ticks(os.getpid())}


def _now_iso() -> str:
    return _iso(datetime.now(timezone.utc))


def _reserve(run_dir: Path) -> None:
    path = run_dir / RESERVE_NAME
    if path.exists():
        return
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT, 0o644)
        try:
            os.posix_fallocate(fd, 0, RESERVE_BYTES)
        finally:
            os.close(fd)
    except (OSError, AttributeError) as e:
        try:
            os.unlink(path)
        except OSError:
            pass
        if getattr(e, "errno", None) in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
            # no room to keep the end writable: the run must not start (its end could not be written)
            raise OSError(e.errno, f"no room for the {RESERVE_BYTES // 1024} KiB that keep run.json's end writable "
                                   f"({e.strerror})", str(path)) from None
        # (a file system without fallocate: the run goes on without a reserve)


def _release(run_dir: Path) -> None:
    try:
        os.unlink(run_dir / RESERVE_NAME)
    except OSError:
        pass


def _strict(v: Any) -> Any:
    """JSON that every reader accepts: a non-finite number (an unlimited duration, an empty
    extreme) becomes the string "inf", "-inf" or "nan" (JSON has no such numbers)."""
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if v != v else ("inf" if v > 0 else "-inf")
    if isinstance(v, Mapping):
        return {k: _strict(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_strict(x) for x in v]
    return v


def _json_text(doc: Mapping[str, Any]) -> str:
    return json.dumps(_strict(doc), indent=2, default=str, allow_nan=False) + "\n"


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
    """Write ``run_dir/run.json`` atomically; ``extra`` adds keys (e.g. ``loop``, ``sinks``).

    ``running`` also records the process and a first heartbeat and keeps the space reserve;
    any other outcome frees the reserve first and ends the heartbeats."""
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
        "process": process_info(),
    }
    if outcome == "running":
        doc["heartbeat_utc"] = _now_iso()
    for k, v in (extra or {}).items():
        if k in doc:
            raise ValueError(f"run.json extra key {k!r} would overwrite a standard key")
        doc[k] = v
    run_dir = Path(run_dir)
    path = run_dir / "run.json"
    key = str(run_dir.resolve())
    with _LOCK:
        if outcome == "running":
            _reserve(run_dir)
            _RUNNING[key] = doc
        else:
            _RUNNING.pop(key, None)
            _release(run_dir)
        try:
            atomic_write_text(path, _json_text(doc))
        finally:
            if outcome != "running":
                release_dir(run_dir)  # (the run's end: the folder is free)
    return path


def heartbeat(run_dir: Path | str, **fields: Any) -> bool:
    """Rewrite a running ``run.json`` with ``heartbeat_utc`` = now (and ``fields`` under
    ``heartbeat``); a no-op (False) once the run's end is written or if this process did
    not write it. A failed write (a full disk) is not an error here: False."""
    run_dir = Path(run_dir)
    key = str(run_dir.resolve())
    with _LOCK:
        doc = _RUNNING.get(key)
        if doc is None:
            return False
        doc["heartbeat_utc"] = _now_iso()
        if fields:
            doc["heartbeat"] = dict(fields)
        try:
            atomic_write_text(run_dir / "run.json", _json_text(doc))
        except OSError:
            return False
    return True


def _pid_alive(pid: int, start_ticks: int | None) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # exists, another user's
    except OSError:
        return False
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            stat = fh.read().decode("ascii", "replace")
        state = stat.rsplit(")", 1)[1].split()[0]
        if state in ("Z", "X"):  # a zombie: dead, not yet reaped
            return False
    except (OSError, IndexError):
        return True
    if start_ticks is not None:
        now_ticks = _start_ticks(pid)
        if now_ticks is not None and now_ticks != start_ticks:
            return False  # the PID now belongs to another process
    return True


def _age_s(iso: str | None, now: datetime) -> float | None:
    if not iso:
        return None
    try:
        t = datetime.fromisoformat(str(iso).replace("Z", "+00:00"))
    except ValueError:
        return None
    if t.tzinfo is None:
        t = t.replace(tzinfo=timezone.utc)
    return (now - t).total_seconds()


def run_status(run_dir: Path | str, *, now: datetime | None = None,
               stale_s: float = HEARTBEAT_STALE_S) -> tuple[str, str | None]:
    """``(outcome, reason)`` of a run folder as it stands: run.json's outcome, except that a
    folder left ``running`` by a process that is gone is ``("killed", reason)`` (module
    docstring). Raises ``ConfigError`` for a folder without a readable run.json."""
    try:
        doc = read_run_json(run_dir)
    except FileNotFoundError:
        raise ConfigError(f"{run_dir}: not a run folder (no run.json)") from None
    except (OSError, ValueError) as e:
        raise ConfigError(f"{run_dir}/run.json: unreadable: {type(e).__name__}: {e}") from None
    if not isinstance(doc, dict):
        raise ConfigError(f"{run_dir}/run.json: not a run description (a JSON object)")
    outcome, reason = doc.get("outcome"), doc.get("reason")
    if outcome != "running":
        return str(outcome), reason
    now = now or datetime.now(timezone.utc)
    proc = doc.get("process") if isinstance(doc.get("process"), dict) else {}
    pid, host = proc.get("pid"), proc.get("host")
    beat = doc.get("heartbeat_utc") or doc.get("start_time_utc")
    age = _age_s(beat, now)
    last = f"last flush {beat}" + (f", {age:.0f} s ago" if age is not None else "")
    if isinstance(pid, int) and host == socket.gethostname():
        if _pid_alive(pid, proc.get("start_ticks")):
            return "running", None
        return "killed", (f"the process (pid {pid}) ended without writing the run's end "
                          f"(killed or crashed); {last}")
    if age is None or age > stale_s:
        who = f"pid {pid} on {host}" if pid else "no process recorded"
        return "killed", f"no heartbeat for more than {stale_s:g} s ({who}); {last}"
    return "running", None


# what a bench run writes in its folder besides the measurement files (daq.files) it was configured with
# the plots ``bench tes report`` draws into a run folder from the run's own data (so ``--overwrite``
# may clear them with the run): Fig. 6.1, Figs. 6.2/6.3, the provenance of the bag's gas, the HTML page
TES_REPORT_FILES = ("tes_loop.png", "tes_valve.png", "tes_provenance.png", "tes_report.html")
RUN_FILES = ("run.json", "run.json.tmp", RESERVE_NAME, "bag.json", "bag.json.tmp", "can.blf", "run.rrd", "cycle.png",
             *TES_REPORT_FILES)


def foreign_files(run_dir: Path | str, doc: Mapping[str, Any]) -> list[str]:
    """The names in ``run_dir`` that the run ``doc`` (its run.json) did not write: a user's files."""
    daq = (doc.get("configuration") or {}).get("daq") if isinstance(doc.get("configuration"), Mapping) else None
    files = daq.get("files") if isinstance(daq, Mapping) else None
    ours = set(RUN_FILES) | {str(f) for f in (files if isinstance(files, (list, tuple)) else ())}
    return sorted(c.name + ("/" if c.is_dir() else "") for c in Path(run_dir).iterdir()
                  if c.name not in ours or c.is_dir())


def read_run_json(run_dir: Path | str) -> dict[str, Any]:
    with open(Path(run_dir) / "run.json", encoding="utf-8") as fh:
        return json.load(fh)
