"""The bench's CAN map (SPEC 10, 17), generated from :mod:`bench.signals` and the command table.

``bench/can/bench.dbc`` is the shipped DBC; it is this module's output, regenerated with
``python -m bench.can.dbc`` (a test checks the shipped file equals the generator's output).

Layout rules: classic CAN, standard 11-bit ids, 8-byte frames, little-endian (Intel) signals.
Signal names are the catalogue names with ``.`` -> ``_``; units and min/max come from the
catalogue unless a frame narrows the range. Every flag and enumeration has a value table (``VAL_``).

"Not available" (SAE J1939's convention): every *value* signal of a status frame (not a flag,
enumeration, counter or alive counter) reserves its all-bits-set raw value (0xFFFF for 16 bits)
for "the bench has no value": a NaN (``engine.lambda`` of a stalled engine: no combustion, no
lambda) or a signal missing from a frame that is sent. Its value table has that one entry,
``not_available``; the range ends below it (values above the maximum clamp to the maximum, so no
number ever encodes as not available). Value signals whose range is negative are offset binary
(unsigned raw, offset = the minimum, a multiple of the scale so 0 is exact), as J1939's, so that
all bits set is free there too; other signals have offset 0. Command signals are signed where
their range is negative and have no not-available value (a command always carries a value).
:func:`bench.can.frames.decode_status` (used by ``bench can monitor`` and the examples) turns
``not_available`` back into NaN; a plain cantools decode shows the value-table text.

Counters in the health frames wrap: a counter field of N bits carries the exact total modulo
2**N (``wraps modulo 65536`` in its comment); a receiver unwraps it from the difference of
successive frames, which is unambiguous while fewer than 2**N events happen between two health
frames (10 Hz: 655,360 frames/s for the 16-bit counters). The exact totals are in the bridge's
``health`` dict and in ``run.json`` (``sinks.can``).

Attributes for Vector tools (a CANoe interaction layer reads them): ``BusType`` "CAN",
``DBName``, ``GenMsgILSupport`` "Yes", ``GenMsgSendType`` "Cyclic" and ``GenMsgCycleTime`` (ms)
on every frame (status *and* command frames: a client sends its commands cyclically, which is
also the watchdog's keep-alive), ``GenSigSendType`` "Cyclic", ``GenSigStartValue`` (raw) on
every signal. The start values of the command signals are safe "no request" values: brake mode
3 ``hold`` (keep the present brake setting), run action 0 ``none``, valve not opened; a client
that starts sending its frames with the start values changes nothing on the bench but the
throttle source (throttle start value 0 deg: closed). The ``E2E_DataID`` attribute of a command
frame is the data ID folded into its CRC.

Status frames (bench -> bus), ids 0x200..0x21F:
  engine, engine_aux, brake, throttle 100 Hz; fuel, ecu (fuel/lambda), exhaust_1/2 50 Hz;
  valve/bag, valve_flow, lambda meter 20 Hz; health, health_rx, health_rx_2, health_rx_3,
  health_tx 10 Hz; analyser_1/2 1 Hz. While the fault ``can_silence`` acts the bench sends none of
  them (it keeps receiving); ``bench_health_tx`` counts the frames it left out
  (``can_tx_suppressed``).

Command frames (client -> bench), ids 0x100..0x11F, end-to-end protected in the style of
AUTOSAR E2E profile 5 (see :mod:`bench.can.commands` for the receiver's rules):
  bits 0..15  ``crc16``: CRC-16/CCITT-FALSE over bytes 2..7, then the frame's 16-bit data ID
              (low byte, high byte; the data ID is not sent);
  bits 16..19 ``alive_counter``: +1 per frame of that id, modulo 16;
  bits 20..63 the command's signals; every bit no signal uses is reserved and must be 0.
  ``cmd_fault`` switches one fault of :mod:`bench.faults` (code = its index in ``FAULT_NAMES``)
  on or off, or releases it to its time schedule; ``cmd_run_action`` ``restart`` starts a stalled
  engine again. ``cmd_set_setting`` writes any live declared setting (``bench.settings``) of the
  configured bench: ``cmd_setting_id`` (bits 20..31) is the setting's index in the bench's live
  settings in declared order (``Bench.live_settings``; a run publishes the table in run.json,
  ``configuration.run.can.settings``), ``cmd_setting_value`` (bits 32..63) an IEEE 754 single.
"""

from __future__ import annotations

import functools
import sys
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import cantools
from cantools.database.can import Database, Message, Node, Signal
from cantools.database.can.formats.dbc import DbcSpecifics
from cantools.database.can.formats.dbc.dbc_attribute import DbcAttribute
from cantools.database.can.formats.dbc.dbc_attribute_definition import DbcAttributeDefinition
from cantools.database.conversion import BaseConversion

from bench.faults import FAULT_NAMES
from bench.signals import BY_NAME

DBC_PATH = Path(__file__).with_name("bench.dbc")
COMMAND_IDS = range(0x100, 0x120)
STATUS_IDS = range(0x200, 0x220)
# XCP on CAN (bench run --xcp can, bench.xcp.can): one XCP packet per frame, not E2E protected
XCP_MASTER_ID, XCP_SLAVE_ID = 0x7F0, 0x7F1
XCP_IDS = (XCP_MASTER_ID, XCP_SLAVE_ID)
BENCH_NODE, CLIENT_NODE = "bench", "client"
E2E_HEADER_BITS = 20  # crc16 + alive_counter
CRC_COMMENT = (
    "E2E CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, xorout 0; check('123456789') "
    "= 0x29B1) over data bytes 2..7, then the frame's data ID low byte and high byte (attribute E2E_DataID)"
)
ALIVE_COMMENT = "E2E alive counter, +1 per frame of this id modulo 16; the bench accepts advances of 1..3"
NOT_AVAILABLE = "not_available"  # the value-table text of a value signal's all-bits-set raw value (J1939)


@dataclass(frozen=True)
class Field:
    """One signal of a frame. ``name`` is a catalogue name (``engine.speed_rpm``) or, for
    frame-local fields (counters, command fields), a name of its own with ``unit``/range given.
    ``wrap``: a counter that carries its total modulo 2**length. ``start``: the physical start
    value (``GenSigStartValue``; 0 when None)."""

    name: str
    length: int
    scale: float = 1.0
    minimum: float | None = None  # None: from the catalogue
    maximum: float | None = None
    unit: str | None = None
    comment: str | None = None
    choices: tuple[tuple[int, str], ...] = ()
    signed: bool | None = None  # None: signed when the minimum is negative
    wrap: bool = False
    start: float | None = None
    is_float: bool = False  # an IEEE 754 single (32 bits), range the declaration's (checked by the receiver)

    @property
    def dbc_name(self) -> str:
        return self.name.replace(".", "_")

    def resolved(self) -> tuple[float, float, str, str]:
        sig = BY_NAME.get(self.name)
        if sig is None and (self.minimum is None or self.maximum is None or self.unit is None):
            raise ValueError(f"{self.name}: not a catalogue signal, so unit, minimum and maximum must be given")
        lo = self.minimum if self.minimum is not None else sig.minimum  # type: ignore[union-attr]
        hi = self.maximum if self.maximum is not None else sig.maximum  # type: ignore[union-attr]
        unit = self.unit if self.unit is not None else sig.unit  # type: ignore[union-attr]
        comment = self.comment if self.comment is not None else (sig.description if sig else "")
        if self.wrap:
            comment = f"{comment} (wraps modulo {2 ** self.length})"
        return lo, hi, unit, comment


@dataclass(frozen=True)
class Frame:
    name: str
    frame_id: int
    fields: tuple[Field, ...]
    comment: str
    cycle_ms: int
    sender: str = BENCH_NODE
    data_id: int | None = None  # command frames: the E2E data ID folded into the CRC
    requires: str | None = None  # status frames: sent only by a run that has this signal (an engine kind's own frame)

    @property
    def is_command(self) -> bool:
        return self.sender == CLIENT_NODE

    def not_available(self, f: Field) -> bool:
        """Whether ``f`` is a value signal of a status frame: all bits set = not available."""
        return not self.is_command and not f.choices and not f.wrap and not f.dbc_name.endswith("alive_counter")


F = Field
OFF_ON = ((0, "off"), (1, "on"))
CRC = F("crc16", 16, minimum=0, maximum=65535, unit="", comment=CRC_COMMENT)
ALIVE = F("alive_counter", 4, minimum=0, maximum=15, unit="", comment=ALIVE_COMMENT)


def _count(name: str, length: int = 16, comment: str | None = None) -> Field:
    """A wrapping event counter of the health frames (exact totals in the health dict)."""
    return F(name, length, minimum=0, maximum=2**length - 1, unit=None if name in BY_NAME else "-", comment=comment,
             wrap=True)


def _alive(prefix: str) -> Field:
    return F(f"{prefix}_alive_counter", 4, minimum=0, maximum=15, unit="", comment="+1 per frame mod 16")


STATUS_FRAMES: tuple[Frame, ...] = (
    Frame("bench_engine", 0x200, (
        F("engine.speed_rpm", 16, 0.2), F("engine.torque_Nm", 16, 0.02),
        F("engine.map_kPa", 16, 0.01), F("engine.air_flow_gps", 16, 0.01),
    ), "engine: speed, torque, manifold pressure, cylinder air flow", 10),
    Frame("bench_engine_aux", 0x201, (
        F("engine.throttle_air_flow_gps", 16, 0.01), F("ecu.air_estimate_gps", 16, 0.01),
        F("engine.stalled", 1, choices=((0, "running"), (1, "stalled"))),
        F("ecu.fuel_cut", 1, choices=((0, "fuelling"), (1, "fuel_cut"))),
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
        F("brake.mode", 2, maximum=2.0, choices=((0, "excitation"), (1, "speed"), (2, "torque"))),
    ), "eddy-current brake: load cell torque, speed set point, eq. 6.1 engine torque, excitation, mode", 10),
    Frame("bench_throttle", 0x205, (
        F("throttle.setpoint_deg", 16, 0.01), F("throttle.angle_deg", 16, 0.01),
        F("throttle.source", 2, minimum=0.0, maximum=3.0, unit="-",
          comment="source of the throttle set point: 0 experiment, 1 signal generator, 2 CAN client, 3 safe state",
          choices=((0, "experiment"), (1, "signal_generator"), (2, "can"), (3, "safe"))),
    ), "throttle servo: set point, plate angle and the source in control", 10),
    Frame("bench_valve", 0x206, (
        F("valve.command", 1, choices=((0, "closed"), (1, "open"))), F("valve.position", 8, 0.004),
        F("valve.trigger_level_kPa", 16, 0.01),
        F("valve.trigger_armed", 1, choices=((0, "learning"), (1, "armed"))), F("valve.openings", 10, maximum=1000),
        F("bag.volume_l", 16, 0.02), F("bag.fill", 8, 0.01), F("bag.overfill", 1, choices=((0, "ok"), (1, "overfilled"))),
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
        F("can.control_owner", 1, maximum=1, choices=((0, "local"), (1, "can"))),
        F("can.safe_state", 1, minimum=0.0, maximum=1.0, unit="-",
          comment="1 while the bench holds the safe state the command watchdog put it in",
          choices=((0, "inactive"), (1, "active"))),
        _count("can.rx_accepted", 16, "command frames accepted and applied"),
        _count("loop.overruns", 24, "count of missed deadlines"),
        F("loop.jitter_us", 16, maximum=65534, comment="step-start jitter (saturates at 65534 us)"),
    ), "bench health: alive counter, command watchdog, control owner, safe state, loop timing", 100),
    Frame("bench_health_rx", 0x211, (
        _alive("health_rx"),
        _count("can.rx_rejected_wrong_length"), _count("can.rx_rejected_unknown_id"),
        _count("can.rx_rejected_bad_crc"),
        _count("can.rx_unconfirmed", 12,
               "changed brake / signal-generator commands not applied until repeated (E2E confirmation)"),
    ), "bench health: rejected command frames by reason (1/3), unconfirmed changes", 100),
    Frame("bench_health_rx_2", 0x212, (
        _alive("health_rx_2"),
        _count("can.rx_rejected_stale_counter"), _count("can.rx_rejected_out_of_range"),
        _count("can.rx_undecodable", comment="received datagrams that are not CAN frames (python-can cannot parse them)"),
    ), "bench health: rejected command frames by reason (2/3), undecodable datagrams", 100),
    Frame("bench_health_rx_3", 0x213, (
        _alive("health_rx_3"),
        _count("can.rx_dropped", comment="received frames lost to the bridge's full RX queue"),
        _count("can.rx_dropped_kernel",
               comment="datagrams the kernel dropped on the bench's socket (full receive buffer; udp_multicast only)"),
        _count("can.rx_synchronised", comment="command frames that only synchronised an alive counter"),
        _count("can.watchdog_trips", 12, "times the command watchdog tripped"),
    ), "bench health: receive losses, counter synchronisations, watchdog trips", 100),
    Frame("bench_health_tx", 0x214, (
        _alive("health_tx"),
        _count("can.tx_frames", 24, "status frames sent before this one"),
        _count("can.tx_suppressed", 24, "status frames not sent while the fault can_silence acted"),
        _count("can.tx_errors", 8, "status frames the bus refused to send"),
        F("fault.active", 4),
    ), "bench health: frames sent, left out under the can_silence fault and refused; faults active", 100),
    # ---- the Diesel (engine.kind = "diesel"; absent signals: the frames are not sent with the SI engine).
    # Its lambda is engine.lambda in bench_fuel.
    Frame("bench_diesel_air", 0x20D, (
        F("engine.boost_kPa", 16, 0.01), F("turbo.speed_rad_s", 16, 1.0),
        F("egr.valve_position", 8, 0.004), F("egr.rate", 8, 0.004),
        F("ecu.smoke_limited", 1, choices=((0, "free"), (1, "limited"))),
    ), "Diesel: boost pressure, turbo shaft speed, EGR valve position and rate, smoke limiter", 20),
    Frame("bench_diesel_exhaust", 0x20E, (
        F("engine.exhaust_manifold_kPa", 16, 0.01), F("exhaust.port_temperature_C", 16, 0.1, -50.0, 1400.0),
        F("exhaust.pm_mg_m3", 16, 0.2), F("ecu.torque_request_Nm", 16, 0.02),
    ), "Diesel: exhaust manifold pressure, exhaust temperature (eq. 4.15), particulates, torque request", 20,
        requires="engine.exhaust_manifold_kPa"),  # (the SI engine has a port temperature too, not the rest)
)

_C = dict(unit="")
SETTING_NONE = 4095  # cmd_set_setting's setting id of no setting (12 bits: ids 0..4094)
FLOAT32_MAX = 3.4028234663852886e38
_DATA_ID_BASE = 0xBE00  # data ID of a command frame: 0xBE00 + (frame id - 0x100)
COMMAND_FRAMES: tuple[Frame, ...] = (
    Frame("cmd_throttle", 0x100, (
        CRC, ALIVE, F("cmd_throttle_setpoint_deg", 16, 0.01, 0.0, 90.0, "deg", "throttle set point"),
    ), "command: throttle set point (leaves the signal generator)", 20, CLIENT_NODE, _DATA_ID_BASE + 0x00),
    Frame("cmd_brake", 0x101, (
        CRC, ALIVE,
        F("cmd_brake_mode", 2, minimum=0, maximum=3, **_C, start=3,
          comment="brake control mode; 3 hold: keep the present brake setting (set points must be 0)",
          choices=((0, "excitation"), (1, "speed"), (2, "torque"), (3, "hold"))),
        F("cmd_brake_speed_setpoint_rpm", 16, 0.2, 0.0, 10000.0, "rpm", "speed set point (mode speed)"),
        F("cmd_brake_torque_setpoint_Nm", 16, 0.01, 0.0, 500.0, "Nm", "torque set point (mode torque)"),
        F("cmd_brake_excitation", 8, 0.004, 0.0, 1.0, "-", "excitation (mode excitation)"),
    ), "command: brake mode and set points", 50, CLIENT_NODE, _DATA_ID_BASE + 0x01),
    Frame("cmd_signal_generator", 0x102, (
        CRC, ALIVE,
        F("cmd_siggen_shape", 3, minimum=0, maximum=4, **_C, comment="waveform of the throttle set point",
          choices=((0, "constant"), (1, "sine"), (2, "triangle"), (3, "square"), (4, "saw"))),
        F("cmd_siggen_frequency_Hz", 11, 0.01, 0.0, 20.0, "Hz", "frequency"),
        F("cmd_siggen_amplitude_deg", 10, 0.1, 0.0, 90.0, "deg", "amplitude"),
        F("cmd_siggen_offset_deg", 12, 0.05, -90.0, 90.0, "deg", "offset"),
        F("cmd_siggen_phase_deg", 8, 1.40625, 0.0, 358.59375, "deg", "phase, modulo 360 deg (binary angle, 256 steps)"),
    ), "command: signal generator driving the throttle set point", 100, CLIENT_NODE, _DATA_ID_BASE + 0x02),
    Frame("cmd_valve", 0x103, (
        CRC, ALIVE,
        F("cmd_valve_open", 1, minimum=0, maximum=1, **_C,
          comment="1: open the valve now (manual opening; acted on when it changes 0 -> 1)",
          choices=((0, "no_request"), (1, "open"))),
        F("cmd_valve_trigger_enable", 1, minimum=0, maximum=1, **_C, start=1, comment="1: MAP trigger enabled",
          choices=((0, "disabled"), (1, "enabled"))),
        F("cmd_valve_trigger_edge", 2, minimum=0, maximum=2, **_C, comment="trigger edge",
          choices=((0, "rising"), (1, "falling"), (2, "both"))),
        F("cmd_valve_duration_s", 16, 0.001, 0.01, 10.0, "s", "opening duration", start=0.5),
    ), "command: TES valve manual opening and trigger configuration", 100, CLIENT_NODE, _DATA_ID_BASE + 0x03),
    Frame("cmd_run_control", 0x104, (
        CRC, ALIVE,
        F("cmd_run_action", 3, minimum=0, maximum=5, **_C,
          comment="run control action, acted on when it changes; 0 none (keep-alive); release hands control back; "
                  "restart starts a stalled engine again",
          choices=((0, "none"), (1, "start"), (2, "stop"), (3, "reset"), (4, "release"), (5, "restart"))),
    ), "command: run control; release hands control back to the local experiment, restart starts a stalled engine",
        100, CLIENT_NODE, _DATA_ID_BASE + 0x04),
    Frame("cmd_fault", 0x105, (
        CRC, ALIVE,
        F("cmd_fault_code", 8, minimum=0, maximum=len(FAULT_NAMES) - 1, **_C,
          comment="the fault (bench.faults.FAULT_NAMES order); 0 with action none",
          choices=tuple(enumerate(FAULT_NAMES))),
        F("cmd_fault_action", 2, minimum=0, maximum=3, **_C,
          comment="0 none (keep-alive, changes nothing); 1 on, 2 off: forced by command until released; "
                  "3 release: back to its time schedule. A changed command acts when the next frame repeats it",
          choices=((0, "none"), (1, "on"), (2, "off"), (3, "release"))),
    ), "command: switch a fault on or off, or release it to its time schedule ([faults.NAME])", 100, CLIENT_NODE,
        _DATA_ID_BASE + 0x05),
    Frame("cmd_set_setting", 0x106, (
        CRC, ALIVE,
        F("cmd_setting_id", 12, minimum=0, maximum=SETTING_NONE, **_C, start=SETTING_NONE,
          comment="the live setting: its index in the configured bench's live settings in declared order "
                  f"(run.json configuration.run.can.settings); {SETTING_NONE} none (keep-alive, writes nothing)"),
        F("cmd_setting_value", 32, minimum=-FLOAT32_MAX, maximum=FLOAT32_MAX, unit="", is_float=True,
          comment="the new value in the setting's unit (IEEE 754 single), checked against its declared range; "
                  "a switch 0/1, a word the index of its choice, an action 1; acted on when it changes"),
    ), "command: write any live declared setting of the bench (a refused id or value counts as out_of_range)", 100,
        CLIENT_NODE, _DATA_ID_BASE + 0x06),
)
FRAMES: tuple[Frame, ...] = STATUS_FRAMES + COMMAND_FRAMES
FIELDS_BY_DBC_NAME: dict[str, Field] = {f.dbc_name: f for fr in FRAMES for f in fr.fields}

# Vector attribute definitions (the CANdb++ interaction-layer template's names and enum order)
_MSG_SEND_TYPES = ["Cyclic", "NotUsed", "NotUsed", "NotUsed", "NotUsed", "NotUsed", "NotUsed", "IfActive",
                   "NoMsgSendType"]
_SIG_SEND_TYPES = ["Cyclic", "OnWrite", "OnWriteWithRepetition", "OnChange", "OnChangeWithRepetition", "IfActive",
                   "IfActiveWithRepetition", "NoSigSendType"]
_DEF = DbcAttributeDefinition
ATTRIBUTE_DEFINITIONS = OrderedDict((d.name, d) for d in (
    _DEF("BusType", default_value="CAN", type_name="STRING"),
    _DEF("DBName", default_value="", type_name="STRING"),
    _DEF("GenMsgCycleTime", default_value=0, kind="BO_", type_name="INT", minimum=0, maximum=65535),
    _DEF("GenMsgSendType", default_value="NoMsgSendType", kind="BO_", type_name="ENUM", choices=_MSG_SEND_TYPES),
    _DEF("GenMsgILSupport", default_value="Yes", kind="BO_", type_name="ENUM", choices=["No", "Yes"]),
    _DEF("E2E_DataID", default_value=0, kind="BO_", type_name="INT", minimum=0, maximum=65535),
    _DEF("GenSigSendType", default_value="Cyclic", kind="SG_", type_name="ENUM", choices=_SIG_SEND_TYPES),
    _DEF("GenSigStartValue", default_value=0.0, kind="SG_", type_name="FLOAT", minimum=0, maximum=4294967295),
))


def _attr(name: str, value: object) -> DbcAttribute:
    return DbcAttribute(value, ATTRIBUTE_DEFINITIONS[name])  # type: ignore[arg-type]


def _signals(frame: Frame) -> list[Signal]:
    out, start = [], 0
    for f in frame.fields:
        lo, hi, unit, comment = f.resolved()
        na = frame.not_available(f)
        # value signals of status frames: unsigned, offset binary when negative (J1939), all bits set reserved
        if na and f.signed:
            raise ValueError(f"{frame.name}.{f.dbc_name}: a status value signal is offset binary, not signed")
        signed = False if na or f.is_float else (f.signed if f.signed is not None else lo < 0)
        offset = lo if na and lo < 0 else 0.0
        if offset and abs(offset / f.scale - round(offset / f.scale)) > 1e-9:
            raise ValueError(f"{frame.name}.{f.dbc_name}: offset {offset} is not a multiple of the scale {f.scale}")
        raw_lo, raw_hi = (-(2 ** (f.length - 1)), 2 ** (f.length - 1) - 1) if signed else (0, 2**f.length - 1)
        top = raw_hi - 1 if na else raw_hi  # all bits set: not available
        if f.is_float and (f.length != 32 or na or f.scale != 1.0):
            raise ValueError(f"{frame.name}.{f.dbc_name}: a float signal is a 32-bit command value of scale 1")
        if not f.is_float and not (raw_lo * f.scale + offset <= lo + 1e-9 and hi <= top * f.scale + offset + 1e-9):
            raise ValueError(f"{frame.name}.{f.dbc_name}: range [{lo}, {hi}] does not fit {f.length} bits x {f.scale}"
                             + (f" below its not-available value {raw_hi}" if na else ""))
        if f.choices and not (lo <= min(k for k, _ in f.choices) and max(k for k, _ in f.choices) <= hi):
            raise ValueError(f"{frame.name}.{f.dbc_name}: value table outside [{lo}, {hi}]")
        if f.choices and (lo, hi) != (min(k for k, _ in f.choices), max(k for k, _ in f.choices)):
            raise ValueError(f"{frame.name}.{f.dbc_name}: limits [{lo}, {hi}] do not match the value table")
        choices = dict(f.choices) or None
        if na:
            choices = {raw_hi: NOT_AVAILABLE}
            comment = (f"{comment}; " if comment else "") + (
                f"raw {raw_hi:#x} (all bits set): not available (J1939), the bench has no value for it (NaN)")
        # GenSigStartValue: explicit on every command signal and where a start value is given; a
        # status value signal starts not available; other status signals take the definition's default 0
        if na:
            raw_start: int | None = raw_hi
        elif frame.is_command or f.start is not None:
            raw_start = round((f.start or 0.0) / f.scale)
        else:
            raw_start = None
        out.append(Signal(
            f.dbc_name, start=start, length=f.length, byte_order="little_endian", is_signed=signed,
            conversion=BaseConversion.factory(scale=f.scale, offset=offset, choices=choices, is_float=f.is_float),
            minimum=lo, maximum=hi, unit=unit, comment=comment, raw_initial=raw_start,
            receivers=[CLIENT_NODE if frame.sender == BENCH_NODE else BENCH_NODE],
        ))
        start += f.length
    if start > 64:
        raise ValueError(f"{frame.name}: {start} bits do not fit 8 bytes")
    return out


def _xcp_messages() -> list[Message]:
    """XCP_Master (client -> bench: commands) and XCP_Slave (bench -> client: responses, events,
    DAQ packets): event-driven, one 64-bit raw signal each carrying the XCP packet."""
    out = []
    for frame_id, name, sender, what in ((XCP_MASTER_ID, "XCP_Master", CLIENT_NODE, "XCP commands (CTO) to the bench"),
                                         (XCP_SLAVE_ID, "XCP_Slave", BENCH_NODE,
                                          "XCP responses, events and DAQ packets from the bench")):
        receiver = BENCH_NODE if sender == CLIENT_NODE else CLIENT_NODE
        sig = Signal(f"{name.lower()}_packet", start=0, length=64, byte_order="little_endian", is_signed=False,
                     conversion=BaseConversion.factory(scale=1, offset=0, is_float=False), minimum=0,
                     maximum=2**64 - 1, comment="the XCP packet, PID/command code in the first byte",
                     raw_initial=0, receivers=[receiver])
        attrs = OrderedDict([("GenMsgSendType", _attr("GenMsgSendType", _MSG_SEND_TYPES.index("NoMsgSendType")))])
        out.append(Message(frame_id, name, 8, [sig], comment=f"{what} (ASAM XCP on CAN, MAX_CTO = MAX_DTO = 8; "
                                                                  "bench run --xcp can)",
                           senders=[sender], dbc_specifics=DbcSpecifics(attributes=attrs)))
    return out


def build_database() -> Database:
    ids = [fr.frame_id for fr in FRAMES]
    assert len(set(ids)) == len(ids), "duplicate frame id"
    data_ids = [fr.data_id for fr in COMMAND_FRAMES]
    assert None not in data_ids and len(set(data_ids)) == len(data_ids), "command frames need distinct data IDs"
    msgs = []
    for fr in FRAMES:
        pool = COMMAND_IDS if fr.is_command else STATUS_IDS
        assert fr.frame_id in pool, f"{fr.name}: id {fr.frame_id:#x} outside its range"
        comment = fr.comment
        attrs = OrderedDict([("GenMsgSendType", _attr("GenMsgSendType", _MSG_SEND_TYPES.index("Cyclic")))])
        if fr.is_command:
            comment += (f". E2E protected (data ID {fr.data_id:#06x}): {CRC_COMMENT}; "
                        "bits not used by a signal are reserved and must be 0")
            attrs["E2E_DataID"] = _attr("E2E_DataID", fr.data_id)
        msgs.append(Message(fr.frame_id, fr.name, 8, _signals(fr), comment=comment, cycle_time=fr.cycle_ms,
                            senders=[fr.sender], send_type="Cyclic", dbc_specifics=DbcSpecifics(attributes=attrs)))
    msgs += _xcp_messages()
    db_attrs = OrderedDict([("BusType", _attr("BusType", "CAN")), ("DBName", _attr("DBName", "bench"))])
    return Database(msgs, nodes=[Node(BENCH_NODE, "the TES bench emulator"), Node(CLIENT_NODE, "test-cell client")],
                    version="bench 3", dbc_specifics=DbcSpecifics(attributes=db_attrs,
                                                                  attribute_definitions=OrderedDict(ATTRIBUTE_DEFINITIONS)))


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
    """Regenerate the shipped DBC: ``python -m bench.can.dbc [OUT]`` (exit 2 on bad input)."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m bench.can.dbc",
                                     description="Write the bench's DBC (the CAN map, generated from the signal "
                                                 "catalogue and the command table) and print its path.")
    parser.add_argument("out", nargs="?", type=Path, default=DBC_PATH, metavar="OUT.dbc",
                        help=f"where to write it (default: the shipped {DBC_PATH.name} in the package)")
    args = parser.parse_args(argv)  # (--help, an unknown option: argparse's exit 0 / 2)
    out: Path = args.out
    if out.suffix.lower() != ".dbc":
        parser.error(f"OUT {out}: a DBC file's name ends in .dbc")
    try:
        out.write_text(dbc_text(), newline="\n")
    except OSError as exc:
        parser.error(f"OUT {out}: cannot write it ({exc.strerror or exc})")
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
