"""Command frames: CRC8, acceptance and rejection per reason, fuzzing, the watchdog."""

from __future__ import annotations

import logging
import math

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.can.commands import (
    REASONS,
    BrakeCommand,
    CanParams,
    CommandSender,
    CommandState,
    KeepAlive,
    Rejection,
    RunControl,
    SafeState,
    SignalGeneratorCommand,
    Synchronised,
    ThrottleSetpoint,
    ValveCommand,
    Watchdog,
    command_crc,
    crc16,
    decode_command,
    encode_command,
)
from bench.can.dbc import load_dbc
from bench.config import ConfigError, build

DB = load_dbc()

COMMANDS = [
    ThrottleSetpoint(12.34),
    ThrottleSetpoint(90.0),
    BrakeCommand("speed", 2000.0, 0.0, 0.0),
    BrakeCommand("torque", 0.0, 180.0, 0.0),
    BrakeCommand("excitation", 0.0, 0.0, 0.4),
    SignalGeneratorCommand("sine", 0.5, 5.0, 15.0, 90.0),
    SignalGeneratorCommand("sine", 0.25, 4.0, 15.85, 0.0),  # tes_rising's generator
    SignalGeneratorCommand("square", 20.0, 90.0, -90.0, -360.0),
    ValveCommand(True, "falling", 0.5, False),
    ValveCommand(False, "both", 10.0, True),
    RunControl("start"),
    RunControl("stop"),
    RunControl("reset"),
    RunControl("release"),
    KeepAlive("cmd_run_control"),
    KeepAlive("cmd_brake"),
]


def test_crc16_ccitt_false_check_value():
    assert crc16(b"123456789") == 0x29B1  # CRC-16/CCITT-FALSE catalogue check value (AUTOSAR Crc_CalculateCRC16)
    assert crc16(b"") == 0xFFFF


def test_command_crc_covers_the_data_id_and_every_payload_bit():
    msg = encode_command(ThrottleSetpoint(20.0), 3)
    data = bytes(msg.data)
    crc = int.from_bytes(data[0:2], "little")
    assert crc == command_crc(0x100, data)
    for other in (0x101, 0x102, 0x103, 0x104):
        assert command_crc(other, data) != crc  # same payload on another id (another data ID) is not valid
    for byte in range(2, 8):
        for bit in range(8):
            flipped = bytearray(data)
            flipped[byte] ^= 1 << bit
            assert command_crc(0x100, flipped) != crc, (byte, bit)


def _close(a, b):
    for k, v in vars(a).items():
        w = getattr(b, k)
        if k == "phase_deg":  # sent modulo 360 deg in 1.40625 deg steps
            assert (w - v) % 360.0 == pytest.approx(0.0, abs=0.71) or (w - v) % 360.0 == pytest.approx(360.0, abs=0.71)
        elif isinstance(v, float):
            assert w == pytest.approx(v, abs=0.051), k
        else:
            assert w == v, k


@pytest.mark.parametrize("cmd", COMMANDS, ids=repr)
def test_every_command_round_trips(cmd):
    state = CommandState()
    first = decode_command(encode_command(cmd, 5), DB, state)
    assert first == Synchronised(encode_command(cmd, 5).arbitration_id, 5)  # the first frame of an id only syncs
    got = decode_command(encode_command(cmd, 6), DB, state)
    assert type(got) is type(cmd)
    _close(cmd, got)
    assert state.accepted == 1 and state.synchronised == 1 and state.received == 2


def _fix_crc(fid: int, data: bytes) -> bytes:
    d = bytearray(data)
    d[0:2] = command_crc(fid, d).to_bytes(2, "little")
    return bytes(d)


def _msg(fid, data, **kw):
    return can.Message(arbitration_id=fid, data=data, is_extended_id=kw.pop("ext", False), **kw)


def _reason(msg, state=None):
    r = decode_command(msg, DB, state or CommandState())
    if isinstance(r, Rejection):
        return r.reason
    return "synchronised" if isinstance(r, Synchronised) else "accepted"


def _synced(*fids):
    state = CommandState()
    for fid in fids:
        state.last_counter[fid] = 0
    return state


def _raw(name: str, counter: int = 1, **fields: int) -> bytes:
    """A frame of message ``name`` with raw field values (no range check), CRC fixed."""
    m = DB.get_message_by_name(name)
    raw = (counter & 0xF) << 16
    for sname, v in fields.items():
        sig = m.get_signal_by_name(sname)
        raw |= (v & ((1 << sig.length) - 1)) << sig.start
    return _fix_crc(m.frame_id, raw.to_bytes(8, "little"))


def test_rejections_by_reason(caplog):
    good = bytes(encode_command(ThrottleSetpoint(20.0), 1).data)
    caplog.set_level(logging.WARNING, logger="bench.can")
    assert _reason(_msg(0x100, good[:7])) == "wrong_length"
    assert _reason(_msg(0x100, None, is_remote_frame=True, dlc=8)) == "wrong_length"
    assert _reason(_msg(0x100, good, is_fd=True)) == "wrong_length"
    assert _reason(_msg(0x110, good)) == "unknown_id"  # free id in the command range
    assert _reason(_msg(0x200, good)) == "unknown_id"  # a status id is not a command
    assert _reason(_msg(0x100, good, ext=True)) == "unknown_id"
    assert _reason(_msg(0x100, bytes([good[0] ^ 1]) + good[1:])) == "bad_crc"
    assert _reason(_msg(0x101, _fix_crc(0x100, good))) == "bad_crc"  # valid on 0x100, not on 0x101 (data ID)
    s = _synced(0x100, 0x101, 0x102, 0x104)
    assert _reason(_msg(0x100, _raw("cmd_throttle", cmd_throttle_setpoint_deg=0xFFFF)), s) == "out_of_range"  # 655 deg
    reserved = bytearray(_raw("cmd_throttle", cmd_throttle_setpoint_deg=100))
    reserved[7] |= 0x80  # a reserved bit
    assert _reason(_msg(0x100, _fix_crc(0x100, reserved)), s) == "out_of_range"
    assert _reason(_msg(0x102, _raw("cmd_signal_generator", cmd_siggen_shape=7)), s) == "out_of_range"  # no shape 7
    assert _reason(_msg(0x104, _raw("cmd_run_control", cmd_run_action=6)), s) == "out_of_range"  # no action 6
    s.last_counter[0x105] = 0
    assert _reason(_msg(0x105, _raw("cmd_fault", cmd_fault_code=14, cmd_fault_action=1)), s) == "out_of_range"  # 14 faults
    assert _reason(_msg(0x105, _raw("cmd_fault", 2, cmd_fault_code=3, cmd_fault_action=0)), s) == "out_of_range"  # none+code
    assert _reason(_msg(0x101, _raw("cmd_brake", cmd_brake_mode=3, cmd_brake_excitation=10)), s) == "out_of_range"
    assert _reason(_msg(0x101, _raw("cmd_brake", cmd_brake_mode=1, cmd_brake_speed_setpoint_rpm=60000)), s) \
        == "out_of_range"  # 12,000 rpm
    shared = CommandState()
    assert _reason(_msg(0x100, good), shared) == "synchronised"
    assert _reason(_msg(0x100, good), shared) == "stale_counter"  # the same frame again: replay
    logged = {m for r in caplog.records for m in REASONS if f"({m}," in r.getMessage()}
    assert logged == set(REASONS)  # every rejection reason is logged


def test_alive_counter_rule():
    state = CommandState(max_counter_jump=3)
    s = lambda k: _reason(encode_command(ThrottleSetpoint(10.0), k), state)  # noqa: E731
    assert s(9) == "synchronised"  # the first frame synchronises, is not applied
    assert s(9) == "stale_counter"  # repeated
    assert s(10) == "accepted"  # +1
    assert s(13) == "accepted"  # +3: two frames lost, tolerated
    assert s(1) == "stale_counter"  # +4: too far
    assert s(12) == "stale_counter"  # backwards (replay)
    assert s(14) == "accepted"
    assert s(15) == "accepted" and s(0) == "accepted"  # wraps modulo 16
    # counters are per id: the brake frame synchronises on its own
    assert _reason(encode_command(BrakeCommand("speed", 1000.0), 0), state) == "synchronised"
    assert state.accepted == 5 and state.synchronised == 2 and state.rejected["stale_counter"] == 3
    assert state.received == 10


def test_sender_counts_up_per_id():
    snd = CommandSender()
    state = CommandState(max_counter_jump=1)
    assert _reason(snd.message(ThrottleSetpoint(5.0)), state) == "synchronised"
    assert _reason(snd.message(ValveCommand(False)), state) == "synchronised"
    for _ in range(40):  # 2.5 wraps, strict +1 rule
        assert _reason(snd.message(ThrottleSetpoint(5.0)), state) == "accepted"
        assert _reason(snd.message(ValveCommand(False)), state) == "accepted"


def test_sender_frames_make_a_one_shot_command_apply_once():
    from bench.can import CanBridge

    bridge = CanBridge("virtual:frames")
    snd = CommandSender(start=11)
    applied = lambda cmd: [c for m in snd.frames(cmd) for c in bridge.handle(m, 0.0)]  # noqa: E731
    assert applied(RunControl("reset")) == [RunControl("reset")]  # synchronising frame, reset, none
    assert applied(RunControl("reset")) == [RunControl("reset")]  # the bag can be reset again
    assert applied(ValveCommand(True, "rising", 0.5)) == [ValveCommand(True, "rising", 0.5)]
    assert applied(ValveCommand(True, "rising", 0.5)) == [ValveCommand(True, "rising", 0.5)]  # opens again
    assert applied(RunControl("release")) == [RunControl("release")] and bridge.watchdog.state == "off"
    assert applied(ThrottleSetpoint(12.0)) == [ThrottleSetpoint(12.0)]  # the bench forgot the counters; so did snd
    assert applied(RunControl("release")) == [RunControl("release")]  # a second release is applied too
    assert bridge.stats()["rx_rejected_stale_counter"] == 0


ids = st.one_of(st.integers(0, 0x7FF), st.sampled_from([0x100, 0x101, 0x102, 0x103, 0x104]))


@st.composite
def frames(draw):
    ext = draw(st.booleans()) and draw(st.booleans())
    fid = draw(st.integers(0, 0x1FFFFFFF)) if ext else draw(ids)
    data = draw(st.binary(min_size=0, max_size=8 if not draw(st.booleans()) else 8))
    if len(data) == 8 and 0x100 <= fid <= 0x104 and draw(st.booleans()):
        data = _fix_crc(fid, data)  # get past the CRC into the plausibility and counter checks
    return can.Message(arbitration_id=fid, is_extended_id=ext, data=data,
                       is_remote_frame=draw(st.booleans()) and draw(st.booleans()) and not data)


@settings(max_examples=300, deadline=None)
@given(st.lists(frames(), min_size=1, max_size=40))
def test_fuzzed_frames_never_raise_and_are_all_counted(msgs):
    state = CommandState()
    for m in msgs:
        r = decode_command(m, DB, state)
        assert isinstance(r, (Rejection, Synchronised)) or type(r).__module__ == "bench.can.commands"
        assert not isinstance(r, Rejection) or r.reason in REASONS
    assert state.accepted + state.synchronised + sum(state.rejected.values()) == len(msgs) == state.received


def test_watchdog_trips_in_simulated_time_and_rearms_on_the_next_applied_command():
    wd = Watchdog(0.5)
    assert wd.state == "off" and not wd.check(100.0)  # never trips before a client took control
    wd.accept(1.0)
    assert wd.state == "armed" and not wd.safe_state
    assert not wd.check(1.5)  # exactly the timeout: not yet
    wd.accept(1.4)
    assert not wd.check(1.9)
    assert wd.check(1.901) and wd.state == "tripped" and wd.trips == 1 and wd.safe_state
    assert not wd.check(5.0)  # the trip is reported once
    wd.accept(5.1)  # the bridge feeds it only applied frames: after a trip the second of an id
    assert wd.state == "armed" and not wd.safe_state
    assert wd.check(5.7) and wd.trips == 2
    wd.release()
    assert wd.state == "off" and not wd.check(100.0)


def test_can_params_ranges_via_config():
    assert build(CanParams, {"watchdog_timeout_s": 0.2}).watchdog_timeout_s == 0.2
    with pytest.raises(ConfigError, match="watchdog_timeout_s"):
        build(CanParams, {"watchdog_timeout_s": 0.0})
    with pytest.raises(ConfigError, match="max_counter_jump"):
        build(CanParams, {"max_counter_jump": 16})
    with pytest.raises(ValueError):
        Watchdog(0.0)


def test_valve_command_sets_edge_duration_and_enable_on_a_running_bench():
    """A ValveCommand's trigger set-up is applied at run time, not only its manual open."""
    from bench.can.commands import ValveCommand
    from bench.assembly import Bench
    from bench.params import load_params

    b = Bench(load_params("tes_rising"))
    b.reset(0.0)
    b.apply_command(ValveCommand(open_now=False, edge="falling", duration_s=0.2, trigger_enabled=True), 0.0)
    assert b.tes_sampler.trigger.edge == "falling" and b.tes_sampler.valve.open_duration_s == 0.2
    dt = 1e-3
    t = 0.0
    for k in range(30000):
        b.step(t, dt)
        t = (k + 1) * dt
    ops = b.tes_sampler.valve.openings
    assert ops, "the falling-edge trigger never opened the valve"
    assert all(o["close_s"] - o["open_s"] == pytest.approx(0.2) for o in ops)
    n = len(ops)
    b.apply_command(ValveCommand(open_now=False, edge="falling", duration_s=0.2, trigger_enabled=False), t)
    for k in range(30000, 45000):
        b.step(t, dt)
        t = (k + 1) * dt
    assert len(b.tes_sampler.valve.openings) == n  # crossings no longer open it


@pytest.mark.parametrize("load", [
    "tes",  # the TES loop at its light load: survives today
    "wide_open_throttle",
    "brake_excitation",
    "step_up",
])
def test_safe_state_holds_the_engine_at_idle(load):
    """A client that took control and vanished: the watchdog's SafeState must leave the engine
    idling (throttle at the idle position, brake unloaded by its speed loop), not stalled, within 10 s."""
    from bench.assembly import Bench
    from bench.params import load_params

    b = Bench(load_params("step_up" if load == "step_up" else "tes_rising"))
    b.reset(0.0)
    dt, k = 1e-3, 0
    lowest = math.inf

    def run(n: int) -> dict:
        nonlocal k, lowest
        s = b.last
        for _ in range(n // 50):
            s = b.advance(k, k + 50, dt)
            k += 50
            lowest = min(lowest, s["engine.speed_rpm"])
        return s

    run(500)
    if load == "wide_open_throttle":  # 60 deg against the brake's 2000 rpm speed loop: ~200 Nm
        b.apply_command(ThrottleSetpoint(60.0), k * dt)
    elif load == "brake_excitation":  # 30 deg against half excitation: ~200 Nm at ~1200 rpm
        b.apply_command(ThrottleSetpoint(30.0), k * dt)
        b.apply_command(BrakeCommand("excitation", 0.0, 0.0, 0.5), k * dt)
    before = run(2500)
    b.apply_command(SafeState(), k * dt)
    lowest = math.inf
    after = run(10_000)
    travel_min = b.p.servo.travel_min_deg
    assert not b.summary["stalled"] and after["engine.stalled"] == 0.0, f"stalled after the safe state ({load})"
    assert lowest > 400.0, f"speed fell to {lowest:.0f} rpm"
    assert after["engine.speed_rpm"] == pytest.approx(850.0, abs=100.0)  # the engine's own idle (bypass air)
    assert after["throttle.angle_deg"] == pytest.approx(travel_min, abs=0.05)  # the idle position
    assert after["brake.torque_Nm"] < 5.0 < before["brake.torque_Nm"] + 5.0  # unloaded
    assert after["engine.lambda"] == pytest.approx(1.0, abs=0.1)  # idling, not a rich misfire
