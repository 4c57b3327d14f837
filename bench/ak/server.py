"""The AK server of a run: TCP connections on their threads, answers made in the loop between steps.

``AkServer(bench, spec, dt_s=)`` binds the socket (``--ak tcp[:PORT]``, ``tcp:HOST:PORT``;
127.0.0.1 unless a host is named, and then with a warning: AK has no authentication). What it
needs of the run: the bench (for :class:`bench.ak.device.AkDevice`), ``task()``, the loop task
that answers the pending requests after each step (reads that step's signals, applies the
writes before the next), ``start()`` once the loop is about to run, ``close()`` and
``report()`` (run.json ``sinks.ak``).

Each connection's thread deframes its bytes (bench.ak.telegram: garbage dropped and counted, a
telegram's length bounded), answers ``????`` itself for a malformed function code, and hands the
others to the loop through a bounded queue, one request of a connection at a time. A full queue
answers ``BS``; a request still waiting when the run ends answers ``OF``. At most
``MAX_CONNECTIONS`` clients at once (more are closed at once, counted). Every telegram gets
exactly one answer and one verdict: ``telegrams == sum(verdicts)``.
"""

from __future__ import annotations

import logging
import queue
import socket
import threading
import warnings
from collections import Counter

from bench.ak.device import VERDICTS, WORD, AkDevice
from bench.ak.telegram import UNKNOWN, Deframer, answer, parse
from bench.config import ConfigError
from bench.loop import Task
from bench.run_extension import Opened, Report, RunContext, RunExtension

log = logging.getLogger("bench.ak")

DEFAULT_PORT = 7072  # (AK over TCP has no registered port; the bench's choice)
MAX_CONNECTIONS = 4
QUEUE_SIZE = 64  # pending requests of all connections
PER_STEP = 16  # requests answered after one physics step at most
WAIT_S = 10.0  # wall seconds a connection waits for the loop's answer before BS
LOOPBACK = ("127.0.0.1", "localhost", "::1")


def parse_spec(spec: str) -> tuple[str, int]:
    """``tcp``, ``tcp:PORT`` or ``tcp:HOST:PORT`` -> (host, port); ConfigError naming what is allowed."""
    parts = str(spec).split(":")
    if parts[0].strip().lower() != "tcp" or len(parts) > 3:
        raise ConfigError(f"--ak {spec!r}: use tcp[:PORT] (on 127.0.0.1, default port {DEFAULT_PORT}) or "
                          "tcp:HOST:PORT")
    host, port = "127.0.0.1", str(DEFAULT_PORT)
    if len(parts) == 2:
        port = parts[1]
    elif len(parts) == 3:
        host, port = parts[1].strip() or host, parts[2]
    try:
        n = int(port)
    except ValueError:
        raise ConfigError(f"--ak {spec!r}: port {port!r} is not a number (1..65535, 0: any free port)") from None
    if not 0 <= n <= 65535:
        raise ConfigError(f"--ak {spec!r}: port {n} outside 0..65535")
    return host, n


class _Pending:
    """A request waiting for the loop; ``cancelled`` (under ``lock``) once its connection gave up on it,
    so a request is applied only when its answer says so."""

    __slots__ = ("request", "reply", "verdict", "done", "cancelled", "lock")

    def __init__(self, request) -> None:
        self.request = request
        self.reply = b""
        self.verdict = ""
        self.done = threading.Event()
        self.cancelled = False
        self.lock = threading.Lock()

    def cancel(self) -> bool:
        """True when cancelled now; False when the loop has answered it already."""
        with self.lock:
            if self.done.is_set():
                return False
            self.cancelled = True
            return True


class AkServer:
    def __init__(self, bench, spec: str, *, dt_s: float) -> None:
        host, port = parse_spec(spec)
        if host not in LOOPBACK:
            warnings.warn(f"--ak {spec}: the AK server listens on {host}, reachable from the network; AK has no "
                          "authentication (anyone there can open the valve and span the analyser)", UserWarning,
                          stacklevel=2)
        self.spec, self.dt_s = spec, dt_s
        self.device = AkDevice(bench)
        try:
            self.sock = socket.create_server((host, port), family=socket.AF_INET6 if ":" in host else socket.AF_INET)
        except OSError as e:
            raise ConfigError(f"--ak {spec}: cannot listen on {host}:{port} ({e.strerror or e}); choose another "
                              "port") from None
        self.sock.settimeout(0.1)
        self.address = self.sock.getsockname()[:2]
        self._queue: queue.Queue[_Pending] = queue.Queue(QUEUE_SIZE)
        self._stop = threading.Event()
        self._closed = False
        self._lock = threading.Lock()
        self._threads: list[threading.Thread] = []
        self._accept = threading.Thread(target=self._serve, name="ak-accept", daemon=True)
        self.verdicts: Counter = Counter({v: 0 for v in VERDICTS})
        self.codes: Counter = Counter()
        self.telegrams = 0
        self.answers = 0
        self.garbage_bytes = 0
        self.overlong = 0
        self.connections = 0
        self.refused_connections = 0
        self._open = 0

    # ------------------------------------------------------------------ the run's side
    def start(self) -> None:
        self._accept.start()

    def task(self) -> Task:
        return Task("ak", self.dt_s, self.on_step)

    def on_step(self, t_s: float, signals) -> None:
        """After a physics step (the loop's thread): answer up to PER_STEP pending requests."""
        dev = self.device
        dev.tick(t_s)
        for _ in range(PER_STEP):
            try:
                p = self._queue.get_nowait()
            except queue.Empty:
                return
            with p.lock:
                if p.cancelled:
                    continue
                try:
                    p.verdict, p.reply = dev.handle(p.request, t_s, signals)
                except Exception as exc:  # noqa: BLE001 - one bad request never stops the run
                    log.warning("AK %s: %s: %s", p.request.code, type(exc).__name__, exc)
                    p.verdict, p.reply = "bad_data", answer(p.request.code, dev.error_status, WORD["bad_data"])
                p.done.set()

    def close(self) -> None:
        self._stop.set()
        self._closed = True
        while True:  # requests the loop will not answer now
            try:
                p = self._queue.get_nowait()
            except queue.Empty:
                break
            p.cancel()
        if self._accept.is_alive():
            self._accept.join(1.0)
        for t in list(self._threads):
            t.join(1.0)
        self.sock.close()

    def report(self) -> dict:
        with self._lock:
            return {"spec": self.spec, "address": f"{self.address[0]}:{self.address[1]}", "telegrams": self.telegrams,
                    "answers": self.answers, "verdicts": dict(self.verdicts), "codes": dict(self.codes),
                    "garbage_bytes": self.garbage_bytes, "overlong": self.overlong, "connections": self.connections,
                    "refused_connections": self.refused_connections, **self.device.report()}

    # ------------------------------------------------------------------ the connections' side
    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, peer = self.sock.accept()
            except (socket.timeout, TimeoutError):
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            with self._lock:
                if self._open >= MAX_CONNECTIONS:
                    self.refused_connections += 1
                    conn.close()
                    continue
                self._open += 1
                self.connections += 1
            t = threading.Thread(target=self._connection, args=(conn,), name=f"ak-{peer[1]}", daemon=True)
            self._threads = [x for x in self._threads if x.is_alive()] + [t]
            t.start()

    def _connection(self, conn: socket.socket) -> None:
        deframer = Deframer()
        conn.settimeout(0.2)
        try:
            while not self._stop.is_set():
                try:
                    data = conn.recv(4096)
                except (socket.timeout, TimeoutError):
                    continue
                if not data:
                    return
                bodies = deframer.feed(data)
                with self._lock:
                    self.garbage_bytes += deframer.garbage_bytes
                    self.overlong += deframer.overlong
                    deframer.garbage_bytes = deframer.overlong = 0
                for body in bodies:
                    verdict, reply = self._answer(body)
                    conn.sendall(reply)
                    with self._lock:
                        self.answers += 1
                        self.verdicts[verdict] += 1
        except OSError:
            return  # the client went away
        finally:
            conn.close()
            with self._lock:
                self._open -= 1

    def _answer(self, body: bytes) -> tuple[str, bytes]:
        req = parse(body)
        with self._lock:
            self.telegrams += 1
            self.codes[req.code] += 1
        if req.code == UNKNOWN:
            return "unknown", answer(UNKNOWN, self.device.error_status)
        p = _Pending(req)
        if self._closed:
            return "offline", answer(req.code, self.device.error_status, WORD["offline"])
        try:
            self._queue.put_nowait(p)
        except queue.Full:
            return "busy", answer(req.code, self.device.error_status, WORD["busy"])
        waited = 0.0
        while not p.done.wait(0.05):
            waited += 0.05
            if (self._closed or waited >= WAIT_S) and p.cancel():  # the run ended / the loop is not stepping
                return ("offline" if self._closed else "busy"), answer(
                    req.code, self.device.error_status, WORD["offline" if self._closed else "busy"])
        return p.verdict, p.reply


class AkExtension(RunExtension):
    """The AK server as a run extension. Checked before anything is written: the TCP port is bound
    now (a port in use is an error before the run folder exists). Open: the server's loop task at
    the physics rate (answers between steps); ``start`` serves and calls ``AkOptions.on_listen``.
    Close: the connections closed, the telegram counts in run.json (``sinks.ak``)."""

    name = "ak"

    def __init__(self) -> None:
        self.server: AkServer | None = None

    def check(self, run: RunContext) -> None:
        self.server = AkServer(run.bench, run.config.ak.spec, dt_s=run.dt_s)

    def open(self, run: RunContext) -> Opened:
        opts, server = run.config.ak, self.server
        run.run_record["ak"] = opts.spec

        def start() -> None:
            server.start()
            if opts.on_listen is not None:
                opts.on_listen(server)

        return Opened(tasks=[server.task()], per_step=True, start=start)

    def close(self, run: RunContext, outcome: str) -> Report | None:
        if self.server is None:
            return None
        self.server.close()
        return Report(sinks={"ak": self.server.report()})
