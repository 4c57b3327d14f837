"""Faults and the engine's stall on CAN: the E2E-protected fault command (cmd_fault),
run-control ``restart``, the ``can_silence`` fault (the bench sends nothing, keeps receiving
and counts what it left out), and NaN on the bus as J1939's "not available" (all bits set),
never 0. A real Bench, python-can's virtual bus and the loopback udp_multicast bus, the shipped
DBC read back by cantools."""

from __future__ import annotations

import json
import math
import random
import threading
import time

import can
import cantools
import pytest

from bench.can import (
    CanBridge,
    CommandSender,
    FaultCommand,
    KeepAlive,
    RunControl,
    SafeState,
    ThrottleSetpoint,
    decode_status,
)
from bench.can.commands import (
    BrakeCommand,
    CanParams,
    CommandState,
    Synchronised,
    Unconfirmed,
    command_crc,
    decode_command,
    encode_command,
)
from bench.can.dbc import DBC_PATH, NOT_AVAILABLE, load_dbc
from bench.cli.can import Monitor
from bench.config import ConfigError
from bench.assembly import Bench
from bench.faults import FAULT_NAMES
from bench.params import load_params

DB = cantools.database.load_file(str(DBC_PATH), database_format="dbc", strict=True)  # as a user's tool reads it
DT = 1e-3


def _channel() -> str:
    return f"faults{random.randrange(1 << 30)}"


def _drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (m := bus.recv(0)) is not None:
        out.append(m)
    return out


# ----------------------------------------------------------------------------- the fault command frame
@pytest.mark.parametrize("action", ["on", "off", "release"])
def test_every_fault_and_action_round_trips_with_its_code_from_the_dbc_value_table(action):
    m = DB.get_message_by_name("cmd_fault")
    for code, name in enumerate(FAULT_NAMES):
        state = CommandState()
        snd = CommandSender(DB)
        got = [decode_command(f, DB, state) for f in snd.frames(FaultCommand(name, action))]
        assert isinstance(got[0], Synchronised) and got[1:] == [FaultCommand(name, action)]
        dec = DB.decode_message(m.frame_id, snd.message(FaultCommand(name, action)).data)
        assert str(dec["cmd_fault_code"]) == name and str(dec["cmd_fault_action"]) == action
        assert int(DB.decode_message(m.frame_id, snd.message(FaultCommand(name, action)).data,
                                     decode_choices=False)["cmd_fault_code"]) == code


def test_a_changed_fault_command_applies_only_when_the_next_frame_repeats_it():
    """One frame -- a client's glitch, a stray frame with a right CRC and counter -- cannot switch
    a fault: the change waits for its repetition (E2E confirmation, as the brake frame)."""
    state = CommandState()
    snd = CommandSender(DB)
    assert [type(decode_command(f, DB, state)) for f in snd.frames(KeepAlive("cmd_fault"))] \
        == [Synchronised, KeepAlive]
    one = snd.message(FaultCommand("misfire", "on"))
    assert isinstance(decode_command(one, DB, state), Unconfirmed)  # alone: nothing switches
    assert decode_command(snd.message(FaultCommand("misfire", "on")), DB, state) == FaultCommand("misfire", "on")
    assert decode_command(snd.message(FaultCommand("misfire", "on")), DB, state) == FaultCommand("misfire", "on")
    # a stray frame with the next counter and a valid CRC, for another fault
    # (the sender used counters 0..4 of the id; a stray frame with 5 steals the client's next one)
    stray = encode_command(FaultCommand("can_silence", "on"), 5, DB)
    assert isinstance(decode_command(stray, DB, state), Unconfirmed)
    snd.message(KeepAlive("cmd_fault"))  # (the client's frame 5, lost to the stray's counter)
    change = snd.frames(FaultCommand("misfire", "off"))
    assert len(change) == 2  # the sender sends a change twice
    assert [decode_command(f, DB, state) for f in change] == [Unconfirmed(0x105), FaultCommand("misfire", "off")]
    # plausibility: a keep-alive (action none) carries fault code 0, a code beyond the faults is rejected
    data = bytearray(encode_command(KeepAlive("cmd_fault"), 8, DB).data)
    data[2] |= 0x30  # fault code 3 with action none
    data[0:2] = command_crc(0x105, data).to_bytes(2, "little")
    r = decode_command(can.Message(arbitration_id=0x105, data=bytes(data), is_extended_id=False), DB, state)
    assert getattr(r, "reason", None) == "out_of_range"


def test_fault_command_names_what_is_wrong():
    with pytest.raises(ConfigError, match="unknown; the faults are intake_leak"):
        FaultCommand("flat_tyre")
    with pytest.raises(ConfigError, match="on, off, release"):
        FaultCommand("misfire", "maybe")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="on, off, release"):
        FaultCommand("misfire", "none")  # type: ignore[arg-type]  # (that is KeepAlive("cmd_fault"))
    assert FaultCommand("misfire", "on").on is True and FaultCommand("misfire", "off").on is False
    assert FaultCommand("misfire", "release").on is None


def test_the_watchdog_and_a_release_put_the_faults_a_client_forced_back_to_their_schedule():
    bridge = CanBridge("virtual:faults-release", params=CanParams(watchdog_timeout_s=0.5))
    snd = CommandSender(DB)
    got = [c for cmd in (FaultCommand("misfire", "on"), FaultCommand("intake_leak", "off"),
                         FaultCommand("map_sensor_offset", "on"), FaultCommand("map_sensor_offset", "release"))
           for m in snd.frames(cmd) for c in bridge.handle(m, 1.0)]
    assert got == [FaultCommand("misfire", "on"), FaultCommand("intake_leak", "off"),
                   FaultCommand("map_sensor_offset", "on"), FaultCommand("map_sensor_offset", "release")]
    assert bridge.stats()["faults_forced"] == ["misfire", "intake_leak"]
    assert bridge.poll(1.6) == [SafeState(), FaultCommand("misfire", "release"), FaultCommand("intake_leak", "release")]
    assert bridge.stats()["faults_forced"] == [] and bridge.poll(2.0) == []
    snd.resync()
    got = [c for m in snd.frames(FaultCommand("can_silence", "on")) + snd.frames(RunControl("release"))
           for c in bridge.handle(m, 3.0)]
    assert got == [FaultCommand("can_silence", "on"), RunControl("release"), FaultCommand("can_silence", "release")]


# ----------------------------------------------------------------------------- on a running bench
class _Rig:
    """A Bench, its CanBridge on a virtual bus and a client on the same bus, stepped as the
    runner does: poll and apply the commands, step, publish."""

    def __init__(self, params, watchdog_timeout_s: float = 0.5):
        self.bench = Bench(params)
        self.bench.reset(0.0)
        ch = _channel()
        self.bridge = CanBridge(f"virtual:{ch}", params=CanParams(watchdog_timeout_s=watchdog_timeout_s)).open()
        self.client = can.Bus(interface="virtual", channel=ch)
        self.sender = CommandSender(DB)
        self.k = 0
        self.received: list[tuple[float, can.Message]] = []  # (simulated time of the publish, frame)
        self.applied: list = []
        self.sent = 0

    def _send(self, msgs) -> None:
        """Send, then wait (wall time) until the bridge's RX thread has queued them: the steps
        run far faster than real time, the frames must reach the poll of this simulated instant."""
        for m in msgs:
            self.client.send(m)
            self.sent += 1
        t0 = time.monotonic()
        while self.bridge.stats()["polled"] + self.bridge.rx_pending < self.sent:
            assert time.monotonic() - t0 < 10.0, "the bridge did not receive the client's frames"
            time.sleep(0.0002)

    def send(self, cmd) -> None:
        self._send(self.sender.frames(cmd))

    def run(self, seconds: float, keep_alive_s: float | None = 0.1, each=None) -> dict:
        s = self.bench.last
        for _ in range(round(seconds / DT)):
            t = self.k * DT
            if keep_alive_s and self.k % round(keep_alive_s / DT) == 0:
                self._send([self.sender.message(KeepAlive("cmd_run_control"))])
            for cmd in self.bridge.poll(t):
                self.applied.append(cmd)
                self.bench.apply_command(cmd, t)
            s = self.bench.step(t, DT)
            self.k += 1
            self.bridge.publish(self.k * DT, s)
            self.received += [(self.k * DT, m) for m in _drain(self.client)]
            if each is not None:
                each(self.k * DT, s)
        return s

    def close(self) -> None:
        self.client.shutdown()
        self.bridge.close()


@pytest.fixture
def rig_factory():
    rigs = []

    def make(*overrides, **kw):
        rigs.append(_Rig(load_params("stationary", list(overrides)), **kw))
        return rigs[-1]

    yield make
    for r in rigs:
        r.close()


def test_a_fault_command_over_can_switches_the_fault_on_the_bench_and_run_json_says_by_can(rig_factory):
    rig = rig_factory()
    rig.send(KeepAlive("cmd_run_control"))  # synchronise the keep-alive's counter
    s = rig.run(0.3)
    assert s["fault.misfire_fraction"] == 0.0 and s["fault.active"] == 0.0
    torque_before = s["engine.torque_Nm"]
    rig.send(FaultCommand("misfire", "on"))
    s = rig.run(1.0)
    assert s["fault.misfire_fraction"] == 0.25 and s["fault.active"] == 1.0  # the default magnitude
    assert s["engine.torque_Nm"] < 0.9 * torque_before  # one cycle in four does not fire
    tx = [decode_status(m, DB) for _, m in rig.received if m.arbitration_id == 0x214]
    assert tx[-1]["fault_active"] == 1.0  # the client sees it on the bus
    rig.send(FaultCommand("misfire", "release"))  # back to its schedule: not configured, so off
    s = rig.run(0.3)
    assert s["fault.misfire_fraction"] == 0.0 and s["fault.active"] == 0.0
    switches = rig.bench.parts["faults"].report()["switches"]
    assert [(e["fault"], e["on"], e["by"]) for e in switches] == [("misfire", True, "CAN"),
                                                                   ("misfire", False, "schedule")]  # (released)
    assert switches[0]["t_s"] == pytest.approx(0.3, abs=0.005)
    assert FaultCommand("misfire", "on") in rig.applied and FaultCommand("misfire", "release") in rig.applied


def test_a_fault_command_for_a_fault_that_cannot_act_on_this_bench_is_refused_and_said(rig_factory):
    """The Diesel has none of the SI engine's faults (SPEC 18; --set and the XCP list refuse them
    too): a CAN command forcing misfire on is refused, once in run.json's faults and the log,
    and nothing pretends the fault is active."""
    rig = rig_factory("engine.kind=diesel")
    rig.send(KeepAlive("cmd_run_control"))
    s = rig.run(0.3)
    torque_before = s["engine.torque_Nm"]
    rig.send(FaultCommand("misfire", "on"))
    s = rig.run(1.0)
    assert FaultCommand("misfire", "on") in rig.applied  # the frame was valid: the bench refused it
    assert s["fault.misfire_fraction"] == 0.0 and s["fault.active"] == 0.0
    assert s["engine.torque_Nm"] == pytest.approx(torque_before, rel=0.01)
    rep = rig.bench.parts["faults"].report()
    assert rep["switches"] == []
    assert [(r["fault"], r["by"]) for r in rep["refused"]] == [("misfire", "CAN")]  # a level, said once
    assert "diesel" in rep["refused"][0]["reason"]


def test_a_scheduled_fault_forced_off_by_a_client_comes_back_when_its_watchdog_trips(rig_factory):
    rig = rig_factory("faults.intake_leak.enabled=true", "faults.intake_leak.start_s=0.0")
    rig.send(KeepAlive("cmd_run_control"))
    assert rig.run(0.2)["fault.intake_leak_mm2"] == 10.0  # on by its schedule
    rig.send(FaultCommand("intake_leak", "off"))
    assert rig.run(0.3)["fault.intake_leak_mm2"] == 0.0  # forced off by the client
    s = rig.run(1.0, keep_alive_s=None)  # the client vanishes: the watchdog trips after 0.5 s
    assert SafeState() in rig.applied and FaultCommand("intake_leak", "release") in rig.applied
    assert s["fault.intake_leak_mm2"] == 10.0  # its schedule again
    assert [e["by"] for e in rig.bench.parts["faults"].report()["switches"]] == ["schedule", "CAN", "schedule"]


def _stall(rig: _Rig) -> dict:
    """Close the throttle against full brake excitation (tests/test_stall.py): the engine stalls."""
    rig.send(BrakeCommand("excitation", 0.0, 0.0, 1.0))
    rig.send(ThrottleSetpoint(0.0))
    s = rig.run(1.0)
    assert s["engine.stalled"] == 1.0 and math.isnan(s["engine.lambda"])
    return s


def test_a_stalled_engine_sends_lambda_not_available_never_zero(rig_factory):
    rig = rig_factory()
    rig.send(KeepAlive("cmd_run_control"))
    running = rig.run(0.2)
    fuel = [m for _, m in rig.received if m.arbitration_id == 0x202]
    assert decode_status(fuel[-1], DB)["engine_lambda"] == pytest.approx(running["engine.lambda"], abs=0.001)
    _stall(rig)
    rig.received.clear()
    rig.run(0.1)
    fuel = [m for _, m in rig.received if m.arbitration_id == 0x202]
    assert len(fuel) == 5  # 50 Hz
    for m in fuel:
        assert math.isnan(decode_status(m, DB)["engine_lambda"])  # the bench's own decoder: NaN
        assert str(DB.decode_message(0x202, m.data)["engine_lambda"]) == NOT_AVAILABLE  # any cantools user
        assert DB.decode_message(0x202, m.data, scaling=False, decode_choices=False)["engine_lambda"] == 0xFFFF
        assert decode_status(m, DB)["engine_fuel_cylinder_gps"] == 0.0  # a value it has: 0 g/s, a number
    aux = decode_status(next(m for _, m in reversed(rig.received) if m.arbitration_id == 0x201), DB)
    assert str(aux["engine_stalled"]) == "stalled"
    mon = Monitor(DB)
    mon.add(fuel[-1])
    line = next(ln for ln in mon.table(1.0, "test").splitlines() if "engine_lambda" in ln)
    assert line.split()[1] == "n/a"


def test_restart_by_can_run_control_starts_a_stalled_engine_again(rig_factory):
    rig = rig_factory()
    rig.send(KeepAlive("cmd_run_control"))
    rig.run(0.1)
    _stall(rig)
    rig.send(BrakeCommand("speed", 2000.0))
    rig.send(ThrottleSetpoint(15.0))
    rig.send(RunControl("restart"))  # the sender takes the action back (none) so a next restart acts again
    s = rig.run(5.0)
    assert RunControl("restart") in rig.applied
    assert s["engine.stalled"] == 0.0 and abs(s["engine.speed_rpm"] - 2000.0) < 10.0
    lam = decode_status(next(m for _, m in reversed(rig.received) if m.arbitration_id == 0x202), DB)["engine_lambda"]
    assert lam == pytest.approx(1.0, abs=0.05)  # a number again
    rig.send(RunControl("restart"))  # on a running engine: applied, changes nothing
    assert rig.run(0.2)["engine.stalled"] == 0.0 and rig.applied.count(RunControl("restart")) == 2


# ----------------------------------------------------------------------------- CAN silence
def test_can_silence_leaves_a_gap_of_its_duration_keeps_receiving_and_counts_the_frames_left_out(rig_factory):
    rig = rig_factory("faults.can_silence.enabled=true", "faults.can_silence.start_s=0.5",
                      "faults.can_silence.duration_s=0.3")
    ref_ch = _channel()
    reference = CanBridge(f"virtual:{ref_ch}").open()  # the same signals, never silent
    rig.send(KeepAlive("cmd_run_control"))

    def each(t, s):
        reference.publish(t, {**s, "fault.can_silence": 0.0})
        if abs(t - 0.65) < DT / 2:  # a command in the middle of the silence is received and applied
            rig.send(ThrottleSetpoint(20.0))

    try:
        rig.run(1.2, each=each)
        ref_sent = reference.tx_frames
    finally:
        reference.close()
    times = sorted({t for t, _ in rig.received})
    before, after = [t for t in times if t <= 0.5 + 1e-9], [t for t in times if t > 0.5 + 1e-9]
    assert before and after
    gap = after[0] - before[-1]
    assert 0.3 <= gap <= 0.3 + 0.01 + 1e-9  # the fault's duration (to the next 100 Hz instant)
    assert before[-1] == pytest.approx(0.5, abs=2 * DT) and after[0] == pytest.approx(0.8, abs=0.01 + DT)
    st = rig.bridge.stats()
    assert st["tx_silences"] == 1 and st["tx_suppressed"] > 0
    assert st["tx_frames"] == len(rig.received) and st["tx_frames"] + st["tx_suppressed"] == ref_sent
    assert ThrottleSetpoint(20.0) in rig.applied and rig.bench.last["throttle.setpoint_deg"] == pytest.approx(20.0)
    assert st["watchdog_state"] == "armed"  # the keep-alives during the silence were received
    health_tx = [decode_status(m, DB) for _, m in rig.received if m.arbitration_id == 0x214]
    assert health_tx[0]["can_tx_suppressed"] == 0 and health_tx[-1]["can_tx_suppressed"] == st["tx_suppressed"]
    assert [e["by"] for e in rig.bench.parts["faults"].report()["switches"]] == ["schedule", "schedule"]


def test_a_client_can_silence_the_bench_by_command_and_end_it(rig_factory):
    rig = rig_factory()
    rig.send(KeepAlive("cmd_run_control"))
    rig.run(0.2)
    rig.send(FaultCommand("can_silence", "on"))
    rig.run(0.1)
    n = len(rig.received)
    rig.run(0.5)
    assert len(rig.received) == n and rig.bridge.tx_suppressed > 0  # nothing on the bus
    rig.send(FaultCommand("can_silence", "off"))  # the bench still listens
    rig.run(0.1)
    assert len(rig.received) > n and rig.bench.last["fault.can_silence"] == 0.0


@pytest.fixture(scope="module")
def multicast():
    from bench.can.interfaces import ensure_multicast_route

    reason = ensure_multicast_route("239.74.163.2")
    if reason:
        pytest.skip(reason)


def test_a_run_with_can_silence_over_udp_multicast_counts_the_frames_left_out_in_run_json(multicast, tmp_path):
    from bench.can.interfaces import enlarge_receive_buffer, open_bus
    from bench.run_config import RunConfig
    from bench.runner import run_experiment

    iface = f"udp_multicast:239.74.163.2:{random.randint(40000, 50000)}"
    params = load_params("stationary", ["faults.can_silence.enabled=true", "faults.can_silence.start_s=0.8",
                                        "faults.can_silence.duration_s=0.5"])
    got: list[can.Message] = []
    stop = threading.Event()
    rx = open_bus(iface)
    enlarge_receive_buffer(rx)

    def listen():
        while not stop.is_set():
            m = rx.recv(0.05)
            if m is not None:
                got.append(m)

    th = threading.Thread(target=listen, daemon=True)
    th.start()
    try:
        res = run_experiment(params, RunConfig.from_options(out=tmp_path / "run", speed="fast", duration_s=2.0, can=iface))
        while True:  # what is still on its way
            n = len(got)
            th.join(0.3)
            if len(got) == n:
                break
    finally:
        stop.set()
        th.join(5)
        rx.shutdown()
    assert res.loop.outcome == "completed"
    doc = json.loads((tmp_path / "run" / "run.json").read_text())
    st = doc["sinks"]["can"]["stats"]
    assert st["tx_silences"] == 1 and st["tx_suppressed"] > 0 and st["tx_errors"] == 0
    assert doc["sinks"]["can"]["can.tx_suppressed"] == st["tx_suppressed"]
    # the BLF has the bench's simulated time: a gap of the fault's duration in what it sent
    sent = sorted(m.timestamp for m in can.BLFReader(tmp_path / "run" / "can.blf") if not m.is_rx)
    assert len(sent) == st["tx_frames"]
    t0 = sent[0]  # (the frames of t = 0 ... the first step)
    gaps = [(b - a, a - t0) for a, b in zip(sent, sent[1:]) if b - a > 0.05]
    assert len(gaps) == 1
    assert gaps[0][0] == pytest.approx(0.5, abs=0.011) and gaps[0][1] == pytest.approx(0.8, abs=0.011)
    # a receiver on the bus: frames before and after, and the count of the frames left out
    bench_frames = [m for m in got if 0x200 <= m.arbitration_id < 0x220]
    assert len(bench_frames) >= 0.95 * st["tx_frames"]  # loopback: nothing expected lost (slack for a busy host)
    suppressed = [decode_status(m)["can_tx_suppressed"] for m in bench_frames if m.arbitration_id == 0x214]
    assert suppressed[0] == 0 and suppressed[-1] == st["tx_suppressed"]


def test_not_available_survives_the_dbc_file_round_trip():
    """The DBC the bench loads and the file a user's tool reads agree on "not available"."""
    mine = load_dbc()
    for name in ("engine_lambda", "ecu_lambda_sensor", "lambda_meter_lambda", "engine_torque_Nm"):
        a = next(s for m in mine.messages for s in m.signals if s.name == name)
        b = next(s for m in DB.messages for s in m.signals if s.name == name)
        assert {int(k): str(v) for k, v in a.choices.items()} == {int(k): str(v) for k, v in b.choices.items()} \
            == {2**a.length - 1: NOT_AVAILABLE}
        assert (a.offset, a.scale, a.minimum, a.maximum) == (b.offset, b.scale, b.minimum, b.maximum)


def test_tes_client_switches_a_fault_over_udp_multicast_and_hands_it_back(multicast):
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    iface = f"udp_multicast:239.74.163.2:{random.randint(40000, 50000)}"
    client = subprocess.Popen([sys.executable, str(root / "examples/tes_client.py"), "--can", iface, "--duration", "1.2",
                               "--fault", "misfire:0.3:0.4", "--fault", "can_silence:0.9"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env={**os.environ, "PYTHONPATH": str(root)})
    got = []
    with CanBridge(iface) as bridge:
        t0 = time.monotonic()
        while client.poll() is None and time.monotonic() - t0 < 30:
            t = time.monotonic() - t0
            bridge.publish(t, {"engine.speed_rpm": 2000.0, "engine.lambda": math.nan})
            got += bridge.poll(t)
            time.sleep(0.001)
        time.sleep(0.2)
        got += bridge.poll(time.monotonic() - t0)
    out, err = client.communicate(timeout=10)
    assert client.returncode == 0, err
    faults = [c for c in got if isinstance(c, FaultCommand)]
    assert faults == [FaultCommand("misfire", "on"), FaultCommand("misfire", "release"),
                      FaultCommand("can_silence", "on"), FaultCommand("can_silence", "release")]
    assert got[-1] == RunControl("release")
    assert "fault misfire on" in out and "fault misfire back to its schedule" in out
    assert "lambda=n/a" in out  # NaN on the bus, shown as not available
    assert bridge.stats()["rx_rejected_out_of_range"] == 0
