"""XCP on TCP (``--xcp tcp[:PORT]``): the LEN/CTR framing on a stream, sessions bound to their
connection, bad frames, and pyxcp's TCP transport against a running bench."""

from __future__ import annotations

import socket
import struct
import time

import pytest

from bench.assembly import Bench
from bench.config import ConfigError
from bench.params import load_params
from bench.xcp.protocol import Cmd, Err
from bench.xcp.slave import XcpSlave
from bench.xcp.transport import TCP_MAX_CONNECTIONS, TcpXcp, parse_spec

pyxcp = pytest.importorskip("pyxcp")


@pytest.fixture(scope="module")
def bench():
    return Bench(load_params("sine_load"))


@pytest.fixture
def tcp(bench):
    slave = XcpSlave(bench, dt_s=1e-3, transport="TCP")
    slave.on_step(0.0)
    t = TcpXcp(slave, "127.0.0.1", 0)
    t.start()
    yield slave, t
    t.close()


class Client:
    """A plain TCP master: each packet with its LEN, CTR header (ASAM XCP on Ethernet)."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5.0)
        self.ctr = 0
        self.buf = b""

    def send(self, *packet: int) -> None:
        self.ctr += 1
        self.sock.sendall(struct.pack("<HH", len(packet), self.ctr) + bytes(packet))

    def recv(self) -> tuple[int, bytes]:
        while len(self.buf) < 4 or len(self.buf) < 4 + struct.unpack_from("<H", self.buf)[0]:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError("closed")
            self.buf += chunk
        n, ctr = struct.unpack_from("<HH", self.buf)
        packet, self.buf = self.buf[4:4 + n], self.buf[4 + n:]
        return ctr, packet

    def ask(self, *packet: int) -> bytes:
        self.send(*packet)
        return self.recv()[1]

    def close(self) -> None:
        self.sock.close()


def test_spec_tcp_is_loopback_unless_allowed():
    assert parse_spec("tcp") == ("tcp", "127.0.0.1", 5555)
    assert parse_spec("tcp:6000") == ("tcp", "127.0.0.1", 6000)
    with pytest.raises(ConfigError, match="not the loopback address.*tcp:PORT"):
        parse_spec("tcp:0.0.0.0:6000")
    assert parse_spec("tcp:0.0.0.0:6000", allow_remote=True) == ("tcp", "0.0.0.0", 6000)
    with pytest.raises(ConfigError, match=r"tcp\[:PORT\]"):
        parse_spec("tcpx")


def test_framing_counter_and_session_bound_to_the_connection(tcp, bench):
    slave, t = tcp
    a, b = Client(t.address[1]), Client(t.address[1])
    try:
        a.send(Cmd.CONNECT, 0)
        a.send(Cmd.GET_STATUS)  # two packets back to back on the stream
        (c1, r1), (c2, r2) = a.recv(), a.recv()
        assert r1[0] == 0xFF and r1[3] == 255 and r2[0] == 0xFF and (c1, c2) == (1, 2)  # the slave's CTR counts
        assert b.ask(Cmd.DISCONNECT) == bytes([0xFE, Err.ACCESS_DENIED])  # another connection: refused
        assert slave.connected and a.ask(Cmd.GET_STATUS)[0] == 0xFF
        assert list(slave.foreign_packets.values()) == [1]
        a.close()  # the master's connection goes: its session ends
        deadline = time.monotonic() + 5.0
        while slave.connected and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not slave.connected and slave.sessions[-1]["ended"] == "TCP connection closed"
        assert b.ask(Cmd.CONNECT, 0)[0] == 0xFF  # now b may
    finally:
        a.close()
        b.close()


def test_a_bad_frame_closes_that_connection_only(tcp):
    slave, t = tcp
    a, bad = Client(t.address[1]), Client(t.address[1])
    try:
        assert a.ask(Cmd.CONNECT, 0)[0] == 0xFF
        bad.sock.sendall(struct.pack("<HH", 0, 1))  # LEN 0: the stream's framing is lost
        assert bad.sock.recv(16) == b""  # closed by the slave
        bad.close()
        bad = Client(t.address[1])
        bad.sock.sendall(struct.pack("<HH", 300, 1) + bytes(300))  # over MAX_CTO
        assert bad.sock.recv(16) == b""
        assert t.bad_frames == 2
        assert a.ask(Cmd.GET_STATUS)[0] == 0xFF  # the master's connection goes on
    finally:
        a.close()
        bad.close()


def test_connections_beyond_the_limit_are_closed_and_counted(tcp):
    slave, t = tcp
    clients = [Client(t.address[1]) for _ in range(TCP_MAX_CONNECTIONS + 1)]
    try:
        assert clients[0].ask(Cmd.CONNECT, 0)[0] == 0xFF
        for c in clients[1:TCP_MAX_CONNECTIONS]:
            assert c.ask(Cmd.GET_STATUS) == bytes([0xFE, Err.ACCESS_DENIED])
        clients[-1].send(Cmd.GET_STATUS)
        with pytest.raises((ConnectionError, OSError)):
            clients[-1].recv()
        assert t.connections_refused == 1 and t.connections_total == TCP_MAX_CONNECTIONS
    finally:
        for c in clients:
            c.close()


@pytest.fixture(scope="module")
def live():
    from bench.background import BackgroundRun

    run = BackgroundRun(load_params("sine_load", ["experiment.frequency_Hz=1.0"]), speed="2", duration_s=600.0,
                        write_files=False, xcp="tcp:0")
    yield run.server
    run.stop()
    run.join()


def test_pyxcp_over_tcp_reads_writes_checksums_and_measures(live):
    from pyxcp.checksum import check

    from bench.xcp.memory import CALIBRATION_BASE, SLOT, measurement_address
    from bench.xcp.pyxcp_master import DaqCollector, start_daq, udp_master

    server = live
    assert server.kind == "tcp" and server.address[0] == "127.0.0.1"
    collector = DaqCollector()
    with udp_master(server.address[1], protocol="TCP", policy=collector) as x:
        r = x.connect()
        assert r.maxCto == 255 and r.resource.calpag
        a2l = x.identifier(4)
        assert "/begin XCP_ON_TCP_IP" in a2l and f"0x0104 {server.address[1]} ADDRESS" in a2l
        speed = struct.unpack("<d", x.shortUpload(8, measurement_address("engine.speed_rpm")))[0]
        assert 1900.0 < speed < 2100.0
        address = server.slave.characteristic_address("engine.wall_wetting.tau_s")
        x.setMta(address)
        x.download(struct.pack("<d", 0.2))
        deadline = time.monotonic() + 10.0
        while not server.calibration_log and time.monotonic() < deadline:
            time.sleep(0.01)
        assert server.calibration_log[-1]["name"] == "engine.wall_wetting.tau_s"
        assert server.calibration_log[-1]["new"] == 0.2 and server.calibration_log[-1]["by"].startswith("TCP 127.0.0.1:")
        n = SLOT * len(server.slave.chars)
        x.setMta(CALIBRATION_BASE)
        page = b"".join(x.upload(min(248, n - i)) for i in range(0, n, 248))
        x.setMta(CALIBRATION_BASE)
        assert x.buildChecksum(n).checksum == check(page, "XCP_CRC_32")
        start_daq(x, ["engine.speed_rpm"], event=2)  # the log event (20 Hz)
        time.sleep(1.0)
        x.startStopSynch(0)
        x.disconnect()
    rows = collector.decode(1)
    assert len(rows) >= 5 and all(1800.0 < v[0] < 2200.0 for _, v in rows)
    assert server.report()["transport"] == "tcp" and server.report()["bad_frames"] == 0


def test_a_port_in_use_is_a_clear_error(tcp):
    slave, t = tcp
    with pytest.raises(ConfigError, match=rf"--xcp tcp:127.0.0.1:{t.address[1]}: cannot listen .*choose another port"):
        TcpXcp(slave, "127.0.0.1", t.address[1])
    assert slave.send_dto == t.send_packets  # the failed one took nothing over
