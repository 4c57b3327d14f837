"""An experiment run on a thread with its XCP slave listening (scripts, tests, examples).

    run = BackgroundRun(params, speed="realtime", duration_s=60.0, write_files=False)
    master.connect(port=run.port) ...
    run.stop(); result = run.join()

``BackgroundRun(params, config=None, *, timeout_s=120, stop_event=None, **options)``: the run's
configuration as ``config`` (a bench.run_config.RunConfig) or as the options' flat names
(``RunConfig.from_options``: ``xcp`` default ``udp:0``, a free port); it returns once the slave
listens (``server``, ``port``).
"""

from __future__ import annotations

import dataclasses
import threading

from bench.run_config import RunConfig, XcpOptions
from bench.runner import run_experiment
from bench.xcp.server import XcpServer


class BackgroundRun:
    """``bench.runner.run_experiment`` on a thread with an XCP slave: ``server`` once it listens,
    ``stop()``, ``join()`` -> the RunResult."""

    def __init__(self, params, config: RunConfig | None = None, *, timeout_s: float = 120.0,
                 stop_event: threading.Event | None = None, **options) -> None:
        if config is None:
            config = RunConfig.from_options(**{"xcp": "udp:0", **options})
        elif options:
            raise TypeError(f"BackgroundRun: give the options in config or as keywords, not both ({sorted(options)})")
        xcp = config.xcp if config.xcp is not None else XcpOptions("udp:0")
        listen = xcp.on_listen
        self.server: XcpServer | None = None
        self.result = None
        self.error: BaseException | None = None
        self._ready = threading.Event()
        self._stop = stop_event or threading.Event()

        def on_listen(server) -> None:
            self.server = server
            if listen is not None:
                listen(server)
            self._ready.set()

        config = dataclasses.replace(config, xcp=dataclasses.replace(xcp, on_listen=on_listen))

        def run() -> None:
            try:
                self.result = run_experiment(params, config, stop_event=self._stop)
            except BaseException as e:  # noqa: BLE001 - handed to the caller by join()
                self.error = e
            finally:
                self._ready.set()

        self._thread = threading.Thread(target=run, name="bench-run", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s) or self.server is None:
            self.stop()
            self.join()
            raise RuntimeError(f"the run did not start its XCP slave within {timeout_s:g} s")

    @property
    def port(self) -> int:
        return self.server.address[1]

    def stop(self) -> None:
        self._stop.set()

    def join(self, timeout_s: float | None = 120.0):
        self._thread.join(timeout_s)
        if self.error is not None:
            raise self.error
        return self.result
