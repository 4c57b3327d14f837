"""The shipped DBC: generated from the catalogue, every frame round-trips at its limits, status
frames are clamped (never raise) and scheduled on their cycle-time grid."""

from __future__ import annotations

import math

import cantools
import pytest

from bench.can.dbc import (COMMAND_FRAMES, COMMAND_IDS, DBC_PATH, STATUS_FRAMES, STATUS_IDS, XCP_IDS, dbc_text,
                           load_dbc)
from bench.can.frames import encode_status
from bench.signals import BY_NAME, SIGNALS

DB = load_dbc()


def test_shipped_dbc_equals_generator_output():
    assert DBC_PATH.read_bytes().decode() == dbc_text(), "bench/can/bench.dbc is stale: run python -m bench.can.dbc"


def test_shipped_dbc_loads_with_cantools_strict():
    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    assert {m.name for m in db.messages} == {f.name for f in STATUS_FRAMES + COMMAND_FRAMES} | {"XCP_Master",
                                                                                               "XCP_Slave"}


@pytest.mark.parametrize("msg", DB.messages, ids=lambda m: m.name)
@pytest.mark.parametrize("where", ["min", "max", "zero"])
def test_every_frame_round_trips_at_its_limits(msg, where):
    values = {}
    for s in msg.signals:
        values[s.name] = {"min": s.minimum, "max": s.maximum, "zero": min(max(0.0, s.minimum), s.maximum)}[where]
    data = msg.encode(values, strict=True)
    assert len(data) == 8
    back = msg.decode(data, decode_choices=False)
    for s in msg.signals:
        assert back[s.name] == pytest.approx(values[s.name], abs=s.scale / 2 + 1e-9), s.name


def test_classic_standard_frames_on_their_id_ranges():
    for m in DB.messages:
        assert not m.is_extended_frame and m.frame_id < 0x800 and m.length == 8 and not m.is_fd
    xcp = set(XCP_IDS)  # XCP on CAN: its own two ids
    assert {m.frame_id for m in DB.messages if m.senders == ["client"]} - xcp <= set(COMMAND_IDS)
    assert {m.frame_id for m in DB.messages if m.senders == ["bench"]} - xcp <= set(STATUS_IDS)
    assert not xcp & (set(COMMAND_IDS) | set(STATUS_IDS))


def test_command_frames_carry_the_e2e_header_a_data_id_and_a_cycle_time():
    data_ids = set()
    for fr in COMMAND_FRAMES:
        m = DB.get_message_by_name(fr.name)
        crc, alive = m.get_signal_by_name("crc16"), m.get_signal_by_name("alive_counter")
        assert (crc.start, crc.length, alive.start, alive.length) == (0, 16, 16, 4)
        assert min(s.start for s in m.signals if s.name not in ("crc16", "alive_counter")) == 20
        assert "0x1021" in m.comment and "data ID" in m.comment
        assert m.cycle_time and m.cycle_time <= 100  # cyclic: also the watchdog's keep-alive (0.5 s)
        did = m.dbc.attributes["E2E_DataID"].value
        assert did == fr.data_id and did not in data_ids
        data_ids.add(did)


def test_status_frames_have_stated_cycle_times():
    rates_ms = {m.name: m.cycle_time for m in DB.messages if m.frame_id in STATUS_IDS}
    assert rates_ms["bench_engine"] == 10 and rates_ms["bench_brake"] == 10  # 100 Hz
    assert rates_ms["bench_valve"] == 50 and rates_ms["bench_health"] == 100  # 20 Hz, 10 Hz
    assert rates_ms["bench_analyzer_1"] == 1000  # 1 Hz
    assert all(rates_ms.values())
    assert DBC_PATH.read_text().count('BA_ "GenMsgCycleTime" BO_') == len(STATUS_FRAMES) + len(COMMAND_FRAMES)


def test_signal_names_units_and_ranges_follow_the_catalogue():
    for fr in STATUS_FRAMES:
        m = DB.get_message_by_name(fr.name)
        for f in fr.fields:
            if f.name not in BY_NAME:
                continue
            sig, s = BY_NAME[f.name], m.get_signal_by_name(BY_NAME[f.name].dbc_name)
            assert s.unit == sig.unit, f.name
            assert s.minimum == (sig.minimum if f.minimum is None else f.minimum)
            assert s.maximum == (sig.maximum if f.maximum is None else f.maximum)
            assert s.maximum <= sig.maximum and s.minimum >= sig.minimum  # a frame may only narrow


# SPEC 15 contract signal names: every one is carried by a status frame
SPEC15 = """engine.speed_rpm engine.torque_Nm engine.map_kPa engine.air_flow_gps engine.throttle_air_flow_gps
engine.fuel_injected_gps engine.fuel_cylinder_gps engine.film_mass_mg engine.lambda ecu.lambda_sensor
ecu.fuel_correction exhaust.co_pct exhaust.co2_pct exhaust.hc_ppm exhaust.nox_ppm exhaust.o2_pct
throttle.setpoint_deg throttle.angle_deg brake.torque_Nm brake.speed_setpoint_rpm dyno.engine_torque_calc_Nm
lambda_meter.lambda valve.command valve.position valve.trigger_level_kPa bag.volume_l analyzer.co_pct
analyzer.co2_pct analyzer.hc_ppm analyzer.nox_ppm analyzer.o2_pct loop.jitter_us loop.overruns""".split()


def test_every_spec15_signal_and_the_health_counters_are_on_the_bus():
    carried = {f.name for fr in STATUS_FRAMES for f in fr.fields}
    health = {s.name for s in SIGNALS if s.name.startswith("can.")} - {"can.rx_dropped", "can.watchdog_trips"}
    assert set(SPEC15) | health <= carried


def _decoded(msgs):
    return {m.arbitration_id: DB.decode_message(m.arbitration_id, m.data, decode_choices=False) for m in msgs}


def test_status_values_are_clamped_before_encoding_never_raise():
    sig = {"engine.speed_rpm": 1e12, "engine.torque_Nm": -math.inf, "engine.map_kPa": math.nan,
           "brake.mode": 7.0, "ecu.fuel_correction": -5.0}
    dec = _decoded(encode_status(sig, 0.0))
    eng = dec[0x200]
    assert eng["engine_speed_rpm"] == 10000.0 and eng["engine_torque_Nm"] == -200.0
    # NaN and missing: not available (all bits set), never a number such as 0
    raw = DB.decode_message(0x200, encode_status(sig, 0.0)[0].data, scaling=False, decode_choices=False)
    assert raw["engine_map_kPa"] == 0xFFFF and raw["engine_air_flow_gps"] == 0xFFFF
    assert eng["engine_map_kPa"] == 655.35 > DB.get_message_by_frame_id(0x200).get_signal_by_name("engine_map_kPa").maximum
    assert dec[0x204]["brake_mode"] == 2 and dec[0x203]["ecu_fuel_correction"] == -1.0  # [0|2]: its value table


def test_status_values_decode_to_what_was_sent_within_resolution():
    sig = {"engine.speed_rpm": 2123.4, "engine.torque_Nm": -12.34, "engine.map_kPa": 55.55,
           "engine.lambda": 0.987, "valve.openings": 17.0, "exhaust.hc_ppm": 1234.5}
    dec = _decoded(encode_status(sig, 0.0))
    for name, v in sig.items():
        s = BY_NAME[name]
        fid = next(f.frame_id for f in STATUS_FRAMES if any(x.name == name for x in f.fields))
        scale = DB.get_message_by_frame_id(fid).get_signal_by_name(s.dbc_name).scale
        assert dec[fid][s.dbc_name] == pytest.approx(v, abs=scale / 2 + 1e-9)


def test_frames_without_any_present_signal_are_not_sent():
    ids = {m.arbitration_id for m in encode_status({"engine.speed_rpm": 1000.0}, 0.0)}
    assert ids == {0x200}


def test_schedule_sends_each_frame_at_its_rate_over_one_second():
    sig = {s.name: 0.0 for s in SIGNALS}
    counts: dict[int, int] = {}
    prev = None
    for k in range(1001):  # t = 0 .. 1.000 s in 1 ms steps
        t = k * 1e-3
        for m in encode_status(sig, t, prev):
            counts[m.arbitration_id] = counts.get(m.arbitration_id, 0) + 1
        prev = t
    for m in DB.messages:
        if m.frame_id in STATUS_IDS:
            assert counts[m.frame_id] == 1000 // m.cycle_time + 1, m.name  # + the frame at t = 0


def test_coarse_steps_send_one_frame_per_step_and_never_drift():
    sig = {"engine.speed_rpm": 1.0}
    # 7 ms steps: the 10 ms engine frame is due whenever a 10 ms grid instant was passed
    times = [k * 0.007 for k in range(144)]  # to 1.001 s
    n = sum(len(encode_status(sig, t, p)) for p, t in zip([None] + times[:-1], times))
    assert n == 101


def test_health_alive_counter_advances_by_one_per_frame():
    sig = {"can.watchdog_state": 0.0}
    alive = [DB.decode_message(0x210, m.data)["health_alive_counter"]
             for k in range(40) for m in encode_status(sig, 0.1 * k, 0.1 * (k - 1) if k else None)
             if m.arbitration_id == 0x210]
    assert len(alive) == 40
    assert all((b - a) % 16 == 1 for a, b in zip(alive, alive[1:]))


def test_encode_status_is_pure():
    sig = {s.name: (i * 7.3) % 50 for i, s in enumerate(SIGNALS)}
    a = [(m.arbitration_id, bytes(m.data)) for m in encode_status(sig, 1.23, 1.22)]
    b = [(m.arbitration_id, bytes(m.data)) for m in encode_status(dict(sig), 1.23, 1.22)]
    assert a == b and a
