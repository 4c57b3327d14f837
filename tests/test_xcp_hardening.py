"""XCP sessions belong to their master; every buffer and the DAQ output are bounded; plug-ins and
binds are checked when the run starts. Real UDP sockets on 127.0.0.1 against the slave's own
transport (and pyxcp against a running bench where a master is natural)."""

from __future__ import annotations

import socket
import struct

import pytest

from bench.config import ConfigError
from bench.assembly import Bench
from bench.params import load_params
from bench.xcp.memory import INFO_BASE, measurement_address
from bench.xcp.protocol import Cmd, Err, Resource
from bench.xcp.seedkey import HmacSha256Key, load_plugin
from bench.xcp.slave import MAX_ENTRIES, MAX_KEY, MAX_ODT_PER_S, XcpSlave
from bench.xcp.transport import UdpXcp, parse_spec

OK = b"\xff"


def denied(code: Err) -> bytes:
    return bytes([0xFE, code])


@pytest.fixture(scope="module")
def bench():
    return Bench(load_params("sine_load"))


class Master:
    """A raw XCP-on-UDP master: one socket of its own on 127.0.0.1."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(5.0)
        self.port, self.ctr = port, 0

    def send(self, *packets: bytes) -> None:
        data = b""
        for p in packets:
            self.ctr += 1
            data += struct.pack("<HH", len(p), self.ctr & 0xFFFF) + p
        self.sock.sendto(data, ("127.0.0.1", self.port))

    def ask(self, *b: int) -> bytes:
        self.send(bytes(b))
        while True:
            data = self.sock.recv(4096)
            n = struct.unpack_from("<H", data)[0]
            packet = data[4:4 + n]
            if packet[0] in (0xFF, 0xFE):  # a response or an error, not a DAQ packet
                return packet

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def udp(bench):
    made = []

    def make(**kw):
        slave = XcpSlave(bench, dt_s=1e-3, **kw)
        slave.on_step(0.0)
        t = UdpXcp(slave, "127.0.0.1", 0)
        t.start()
        made.append(t)
        return slave, t

    yield make
    for t in made:
        t.close()


def _short_download(address: int, value: float) -> tuple[int, ...]:
    return (Cmd.SHORT_DOWNLOAD, 8, 0, 0, *struct.pack("<I", address), *struct.pack("<d", value))


# ------------------------------------------------------------------ sessions belong to their master
def test_another_socket_cannot_write_or_end_the_masters_session(udp, bench):
    slave, t = udp()
    a, b = Master(t.address[1]), Master(t.address[1])
    try:
        assert a.ask(Cmd.CONNECT, 0)[0] == 0xFF
        address = slave.characteristic_address("engine.wall_wetting.tau_s")
        tau0 = float(bench.parts["engine"].constants.film.tau_s)
        assert b.ask(*_short_download(address, 0.5)) == denied(Err.ACCESS_DENIED)
        assert b.ask(Cmd.DISCONNECT) == denied(Err.ACCESS_DENIED)
        assert b.ask(Cmd.CONNECT, 0) == denied(Err.ACCESS_DENIED)  # nor take the session over
        slave.on_step(0.001)
        assert float(bench.parts["engine"].constants.film.tau_s) == tau0  # nothing written
        assert slave.connected and a.ask(Cmd.GET_STATUS)[0] == 0xFF  # the master's session goes on
        who_b = f"UDP 127.0.0.1:{b.sock.getsockname()[1]}"
        assert slave.foreign_packets == {who_b: 3}
        # the master's own write is applied and names the master
        assert a.ask(*_short_download(address, tau0 * 0.5)) == OK
        slave.on_step(0.002)
        who_a = f"UDP 127.0.0.1:{a.sock.getsockname()[1]}"
        assert slave.calibration_log[-1]["by"] == who_a and slave.calibration_log[-1]["new"] == tau0 * 0.5
        assert a.ask(*_short_download(address, tau0)) == OK  # (the module's bench is shared: put it back)
        slave.on_step(0.003)
        assert a.ask(Cmd.DISCONNECT) == OK
        # after the master's DISCONNECT another master may connect
        assert b.ask(Cmd.CONNECT, 0)[0] == 0xFF
        stats = slave.stats()
        assert [s["master"] for s in stats["sessions"]] == [who_a, who_b]
        assert stats["sessions"][0]["ended"] == "DISCONNECT" and stats["sessions"][1]["ended"] is None
    finally:
        a.close()
        b.close()


def test_unlock_opens_the_masters_session_only(udp, bench):
    plugin = HmacSha256Key("s3cret")
    slave, t = udp(seed_key=plugin)
    a, b = Master(t.address[1]), Master(t.address[1])
    try:
        a.ask(Cmd.CONNECT, 0)
        r = a.ask(Cmd.GET_SEED, 0, Resource.CAL_PAG)
        key = plugin.key(Resource.CAL_PAG, r[2:2 + r[1]])
        assert a.ask(Cmd.UNLOCK, len(key), *key) == bytes([0xFF, 0])
        address = slave.characteristic_address("brake.kp_per_rpm")
        assert b.ask(*_short_download(address, 0.003)) == denied(Err.ACCESS_DENIED)
        assert b.ask(Cmd.SET_CAL_PAGE, 0x03, 0, 1) == denied(Err.ACCESS_DENIED)
        assert b.ask(Cmd.COPY_CAL_PAGE, 0, 1, 0, 0) == denied(Err.ACCESS_DENIED)
        slave.on_step(0.001)
        assert slave.calibration_log == [] and slave.ecu_page == 0
        assert slave.stats()["sessions"][0]["unlocked"] == ["CAL_PAG"]
    finally:
        a.close()
        b.close()


def test_unlock_key_buffer_is_bounded_and_reset(bench):
    s = XcpSlave(bench, dt_s=1e-3, seed_key=HmacSha256Key("k"))
    s.handle(bytes([Cmd.CONNECT, 0]))
    s.handle(bytes([Cmd.GET_SEED, 0, Resource.CAL_PAG]))
    part = bytes([Cmd.UNLOCK, 255]) + bytes(253)
    assert s.handle(part) == [bytes([0xFF, Resource.CAL_PAG])]  # 253 of 255 bytes: waiting for 2 more
    for _ in range(100):  # the same "255 remaining" again is not the continuation: starts over
        s.handle(part)
        assert len(s._key_buf) <= MAX_KEY
    assert s.errors["SEQUENCE"] == 100 and s._key_buf == b""
    assert s.connected  # (a broken sequence is not a wrong key)


# ------------------------------------------------------------------ the transport counts and bounds
def test_bad_datagrams_counted_once_each(udp):
    slave, t = udp()
    m = Master(t.address[1])
    try:
        for _ in range(20):
            m.sock.sendto(struct.pack("<HH", 50, 1) + b"\xff\x00", ("127.0.0.1", t.address[1]))  # LEN past the end
        assert m.ask(Cmd.CONNECT, 0)[0] == 0xFF  # (answered after the 20: all of them were read)
        assert t.stats()["bad_frames"] == 20 and t.stats()["datagrams_in"] == 21
    finally:
        m.close()


def test_commands_beyond_the_step_budget_are_dropped_and_counted(udp):
    slave, t = udp()
    m = Master(t.address[1])
    try:
        m.ask(Cmd.CONNECT, 0)
        slave.on_step(0.001)  # a fresh budget
        n = slave.commands_per_step
        assert n == 8  # 8000 per simulated second at 1 ms
        m.send(*[bytes([Cmd.GET_STATUS])] * 100)  # one datagram of 100 commands
        answers = 0
        m.sock.settimeout(1.0)
        try:
            while True:
                m.sock.recv(4096)
                answers += 1
        except socket.timeout:
            pass
        assert answers == n and slave.dropped_budget == 100 - n
        assert slave.input_stats() == {"handled": 1 + n, "dropped": 100 - n, "budget_per_step": n}
    finally:
        m.close()


# ------------------------------------------------------------------ DAQ
def _daq_list(s, entries, *, event=0, lists=1):
    assert s.handle(bytes([Cmd.FREE_DAQ])) == [OK]
    assert s.handle(bytes([Cmd.ALLOC_DAQ, 0, *struct.pack("<H", lists)])) == [OK]
    for i in range(lists):
        assert s.handle(bytes([Cmd.ALLOC_ODT, 0, *struct.pack("<H", i), 1])) == [OK]
    for i in range(lists):
        assert s.handle(bytes([Cmd.ALLOC_ODT_ENTRY, 0, *struct.pack("<H", i), 0, len(entries)])) == [OK]
    out = []
    for i in range(lists):
        s.handle(bytes([Cmd.SET_DAQ_PTR, 0, *struct.pack("<H", i), 0, 0]))
        out.append([s.handle(bytes([Cmd.WRITE_DAQ, 0xFF, n, 0, *struct.pack("<I", a)]))[0] for a, n in entries])
        s.handle(bytes([Cmd.SET_DAQ_LIST_MODE, 0x10, *struct.pack("<H", i), *struct.pack("<H", event), 1, 0]))
    return out


def test_daq_entry_in_the_info_region_is_refused_at_write_daq(bench):
    s = XcpSlave(bench, dt_s=1e-3)
    s.handle(bytes([Cmd.CONNECT, 0]))
    s.handle(bytes([Cmd.GET_ID, 0]))  # the info region now holds the identification text
    [written] = _daq_list(s, [(INFO_BASE + 0x18, 8)])
    assert written == [denied(Err.ACCESS_DENIED)]
    # the list is incomplete: START refuses it, nothing runs, nothing can fail later
    assert s.handle(bytes([Cmd.START_STOP_DAQ_LIST, 1, 0, 0])) == [denied(Err.DAQ_CONFIG)]
    # an entry that got in some other way is checked again at START
    s.daq[0].odts[0][0] = (INFO_BASE + 0x18, 8)
    assert s.handle(bytes([Cmd.START_STOP_DAQ_LIST, 1, 0, 0])) == [denied(Err.ACCESS_DENIED)]
    assert not any(d.running for d in s.daq)


def test_daq_on_measurements_survives_get_id_repointing_the_info_region(bench):
    s = XcpSlave(bench, dt_s=1e-3)
    sent = []
    s.send_dto = lambda packets: sent.extend(packets) or 0
    s.handle(bytes([Cmd.CONNECT, 0]))
    s.handle(bytes([Cmd.GET_ID, 0]))
    [written] = _daq_list(s, [(measurement_address("engine.speed_rpm"), 8), (s.characteristic_address(
        "brake.kp_per_rpm"), 8)])
    assert written == [OK, OK]
    assert s.handle(bytes([Cmd.START_STOP_DAQ_LIST, 1, 0, 0]))[0][0] == 0xFF
    s.handle(bytes([Cmd.GET_ID, 1]))  # the info region shrinks: no DAQ entry points there
    for k in range(1, 11):
        s.on_step(k * 1e-3)
    assert len(sent) == 10 and not s.daq_errors and s.daq[0].running


def test_daq_output_is_limited_per_simulated_second(bench):
    s = XcpSlave(bench, dt_s=1e-3)
    s.handle(bytes([Cmd.CONNECT, 0]))
    _daq_list(s, [(measurement_address("engine.speed_rpm"), 8)], event=0, lists=63)  # 63 lists on the 1 kHz event
    answers = [s.handle(bytes([Cmd.START_STOP_DAQ_LIST, 1, *struct.pack("<H", i)]))[0] for i in range(63)]
    fit = int(MAX_ODT_PER_S // 1000)  # one ODT per step each
    assert [a[0] for a in answers[:fit]] == [0xFF] * fit
    assert answers[fit:] == [denied(Err.MEMORY_OVERFLOW)] * (63 - fit)
    assert sum(d.running for d in s.daq) == fit
    # START_STOP_SYNCH of selected lists is held to the same limit: all or nothing
    s.handle(bytes([Cmd.START_STOP_SYNCH, 0]))
    for i in range(63):
        s.handle(bytes([Cmd.START_STOP_DAQ_LIST, 2, *struct.pack("<H", i)]))
    assert s.handle(bytes([Cmd.START_STOP_SYNCH, 1])) == [denied(Err.MEMORY_OVERFLOW)]
    assert not any(d.running for d in s.daq)


def test_alloc_odt_entry_again_replaces_the_odts_entries(bench):
    s = XcpSlave(bench, dt_s=1e-3)
    s.handle(bytes([Cmd.CONNECT, 0]))
    s.handle(bytes([Cmd.ALLOC_DAQ, 0, 1, 0]))
    s.handle(bytes([Cmd.ALLOC_ODT, 0, 0, 0, 1]))
    for _ in range(16):  # 255 entries sixteen times on one ODT: 255 in use, not 4080
        assert s.handle(bytes([Cmd.ALLOC_ODT_ENTRY, 0, 0, 0, 0, 255])) == [OK]
    assert s._entries == 255 and len(s.daq[0].odts[0]) == 255
    # the limit is over all lists, and its message says so
    s.handle(bytes([Cmd.FREE_DAQ]))
    s.handle(bytes([Cmd.ALLOC_DAQ, 0, 20, 0]))
    for i in range(20):
        s.handle(bytes([Cmd.ALLOC_ODT, 0, i, 0, 1]))
    results = [s.handle(bytes([Cmd.ALLOC_ODT_ENTRY, 0, i, 0, 0, 255]))[0] for i in range(20)]
    fit = MAX_ENTRIES // 255
    assert results[:fit] == [OK] * fit and results[fit] == denied(Err.MEMORY_OVERFLOW)


# ------------------------------------------------------------------ checked when the run starts
@pytest.mark.parametrize("spec, says", [
    ("os:getcwd", "failed: TypeError"),  # takes no arguments
    ("os:getpid", "failed: TypeError"),
    ("operator:is_", "returned bool"),
    ("builtins:print", "returned NoneType"),
])
def test_seed_key_plugin_is_tried_at_start(spec, says):
    with pytest.raises(ConfigError, match=says):
        load_plugin(spec)


def test_seed_key_plugin_with_a_wrong_key_size_is_refused(tmp_path, monkeypatch, bench):
    (tmp_path / "lab_keys.py").write_text("def empty(resource, seed):\n    return b''\n\n"
                                          "def huge(resource, seed):\n    return bytes(300)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ConfigError, match="returned 0 bytes; a key has 1..255"):
        load_plugin("lab_keys:empty")
    with pytest.raises(ConfigError, match="returned 300 bytes"):
        load_plugin("lab_keys:huge")
    with pytest.raises(ConfigError, match="returned str"):  # an object given through the API is tried too
        XcpSlave(bench, dt_s=1e-3, seed_key=lambda resource, seed: "text")


def test_cli_refuses_getcwd_before_the_run_writes_anything(tmp_path, capsys):
    from bench.cli.__main__ import main

    code = main(["run", "sine_load", "--out", str(tmp_path / "r"), "--xcp", "udp:0", "--xcp-key", "os:getcwd",
                 "--duration", "0.1"])
    assert code == 2 and not (tmp_path / "r").exists()
    assert "--xcp-key 'os:getcwd'" in capsys.readouterr().err


def test_a_non_loopback_bind_needs_allow_remote(caplog):
    with pytest.raises(ConfigError, match="--xcp-allow-remote"):
        parse_spec("udp:0.0.0.0:5555")
    with pytest.raises(ConfigError, match="not the loopback address"):
        parse_spec("udp:192.0.2.7:5555")
    assert parse_spec("udp:0.0.0.0:5555", allow_remote=True) == ("udp", "0.0.0.0", 5555)
    assert parse_spec("udp:127.0.0.2:5555") == ("udp", "127.0.0.2", 5555)  # (all of 127/8 is loopback)
    assert parse_spec("udp:localhost:5555") == ("udp", "localhost", 5555)


def test_cli_xcp_allow_remote_flag_reaches_the_check(tmp_path, capsys):
    from bench.cli.__main__ import main

    code = main(["run", "sine_load", "--out", str(tmp_path / "r"), "--xcp", "udp:0.0.0.0:0", "--duration", "0.1"])
    assert code == 2 and "--xcp-allow-remote" in capsys.readouterr().err and not (tmp_path / "r").exists()


# ------------------------------------------------------------------ a running bench, pyxcp as the master
def test_get_id_after_a_daq_start_cannot_fail_the_run():
    pytest.importorskip("pyxcp")
    from pyxcp.types import XcpResponseError

    from bench.xcp.pyxcp_master import udp_master
    from bench.background import BackgroundRun

    run = BackgroundRun(load_params("sine_load"), speed="realtime", duration_s=600.0, write_files=False)
    try:
        with udp_master(run.port) as x:
            x.connect()
            x.identifier(0)
            x.freeDaq()
            x.allocDaq(1)
            x.allocOdt(0, 1)
            x.allocOdtEntry(0, 0, 1)
            x.setDaqPtr(0, 0, 0)
            with pytest.raises(XcpResponseError):  # the info region: refused here, not later on the loop
                x.writeDaq(0xFF, 8, 0, INFO_BASE + 0x18)
            x.setDaqPtr(0, 0, 0)
            x.writeDaq(0xFF, 8, 0, measurement_address("engine.speed_rpm"))
            x.setDaqListMode(0x10, 0, 0, 1, 0)
            x.startStopDaqList(1, 0)
            x.identifier(1)  # re-points the info region
            steps = run.server.slave.steps
            while run.server.slave.steps < steps + 200:  # DAQ samples on 200 more loop steps
                x.getStatus()
            x.startStopSynch(0)
            x.disconnect()
    finally:
        run.stop()
        res = run.join()
    assert res.outcome == "interrupted" and res.reason == "stop requested"
    assert not run.server.slave.daq_errors and run.server.slave.odts_sent >= 200
