"""Command frames: dataclasses, encoding (client side), the end-to-end receiver and the watchdog
(SPEC 10, 14, 17).

End-to-end protection, in the style of AUTOSAR E2E profile 5 (layout in :mod:`bench.can.dbc`):
every command frame carries ``crc16`` (bits 0..15) and ``alive_counter`` (bits 16..19); the CRC
is CRC-16/CCITT-FALSE over bytes 2..7 and then the frame's 16-bit *data ID* (not sent, one per
frame id: ``0xBE00 + id - 0x100``, DBC attribute ``E2E_DataID``), so a frame valid on one id is
not valid on another. :func:`decode_command` accepts a frame only when, in this order:

1. the id is a command id of the DBC (standard 11-bit)            else ``unknown_id``
2. it is a classic data frame of exactly 8 bytes (DLC 8)           else ``wrong_length``
3. bytes 0..1 equal :func:`command_crc` of the id and bytes 2..7   else ``bad_crc``
4. plausibility: every bit no signal uses (reserved) is 0, every value is inside its DBC
   [min, max], every enumeration code is defined, a brake frame in mode ``hold`` carries
   zero set points and a fault frame with action ``none`` fault code 0; a ``cmd_set_setting``
   frame names a live setting of the bench (:attr:`CommandState.settings`) with a value its
   declaration allows, or is the keep-alive (id ``SETTING_NONE``, value 0)  else ``out_of_range``
5. the alive counter: per id, the first valid frame (after open, a watchdog trip or a
   release) only *synchronises* (:class:`Synchronised`, not applied: AUTOSAR's E2E state
   machine with two OK frames to leave its initial state); afterwards ``(counter - last) mod
   16`` must be in ``1..max_counter_jump`` (up to ``max_counter_jump - 1`` lost frames are
   tolerated; a repeat or a jump backwards is a replay and does not move the counter)
                                                                   else ``stale_counter``
6. confirmation of the frames whose every bit carries a value (``cmd_brake``,
   ``cmd_signal_generator``, ``cmd_set_setting``: plausibility alone passes a good part of random
   payloads) and of
   ``cmd_fault`` (a fault switched on or off by one corrupted or stray frame would change the
   engine or the bus behind the test's back): a *changed* command is applied when the next
   frame of the id (counter in the window) carries the same values; the first is
   :class:`Unconfirmed` (not applied). A cyclic sender's change takes effect one cycle later;
   :meth:`CommandSender.frames` sends a change twice.

Random traffic: a random 8-byte frame on a random id of 0x100..0x11F passes steps 1-3 with
probability 5/32 x 2**-16; then it needs plausible values (reserved bits 0, ranges, codes: below
1e-8 for the throttle, valve, run-control and fault frames, ~0.1 and ~0.5 for the full brake and
signal-generator frames) and, to be applied, a second such frame of the same id with the counter
1..3 ahead (step 5) or, next to a client in control, the same values twice in a row (step 6).
``benchmarks/can_random_frames.py`` measures it: 0 of 1e6, with and without a client.

Every frame gets one verdict, counted in :class:`CommandState` (``accepted``, ``synchronised``,
``rejected`` by reason); rejections are logged rate-limited (one warning per reason per second,
the rest counted). Nothing raises.

Watchdog (in the bench's simulated time ``t_s``, so fast mode is deterministic): off until the
first applied command (a CAN client takes control -> ``armed``); when no frame is accepted for
more than ``timeout_s`` it trips: the bridge emits :class:`SafeState` once (throttle ramped to
the idle position, valve closed, brake holding the speed), the safe state is reported in the health frame
(``can_safe_state``) and every alive counter is forgotten. Recovery: the next applied command
(which, the counters being forgotten, is the second in-window frame of its id since the trip)
re-arms the watchdog. ``RunControl("release")`` hands control back (``off``).
"""

from __future__ import annotations

import functools
import logging
from collections import Counter
from dataclasses import dataclass, field, replace
from typing import Literal, Union, get_args, get_origin

import can
from cantools.database.can import Database

from bench.can.dbc import COMMAND_FRAMES, E2E_HEADER_BITS, SETTING_NONE, load_dbc
from bench.can.ratelimit import RateLimitedLog
from bench.config import ConfigError, rng
from bench.faults import FAULT_NAMES, fault_index
from bench.settings import NOW, Setting, Signal

Writes = tuple[tuple[str, object], ...]  # (live setting key, value) in the order the bench applies them

log = logging.getLogger("bench.can")

REASONS = ("wrong_length", "unknown_id", "bad_crc", "stale_counter", "out_of_range")
CRC16_POLY, CRC16_INIT = 0x1021, 0xFFFF  # CRC-16/CCITT-FALSE (AUTOSAR Crc_CalculateCRC16)
COUNTER_MODULUS = 16
DATA_IDS: dict[int, int] = {fr.frame_id: fr.data_id for fr in COMMAND_FRAMES}  # type: ignore[misc]


def _table16(poly: int) -> tuple[int, ...]:
    out = []
    for b in range(256):
        c = b << 8
        for _ in range(8):
            c = ((c << 1) ^ poly) & 0xFFFF if c & 0x8000 else (c << 1) & 0xFFFF
        out.append(c)
    return tuple(out)


_CRC16_TABLE = _table16(CRC16_POLY)


def crc16(data: bytes | bytearray, init: int = CRC16_INIT) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, not reflected, xorout 0; check = 0x29B1."""
    c = init
    t = _CRC16_TABLE
    for b in data:
        c = ((c << 8) & 0xFFFF) ^ t[(c >> 8) ^ b]
    return c


def command_crc(frame_id: int, data: bytes | bytearray) -> int:
    """E2E CRC of a command frame: over data bytes 2..7, then the id's data ID (low, high byte).
    KeyError for an id that is not a command id. This is AUTOSAR E2E profile 5's CRC, the same as
    ``cantools.autosar.end_to_end.compute_profile5_crc(data, data_id)`` (tests/test_can_client.py);
    kept as the bench's own table-driven code because it is ~9x faster on the receive path
    (``python benchmarks/crc_profile5.py``)."""
    did = DATA_IDS[frame_id]
    return crc16(bytes(data[2:8]) + bytes((did & 0xFF, did >> 8)))


# ----------------------------------------------------------------------------- commands
BrakeMode = Literal["excitation", "speed", "torque"]
Shape = Literal["constant", "sine", "triangle", "square", "saw"]
Edge = Literal["rising", "falling", "both"]
Action = Literal["start", "stop", "reset", "release", "restart"]
FaultAction = Literal["on", "off", "release"]


@dataclass(frozen=True)
class ThrottleSetpoint:
    angle_deg: float

    def writes(self) -> Writes:
        """The live settings the command sets (``bench.assembly.Bench.apply_command``)."""
        return (("throttle_command.can_setpoint_deg", self.angle_deg),)


@dataclass(frozen=True)
class BrakeCommand:
    mode: BrakeMode
    speed_setpoint_rpm: float = 0.0
    torque_setpoint_Nm: float = 0.0
    excitation: float = 0.0  # used in mode "excitation"

    def writes(self) -> Writes:
        """The set point of the mode, then the mode."""
        point = {"speed": ("brake.speed_setpoint_rpm", self.speed_setpoint_rpm),
                 "torque": ("brake.torque_setpoint_Nm", self.torque_setpoint_Nm)}.get(
            self.mode, ("brake.excitation_setpoint", self.excitation))
        return (point, ("brake.mode", self.mode))


@dataclass(frozen=True)
class SignalGeneratorCommand:
    shape: Shape
    frequency_Hz: float
    amplitude: float  # deg of throttle set point (as SignalGeneratorParams)
    offset: float  # deg
    phase_deg: float = 0.0  # sent modulo 360 deg in 256 steps (1.40625 deg)

    def writes(self) -> Writes:
        """The signal generator's settings, then the throttle follows it."""
        return (("signal_generator.shape", self.shape), ("signal_generator.frequency_Hz", self.frequency_Hz),
                ("signal_generator.amplitude", self.amplitude), ("signal_generator.offset", self.offset),
                ("signal_generator.phase_deg", self.phase_deg), ("throttle_command.source", "signal_generator"))


@dataclass(frozen=True)
class ValveCommand:
    open_now: bool
    edge: Edge = "rising"
    duration_s: float = 0.5
    trigger_enabled: bool = True

    def writes(self) -> Writes:
        """The trigger set-up from this step on, then a manual opening."""
        out: Writes = (("tes.edge", self.edge), ("tes.open_duration_s", self.duration_s),
                       ("trigger.enabled", self.trigger_enabled))
        return out + ((("trigger.open_now", True),) if self.open_now else ())


@dataclass(frozen=True)
class RunControl:
    """``start``/``stop``/``reset`` (the bag), ``release`` (control back to the local
    experiment), ``restart`` (start a stalled engine again: the engine's action setting ``engine.restart``)."""

    action: Action

    def writes(self) -> Writes:
        return {"release": (("throttle_command.release", True),), "reset": (("bag.reset", True),),
                "restart": (("engine.restart", True),)}.get(self.action, ())


@dataclass(frozen=True)
class FaultCommand:
    """Switch the fault ``fault`` (a name of :data:`bench.faults.FAULT_NAMES`) ``on`` or ``off``
    by command, or ``release`` it back to its time schedule (``[faults.NAME]``; a fault without
    one is then off). Applied as :meth:`bench.faults.schedule.FaultSchedule.force` with
    ``by="CAN"``. The bench holds the last command per fault (level, not edge: a cyclic sender
    may repeat it); the faults a CAN client forced go back to their schedule when it releases
    control or the command watchdog trips."""

    fault: str
    action: FaultAction = "on"

    def __post_init__(self) -> None:
        fault_index(self.fault)  # ConfigError naming the faults there are
        if self.action not in ("on", "off", "release"):  # ("none" is KeepAlive("cmd_fault"))
            raise ConfigError(f"fault action {self.action!r}: must be one of on, off, release")

    @property
    def on(self) -> bool | None:
        """What :meth:`FaultSchedule.force` takes: True, False, or None (back to its schedule)."""
        return {"on": True, "off": False}.get(self.action)

    def writes(self) -> Writes:
        """The fault's switch (``faults.NAME.switch``: 0 its schedule, 1 forced off, 2 forced on)."""
        return ((f"faults.{self.fault}.switch", {"release": 0, "off": 1, "on": 2}[self.action]),)


@dataclass(frozen=True)
class SetSetting:
    """Write the live setting number ``setting_id`` of the configured bench (its index in the
    bench's live settings in declared order, ``Bench.live_settings``) to ``value`` (in the setting's unit; a
    switch 0/1, a word the index of its choice, an action 1). The receiver resolves the id and
    checks the value against the declaration (``key``, ``checked``); a client gives the two numbers."""

    setting_id: int
    value: float
    key: str = ""
    checked: object = None

    def writes(self) -> Writes:
        return ((self.key, self.checked),) if self.key else ()


def setting_words(s: Setting) -> tuple:
    """The words of a setting that is one of a few (``cmd_set_setting`` sends the index); () otherwise."""
    return get_args(s.type) if get_origin(s.type) is Literal else ()


def setting_value(s: Setting, value: float) -> object:
    """The value a ``cmd_set_setting`` number carries for the setting ``s``, checked against its
    declaration; a ConfigError naming what is allowed otherwise."""
    if s.kind == "action":
        if s.type is not bool:
            raise ConfigError(f"{s.key}: an action whose value is a {s.type.__name__}, not writable by a number over CAN")
        if value != 1.0:
            raise ConfigError(f"{s.key}: an action; send 1 to request it, not {value!r}")
        return True
    words = setting_words(s)
    if words:
        if value != int(value) or not 0 <= value < len(words):
            raise ConfigError(f"{s.key}: {value!r} is not the index of one of " + ", ".join(
                f"{i} {w!r}" for i, w in enumerate(words)))
        return words[int(value)]
    if s.kind == "bool" or s.type is bool:
        if value not in (0.0, 1.0):
            raise ConfigError(f"{s.key}: a switch; send 0 or 1, not {value!r}")
        return bool(value)
    if not s.numeric:
        raise ConfigError(f"{s.key}: a {s.kind} setting, not writable by a number over CAN")
    return s.check(value)


def resolve_setting(cmd: SetSetting, settings: tuple[Setting, ...]) -> SetSetting:
    """``cmd`` with its setting's key and checked value; a ConfigError for an id the bench lacks
    or a value outside the declaration."""
    if not 0 <= cmd.setting_id < len(settings):
        raise ConfigError(f"setting id {cmd.setting_id}: this bench has {len(settings)} live settings "
                          f"(ids 0..{len(settings) - 1})")
    s = settings[cmd.setting_id]
    return replace(cmd, key=s.key, checked=setting_value(s, cmd.value))


@dataclass(frozen=True)
class KeepAlive:
    """A frame that requests nothing (run action ``none``, brake mode ``hold``, fault action
    ``none``, setting id ``SETTING_NONE``): it keeps the watchdog fed and changes nothing. ``frame``
    names the frame it is sent as."""

    frame: Literal["cmd_run_control", "cmd_brake", "cmd_fault", "cmd_set_setting"] = "cmd_run_control"

    def writes(self) -> Writes:
        return ()


@dataclass(frozen=True)
class SafeState:
    """Emitted once when the watchdog trips: the engine to a safe idle. The throttle set point
    ramps down at ``throttle_rate_deg_per_s`` to its idle position (the travel minimum, where the
    engine idles on its bypass air; a snap closed from high load dumps the wall film into the
    cylinders, the charge goes beyond the rich limit and the engine stalls), the valve closes,
    the brake holds the speed of the moment (speed mode: it unloads by itself as the engine
    torque falls, an eddy-current brake only absorbs) so the engine cannot run away while the
    throttle is still open."""

    reason: str = "watchdog"
    throttle_deg: float = 0.0  # clipped to the servo's travel minimum: the idle position
    throttle_rate_deg_per_s: float = 10.0
    valve_open: bool = False
    brake_mode: BrakeMode = "speed"  # at the present speed

    def writes(self) -> Writes:
        """The throttle's ramp to idle from its set point now, the brake holding the present speed,
        no new valve opening and one in progress cut short."""
        return (("throttle_command.safe", {"t_s": NOW, "from_deg": Signal("throttle.setpoint_deg"),
                                           "rate_deg_per_s": self.throttle_rate_deg_per_s}),
                ("brake.speed_setpoint_rpm", Signal("engine.speed_rpm", lo=0.0)), ("brake.mode", "speed"),
                ("trigger.enabled", False), ("valve.close_at_s", NOW))


Command = Union[ThrottleSetpoint, BrakeCommand, SignalGeneratorCommand, ValveCommand, RunControl, FaultCommand,
                SetSetting, KeepAlive]


@dataclass(frozen=True)
class Rejection:
    reason: str  # one of REASONS
    frame_id: int
    detail: str = ""


@dataclass(frozen=True)
class Synchronised:
    """A valid frame that only synchronised its id's alive counter (not applied)."""

    frame_id: int
    counter: int


@dataclass(frozen=True)
class Unconfirmed:
    """A valid frame of a confirmed id whose values changed: applied when the next repeats them."""

    frame_id: int


_BRAKE = ("excitation", "speed", "torque")
BRAKE_HOLD = 3
_SHAPES = ("constant", "sine", "triangle", "square", "saw")
_EDGES = ("rising", "falling", "both")
_ACTIONS = {0: "none", 1: "start", 2: "stop", 3: "reset", 4: "release", 5: "restart"}
_ACTION_CODES = {a: k for k, a in _ACTIONS.items()}
_FAULT_ACTIONS = {0: "none", 1: "on", 2: "off", 3: "release"}
_FAULT_ACTION_CODES = {a: k for k, a in _FAULT_ACTIONS.items()}
_IDS = {fr.name: fr.frame_id for fr in COMMAND_FRAMES}
CONFIRMED_IDS = frozenset((_IDS["cmd_brake"], _IDS["cmd_signal_generator"], _IDS["cmd_fault"], _IDS["cmd_set_setting"]))
PHASE_STEP_DEG = 360.0 / 256


def _to_command(name: str, v: dict[str, float]) -> Command:
    if name == "cmd_throttle":
        return ThrottleSetpoint(v["cmd_throttle_setpoint_deg"])
    if name == "cmd_brake":
        if int(v["cmd_brake_mode"]) == BRAKE_HOLD:
            return KeepAlive("cmd_brake")
        return BrakeCommand(_BRAKE[int(v["cmd_brake_mode"])], v["cmd_brake_speed_setpoint_rpm"],  # type: ignore[arg-type]
                            v["cmd_brake_torque_setpoint_Nm"], v["cmd_brake_excitation"])
    if name == "cmd_signal_generator":
        return SignalGeneratorCommand(_SHAPES[int(v["cmd_siggen_shape"])], v["cmd_siggen_frequency_Hz"],  # type: ignore[arg-type]
                                      v["cmd_siggen_amplitude_deg"], v["cmd_siggen_offset_deg"],
                                      v["cmd_siggen_phase_deg"])
    if name == "cmd_valve":
        return ValveCommand(bool(v["cmd_valve_open"]), _EDGES[int(v["cmd_valve_trigger_edge"])],  # type: ignore[arg-type]
                            v["cmd_valve_duration_s"], bool(v["cmd_valve_trigger_enable"]))
    if name == "cmd_run_control":
        action = _ACTIONS[int(v["cmd_run_action"])]
        return KeepAlive("cmd_run_control") if action == "none" else RunControl(action)  # type: ignore[arg-type]
    if name == "cmd_fault":
        action = _FAULT_ACTIONS[int(v["cmd_fault_action"])]
        if action == "none":
            return KeepAlive("cmd_fault")
        return FaultCommand(FAULT_NAMES[int(v["cmd_fault_code"])], action)  # type: ignore[arg-type]
    if name == "cmd_set_setting":
        if int(v["cmd_setting_id"]) == SETTING_NONE:
            return KeepAlive("cmd_set_setting")
        return SetSetting(int(v["cmd_setting_id"]), float(v["cmd_setting_value"]))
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
        phase = (round((cmd.phase_deg % 360.0) / PHASE_STEP_DEG) % 256) * PHASE_STEP_DEG
        return "cmd_signal_generator", {"cmd_siggen_shape": _SHAPES.index(cmd.shape),
                                        "cmd_siggen_frequency_Hz": cmd.frequency_Hz,
                                        "cmd_siggen_amplitude_deg": cmd.amplitude,
                                        "cmd_siggen_offset_deg": cmd.offset, "cmd_siggen_phase_deg": phase}
    if isinstance(cmd, ValveCommand):
        return "cmd_valve", {"cmd_valve_open": int(cmd.open_now), "cmd_valve_trigger_enable": int(cmd.trigger_enabled),
                             "cmd_valve_trigger_edge": _EDGES.index(cmd.edge), "cmd_valve_duration_s": cmd.duration_s}
    if isinstance(cmd, RunControl):
        return "cmd_run_control", {"cmd_run_action": _ACTION_CODES[cmd.action]}
    if isinstance(cmd, FaultCommand):
        return "cmd_fault", {"cmd_fault_code": fault_index(cmd.fault), "cmd_fault_action": _FAULT_ACTION_CODES[cmd.action]}
    if isinstance(cmd, SetSetting):
        return "cmd_set_setting", {"cmd_setting_id": cmd.setting_id, "cmd_setting_value": cmd.value}
    if isinstance(cmd, KeepAlive):
        if cmd.frame == "cmd_fault":
            return "cmd_fault", {"cmd_fault_code": 0, "cmd_fault_action": 0}
        if cmd.frame == "cmd_set_setting":
            return "cmd_set_setting", {"cmd_setting_id": SETTING_NONE, "cmd_setting_value": 0.0}
        if cmd.frame == "cmd_brake":
            return "cmd_brake", {"cmd_brake_mode": BRAKE_HOLD, "cmd_brake_speed_setpoint_rpm": 0.0,
                                 "cmd_brake_torque_setpoint_Nm": 0.0, "cmd_brake_excitation": 0.0}
        return "cmd_run_control", {"cmd_run_action": 0}
    raise TypeError(f"not a command: {cmd!r}")


def encode_command(cmd: Command, alive_counter: int, dbc: Database | None = None) -> can.Message:
    """The client side: a command frame with the given alive counter and its E2E CRC. Values
    outside the DBC range raise (cantools strict): a client should not send them."""
    dbc = dbc or load_dbc()
    name, values = _values(cmd)
    msg = dbc.get_message_by_name(name)
    data = bytearray(msg.encode({"crc16": 0, "alive_counter": alive_counter % COUNTER_MODULUS, **values}, strict=True))
    data[0:2] = command_crc(msg.frame_id, data).to_bytes(2, "little")
    return can.Message(arbitration_id=msg.frame_id, is_extended_id=False, data=bytes(data), dlc=8)


class CommandSender:
    """Client helper: keeps one alive counter per command id (+1 per frame mod 16).

    The bench applies a frame of an id only after a first frame of that id synchronised its
    counter, a changed brake, signal-generator or fault command only when repeated, and a run
    action or a valve ``open_now`` only when it changes. Cyclic senders need not care.
    :meth:`frames` returns what a one-shot command needs to be applied exactly once: a
    synchronising frame the first time an id is used, a confirming repetition of a changed
    brake / signal-generator / fault command, and after a run action or a valve opening the
    frame that takes the request back (run action ``none``, ``open_now`` False) so the next one
    acts again. (A fault command is a level: the bench holds it until another one for that
    fault; nothing is taken back.)"""

    def __init__(self, dbc: Database | None = None, start: int = 0):
        self.dbc = dbc or load_dbc()
        self._next: dict[str, int] = {}
        self._start = start
        self._last: dict[str, Command] = {}

    def message(self, cmd: Command) -> can.Message:
        name = _values(cmd)[0]
        k = self._next.get(name, self._start)
        self._next[name] = (k + 1) % COUNTER_MODULUS
        return encode_command(cmd, k, self.dbc)

    def frames(self, cmd: Command) -> list[can.Message]:
        """The frames that get ``cmd`` applied once when sent in a row (class docstring)."""
        name = _values(cmd)[0]
        twice = name not in self._next or (_IDS[name] in CONFIRMED_IDS and self._last.get(name) != cmd)
        self._last[name] = cmd
        out = [self.message(cmd) for _ in range(2 if twice else 1)]
        if isinstance(cmd, RunControl) and cmd.action == "release":
            self.resync()  # the bench forgets every counter when it hands control back
        elif isinstance(cmd, RunControl):
            out.append(self.message(KeepAlive("cmd_run_control")))
        elif isinstance(cmd, ValveCommand) and cmd.open_now:
            out.append(self.message(replace(cmd, open_now=False)))
        return out

    def resync(self) -> None:
        """Send synchronising frames again: after a release, or when the bench's health frame
        shows its watchdog tripped (it then forgot every counter)."""
        self._next.clear()
        self._last.clear()


# ----------------------------------------------------------------------------- validation
@dataclass(frozen=True)
class CanParams:
    """CAN command handling (SPEC 10)."""

    watchdog_timeout_s: float = field(default=0.5, metadata=rng(gt=0.0))  # E: estimate
    max_counter_jump: int = field(default=3, metadata=rng(1, 15))  # E: estimate, tolerates 2 lost frames
    rx_queue_size: int = field(default=10000, metadata=rng(1, 10_000_000))
    warn_interval_s: float = field(default=1.0, metadata=rng(0.0, 3600.0))  # one warning per reason per interval


@dataclass
class CommandState:
    """Per-bus RX state of the E2E receiver: last alive counter per id and counts per verdict."""

    max_counter_jump: int = 3
    settings: tuple[Setting, ...] = ()  # the bench's live settings in declared order (cmd_set_setting ids)
    last_counter: dict[int, int] = field(default_factory=dict)
    last_values: dict[int, bytes] = field(default_factory=dict)  # confirmed ids: the values last seen
    accepted: int = 0
    synchronised: int = 0
    unconfirmed: int = 0
    rejected: Counter = field(default_factory=Counter)
    warnings: RateLimitedLog = field(default_factory=lambda: RateLimitedLog(log))

    @property
    def received(self) -> int:
        return self.accepted + self.synchronised + self.unconfirmed + sum(self.rejected.values())

    def resync(self) -> None:
        self.last_counter.clear()
        self.last_values.clear()


def _reject(state: CommandState, reason: str, frame_id: int, detail: str) -> Rejection:
    state.rejected[reason] += 1
    state.warnings.warn(reason, "CAN command rejected (%s, %d so far): id=%#x %s", reason, state.rejected[reason],
                        frame_id, detail)
    return Rejection(reason, frame_id, detail)


@dataclass(frozen=True)
class _Check:
    """What plausibility needs of one command frame, prepared once per database."""

    mdef: object  # cantools Message
    reserved_mask: int
    limits: tuple[tuple[str, float, float, frozenset | None], ...]


@functools.lru_cache(maxsize=8)
def _checks(dbc: Database) -> dict[int, _Check]:
    out = {}
    for fid in _IDS.values():
        mdef = dbc.get_message_by_frame_id(fid)
        used = 0
        for s in mdef.signals:
            if s.byte_order != "little_endian":
                raise ValueError(f"{mdef.name}.{s.name}: command signals are little-endian")
            used |= ((1 << s.length) - 1) << s.start
        limits = tuple((s.name, float(s.minimum), float(s.maximum), frozenset(s.choices) if s.choices else None)
                       for s in mdef.signals)
        out[fid] = _Check(mdef, ~used & ((1 << 64) - 1), limits)
    return out


def decode_command(msg: can.Message, dbc: Database | None,
                   state: CommandState) -> Command | Rejection | Synchronised | Unconfirmed:
    """Validate one received frame (rules in the module docstring); never raises."""
    fid = -1
    try:
        dbc = dbc or load_dbc()
        fid = int(msg.arbitration_id)
        if msg.is_extended_id or fid not in DATA_IDS:
            return _reject(state, "unknown_id", fid, "extended id" if msg.is_extended_id else "")
        data = bytes(msg.data or b"")
        if msg.is_remote_frame or msg.is_error_frame or msg.is_fd or len(data) != 8 or msg.dlc != 8:
            return _reject(state, "wrong_length", fid, f"dlc={msg.dlc} len={len(data)} fd={msg.is_fd} "
                                                        f"remote={msg.is_remote_frame} error={msg.is_error_frame}")
        got, want = int.from_bytes(data[0:2], "little"), command_crc(fid, data)
        if got != want:
            return _reject(state, "bad_crc", fid, f"got {got:#06x}, want {want:#06x}")
        chk = _checks(dbc)[fid]
        raw = int.from_bytes(data, "little")
        if raw & chk.reserved_mask:
            return _reject(state, "out_of_range", fid, f"reserved bits set: {raw & chk.reserved_mask:#018x}")
        values = chk.mdef.decode(data, decode_choices=False, scaling=True)  # type: ignore[attr-defined]
        for name, lo, hi, choices in chk.limits:
            v = values[name]
            if v < lo - 1e-9 or v > hi + 1e-9 or (choices is not None and int(v) not in choices):
                return _reject(state, "out_of_range", fid, f"{name}={v} not in [{lo}, {hi}]")
        cmd = _to_command(chk.mdef.name, values)  # type: ignore[attr-defined]
        if isinstance(cmd, KeepAlive) and cmd.frame == "cmd_brake" and any(
                values[k] for k in ("cmd_brake_speed_setpoint_rpm", "cmd_brake_torque_setpoint_Nm", "cmd_brake_excitation")):
            return _reject(state, "out_of_range", fid, "brake mode hold with a set point")
        if isinstance(cmd, KeepAlive) and cmd.frame == "cmd_fault" and values["cmd_fault_code"]:
            return _reject(state, "out_of_range", fid, "fault action none with a fault code")
        if isinstance(cmd, KeepAlive) and cmd.frame == "cmd_set_setting" and values["cmd_setting_value"]:
            return _reject(state, "out_of_range", fid, "setting id none with a value")
        if isinstance(cmd, SetSetting):
            try:
                cmd = resolve_setting(cmd, state.settings)
            except ConfigError as e:  # an id this bench lacks, a value outside its declaration
                return _reject(state, "out_of_range", fid, str(e))
        counter = data[2] & 0x0F
        last = state.last_counter.get(fid)
        values_now = bytes((data[2] & 0xF0,)) + data[3:8] if fid in CONFIRMED_IDS else b""
        if last is None:
            state.last_counter[fid] = counter
            state.last_values[fid] = values_now
            state.synchronised += 1
            return Synchronised(fid, counter)
        if not 1 <= (counter - last) % COUNTER_MODULUS <= state.max_counter_jump:
            return _reject(state, "stale_counter", fid, f"counter {counter} after {last}")
        state.last_counter[fid] = counter
        if fid in CONFIRMED_IDS and state.last_values.get(fid) != values_now:
            state.last_values[fid] = values_now
            state.unconfirmed += 1
            return Unconfirmed(fid)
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
        self.trip_times_s: list[float] = []  # the simulated time of each trip
        self._last_t: float | None = None

    @property
    def safe_state(self) -> bool:
        """True from a trip until a client re-arms the watchdog or releases control."""
        return self.state == "tripped"

    def accept(self, t_s: float) -> None:
        """An accepted (applied) command arrived at ``t_s``: a client is in control."""
        self.state = "armed"
        self._last_t = t_s

    def check(self, t_s: float) -> bool:
        """Advance to ``t_s``; True exactly when the watchdog trips now."""
        if self.state == "armed" and self._last_t is not None and t_s - self._last_t > self.timeout_s:
            self.state = "tripped"
            self.trips += 1
            self.trip_times_s.append(float(t_s))
            log.warning("CAN command watchdog tripped at t=%.3f s (no valid command for %.3f s): safe state "
                        "(throttle ramped to idle, valve closed, brake holding the speed)", t_s, self.timeout_s)
            return True
        return False

    def release(self) -> None:
        self.state = "off"
        self._last_t = None
