"""CanBridge on real python-can buses: virtual (in-process) and udp_multicast (between processes),
BLF log read back, can.logger + cantools decode, the TES client example, the monitor CLI."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from bench.can import (
    CanBridge,
    CommandSender,
    RunControl,
    SafeState,
    ThrottleSetpoint,
    ValveCommand,
    ensure_multicast_route,
    load_dbc,
)
from bench.can.commands import CanParams
from bench.config import ConfigError

ROOT = Path(__file__).resolve().parents[1]
DB = load_dbc()
GROUP = "239.74.163.2"
SIGNALS = {"engine.speed_rpm": 2000.0, "engine.map_kPa": 55.0, "engine.torque_Nm": 80.0, "throttle.angle_deg": 15.0,
           "throttle.setpoint_deg": 15.0, "valve.command": 0.0, "valve.position": 0.0, "brake.torque_Nm": 79.0}


def _channel() -> str:
    return f"test{random.randrange(1 << 30)}"


def _wait_rx(bridge: CanBridge, n: int, timeout_s: float = 5.0) -> None:
    t0 = time.monotonic()
    while bridge.rx_pending < n and time.monotonic() - t0 < timeout_s:
        time.sleep(0.002)
    assert bridge.rx_pending >= n, f"only {bridge.rx_pending} of {n} frames arrived"


def _drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (m := bus.recv(0.05)) is not None:
        out.append(m)
    return out


def test_virtual_bridge_publishes_status_frames_at_their_rates():
    ch = _channel()
    with CanBridge(f"virtual:{ch}") as bridge, can.Bus(interface="virtual", channel=ch) as client:
        for k in range(1001):
            bridge.publish(k * 1e-3, SIGNALS)
        got = _drain(client)
    counts: dict[int, int] = {}
    for m in got:
        counts[m.arbitration_id] = counts.get(m.arbitration_id, 0) + 1
    assert counts[0x200] == 101 and counts[0x205] == 101  # 100 Hz frames over 1 s (+ t = 0)
    assert counts[0x206] == 21 and counts[0x210] == 11  # valve 20 Hz, health 10 Hz (always sent)
    assert 0x20A not in counts  # analyser frame: no analyser signal in this run -> absent
    eng = DB.decode_message(0x200, got[0].data)
    assert eng["engine_speed_rpm"] == 2000.0 and eng["engine_map_kPa"] == 55.0
    assert bridge.tx_frames == len(got)


def test_commands_are_accepted_or_rejected_counted_and_reported_in_health():
    ch = _channel()
    snd = CommandSender()
    with CanBridge(f"virtual:{ch}") as bridge, can.Bus(interface="virtual", channel=ch) as client:
        sync, good = snd.frames(ThrottleSetpoint(22.5))  # the first frame of an id synchronises its counter
        bad_crc = can.Message(arbitration_id=0x100, data=bytes([good.data[0] ^ 0xFF]) + bytes(good.data[1:]),
                              is_extended_id=False)
        short = can.Message(arbitration_id=0x103, data=b"\x00\x01", is_extended_id=False)
        for m in (sync, good, bad_crc, short, good):  # the last one repeats the counter
            client.send(m)
        client.send(can.Message(arbitration_id=0x200, data=bytes(8), is_extended_id=False))  # a status id: ignored
        _wait_rx(bridge, 6)
        cmds = bridge.poll(0.0)
        assert cmds == [ThrottleSetpoint(22.5)]
        h = bridge.health
        assert h["can.rx_accepted"] == 1 and h["can.rx_rejected_bad_crc"] == 1 and h["can.rx_synchronised"] == 1
        assert h["can.rx_rejected_wrong_length"] == 1 and h["can.rx_rejected_stale_counter"] == 1
        assert bridge.received == 5 and bridge.rx_ignored == 1
        bridge.publish(0.0, SIGNALS)
        frames = {m.arbitration_id: m for m in _drain(client)}
    rx = DB.decode_message(0x211, frames[0x211].data, decode_choices=False)
    rx2 = DB.decode_message(0x212, frames[0x212].data, decode_choices=False)
    rx3 = DB.decode_message(0x213, frames[0x213].data, decode_choices=False)
    assert (rx["can_rx_rejected_bad_crc"], rx["can_rx_rejected_wrong_length"], rx2["can_rx_rejected_stale_counter"]) \
        == (1, 1, 1)
    assert rx3["can_rx_synchronised"] == 1
    hl = DB.decode_message(0x210, frames[0x210].data)
    assert hl["can_rx_accepted"] == 1 and str(hl["can_watchdog_state"]) == "armed" and str(hl["can_control_owner"]) == "can"
    assert str(hl["can_safe_state"]) == "inactive"


def test_watchdog_trips_in_simulated_time_gives_safe_state_and_recovers():
    ch = _channel()
    snd = CommandSender()
    with CanBridge(f"virtual:{ch}", params=CanParams(watchdog_timeout_s=0.5)) as bridge, \
            can.Bus(interface="virtual", channel=ch) as client:
        assert bridge.poll(10.0) == []  # no client yet: nothing trips
        for m in snd.frames(ThrottleSetpoint(30.0)):  # synchronising frame + the command
            client.send(m)
        _wait_rx(bridge, 2)
        assert bridge.poll(10.0) == [ThrottleSetpoint(30.0)]
        assert bridge.poll(10.5) == []  # exactly the timeout
        assert bridge.poll(10.501) == [SafeState()]  # throttle ramped to idle, valve closed, brake holds speed
        assert bridge.poll(11.0) == []  # reported once
        assert bridge.health["can.watchdog_state"] == 2 and bridge.health["can.watchdog_trips"] == 1
        bridge.publish(11.0, SIGNALS)
        hl = DB.decode_message(0x210, next(m for m in _drain(client) if m.arbitration_id == 0x210).data)
        assert str(hl["can_watchdog_state"]) == "tripped" and str(hl["can_safe_state"]) == "active"
        fresh = CommandSender(start=7)  # a restarted client: new counters
        client.send(fresh.message(ThrottleSetpoint(5.0)))
        client.send(fresh.message(ThrottleSetpoint(6.0)))
        _wait_rx(bridge, 2)
        assert bridge.poll(11.1) == [ThrottleSetpoint(6.0)]  # first re-synchronises, second applies
        assert bridge.health["can.watchdog_state"] == 1 and bridge.health["can.safe_state"] == 0
        for m in fresh.frames(RunControl("release")):  # a new id: synchronising frame first
            client.send(m)
        _wait_rx(bridge, 2)
        assert bridge.poll(11.2) == [RunControl("release")]
        assert bridge.health["can.watchdog_state"] == 0 and bridge.poll(20.0) == []  # released: no trip


def test_blf_log_reads_back_and_decodes_through_the_dbc(tmp_path):
    ch = _channel()
    blf = tmp_path / "run" / "can.blf"
    snd = CommandSender()
    with can.Bus(interface="virtual", channel=ch) as client:
        bridge = CanBridge(f"virtual:{ch}", blf_path=blf).open()
        try:
            for k in range(201):
                bridge.publish(k * 1e-3, SIGNALS)
                if k == 100:
                    for m in snd.frames(ThrottleSetpoint(12.0)) + snd.frames(ValveCommand(True, "falling", 0.5, True)):
                        client.send(m)
                    _wait_rx(bridge, 5)  # sync + throttle, sync + open + request taken back
                    assert len(bridge.poll(k * 1e-3)) == 2
            sent = bridge.tx_frames
        finally:
            bridge.close()
    msgs = list(can.BLFReader(blf))
    tx = [m for m in msgs if not m.is_rx]
    rx = [m for m in msgs if m.is_rx]
    assert len(tx) == sent and len(rx) == 5  # every received frame is logged, the synchronising ones too
    assert [m.arbitration_id for m in rx] == [0x100, 0x100, 0x103, 0x103, 0x103]
    for m in msgs:
        DB.decode_message(m.arbitration_id, m.data)  # every logged frame decodes
    assert DB.decode_message(0x200, tx[0].data)["engine_speed_rpm"] == 2000.0
    assert rx[0].timestamp - tx[0].timestamp == pytest.approx(0.1, abs=1e-5)  # simulated-time axis
    assert DB.decode_message(0x100, rx[0].data)["cmd_throttle_setpoint_deg"] == 12.0


def test_bad_interface_is_a_config_error_before_anything_opens():
    with pytest.raises(ConfigError, match="not a multicast group"):
        CanBridge("udp_multicast:10.1.2.3")
    with pytest.raises(ConfigError, match="unknown interface"):
        CanBridge("nosuchbus:0")


def test_no_stock_multicast_frame_is_sent_while_the_group_is_routed_off_lo(tmp_path, monkeypatch):
    """A host whose multicast follows its default route (eth0 here) would carry a stock python-can
    bus's frames onto its network: the check says so without sending anything (the route table is
    what an `ip` on such a host prints)."""
    import bench.can.interfaces as ifc

    ip = tmp_path / "ip"
    ip.write_text("#!/bin/sh\n"
                  'case "$*" in\n'
                  '  "route get "*) echo "multicast $3 dev eth0 src 192.0.2.2 uid 0" ;;\n'
                  '  "route show 224.0.0.0/4") echo "224.0.0.0/4 dev eth0 scope link" ;;\n'
                  "  *) exit 1 ;;\n"
                  "esac\n")
    ip.chmod(0o755)
    monkeypatch.setenv("PATH", f"{tmp_path}:{os.environ['PATH']}")

    def no_send(*a, **k):
        raise AssertionError("a multicast frame was sent while the group is routed through eth0")

    monkeypatch.setattr(ifc, "multicast_probe", no_send)
    reason = ifc.ensure_multicast_route(GROUP)
    assert reason and "routed through eth0" in reason and "not lo" in reason


# ------------------------------------------------------------------ between processes (udp_multicast)
@pytest.fixture(scope="module")
def multicast():
    reason = ensure_multicast_route(GROUP)
    if reason:
        pytest.skip(reason)


def _sigint_default() -> None:
    """In the child before exec: SIGINT as by default (a shell's background job ignores it, and
    python-can's logger, which the test stops with SIGINT, installs no handler of its own)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _iface() -> str:
    return f"udp_multicast:{GROUP}:{random.randint(40000, 50000)}"


BRIDGE_PROC = """
import sys, time
from bench.can import CanBridge
sig = {"engine.speed_rpm": 2000.0, "engine.map_kPa": 55.0, "valve.command": 1.0, "valve.position": 1.0}
with CanBridge(sys.argv[1]) as b:
    t0 = time.monotonic()
    while (t := time.monotonic() - t0) < float(sys.argv[2]):
        b.publish(t, sig)
        time.sleep(0.001)
    print(b.tx_frames)
"""


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def test_can_logger_records_a_bridge_in_another_process_and_cantools_decodes(multicast, tmp_path):
    iface = _iface()
    port = iface.rsplit(":", 1)[1]
    log = tmp_path / "file.log"
    logger = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "udp_multicast", "-c", GROUP,
                               "--bus-kwargs", f"port={port}", "-f", str(log)],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              env={**_env(), "PYTHONUNBUFFERED": "1"},
                              preexec_fn=_sigint_default)
    try:
        while "Can Logger" not in (line := logger.stdout.readline()) and line:  # joined the group
            pass
        out = subprocess.run([sys.executable, "-c", BRIDGE_PROC, iface, "0.5"], capture_output=True, text=True,
                             env=_env(), cwd=ROOT, timeout=30)
        assert out.returncode == 0, out.stderr
        time.sleep(0.3)
    finally:
        logger.send_signal(signal.SIGINT)
        logger.wait(10)
    lines = log.read_text().splitlines()
    assert len(lines) >= 0.8 * int(out.stdout)  # loss on loopback is not expected; allow slack
    dec = subprocess.run([sys.executable, "-m", "cantools", "decode", str(ROOT / "bench/can/bench.dbc")],
                         input=log.read_text(), capture_output=True, text=True, timeout=60)
    assert dec.returncode == 0, dec.stderr
    assert "bench_engine(" in dec.stdout and "engine_speed_rpm: 2000.0 rpm" in dec.stdout
    assert "engine_map_kPa: 55.0 kPa" in dec.stdout and "can_watchdog_state: off" in dec.stdout


def test_tes_client_in_another_process_takes_control_and_releases(multicast):
    iface = _iface()
    client = subprocess.Popen([sys.executable, str(ROOT / "examples/tes_client.py"), "--can", iface,
                               "--duration", "1.0", "--period-s", "0.02", "--edge", "falling"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
    got = []
    with CanBridge(iface, params=CanParams(watchdog_timeout_s=0.5)) as bridge:
        t0 = time.monotonic()
        while client.poll() is None and time.monotonic() - t0 < 30:
            t = time.monotonic() - t0
            bridge.publish(t, {**SIGNALS, "throttle.setpoint_deg": bridge.health["can.rx_accepted"]})
            got += bridge.poll(t)
            time.sleep(0.001)
        time.sleep(0.2)
        got += bridge.poll(time.monotonic() - t0)
        health = bridge.health
    out, err = client.communicate(timeout=10)
    assert client.returncode == 0, err
    throttle = [c for c in got if isinstance(c, ThrottleSetpoint)]
    assert got[0] == ValveCommand(False, "falling", 0.5, True)  # trigger configuration first
    assert len(throttle) >= 30 and all(10.0 - 0.01 <= c.angle_deg <= 20.0 + 0.01 for c in throttle)  # 15 +- 5 deg
    assert got[-1] == RunControl("release") and health["can.watchdog_state"] == 0
    assert not any(isinstance(c, SafeState) for c in got)
    assert sum(v for k, v in health.items() if k.startswith("can.rx_rejected_")) == 0
    assert "speed=2000.0 rpm" in out and "MAP=55.0 kPa" in out and "owner=can" in out


def test_monitor_cli_decodes_a_bridge_over_udp_multicast(multicast):
    iface = _iface()
    mon = subprocess.Popen([sys.executable, "-m", "bench.cli", "can", "monitor", "--can", iface, "--once",
                            "--duration", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           env=_env(), cwd=ROOT)
    assert "listening" in mon.stderr.readline()  # the bus is open
    subprocess.run([sys.executable, "-c", BRIDGE_PROC, iface, "0.5"], env=_env(), cwd=ROOT, timeout=30, check=True)
    time.sleep(0.2)
    mon.send_signal(signal.SIGINT)  # Ctrl-C ends the monitor with a final table
    out, err = mon.communicate(timeout=30)
    assert mon.returncode == 0, err
    assert "0x200 bench_engine" in out and "0x210 bench_health" in out
    speed = next(line for line in out.splitlines() if "engine_speed_rpm" in line)
    assert speed.split()[1] == "2000" and "rpm" in speed


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGHUP, 129), (signal.SIGINT, 0)])
def test_monitor_ends_on_a_signal_with_its_table_and_the_signals_exit_code(sig, code):
    """SPEC 17: SIGTERM 143, SIGHUP 129 (the final table printed); Ctrl-C is how a monitor without
    --duration is ended: 0."""
    mon = subprocess.Popen([sys.executable, "-m", "bench.cli", "can", "monitor", "--can", f"virtual:{_channel()}"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), cwd=ROOT,
                           preexec_fn=_sigint_default)
    assert "listening" in mon.stderr.readline()
    mon.send_signal(sig)
    out, err = mon.communicate(timeout=30)
    assert mon.returncode == code, err
    assert "(no frames received)" in out and "Traceback" not in err


def test_dbc_generator_has_a_real_command_line(tmp_path):
    """python -m bench.can.dbc --help prints its usage (it wrote a DBC named --help); OUT must be a .dbc."""
    run = [sys.executable, "-m", "bench.can.dbc"]
    r = subprocess.run([*run, "--help"], capture_output=True, text=True, env=_env(), cwd=tmp_path, timeout=60)
    assert r.returncode == 0 and "usage: python -m bench.can.dbc" in r.stdout and list(tmp_path.iterdir()) == []
    for bad, says in ((["--out"], "unrecognized arguments: --out"), (["map.txt"], "a DBC file's name ends in .dbc"),
                      ([str(tmp_path / "no" / "x.dbc")], "cannot write it (No such file or directory)")):
        r = subprocess.run([*run, *bad], capture_output=True, text=True, env=_env(), cwd=tmp_path, timeout=60)
        assert r.returncode == 2 and says in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert list(tmp_path.iterdir()) == []
    r = subprocess.run([*run, str(tmp_path / "bench.dbc")], capture_output=True, text=True, env=_env(), timeout=60)
    assert r.returncode == 0 and (tmp_path / "bench.dbc").read_text() == (ROOT / "bench/can/bench.dbc").read_text()
