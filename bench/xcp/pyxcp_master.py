"""pyxcp as the master of the bench's slave: small helpers for scripts, tests and benchmarks.

Needs pyxcp (``pip install pyxcp``; the ``[test]`` extra has it); the bench itself does not.

    from bench.xcp.pyxcp_master import udp_master, start_daq, DaqCollector
    collector = DaqCollector()
    with udp_master(5555, policy=collector) as x:
        x.connect()
        start_daq(x, ["engine.speed_rpm", "engine.lambda"], event=0)
        ...
        x.startStopSynch(0)
    rows = collector.decode(2)   # (time stamp in us, values) per ODT
"""

from __future__ import annotations

import struct

from bench.xcp.memory import measurement_address


def wait_for_slave(port: int, host: str = "127.0.0.1", timeout_s: float = 120.0) -> float:
    """Wait until a bench's XCP slave answers CONNECT on UDP (a bench started just before may
    still be compiling); then DISCONNECT, so a master connects to a fresh session. Returns the
    seconds waited; TimeoutError naming the address after ``timeout_s``."""
    import socket
    import struct
    import time

    t0 = time.monotonic()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(0.5)
        ctr = 0
        while True:
            ctr += 1
            sock.sendto(struct.pack("<HHBB", 2, ctr & 0xFFFF, 0xFF, 0x00), (host, port))  # XCP on UDP: LEN, CTR, CONNECT
            try:
                data = sock.recv(1024)
                if len(data) >= 5 and data[4] == 0xFF:  # a positive response
                    sock.sendto(struct.pack("<HHB", 1, (ctr + 1) & 0xFFFF, 0xFE), (host, port))  # DISCONNECT
                    try:
                        sock.recv(1024)
                    except OSError:
                        pass
                    return time.monotonic() - t0
            except OSError:  # timeout, or nothing listening yet (ICMP port unreachable)
                time.sleep(0.2)
            if time.monotonic() - t0 > timeout_s:
                raise TimeoutError(f"no XCP slave answered CONNECT on udp {host}:{port} within {timeout_s:g} s "
                                   "(is a bench running with --xcp udp:PORT?)")


def udp_master(port: int, host: str = "127.0.0.1", *, policy=None, error_handling: bool = False, seed_key=None,
               protocol: str = "UDP"):
    """A pyxcp ``Master`` for XCP on UDP (``protocol="TCP"``: on TCP; not connected yet). ``error_handling=False``: an ERR
    packet raises ``pyxcp.types.XcpResponseError`` at once instead of pyxcp's retry/exit handler;
    ``seed_key``: a bench.xcp.seedkey plug-in (or a callable ``(resource, seed) -> key``) for
    ``cond_unlock``."""
    from pyxcp.config import create_application_from_config
    from pyxcp.master import Master

    general = {"disable_error_handling": not error_handling}
    if seed_key is not None:
        def seed_n_key(resource: int, seed: bytes) -> bytes:
            return bytes(seed_key.key(resource, seed) if hasattr(seed_key, "key") else seed_key(resource, seed))

        general["seed_n_key_function"] = seed_n_key
    app = create_application_from_config({"Transport": {"Eth": {"host": host, "port": port, "protocol": protocol}},
                                          "General": general})
    return Master("eth", config=app, policy=policy)  # (the policy learns its master: pyxcp's DAQ lists)


def DaqCollector():  # noqa: N802 - a class made on first use (pyxcp is imported only then)
    """A pyxcp frame-acquisition policy that keeps the DAQ packets (``frames``)."""
    from pyxcp.transport.transport_ext import FrameAcquisitionPolicy, FrameCategory

    class _Collector(FrameAcquisitionPolicy):
        def __init__(self):
            super().__init__(None)
            self.frames: list[bytes] = []

        def feed(self, category, counter, timestamp, payload):
            if category == FrameCategory.DAQ:
                self.frames.append(payload.encode("latin-1") if isinstance(payload, str) else bytes(payload))

        def finalize(self):
            pass

        def decode(self, n_values: int) -> list[tuple[int, tuple[float, ...]]]:
            """(time stamp in us, float64 values) of each single-ODT, time-stamped packet."""
            fmt = f"<I{n_values}d"
            return [(v[0], v[1:]) for v in (struct.unpack_from(fmt, f, 1) for f in list(self.frames))]

    return _Collector()


def start_daq(x, names, *, event: int = 0, prescaler: int = 1) -> None:
    """One dynamic DAQ list of float64 signals (one ODT, time-stamped) on ``event``, started."""
    x.freeDaq()
    x.allocDaq(1)
    x.allocOdt(0, 1)
    x.allocOdtEntry(0, 0, len(names))
    x.setDaqPtr(0, 0, 0)
    for name in names:
        x.writeDaq(0xFF, 8, 0, measurement_address(name))
    x.setDaqListMode(0x10, 0, event, prescaler, 0)  # time stamps
    x.startStopDaqList(2, 0)  # select
    x.startStopSynch(1)  # start the selected lists together


def lost_by_timestamps(stamps: list[int], period_us: int) -> int:
    """ODTs missing between consecutive time stamps (a 32-bit counter of 1 us ticks)."""
    return sum(max(0, ((b - a) % 2**32) // period_us - 1) for a, b in zip(stamps, stamps[1:]))
