"""The XCP slave of a run: transport + slave + the loop task, and what the run folder keeps.

``XcpServer(bench, spec, dt_s=, log_rate_Hz=)`` opens the transport (``--xcp udp[:PORT]`` or
``--xcp can`` with the CAN bridge), ``task()`` is the loop task at the physics rate that steps
the slave (``XcpSlave.on_step``), ``close()`` stops it; ``report()`` goes into run.json (``xcp``),
``calibration_log`` into run.json (``calibration``) and the MDF4 (bench.xcp.record).
"""

from __future__ import annotations

from bench.config import ConfigError
from bench.loop import Task
from bench.xcp.slave import XcpSlave
from bench.xcp.transport import CAN_MAX, UDP_MAX_CTO, UDP_MAX_DTO, UdpXcp, parse_spec


class XcpServer:
    def __init__(self, bench, spec: str, *, dt_s: float, log_rate_Hz: float, bridge=None, seed_key=None,
                 a2l_name: str = "bench", allow_remote: bool = False) -> None:
        self.kind, host, port = parse_spec(spec, allow_remote)
        self.spec = spec
        if self.kind == "can":
            if bridge is None:
                raise ConfigError("--xcp can: needs --can (XCP on CAN travels on the bus the CAN bridge has open)")
            self.slave = XcpSlave(bench, dt_s=dt_s, log_rate_Hz=log_rate_Hz, max_cto=CAN_MAX, max_dto=CAN_MAX,
                                  a2l_name=a2l_name, seed_key=seed_key, transport="CAN")
            from bench.xcp.can import CanXcp

            self.transport = CanXcp(self.slave, bridge)
        else:
            self.slave = XcpSlave(bench, dt_s=dt_s, log_rate_Hz=log_rate_Hz, max_cto=UDP_MAX_CTO, max_dto=UDP_MAX_DTO,
                                  a2l_name=a2l_name, seed_key=seed_key, transport="UDP")
            self.transport = UdpXcp(self.slave, host, port)
        self.dt_s = dt_s

        def a2l() -> str:  # what `bench xcp a2l` writes for this run (GET_ID type 4)
            from bench.xcp.a2l import generate

            port = self.address[1] if self.kind == "udp" else 5555
            return generate(bench.p, dt_s=dt_s, log_rate_Hz=log_rate_Hz, udp_port=port, float32=self.kind == "can")

        self.slave.a2l = a2l

    @property
    def address(self):
        return getattr(self.transport, "address", None)

    @property
    def calibration_log(self) -> list[dict]:
        return self.slave.calibration_log

    def start(self) -> None:
        self.transport.start()

    def task(self) -> Task:
        return Task("xcp", self.dt_s, self.slave.on_step)

    def close(self) -> None:
        self.transport.close()

    def report(self) -> dict:
        return {"spec": self.spec, **self.transport.stats(), **self.slave.stats(),
                "events": [{"channel": i, "name": e.name, "period_s": e.period_s} for i, e in enumerate(self.slave.events)]}


class BackgroundRun:
    """``bench.runner.run_experiment`` on a thread with an XCP slave (scripts, tests, examples):
    ``server`` once it listens, ``stop()``, ``join()`` -> the RunResult."""

    def __init__(self, params, *, xcp: str = "udp:0", timeout_s: float = 120.0, **run_kwargs) -> None:
        import threading

        from bench.runner import run_experiment

        self.server: XcpServer | None = None
        self.result = None
        self.error: BaseException | None = None
        self._ready = threading.Event()
        self._stop = run_kwargs.pop("stop_event", None) or threading.Event()

        def on_xcp(server) -> None:
            self.server = server
            self._ready.set()

        def run() -> None:
            try:
                self.result = run_experiment(params, xcp=xcp, on_xcp=on_xcp, stop_event=self._stop, **run_kwargs)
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
