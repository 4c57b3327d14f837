"""What a CANoe interaction layer and other Vector tools read from the shipped DBC (SPEC 17):
value tables for every flag and enumeration, BusType, GenMsgSendType, GenMsgCycleTime on every
frame, GenSigStartValue, limits that match the value tables, counters that wrap instead of
saturating. Read back from the file with cantools, as a user's tool would."""

from __future__ import annotations

import can
import cantools
import pytest

from bench.can.commands import CommandState, KeepAlive, Synchronised, ValveCommand, command_crc, decode_command
from bench.can.dbc import COMMAND_FRAMES, DBC_PATH, NOT_AVAILABLE, STATUS_FRAMES, STATUS_IDS
from bench.can.frames import encode_status
from bench.faults import FAULT_NAMES

DB = cantools.database.load_file(str(DBC_PATH), database_format="dbc", strict=True)

ENUMS = {  # frame signal -> its codes (the thesis bench's flags and modes, the CAN protocol's enums)
    "brake_mode": {0: "excitation", 1: "speed", 2: "torque"},
    "valve_command": {0: "closed", 1: "open"},
    "throttle_source": {0: "experiment", 1: "signal_generator", 2: "can", 3: "safe"},
    "engine_stalled": {0: "running", 1: "stalled"},
    "ecu_fuel_cut": {0: "fuelling", 1: "fuel_cut"},
    "valve_trigger_armed": {0: "learning", 1: "armed"},
    "bag_overfill": {0: "ok", 1: "overfilled"},
    "can_watchdog_state": {0: "off", 1: "armed", 2: "tripped"},
    "can_control_owner": {0: "local", 1: "can"},
    "can_safe_state": {0: "inactive", 1: "active"},
    "cmd_brake_mode": {0: "excitation", 1: "speed", 2: "torque", 3: "hold"},
    "cmd_siggen_shape": {0: "constant", 1: "sine", 2: "triangle", 3: "square", 4: "saw"},
    "cmd_valve_open": {0: "no_request", 1: "open"},
    "cmd_valve_trigger_enable": {0: "disabled", 1: "enabled"},
    "cmd_valve_trigger_edge": {0: "rising", 1: "falling", 2: "both"},
    "cmd_run_action": {0: "none", 1: "start", 2: "stop", 3: "reset", 4: "release", 5: "restart"},
    "cmd_fault_code": dict(enumerate(FAULT_NAMES)),
    "cmd_fault_action": {0: "none", 1: "on", 2: "off", 3: "release"},
}


def _signal(name):
    return next(s for m in DB.messages for s in m.signals if s.name == name)


@pytest.mark.parametrize("name", sorted(ENUMS))
def test_every_flag_and_enumeration_has_a_value_table(name):
    s = _signal(name)
    assert {int(k): str(v) for k, v in (s.choices or {}).items()} == ENUMS[name]


def test_no_flag_or_small_code_without_a_value_table():
    for m in DB.messages:
        for s in m.signals:
            if s.length <= 3 and s.scale == 1 and not s.name.endswith("alive_counter"):
                assert s.choices, f"{m.name}.{s.name}: a {s.length}-bit code without VAL_"


def _is_na_table(s):
    return s.choices and list(map(str, s.choices.values())) == [NOT_AVAILABLE]


def test_limits_match_the_value_tables():
    for m in DB.messages:
        for s in m.signals:
            if s.choices and not _is_na_table(s):
                assert (s.minimum, s.maximum) == (min(s.choices), max(s.choices)), f"{m.name}.{s.name}"
    assert (_signal("brake_mode").minimum, _signal("brake_mode").maximum) == (0, 2)


def test_every_status_value_signal_reserves_all_bits_set_for_not_available():
    """J1939's convention: the top raw value means "no value" (NaN); the range ends below it, so
    no number encodes as it, and a value signal with a negative range is offset binary."""
    n = 0
    for m in DB.messages:
        for s in m.signals:
            value = m.frame_id in STATUS_IDS and not s.name.endswith("alive_counter") and "wraps modulo" not in \
                (s.comment or "") and not (s.choices and not _is_na_table(s))
            if not value:
                assert not _is_na_table(s), f"{m.name}.{s.name}"
                continue
            n += 1
            top = 2**s.length - 1
            assert not s.is_signed and {int(k): str(v) for k, v in s.choices.items()} == {top: NOT_AVAILABLE}, s.name
            assert s.maximum <= (top - 1) * s.scale + s.offset + 1e-9, s.name  # the range ends below it
            assert s.minimum == (s.offset if s.minimum < 0 else 0.0) and s.offset <= 0.0, s.name
            assert f"raw {top:#x} (all bits set): not available" in s.comment, s.name
            assert s.raw_initial == top, s.name  # before the bench has a value: not available
    assert n == sum(fr.not_available(f) for fr in STATUS_FRAMES for f in fr.fields) == 48  # 40 + the Diesel frames' 8
    assert _signal("engine_torque_Nm").offset == -200.0 and _signal("loop_jitter_us").maximum == 65534


def test_vector_attributes():
    assert DB.dbc.attributes["BusType"].value == "CAN"
    assert DB.dbc.attributes["DBName"].value == "bench"
    defs = DB.dbc.attribute_definitions
    assert defs["GenMsgSendType"].choices[0] == "Cyclic" and "NoMsgSendType" in defs["GenMsgSendType"].choices
    assert defs["GenMsgILSupport"].default_value == "Yes"
    for m in DB.messages:
        if m.name in ("XCP_Master", "XCP_Slave"):  # XCP on CAN: event-driven, no cycle time
            assert m.send_type == "NoMsgSendType" and not m.cycle_time, m.name
            continue
        assert m.send_type == "Cyclic", m.name
        assert m.cycle_time and m.cycle_time > 0, m.name  # status and command frames
    assert {m.name: m.cycle_time for m in DB.messages if m.senders == ["client"] and m.cycle_time} == {
        "cmd_throttle": 20, "cmd_brake": 50, "cmd_signal_generator": 100, "cmd_valve": 100, "cmd_run_control": 100,
        "cmd_fault": 100, "cmd_set_setting": 100}


def test_command_signals_have_start_values_that_request_nothing():
    state = CommandState()
    for fr in COMMAND_FRAMES:
        m = DB.get_message_by_name(fr.name)
        assert all(s.raw_initial is not None for s in m.signals), fr.name
        raw = {s.name: s.raw_initial for s in m.signals}
        data = bytearray(m.encode(raw, scaling=False, strict=True))
        data[0:2] = command_crc(m.frame_id, data).to_bytes(2, "little")
        first = decode_command(can.Message(arbitration_id=m.frame_id, data=bytes(data), is_extended_id=False), DB, state)
        assert isinstance(first, Synchronised)
        data[2] = (data[2] & 0xF0) | 1  # the next frame of a cyclic sender
        data[0:2] = command_crc(m.frame_id, data).to_bytes(2, "little")
        got = decode_command(can.Message(arbitration_id=m.frame_id, data=bytes(data), is_extended_id=False), DB, state)
        want = {"cmd_throttle": None, "cmd_brake": KeepAlive("cmd_brake"), "cmd_run_control": KeepAlive("cmd_run_control"),
                "cmd_valve": ValveCommand(False, "rising", 0.5, True), "cmd_fault": KeepAlive("cmd_fault"),
                "cmd_set_setting": KeepAlive("cmd_set_setting")}.get(fr.name)
        if fr.name == "cmd_signal_generator":
            assert got.shape == "constant" and got.amplitude == 0 and got.offset == 0
        elif fr.name == "cmd_throttle":
            assert got.angle_deg == 0.0  # closed: the idle position
        else:
            assert got == want, fr.name


def test_health_counters_wrap_instead_of_saturating_at_4095():
    sig = {"can.rx_accepted": 70000.0, "can.rx_rejected_bad_crc": 5000.0, "can.rx_undecodable": 500.0,
           "loop.overruns": float(2**24 + 5), "can.rx_rejected_stale_counter": 65536.0 * 3 + 7}
    dec = {m.arbitration_id: DB.decode_message(m.arbitration_id, m.data) for m in encode_status(sig, 0.0)}
    assert dec[0x210]["can_rx_accepted"] == 70000 % 65536 and dec[0x210]["loop_overruns"] == 5
    assert dec[0x211]["can_rx_rejected_bad_crc"] == 5000  # was 4095 (12-bit, saturating)
    assert dec[0x212]["can_rx_undecodable"] == 500 and dec[0x212]["can_rx_rejected_stale_counter"] == 7
    counters = [s for fid in (0x210, 0x211, 0x212, 0x213) for s in DB.get_message_by_frame_id(fid).signals
                if s.name.startswith("can_rx_") or s.name in ("loop_overruns", "can_watchdog_trips")]
    assert len(counters) == 13 and all(f"wraps modulo {2 ** s.length}" in s.comment for s in counters)
