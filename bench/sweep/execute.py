"""Where a sweep's points run (SPEC 19): in this process, on local worker processes, or on a Dask
distributed cluster; the rows are the same, point by point, wherever a point ran.

* ``jobs=1``: in this process, the task set up once.
* ``jobs > 1`` (``None``: every core this process may use): that many worker processes. Each one
  unpickles the task once, calls its ``setup()`` once (builds the bench; the compiled code comes
  from the cache) and then runs points one at a time as the parent hands them out, so a slow
  point never holds others back and the parent always knows which point each worker is running.
  A point whose worker dies (a crash, the out-of-memory killer) is a ``failed`` row naming the
  signal; the worker is replaced. The workers sit in their own process group: Ctrl-C at the
  terminal reaches only the parent, which stops them. A worker is a fork of this process while
  it runs no other thread (it starts at once, with what this process imported and loaded), else
  a fork of a forkserver (:func:`start_method`); a script that uses the latter, or spawn, must
  start its sweep under ``if __name__ == "__main__":``, as with multiprocessing.
* ``scheduler="tcp://HOST:PORT"``: an existing Dask distributed cluster (``pip install -e
  '.[cluster]'``; workers started with ``dask worker tcp://HOST:PORT --nworkers N --nthreads 1``,
  with this same version of bench installed). The task goes to each worker once; each worker
  thread sets up its own copy once and keeps it for the sweep's points. The workers' bench code is
  checked against this process's first: other code could give other rows.

Progress (``progress=True``): on a terminal, one line rewritten in place with a bar, points done,
failed, points/s and the ETA; elsewhere (a log, CI) a plain line every 10 s and at the end. On
stderr.

Ctrl-C (or SIGTERM): the points in flight are abandoned, every finished point has already gone to
``on_row`` (the sweep's ``rows.jsonl``), and :class:`~bench.sweep.SweepInterrupted` is raised
with the counts; ``--resume`` runs only the others.
"""

from __future__ import annotations

import hashlib
import math
import multiprocessing
import os
import pickle
import signal
import sys
import threading
import time
import traceback
import uuid
from collections import OrderedDict, deque
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence, TextIO

from bench.config import ConfigError
from bench.procs import die_with_parent
from bench.sweep.points import Point, PointTask, SweepInterrupted, run_one
from bench.version import __version__

# how worker processes start: a fork of this process while it runs no other thread (the workers
# start at once, with bench imported and the compiled code this process loaded); else (a thread
# could hold a lock the fork would copy locked: sinks, a Dask client) forkserver (a clean server
# process that imported bench once; each worker a fork of it), or spawn where there is neither.
METHODS = multiprocessing.get_all_start_methods()
FALLBACK_METHOD = "forkserver" if "forkserver" in METHODS else "spawn"


def start_method() -> str:
    """The start method for worker processes now (see above)."""
    forced = os.environ.get("BENCH_SWEEP_START")  # (tests run every method)
    if forced:
        if forced not in METHODS:
            raise ConfigError(f"BENCH_SWEEP_START={forced!r}: this platform starts processes by "
                              f"{', '.join(METHODS)}")
        return forced
    return "fork" if "fork" in METHODS and threading.active_count() == 1 else FALLBACK_METHOD


PRELOAD = ("bench.sweep.execute", "bench.runner", "bench.assembly", "bench.params")
# set by the command's signal handler (bench.cli.sweep.stop_signals) beside the KeyboardInterrupt it
# raises: that exception can land where Python drops it (a fork handler, a finalizer), so the
# runners also look at this between rows and every wait (<= 0.5 s), and stop as Ctrl-C stops them
STOP_REQUESTED = threading.Event()
STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}


def check_stop() -> None:
    """KeyboardInterrupt when a stop was asked for (:data:`STOP_REQUESTED`)."""
    if STOP_REQUESTED.is_set():
        raise KeyboardInterrupt
SHUTDOWN_S = 5.0  # a worker asked to stop is killed after this long
CLUSTER_HINT = "pip install -e '.[cluster]'"


def local_cores() -> int:
    """The cores this process may run on (its CPU affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def resolve_jobs(jobs: int | None) -> int:
    """``--jobs``: None -> every local core; else a whole number >= 1 (ConfigError otherwise)."""
    if jobs is None:
        return local_cores()
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ConfigError(f"--jobs {jobs!r}: must be a whole number >= 1 (1: in this process; default: all "
                          f"{local_cores()} cores)")
    return jobs


def check_scheduler(address: str) -> str:
    """``--scheduler``: a Dask scheduler address SCHEME://HOST:PORT (tcp, tls, ws, wss)."""
    text = str(address).strip()
    scheme, sep, rest = text.partition("://")
    host, colon, port = rest.rpartition(":")
    if (not sep or scheme not in ("tcp", "tls", "ws", "wss") or not colon or not host or not port.isdigit()
            or not 0 < int(port) < 65536):
        raise ConfigError(f"--scheduler {address!r}: expected a Dask scheduler address tcp://HOST:PORT (e.g. "
                          "tcp://127.0.0.1:8786; tls://, ws://, wss:// also work)")
    return text


def probe_scheduler(address: str, timeout_s: float) -> None:
    """A ConfigError, within ``timeout_s``, unless something that speaks Dask's protocol listens at
    ``address``: the port must accept a connection and (tcp://) send the first frame of a Dask
    handshake, an 8-byte length that a handshake could have, as a Dask scheduler does at once. (A
    Dask client given another service reads its bytes as a length and tries to allocate exabytes.)"""
    import socket
    import struct

    scheme, _, rest = check_scheduler(address).partition("://")
    host, _, port = rest.rpartition(":")
    host = host.strip("[]")
    start = (f"'dask scheduler' (it listens on port 8786) and its workers with 'dask worker {address} --nworkers N "
             "--nthreads 1'")
    try:
        sock = socket.create_connection((host, int(port)), timeout=timeout_s)
    except OSError as e:
        why = "connection refused: nothing listens there" if isinstance(e, ConnectionRefusedError) else (
            f"no answer within {timeout_s:g} s" if isinstance(e, TimeoutError) else f"{e.strerror or e}")
        raise ConfigError(f"--scheduler {address}: no Dask scheduler answered ({why}); start one with {start}") from None
    with sock:
        if scheme != "tcp":  # (tls, ws: the handshake is wrapped; the client checks it)
            return
        head, said = b"", f"said nothing within {timeout_s:g} s"
        try:
            while len(head) < 8:
                chunk = sock.recv(8 - len(head))
                if not chunk:
                    said = "closed the connection"
                    break
                head += chunk
        except OSError:  # (the timeout)
            pass
    if len(head) < 8:
        raise ConfigError(f"--scheduler {address}: the service listening there is not a Dask scheduler (it {said}, "
                          f"without the Dask handshake); give the address of a Dask scheduler, or start one with "
                          f"{start}")
    (n,) = struct.unpack("<Q", head)
    if not 0 < n < 1 << 24:
        shown = head.decode("ascii", "replace").encode("unicode_escape").decode("ascii")
        raise ConfigError(f"--scheduler {address}: the service listening there is not a Dask scheduler (it "
                          f"answered {shown!r}, not a Dask handshake); give the address of a Dask scheduler, or "
                          f"start one with {start}")


def code_version() -> str:
    """What the rows depend on besides the task: a hash of bench's sources and the versions of
    Python, numpy, numba and scipy (the Dask workers' must equal this process's)."""
    import numpy

    h = hashlib.sha256()
    for mod in ("numba", "scipy"):
        try:
            h.update(__import__(mod).__version__.encode())
        except ImportError:  # pragma: no cover
            pass
    h.update(numpy.__version__.encode())
    h.update(f"{sys.version_info[0]}.{sys.version_info[1]}".encode())
    package = Path(__file__).resolve().parents[1]
    for p in sorted(package.rglob("*.py")):
        if "__pycache__" not in p.parts:
            h.update(str(p.relative_to(package)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()[:16]


# ---------------------------------------------------------------------------------- progress
def _clock(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "--:--"
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


class Progress:
    """The sweep's progress on ``stream`` (stderr): a bar rewritten in place on a terminal, a plain
    line every ``plain_every_s`` elsewhere; nothing when not ``enabled``."""

    def __init__(self, total: int, already: int, *, enabled: bool, label: str = "sweep",
                 stream: TextIO | None = None, tty: bool | None = None, every_s: float = 0.2,
                 plain_every_s: float = 10.0) -> None:
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = bool(self.stream.isatty()) if tty is None else tty
        self.every_s = every_s if self.tty else plain_every_s
        self.total, self.already, self.label = total, already, label
        self.new = 0
        self.failed = 0
        self._t0 = time.monotonic()
        self._last = -math.inf if self.tty else self._t0
        self.lines = 0
        enc = (getattr(self.stream, "encoding", None) or "").lower().replace("-", "")
        self._cells = ("\u2588", "\u2591") if enc == "utf8" else ("#", "-")

    @property
    def done(self) -> int:
        return self.already + self.new

    def add(self, row: Mapping[str, Any]) -> None:
        self.new += 1
        if row.get("outcome") != "completed":
            self.failed += 1
        self.update(force=self.done == self.total)

    def rate(self) -> float:
        """New points per second of wall time since the start (worker start-up included)."""
        wall = time.monotonic() - self._t0
        return self.new / wall if wall > 0 and self.new else math.nan

    def text(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        rate = self.rate()
        eta = (self.total - self.done) / rate if rate > 0 else math.inf
        fail = f", {self.failed} failed" if self.failed else ""
        wall = time.monotonic() - self._t0
        tail = (f"{self.done}/{self.total} points ({100 * frac:.0f} %){fail}, "
                + (f"{rate:.3g} points/s, " if rate == rate else "")
                + (f"ETA {_clock(eta)}" if self.done < self.total else f"done in {_clock(wall)}"))
        if not self.tty:
            return f"{self.label}: {tail}"
        width = 24
        full = int(round(width * frac))
        return f"{self.label} {self._cells[0] * full}{self._cells[1] * (width - full)} {tail}"

    def update(self, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now - self._last < self.every_s:
            return
        self._last = now
        if self.tty:
            self.stream.write("\r" + self.text() + "\x1b[K")
        else:
            self.stream.write(self.text() + "\n")
        self.stream.flush()
        self.lines += 1

    def close(self) -> None:
        if self.enabled and self.tty and self.lines:
            self.stream.write("\n")
            self.stream.flush()


# ---------------------------------------------------------------------------------- the rows
def split_done(points: Sequence[Point], done: Sequence[Mapping[str, Any]]) -> tuple[dict[int, dict], list[Point]]:
    """The rows of ``done`` that belong to ``points`` (by index) and the points still to run. A
    finished row whose coordinates differ from its point's is a ConfigError: the rows are of
    another sweep (resuming into another sweep's folder)."""
    by_index = {p.index: p for p in points}
    if len(by_index) != len(points):
        raise ValueError("sweep: two points share an index")
    finished: dict[int, dict] = {}
    for r in done:
        try:
            i = int(r["point"])
        except (KeyError, TypeError, ValueError):
            raise ConfigError(f"--resume: a finished row has no point number: {dict(r)!r}") from None
        p = by_index.get(i)
        if p is None:
            continue
        for k, v in p.values.items():
            if k not in r or not _same(r[k], v):
                raise ConfigError(f"--resume: the finished row of point {i} has {k} = {r.get(k)!r}, but this "
                                  f"sweep's point {i} has {k} = {v!r}: the folder holds the rows of another "
                                  "sweep; use another --out, or leave out --resume to start again")
        finished[i] = dict(r)
    return finished, [p for p in points if p.index not in finished]


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


def _interrupted(points: Sequence[Point], finished: Mapping[int, dict], already: int) -> SweepInterrupted:
    rows = [finished[p.index] for p in points if p.index in finished]
    return SweepInterrupted(finished=len(rows), total=len(points), new=len(rows) - already, rows=rows)


# ---------------------------------------------------------------------------------- runners
class Runner:
    """Runs a task's points somewhere; ``run`` may be called many times (the workers stay set
    up between calls: bisections, rounds); ``close`` ends the workers."""

    where = "here"

    def run(self, points: Sequence[Point], *, done: Sequence[Mapping[str, Any]] = (),
            on_row: Callable[[dict[str, Any]], None] | None = None, progress: bool = False,
            label: str = "sweep") -> list[dict[str, Any]]:
        points = list(points)
        finished, todo = split_done(points, done)
        bar = Progress(len(points), len(finished), enabled=progress and bool(todo), label=label)

        def record(row: dict[str, Any]) -> None:
            finished[int(row["point"])] = row
            if on_row is not None:
                on_row(row)
            bar.add(row)
            check_stop()

        already = len(finished)
        try:
            if todo:
                self._run(todo, record, bar)
        except KeyboardInterrupt:
            self.close(abandon=True)
            raise _interrupted(points, finished, already) from None
        finally:
            bar.close()
        return [finished[p.index] for p in points]

    def _run(self, todo: list[Point], record: Callable[[dict[str, Any]], None], bar: Progress) -> None:
        raise NotImplementedError

    def close(self, abandon: bool = False) -> None:
        """End the workers (``abandon``: at once, without waiting for points in flight)."""

    def __enter__(self) -> "Runner":
        return self

    def __exit__(self, *exc) -> None:
        self.close(abandon=exc[0] is not None)


class SerialRunner(Runner):
    """In this process; the task is set up before its first point."""

    def __init__(self, task: PointTask) -> None:
        self.task = task
        self._ready = False

    def _run(self, todo, record, bar) -> None:
        if not self._ready:
            self.task.setup()
            self._ready = True
        for p in todo:
            record(run_one(self.task, p))


# ---- local worker processes
def _worker_main(conn, blob: bytes, parent_pid: int | None = None) -> None:
    """A worker process: set the task up once, then run the points the parent sends (None ends).
    It dies with its parent (``bench.procs.die_with_parent``: a SIGKILLed sweep leaves no worker;
    ``parent_pid``: the sweep's process where it is the worker's parent, a fork; under forkserver
    the parent is the fork server, which ends when the sweep's process does)."""
    die_with_parent(signal.SIGKILL, parent_pid)
    try:
        os.setpgrp()  # the terminal's Ctrl-C goes to the parent's group only; the parent stops us
    except OSError:  # pragma: no cover
        pass
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for sig in (signal.SIGTERM, signal.SIGHUP):  # (a fork has the parent's handlers)
        signal.signal(sig, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)  # (and the mask _start held them with)
    try:
        task = pickle.loads(blob)
        task.setup()
    except BaseException as e:  # noqa: BLE001 - reported to the parent, which raises it
        conn.send(("setup_failed", _pickled(e), f"{type(e).__name__}: {e}", traceback.format_exc(limit=12)))
        return
    conn.send(("ready",))
    while True:
        try:
            point = conn.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        if point is None:
            return
        row = run_one(task, point)
        try:
            conn.send(("row", row))
        except (BrokenPipeError, OSError):
            return
        except Exception:  # noqa: BLE001 - a metric that cannot be pickled: the point's row says so
            bad = {k: v for k, v in row.items() if k in ("point", *point.values)}
            bad.update(outcome="failed", reason="the point's metrics could not be sent back (not picklable)")
            conn.send(("row", bad))


def _received(conn) -> list:
    """The messages waiting on a worker's pipe; none more once it is closed (the worker died: its
    process sentinel says how)."""
    out = []
    try:
        while conn.poll():
            out.append(conn.recv())
    except (EOFError, OSError):  # the worker's end is closed: what came before it is all there is
        return out
    return out


def _exit_text(code: int | None) -> str:
    if code is None:
        return "it is gone"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


class _Worker:
    def __init__(self, ctx, blob: bytes) -> None:
        parent, child = ctx.Pipe()
        self.conn = parent
        parent = os.getpid() if ctx.get_start_method() == "fork" else None
        self.proc = ctx.Process(target=_worker_main, args=(child, blob, parent), daemon=True, name="bench-sweep-worker")
        self.proc.start()
        child.close()
        self.ready = False
        self.point: Point | None = None
        self.t_start = time.monotonic()

    def alive(self) -> bool:
        return self.proc.is_alive()


class LocalRunner(Runner):
    """``jobs`` worker processes on this machine, each with the task set up once."""

    where = "local processes"

    def __init__(self, task: PointTask, jobs: int) -> None:
        self.task = task
        self.jobs = jobs
        self.blob = pickle.dumps(task)
        self.workers: list[_Worker] = []
        self._ctx = None

    def _context(self):
        method = start_method()
        ctx = multiprocessing.get_context(method)
        if method == "forkserver" and self._ctx is None:
            ctx.set_forkserver_preload(list(PRELOAD) + [type(self.task).__module__])
            self._ctx = ctx
        return ctx

    def _start(self, n: int) -> None:
        ctx = self._context()
        # a stop signal waits until the workers are started: its KeyboardInterrupt raised inside a
        # fork's at-fork handlers would be dropped ("Exception ignored") and the sweep go on
        held = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
        try:
            while len(self.workers) < n:
                self.workers.append(_Worker(ctx, self.blob))
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, held)

    def _run(self, todo, record, bar) -> None:
        queue = deque(todo)
        self._start(min(self.jobs, len(queue)))
        while queue or any(w.point is not None for w in self.workers):
            for w in self.workers:
                if w.ready and w.point is None and queue:
                    w.point = queue.popleft()
                    w.conn.send(w.point)
            waitables = [w.conn for w in self.workers] + [w.proc.sentinel for w in self.workers]
            ready = wait(waitables, timeout=0.5)
            check_stop()
            for w in list(self.workers):
                if w.conn in ready:
                    # (an error of record(), e.g. rows.jsonl on a full disk, is the sweep's: it is raised)
                    for msg in _received(w.conn):
                        self._message(w, msg, record)
                if not w.alive() and (w.proc.sentinel in ready or w.conn in ready):
                    self._dead(w, record, replace=bool(queue))
            bar.update()

    def _message(self, w: _Worker, msg: tuple, record) -> None:
        kind = msg[0]
        if kind == "ready":
            w.ready = True
        elif kind == "row":
            w.point = None
            record(msg[1])
        elif kind == "setup_failed":
            payload, text, tb = msg[1:]
            self.close(abandon=True)
            raise TaskSetupError(f"{text}\n{tb}", payload).original()

    def _dead(self, w: _Worker, record, replace: bool) -> None:
        w.proc.join(0.1)
        why = _exit_text(w.proc.exitcode)
        self.workers.remove(w)
        w.conn.close()
        if not w.ready:
            self.close(abandon=True)
            raise RuntimeError(f"sweep: a worker process died while setting the task up ({why}; its error, if any, "
                               "is above on stderr). A script that runs a sweep on worker processes must start it "
                               "under 'if __name__ == \"__main__\":' (each worker imports the script's main module, "
                               "as with multiprocessing's spawn), or use jobs=1")
        if w.point is not None:
            p = w.point
            record({"point": p.index, **dict(p.values), "outcome": "failed",
                    "reason": f"the worker process running this point died ({why})"})
        if replace:
            self._start(min(self.jobs, len(self.workers) + 1))

    def close(self, abandon: bool = False) -> None:
        workers, self.workers = self.workers, []
        for w in workers:
            if abandon:
                w.proc.kill()
            else:
                try:
                    w.conn.send(None)
                except (BrokenPipeError, OSError):
                    pass
        deadline = time.monotonic() + SHUTDOWN_S
        for w in workers:
            w.proc.join(max(0.0, deadline - time.monotonic()))
            if w.proc.is_alive():
                w.proc.kill()
                w.proc.join(1.0)
            w.conn.close()


# ---- Dask
_DASK_TASKS: "OrderedDict[str, dict[int, PointTask]]" = OrderedDict()  # task token -> thread -> set-up task
_DASK_KEEP = 2  # the sweeps (tokens) a worker keeps set up: this one and the one before
_DASK_LOCK = threading.Lock()


def _dask_point(blob: bytes, token: str, point: Point) -> dict[str, Any]:
    """On a Dask worker: the row of one point, with the worker thread's own copy of the task (set
    up on its first point of this sweep; a Bench is not shared between threads)."""
    me = threading.get_ident()
    with _DASK_LOCK:
        task = _DASK_TASKS.get(token, {}).get(me)
    if task is None:
        try:
            task = pickle.loads(blob)
            task.setup()
        except Exception as e:  # noqa: BLE001 - the client raises it (a sweep that cannot start)
            raise TaskSetupError(f"{type(e).__name__}: {e}", _pickled(e)) from e
        with _DASK_LOCK:
            _DASK_TASKS.setdefault(token, {})[me] = task
            _DASK_TASKS.move_to_end(token)
            while len(_DASK_TASKS) > _DASK_KEEP:
                _DASK_TASKS.popitem(last=False)
    return run_one(task, point)


class TaskSetupError(RuntimeError):
    """A worker could not set the task up (the client raises the original exception)."""

    def __init__(self, text: str, payload: bytes | None = None) -> None:
        super().__init__(text, payload)
        self.text, self.payload = text, payload

    def __str__(self) -> str:
        return f"a worker could not set the task up: {self.text}"

    def original(self) -> BaseException:
        if self.payload is not None:
            try:
                e = pickle.loads(self.payload)
                if isinstance(e, Exception):
                    return e
            except Exception:  # noqa: BLE001
                pass
        return RuntimeError(str(self))


def _pickled(e: BaseException) -> bytes | None:
    try:
        return pickle.dumps(e)
    except Exception:  # noqa: BLE001
        return None


def _dask_probe() -> dict[str, Any]:
    return {"bench": __version__, "code": code_version(), "python": sys.version.split()[0]}


def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise ConfigError(f"--scheduler: needs the Dask packages dask and distributed, which are not installed; "
                          f"install them with: {CLUSTER_HINT}") from None
    return distributed


class DaskRunner(Runner):
    """The points on an existing Dask distributed cluster."""

    where = "Dask"
    CONNECT_S = 10.0
    WORKERS_S = 60.0

    def __init__(self, task: PointTask, scheduler: str) -> None:
        self.address = check_scheduler(scheduler)
        distributed = _import_distributed()
        self.task = task
        self.blob = pickle.dumps(task)
        self.token = hashlib.sha256(self.blob).hexdigest()[:16] + uuid.uuid4().hex[:8]
        probe_scheduler(self.address, self.CONNECT_S)
        try:
            self.client = distributed.Client(self.address, timeout=self.CONNECT_S, set_as_default=False)
        except (OSError, TimeoutError, MemoryError) as e:
            raise ConfigError(f"--scheduler {self.address}: no Dask scheduler answered within {self.CONNECT_S:g} s "
                              f"({type(e).__name__}: {e}); start one with 'dask scheduler' and its workers with "
                              f"'dask worker {self.address} --nworkers N --nthreads 1'") from None
        self._blob_future = None
        try:
            self._check_workers()
        except BaseException:
            self.client.close()
            raise

    def _check_workers(self) -> None:
        try:
            self.client.wait_for_workers(1, timeout=self.WORKERS_S)
        except (TimeoutError, OSError):
            raise ConfigError(f"--scheduler {self.address}: the scheduler has no workers (waited "
                              f"{self.WORKERS_S:g} s); start some with 'dask worker {self.address} --nworkers N "
                              "--nthreads 1'") from None
        mine = _dask_probe()
        try:
            theirs = self.client.run(_dask_probe)
        except Exception as e:  # noqa: BLE001 - e.g. bench not importable there
            raise ConfigError(f"--scheduler {self.address}: the workers cannot run bench ({type(e).__name__}: {e}); "
                              "install the same version of bench on every worker") from None
        bad = {w: v for w, v in theirs.items() if v["code"] != mine["code"]}
        if bad:
            w, v = next(iter(bad.items()))
            raise ConfigError(f"--scheduler {self.address}: {len(bad)} of {len(theirs)} workers run other bench code "
                              f"than this process (worker {w}: bench {v['bench']}, code {v['code']}, Python "
                              f"{v['python']}; here: bench {mine['bench']}, code {mine['code']}, Python "
                              f"{mine['python']}), so their rows could differ; install the same bench on every "
                              "worker")

    def _run(self, todo, record, bar) -> None:
        distributed = _import_distributed()
        if self._blob_future is None:
            [self._blob_future] = self.client.scatter([self.blob], broadcast=True, hash=False)
        run_id = uuid.uuid4().hex[:8]
        futures = {}
        for p in todo:
            f = self.client.submit(_dask_point, self._blob_future, self.token, p, key=f"bench-sweep-{run_id}-{p.index}",
                                   pure=False, retries=0)
            futures[f] = p
        try:
            pending = distributed.as_completed(list(futures), loop=self.client.loop, with_results=False)
            for f in pending:
                p = futures[f]
                try:
                    row = f.result()
                except (KeyboardInterrupt, SystemExit):
                    raise
                except TaskSetupError as e:
                    raise e.original() from None
                except distributed.KilledWorker as e:
                    row = {"point": p.index, **dict(p.values), "outcome": "failed",
                           "reason": f"the Dask workers running this point died ({e})"}
                except Exception as e:  # noqa: BLE001 - the task could not run there (setup failed, ...)
                    if type(e).__name__ == "CancelledError":
                        raise
                    row = {"point": p.index, **dict(p.values), "outcome": "failed",
                           "reason": f"{type(e).__name__}: {e}"}
                record(row)
                bar.update()
        except BaseException:
            self.client.cancel(list(futures), force=True)
            raise

    def close(self, abandon: bool = False) -> None:
        client = getattr(self, "client", None)
        if client is not None:
            self.client = None
            try:
                client.close(timeout=5)
            except Exception:  # noqa: BLE001 - closing a client whose scheduler is gone
                pass


def open_runner(task: PointTask, *, jobs: int | None = None, scheduler: str | None = None,
                points_hint: int | None = None) -> Runner:
    """The runner for ``jobs``/``scheduler`` (``points_hint``: at most that many workers are worth
    starting; 1 runs here)."""
    if scheduler is not None:
        if jobs is not None and jobs != 1:
            raise ConfigError(f"--jobs {jobs} with --scheduler: the cluster's workers run the points (as many at "
                              "once as it has worker threads); leave out --jobs")
        return DaskRunner(task, scheduler)
    n = resolve_jobs(jobs)
    if points_hint is not None:
        n = min(n, max(1, points_hint))
    return SerialRunner(task) if n == 1 else LocalRunner(task, n)


def execute(task: PointTask, points: list[Point], *, jobs: int | None, scheduler: str | None,
            done: list[Mapping[str, Any]], on_row: Callable[[dict[str, Any]], None] | None,
            progress: bool, label: str = "sweep") -> list[dict[str, Any]]:
    """:func:`bench.sweep.run_points`: one runner for this call."""
    if scheduler is not None:
        check_scheduler(scheduler)
    _, todo = split_done(points, done)
    runner = open_runner(task, jobs=jobs, scheduler=scheduler, points_hint=len(todo))
    try:
        rows = runner.run(points, done=done, on_row=on_row, progress=progress, label=label)
    except BaseException:
        runner.close(abandon=True)
        raise
    runner.close()
    return rows
