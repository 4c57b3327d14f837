"""The bench's CAN map (SPEC 10), generated from :mod:`bench.signals` and the command table.

``bench/can/bench.dbc`` is the shipped DBC; it is this module's output, regenerated with
``python -m bench.can.dbc`` (a test checks the shipped file equals the generator's output).

Layout rules: classic CAN, standard 11-bit ids, 8-byte frames, little-endian (Intel) signals,
offset 0, signed where the range is negative. Signal names are the catalogue names with
``.`` -> ``_``; units and min/max come from the catalogue unless a frame narrows the range
(counters that saturate). Periodic frames carry ``GenMsgCycleTime`` (ms).

Status frames (bench -> bus), ids 0x200..0x21F:
  engine, engine_aux, brake, throttle 100 Hz; fuel, ecu (fuel/lambda), exhaust_1/2 50 Hz;
  valve/bag, valve_flow, lambda meter 20 Hz; health, health_rx 10 Hz; analyser_1/2 1 Hz.
Command frames (client -> bench), ids 0x100..0x11F: byte 0 ``crc8``, bits 8..11
``alive_counter``; see :mod:`bench.can.commands` for the acceptance rules.
"""

from __future__ import annotations

import functools
import sys
from dataclasses import dataclass
from pathlib import Path

import cantools
from cantools.database.can import Database, Message, Node, Signal
from cantools.database.conversion import BaseConversion

from bench.signals import BY_NAME

DBC_PATH = Path(__file__).with_name("bench.dbc")
COMMAND_IDS = range(0x100, 0x120)
STATUS_IDS = range(0x200, 0x220)
BENCH_NODE, CLIENT_NODE = "bench", "client"
CRC_COMMENT = (
    "CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF, no reflection; check('123456789') = 0x4B) "
    "over the frame id low byte, the frame id high byte, then data bytes 1..7"
)


@dataclass(frozen=True)
class Field:
    """One signal of a frame. ``name`` is a catalogue name (``engine.speed_rpm``) or, for
    frame-local fields (counters, command fields), the DBC name itself with ``unit``/range given."""

    name: str
    length: int
    scale: float = 1.0
    minimum: float | None = None  # None: from the catalogue
    maximum: float | None = None
    unit: str | None = None
    comment: str | None = None
    choices: tuple[tuple[int, str], ...] = ()
    signed: bool | None = None  # None: signed when the minimum is negative

    @property
    def dbc_name(self) -> str:
        return self.name.replace(".", "_")

    def resolved(self) -> tuple[float, float, str, str]:
        sig = BY_NAME.get(self.name)
        lo = self.minimum if self.minimum is not None else sig.minimum  # type: ignore[union-attr]
        hi = self.maximum if self.maximum is not None else sig.maximum  # type: ignore[union-attr]
        unit = self.unit if self.unit is not None else (sig.unit if sig else "")
        comment = self.comment if self.comment is not None else (sig.description if sig else "")
        return lo, hi, unit, comment


@dataclass(frozen=True)
class Frame:
    name: str
    frame_id: int
    fields: tuple[Field, ...]
    comment: str
    cycle_ms: int | None = None  # periodic status frames; commands are event-driven (None)
    sender: str = BENCH_NODE


F = Field
ALIVE = F("alive_counter", 4, minimum=0, maximum=15, unit="", comment="alive counter, +1 per frame mod 16")
CRC = F("crc8", 8, minimum=0, maximum=255, unit="", comment=CRC_COMMENT)
_COUNT12 = dict(minimum=0, maximum=4095)  # saturating 12-bit counters in the health_rx frame

STATUS_FRAMES: tuple[Frame, ...] = (
    Frame("bench_engine", 0x200, (
        F("engine.speed_rpm", 16, 0.2), F("engine.torque_Nm", 16, 0.02),
        F("engine.map_kPa", 16, 0.01), F("engine.air_flow_gps", 16, 0.01),
    ), "engine: speed, torque, manifold pressure, cylinder air flow", 10),
    Frame("bench_engine_aux", 0x201, (
        F("engine.throttle_air_flow_gps", 16, 0.01), F("ecu.air_estimate_gps", 16, 0.01),
        F("engine.stalled", 1), F("ecu.fuel_cut", 1),
    ), "engine: throttle air flow, ECU air estimate, stall and fuel-cut flags", 10),
    Frame("bench_fuel", 0x202, (
        F("engine.fuel_injected_gps", 16, 0.001), F("engine.fuel_cylinder_gps", 16, 0.001),
        F("engine.film_mass_mg", 16, 0.1), F("engine.lambda", 16, 0.001),
    ), "fuel path: injected and cylinder fuel flow, wall film, in-cylinder lambda", 20),
    Frame("bench_ecu", 0x203, (
        F("ecu.lambda_sensor", 16, 0.001), F("ecu.fuel_correction", 16, 0.0001),
    ), "ECU: switching lambda sensor (filtered) and closed-loop fuel correction", 20),
    Frame("bench_brake", 0x204, (
        F("brake.torque_Nm", 16, 0.01), F("brake.speed_setpoint_rpm", 16, 0.2),
        F("dyno.engine_torque_calc_Nm", 16, 0.02), F("brake.excitation", 8, 0.004),
        F("brake.mode", 2, choices=((0, "excitation"), (1, "speed"), (2, "torque"))),
    ), "eddy-current brake: load cell torque, speed set point, eq. 6.1 engine torque, excitation, mode", 10),
    Frame("bench_throttle", 0x205, (
        F("throttle.setpoint_deg", 16, 0.01), F("throttle.angle_deg", 16, 0.01),
    ), "throttle servo: set point and plate angle", 10),
    Frame("bench_valve", 0x206, (
        F("valve.command", 1), F("valve.position", 8, 0.004), F("valve.trigger_level_kPa", 16, 0.01),
        F("valve.trigger_armed", 1), F("valve.openings", 10, maximum=1000),
        F("bag.volume_l", 16, 0.02), F("bag.fill", 8, 0.01), F("bag.overfill", 1),
    ), "TES valve and bag", 50),
    Frame("bench_valve_flow", 0x20C, (
        F("valve.gas_age_s", 16, 0.01), F("valve.sample_flow_gps", 16, 0.01),
        F("valve.catalyst_flow_gps", 16, 0.01),
    ), "TES valve: age of the gas at the valve (plug flow), flows to the bag and to the catalyst", 50),
    Frame("bench_exhaust_1", 0x207, (
        F("exhaust.co_pct", 16, 0.001), F("exhaust.co2_pct", 16, 0.001),
        F("exhaust.o2_pct", 16, 0.001), F("exhaust.nox_ppm", 16, 0.2),
    ), "engine-out exhaust (dry): CO, CO2, O2, NOx", 20),
    Frame("bench_exhaust_2", 0x208, (
        F("exhaust.hc_ppm", 24, 0.01), F("exhaust.h2_pct", 16, 0.001),
    ), "engine-out exhaust (dry): HC, H2", 20),
    Frame("bench_lambda_meter", 0x209, (F("lambda_meter.lambda", 16, 0.001),),
          "broadband lambda meter", 50),
    Frame("bench_analyzer_1", 0x20A, (
        F("analyzer.co_pct", 16, 0.001), F("analyzer.co2_pct", 16, 0.001),
        F("analyzer.o2_pct", 16, 0.001), F("analyzer.nox_ppm", 16, 0.2),
    ), "exhaust analyser: CO, CO2, O2, NOx", 1000),
    Frame("bench_analyzer_2", 0x20B, (F("analyzer.hc_ppm", 24, 0.01),), "exhaust analyser: HC", 1000),
    Frame("bench_health", 0x210, (
        F("health_alive_counter", 4, minimum=0, maximum=15, unit="", comment="+1 per health frame mod 16"),
        F("can.watchdog_state", 2, choices=((0, "off"), (1, "armed"), (2, "tripped"))),
        F("can.control_owner", 2, maximum=1, choices=((0, "local"), (1, "can"))),
        F("can.rx_accepted", 16, maximum=65535, comment="command frames accepted (saturates)"),
        F("loop.overruns", 24, maximum=16777215, comment="count of missed deadlines (saturates)"),
        F("loop.jitter_us", 16, maximum=65535, comment="step-start jitter (saturates)"),
    ), "bench health: alive counter, command watchdog, control owner, loop timing", 100),
    Frame("bench_health_rx", 0x211, (
        F("health_rx_alive_counter", 4, minimum=0, maximum=15, unit="", comment="+1 per frame mod 16"),
        F("can.rx_rejected_wrong_length", 12, **_COUNT12), F("can.rx_rejected_unknown_id", 12, **_COUNT12),
        F("can.rx_rejected_bad_crc", 12, **_COUNT12), F("can.rx_rejected_stale_counter", 12, **_COUNT12),
        F("can.rx_rejected_out_of_range", 12, **_COUNT12),
    ), "bench health: rejected command frames by reason (12-bit, saturating)", 100),
)

_C = dict(unit="")
COMMAND_FRAMES: tuple[Frame, ...] = (
    Frame("cmd_throttle", 0x100, (
        CRC, ALIVE, F("cmd_throttle_setpoint_deg", 16, 0.01, 0.0, 90.0, "deg", "throttle set point"),
    ), "command: throttle set point (leaves the signal generator)", sender=CLIENT_NODE),
    Frame("cmd_brake", 0x101, (
        CRC, ALIVE,
        F("cmd_brake_mode", 4, minimum=0, maximum=2, **_C, comment="brake control mode",
          choices=((0, "excitation"), (1, "speed"), (2, "torque"))),
        F("cmd_brake_speed_setpoint_rpm", 16, 0.2, 0.0, 10000.0, "rpm", "speed set point (mode speed)"),
        F("cmd_brake_torque_setpoint_Nm", 16, 0.01, 0.0, 500.0, "Nm", "torque set point (mode torque)"),
        F("cmd_brake_excitation", 8, 0.004, 0.0, 1.0, "-", "excitation (mode excitation)"),
    ), "command: brake mode and set points", sender=CLIENT_NODE),
    Frame("cmd_signal_generator", 0x102, (
        CRC, ALIVE,
        F("cmd_siggen_shape", 4, minimum=0, maximum=4, **_C, comment="waveform of the throttle set point",
          choices=((0, "constant"), (1, "sine"), (2, "triangle"), (3, "square"), (4, "saw"))),
        F("cmd_siggen_frequency_Hz", 12, 0.005, 0.0, 20.0, "Hz", "frequency"),
        F("cmd_siggen_amplitude_deg", 12, 0.025, 0.0, 90.0, "deg", "amplitude"),
        F("cmd_siggen_offset_deg", 12, 0.05, -90.0, 90.0, "deg", "offset"),
        F("cmd_siggen_phase_deg", 12, 0.2, -360.0, 360.0, "deg", "phase"),
    ), "command: signal generator driving the throttle set point", sender=CLIENT_NODE),
    Frame("cmd_valve", 0x103, (
        CRC, ALIVE,
        F("cmd_valve_open", 1, minimum=0, maximum=1, **_C, comment="1: open the valve now (manual opening)"),
        F("cmd_valve_trigger_enable", 1, minimum=0, maximum=1, **_C, comment="1: MAP trigger enabled"),
        F("cmd_valve_trigger_edge", 2, minimum=0, maximum=2, **_C, comment="trigger edge",
          choices=((0, "rising"), (1, "falling"), (2, "both"))),
        F("cmd_valve_duration_s", 16, 0.001, 0.01, 10.0, "s", "opening duration"),
    ), "command: TES valve manual opening and trigger configuration", sender=CLIENT_NODE),
    Frame("cmd_run_control", 0x104, (
        CRC, ALIVE,
        F("cmd_run_action", 4, minimum=1, maximum=4, **_C, comment="run control action",
          choices=((1, "start"), (2, "stop"), (3, "reset"), (4, "release"))),
    ), "command: run control; release hands control back to the local experiment", sender=CLIENT_NODE),
)
FRAMES: tuple[Frame, ...] = STATUS_FRAMES + COMMAND_FRAMES


def _signals(frame: Frame) -> list[Signal]:
    out, start = [], 0
    for f in frame.fields:
        lo, hi, unit, comment = f.resolved()
        signed = f.signed if f.signed is not None else lo < 0
        raw_lo, raw_hi = (-(2 ** (f.length - 1)), 2 ** (f.length - 1) - 1) if signed else (0, 2**f.length - 1)
        if not (raw_lo * f.scale <= lo + 1e-9 and hi <= raw_hi * f.scale + 1e-9):
            raise ValueError(f"{frame.name}.{f.dbc_name}: range [{lo}, {hi}] does not fit {f.length} bits x {f.scale}")
        choices = dict(f.choices) or None
        out.append(Signal(
            f.dbc_name, start=start, length=f.length, byte_order="little_endian", is_signed=signed,
            conversion=BaseConversion.factory(scale=f.scale, offset=0, choices=choices, is_float=False),
            minimum=lo, maximum=hi, unit=unit, comment=comment,
            receivers=[CLIENT_NODE if frame.sender == BENCH_NODE else BENCH_NODE],
        ))
        start += f.length
    if start > 64:
        raise ValueError(f"{frame.name}: {start} bits do not fit 8 bytes")
    return out


def build_database() -> Database:
    ids = [fr.frame_id for fr in FRAMES]
    assert len(set(ids)) == len(ids), "duplicate frame id"
    msgs = []
    for fr in FRAMES:
        pool = COMMAND_IDS if fr.sender == CLIENT_NODE else STATUS_IDS
        assert fr.frame_id in pool, f"{fr.name}: id {fr.frame_id:#x} outside its range"
        comment = fr.comment + (f". {CRC_COMMENT}" if fr.sender == CLIENT_NODE else "")
        msgs.append(Message(fr.frame_id, fr.name, 8, _signals(fr), comment=comment,
                            cycle_time=fr.cycle_ms, senders=[fr.sender]))
    return Database(msgs, nodes=[Node(BENCH_NODE, "the TES bench emulator"), Node(CLIENT_NODE, "test-cell client")],
                    version="bench 1")


def dbc_text() -> str:
    """The DBC as text with LF line ends (cantools writes CRLF)."""
    return build_database().as_dbc_string().replace("\r\n", "\n")


@functools.lru_cache(maxsize=4)
def _load(path: str) -> Database:
    return cantools.database.load_file(path, database_format="dbc")


def load_dbc(path: Path | str | None = None) -> Database:
    """The shipped DBC (or ``path``) as a cantools database (cached per path)."""
    return _load(str(Path(path) if path else DBC_PATH))


def main(argv: list[str] | None = None) -> int:
    """Regenerate the shipped DBC: ``python -m bench.can.dbc [OUT]``."""
    argv = sys.argv[1:] if argv is None else argv
    out = Path(argv[0]) if argv else DBC_PATH
    out.write_text(dbc_text(), newline="\n")
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
