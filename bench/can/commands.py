"""Command frames: dataclasses, encoding (client side), validation and the watchdog (SPEC 10, 14).

Every command frame (ids 0x100..0x11F, see :mod:`bench.can.dbc`) carries ``crc8`` in byte 0 and
``alive_counter`` in bits 8..11. :func:`decode_command` accepts a frame only when, in this order:

1. the id is a command id of the DBC (standard 11-bit)         else ``unknown_id``
2. it is a classic data frame of exactly 8 bytes               else ``wrong_length``
3. byte 0 equals :func:`command_crc` of the id and bytes 1..7  else ``bad_crc``
4. the alive counter advanced: per id, the first frame (after open, a trip or a release)
   synchronises; afterwards ``(counter - last) mod 16`` must be in ``1..max_counter_jump``
   (so up to ``max_counter_jump - 1`` lost frames are tolerated; a repeat or a jump
   backwards is a replay)                                       else ``stale_counter``
5. every value is inside its DBC [min, max] and enumerations are known else ``out_of_range``

Anything else is a :class:`Rejection`, counted per reason and logged; nothing raises.

Watchdog (in the bench's simulated time ``t_s``, so fast mode is deterministic): off until the
first accepted command (a CAN client takes control -> ``armed``); if no command is accepted for
more than ``timeout_s`` it trips: the bridge emits :class:`SafeState` once (throttle closed, valve
closed, brake holding its present speed) and the alive counters are forgotten. Recovery: a new
sequence of two accepted frames of one id within ``timeout_s`` (the first re-synchronises the
counter and is *not* applied, the second proves the counter advances and re-arms the watchdog;
it and all later commands are applied). ``RunControl("release")`` hands control back (``off``).
"""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass, field
from typing import Literal, Union

import can
from cantools.database.can import Database

from bench.can.dbc import COMMAND_FRAMES, load_dbc
from bench.config import rng

log = logging.getLogger("bench.can")

REASONS = ("wrong_length", "unknown_id", "bad_crc", "stale_counter", "out_of_range")
CRC8_POLY, CRC8_INIT, CRC8_XOROUT = 0x1D, 0xFF, 0xFF  # CRC-8/SAE-J1850


def _table(poly: int) -> tuple[int, ...]:
    out = []
    for b in range(256):
        c = b
        for _ in range(8):
            c = ((c << 1) ^ poly) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        out.append(c)
    return tuple(out)


_CRC_TABLE = _table(CRC8_POLY)


def crc8(data: bytes | bytearray, init: int = CRC8_INIT, xorout: int = CRC8_XOROUT) -> int:
    """CRC-8/SAE-J1850: poly 0x1D, init 0xFF, xorout 0xFF, not reflected; check = 0x4B."""
    c = init
    for b in data:
        c = _CRC_TABLE[c ^ b]
    return c ^ xorout


def command_crc(frame_id: int, data: bytes | bytearray) -> int:
    """CRC of a command frame: over id low byte, id high byte, then data bytes 1..7."""
    return crc8(bytes((frame_id & 0xFF, (frame_id >> 8) & 0xFF)) + bytes(data[1:8]))


# ----------------------------------------------------------------------------- commands
BrakeMode = Literal["excitation", "speed", "torque"]
Shape = Literal["constant", "sine", "triangle", "square", "saw"]
Edge = Literal["rising", "falling", "both"]
Action = Literal["start", "stop", "reset", "release"]


@dataclass(frozen=True)
class ThrottleSetpoint:
    angle_deg: float


@dataclass(frozen=True)
class BrakeCommand:
    mode: BrakeMode
    speed_setpoint_rpm: float = 0.0
    torque_setpoint_Nm: float = 0.0
    excitation: float = 0.0  # used in mode "excitation"


@dataclass(frozen=True)
class SignalGeneratorCommand:
    shape: Shape
    frequency_Hz: float
    amplitude: float  # deg of throttle set point (as SignalGeneratorParams)
    offset: float  # deg
    phase_deg: float = 0.0


@dataclass(frozen=True)
class ValveCommand:
    open_now: bool
    edge: Edge = "rising"
    duration_s: float = 0.5
    trigger_enabled: bool = True


@dataclass(frozen=True)
class RunControl:
    action: Action


@dataclass(frozen=True)
class SafeState:
    """Emitted once when the watchdog trips: close the throttle and the valve, brake holds speed."""

    reason: str = "watchdog"
    throttle_deg: float = 0.0
    valve_open: bool = False
    brake_mode: BrakeMode = "speed"  # hold the speed the engine has now


Command = Union[ThrottleSetpoint, BrakeCommand, SignalGeneratorCommand, ValveCommand, RunControl]


@dataclass(frozen=True)
class Rejection:
    reason: str  # one of REASONS
    frame_id: int
    detail: str = ""


_BRAKE = ("excitation", "speed", "torque")
_SHAPES = ("constant", "sine", "triangle", "square", "saw")
_EDGES = ("rising", "falling", "both")
_ACTIONS = {1: "start", 2: "stop", 3: "reset", 4: "release"}
_IDS = {fr.name: fr.frame_id for fr in COMMAND_FRAMES}


def _to_command(name: str, v: dict[str, float]) -> Command:
    if name == "cmd_throttle":
        return ThrottleSetpoint(v["cmd_throttle_setpoint_deg"])
    if name == "cmd_brake":
        return BrakeCommand(_BRAKE[int(v["cmd_brake_mode"])], v["cmd_brake_speed_setpoint_rpm"],
                            v["cmd_brake_torque_setpoint_Nm"], v["cmd_brake_excitation"])
    if name == "cmd_signal_generator":
        return SignalGeneratorCommand(_SHAPES[int(v["cmd_siggen_shape"])], v["cmd_siggen_frequency_Hz"],
                                      v["cmd_siggen_amplitude_deg"], v["cmd_siggen_offset_deg"],
                                      v["cmd_siggen_phase_deg"])
    if name == "cmd_valve":
        return ValveCommand(bool(v["cmd_valve_open"]), _EDGES[int(v["cmd_valve_trigger_edge"])],
                            v["cmd_valve_duration_s"], bool(v["cmd_valve_trigger_enable"]))
    if name == "cmd_run_control":
        return RunControl(_ACTIONS[int(v["cmd_run_action"])])  # type: ignore[arg-type]
    raise KeyError(name)


def _values(cmd: Command) -> tuple[str, dict[str, float]]:
    if isinstance(cmd, ThrottleSetpoint):
        return "cmd_throttle", {"cmd_throttle_setpoint_deg": cmd.angle_deg}
    if isinstance(cmd, BrakeCommand):
        return "cmd_brake", {"cmd_brake_mode": _BRAKE.index(cmd.mode),
                             "cmd_brake_speed_setpoint_rpm": cmd.speed_setpoint_rpm,
                             "cmd_brake_torque_setpoint_Nm": cmd.torque_setpoint_Nm,
                             "cmd_brake_excitation": cmd.excitation}
    if isinstance(cmd, SignalGeneratorCommand):
        return "cmd_signal_generator", {"cmd_siggen_shape": _SHAPES.index(cmd.shape),
                                        "cmd_siggen_frequency_Hz": cmd.frequency_Hz,
                                        "cmd_siggen_amplitude_deg": cmd.amplitude,
                                        "cmd_siggen_offset_deg": cmd.offset, "cmd_siggen_phase_deg": cmd.phase_deg}
    if isinstance(cmd, ValveCommand):
        return "cmd_valve", {"cmd_valve_open": int(cmd.open_now), "cmd_valve_trigger_enable": int(cmd.trigger_enabled),
                             "cmd_valve_trigger_edge": _EDGES.index(cmd.edge), "cmd_valve_duration_s": cmd.duration_s}
    if isinstance(cmd, RunControl):
        return "cmd_run_control", {"cmd_run_action": {a: k for k, a in _ACTIONS.items()}[cmd.action]}
    raise TypeError(f"not a command: {cmd!r}")


def encode_command(cmd: Command, alive_counter: int, dbc: Database | None = None) -> can.Message:
    """The client side: a command frame with the given alive counter and its CRC8. Values
    outside the DBC range raise (cantools strict): a client should not send them."""
    dbc = dbc or load_dbc()
    name, values = _values(cmd)
    msg = dbc.get_message_by_name(name)
    data = bytearray(msg.encode({"crc8": 0, "alive_counter": alive_counter % 16, **values}, strict=True))
    data[0] = command_crc(msg.frame_id, data)
    return can.Message(arbitration_id=msg.frame_id, is_extended_id=False, data=bytes(data), dlc=8)


class CommandSender:
    """Client helper: keeps one alive counter per command id (+1 per frame mod 16)."""

    def __init__(self, dbc: Database | None = None, start: int = 0):
        self.dbc = dbc or load_dbc()
        self._next: dict[str, int] = {}
        self._start = start

    def message(self, cmd: Command) -> can.Message:
        name = _values(cmd)[0]
        k = self._next.get(name, self._start)
        self._next[name] = (k + 1) % 16
        return encode_command(cmd, k, self.dbc)


# ----------------------------------------------------------------------------- validation
@dataclass(frozen=True)
class CanParams:
    """CAN command handling (SPEC 10)."""

    watchdog_timeout_s: float = field(default=0.5, metadata=rng(gt=0.0))  # E: estimate
    max_counter_jump: int = field(default=3, metadata=rng(1, 15))  # E: estimate, tolerates 2 lost frames
    rx_queue_size: int = field(default=10000, metadata=rng(1, 10_000_000))


@dataclass
class CommandState:
    """Per-bus RX state: last alive counter per id and counts per outcome."""

    max_counter_jump: int = 3
    last_counter: dict[int, int] = field(default_factory=dict)
    accepted: int = 0
    rejected: Counter = field(default_factory=Counter)

    @property
    def received(self) -> int:
        return self.accepted + sum(self.rejected.values())

    def resync(self) -> None:
        self.last_counter.clear()


_LOG_FIRST, _LOG_EVERY = 10, 1000


def _reject(state: CommandState, reason: str, frame_id: int, detail: str) -> Rejection:
    state.rejected[reason] += 1
    n = state.rejected[reason]
    level = logging.WARNING if n <= _LOG_FIRST or n % _LOG_EVERY == 0 else logging.DEBUG
    log.log(level, "CAN command rejected (%s, #%d): id=%#x %s", reason, n, frame_id, detail)
    return Rejection(reason, frame_id, detail)


def decode_command(msg: can.Message, dbc: Database | None, state: CommandState) -> Command | Rejection:
    """Validate one received frame (rules in the module docstring); never raises."""
    fid = -1
    try:
        dbc = dbc or load_dbc()
        fid = int(msg.arbitration_id)
        if msg.is_extended_id or fid not in _IDS.values():
            return _reject(state, "unknown_id", fid, "extended id" if msg.is_extended_id else "")
        data = bytes(msg.data or b"")
        if msg.is_remote_frame or msg.is_error_frame or msg.is_fd or len(data) != 8 or msg.dlc != 8:
            return _reject(state, "wrong_length", fid, f"dlc={msg.dlc} len={len(data)} fd={msg.is_fd} "
                                                        f"remote={msg.is_remote_frame} error={msg.is_error_frame}")
        want = command_crc(fid, data)
        if data[0] != want:
            return _reject(state, "bad_crc", fid, f"got {data[0]:#04x}, want {want:#04x}")
        counter = data[1] & 0x0F
        last = state.last_counter.get(fid)
        if last is not None and not 1 <= (counter - last) % 16 <= state.max_counter_jump:
            return _reject(state, "stale_counter", fid, f"counter {counter} after {last}")
        state.last_counter[fid] = counter
        mdef = dbc.get_message_by_frame_id(fid)
        values = mdef.decode(data, decode_choices=False, scaling=True)
        for s in mdef.signals:
            v = values[s.name]
            if (s.minimum is not None and v < s.minimum - 1e-9) or (s.maximum is not None and v > s.maximum + 1e-9) \
                    or (s.choices and int(v) not in s.choices):
                return _reject(state, "out_of_range", fid, f"{s.name}={v} not in [{s.minimum}, {s.maximum}]")
        cmd = _to_command(mdef.name, values)
    except Exception as exc:  # noqa: BLE001 - the RX path must never raise
        return _reject(state, "out_of_range", fid, f"undecodable: {exc!r}")
    state.accepted += 1
    return cmd


# ----------------------------------------------------------------------------- watchdog
WatchdogState = Literal["off", "armed", "tripped"]
WATCHDOG_CODE = {"off": 0, "armed": 1, "tripped": 2}


class Watchdog:
    """Command watchdog in simulated time (rules in the module docstring)."""

    def __init__(self, timeout_s: float):
        if not timeout_s > 0:
            raise ValueError(f"watchdog timeout_s must be > 0, got {timeout_s!r}")
        self.timeout_s = float(timeout_s)
        self.state: WatchdogState = "off"
        self.trips = 0
        self._last_t: float | None = None
        self._recover: tuple[int, float] | None = None  # (frame id, t_s) of the first frame after a trip

    def accept(self, t_s: float, frame_id: int) -> bool:
        """An accepted command arrived at ``t_s``; returns whether to apply it."""
        if self.state == "tripped":
            first = self._recover
            if first is None or first[0] != frame_id or t_s - first[1] > self.timeout_s:
                self._recover = (frame_id, t_s)
                return False
            self._recover = None
        self.state = "armed"
        self._last_t = t_s
        return True

    def check(self, t_s: float) -> bool:
        """Advance to ``t_s``; True exactly when the watchdog trips now."""
        if self.state == "armed" and self._last_t is not None and t_s - self._last_t > self.timeout_s:
            self.state = "tripped"
            self.trips += 1
            self._recover = None
            log.warning("CAN command watchdog tripped at t=%.3f s (no valid command for %.3f s): safe state",
                        t_s, self.timeout_s)
            return True
        return False

    def release(self) -> None:
        self.state = "off"
        self._last_t = None
        self._recover = None
