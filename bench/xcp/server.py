"""The XCP slave of a run: transport + slave + the loop task, and what the run folder keeps.

``XcpServer(bench, spec, dt_s=, log_rate_Hz=)`` opens the transport (``--xcp udp[:PORT]``,
``--xcp tcp[:PORT]`` or ``--xcp can`` with the CAN bridge), ``task()`` is the loop task at the physics rate that steps
the slave (``XcpSlave.on_step``), ``close()`` stops it; ``report()`` goes into run.json (``xcp``),
``calibration_log`` into run.json (``calibration``) and the MDF4 (bench.xcp.record).

:class:`XcpExtension` is the slave as a run extension (bench.run_extension), asked for by
``RunConfig.xcp``: a run composes it; it knows nothing of how the run is run.
"""

from __future__ import annotations

from bench.config import ConfigError
from bench.loop import Task
from bench.run_extension import Opened, Report, RunContext, RunExtension
from bench.xcp.a2l import generate
from bench.xcp.calibration import bench_signals
from bench.xcp.can import CanXcp
from bench.xcp.slave import XcpSlave
from bench.xcp.transport import CAN_MAX, UDP_MAX_CTO, UDP_MAX_DTO, TcpXcp, UdpXcp, parse_spec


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
            self.transport = CanXcp(self.slave, bridge)
        else:
            self.slave = XcpSlave(bench, dt_s=dt_s, log_rate_Hz=log_rate_Hz, max_cto=UDP_MAX_CTO, max_dto=UDP_MAX_DTO,
                                  a2l_name=a2l_name, seed_key=seed_key, transport=self.kind.upper())
            self.transport = (TcpXcp if self.kind == "tcp" else UdpXcp)(self.slave, host, port)
        self.dt_s = dt_s

        def a2l() -> str:  # what `bench xcp a2l` writes for this run (GET_ID type 4)
            port = self.address[1] if self.kind in ("udp", "tcp") else 5555
            return generate(bench.p, dt_s=dt_s, log_rate_Hz=log_rate_Hz, udp_port=port, float32=self.kind == "can",
                            signals=bench_signals(bench), tcp_port=port if self.kind == "tcp" else None)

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


class XcpExtension(RunExtension):
    """Checked before anything is written: ``--xcp can`` needs ``--can``; ``--xcp udp...`` binds
    its port now (a port in use is an error before the run folder exists). Open: XCP on CAN on
    the CAN bridge's bus; the slave's loop task at the physics rate; ``start`` serves and calls
    ``XcpOptions.on_listen(server)``. Close: the transport closed, its report in run.json
    (``sinks.xcp``); ``calibration_log`` for the run's calibration record (bench.xcp.record)."""

    name = "xcp"

    def __init__(self) -> None:
        self.server: XcpServer | None = None

    def check(self, run: RunContext) -> None:
        opts = run.config.xcp
        if opts.spec is None:
            raise ConfigError("--xcp-key: needs --xcp (it locks the XCP slave's calibration)")
        if parse_spec(opts.spec, opts.allow_remote)[0] == "can":
            if run.config.can is None:
                raise ConfigError("--xcp can: needs --can (XCP on CAN travels on the bus the CAN bridge has open)")
        else:  # the UDP (TCP) port is bound now: a port in use is an error before the run folder exists
            self.server = XcpServer(run.bench, opts.spec, dt_s=run.dt_s, log_rate_Hz=run.rate_Hz,
                                    seed_key=opts.seed_key, allow_remote=opts.allow_remote)

    def open(self, run: RunContext) -> Opened:
        opts = run.config.xcp
        if self.server is None:  # on the CAN bridge's bus
            can = run.extension("can")
            self.server = XcpServer(run.bench, opts.spec, dt_s=run.dt_s, log_rate_Hz=run.rate_Hz,
                                    bridge=getattr(can, "bridge", None), seed_key=opts.seed_key,
                                    allow_remote=opts.allow_remote)
        run.run_record["xcp"] = opts.spec
        server = self.server

        def start() -> None:
            server.start()
            if opts.on_listen is not None:
                opts.on_listen(server)

        return Opened(tasks=[server.task()], per_step=True, start=start, inputs={"xcp": server.slave})

    def close(self, run: RunContext, outcome: str) -> Report | None:
        if self.server is None:
            return None
        self.server.close()
        return Report(sinks={"xcp": self.server.report()})

    @property
    def calibration_log(self) -> list[dict]:
        return self.server.calibration_log if self.server is not None else []
