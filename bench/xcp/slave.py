"""The bench's XCP slave: commands, calibration pages, dynamic DAQ (ASAM MCD-1 XCP 1.x).

:class:`XcpSlave` answers command packets (``handle(cto) -> [response packets]``, called on the
transport's thread) and is stepped by the real-time loop (``on_step(t_s, values)``, a loop task at
the physics rate, on the loop's thread). What crosses between the two threads is under one lock.

Commands: CONNECT, DISCONNECT, GET_STATUS, SYNCH, GET_COMM_MODE_INFO, GET_ID, GET_SEED, UNLOCK,
SET_MTA, UPLOAD, SHORT_UPLOAD, BUILD_CHECKSUM, DOWNLOAD, SHORT_DOWNLOAD, SET_CAL_PAGE, GET_CAL_PAGE,
GET_PAG_PROCESSOR_INFO, COPY_CAL_PAGE, FREE_DAQ, ALLOC_DAQ, ALLOC_ODT, ALLOC_ODT_ENTRY, SET_DAQ_PTR,
WRITE_DAQ, SET_DAQ_LIST_MODE, GET_DAQ_LIST_MODE, START_STOP_DAQ_LIST, START_STOP_SYNCH,
GET_DAQ_CLOCK, GET_DAQ_PROCESSOR_INFO, GET_DAQ_RESOLUTION_INFO, GET_DAQ_EVENT_INFO. Any other
command gets ERR_CMD_UNKNOWN, a short one ERR_CMD_SYNTAX, and so on as the standard defines; every
error packet is counted by its code (``stats()``). Before CONNECT the slave answers nothing (the
standard's disconnected state; counted as ``ignored_disconnected``).

Sessions belong to their master: the CONNECT that opens a session binds it to the packet's source
(``handle(cto, source)``: the UDP address and port of the master's socket); while it lasts, a
packet from any other source has no effect and is answered ERR_ACCESS_DENIED (counted by source in
``foreign_packets``) -- its DISCONNECT does not end the master's session, its DOWNLOAD writes
nothing, an UNLOCK the master earned is the master's only. Every session is recorded in
``sessions`` (who, from when to when, how it ended, what it unlocked) and every calibration change
names its master (``by``). XCP on CAN has no sender address: there the seed & key is what protects
calibration. A master that vanished without DISCONNECT keeps the session until the run ends.

Input budget: the transports hand at most ``commands_per_step`` command packets
(``COMMANDS_PER_S`` per simulated second, at least one per step) to the slave between two loop
steps (:meth:`XcpSlave.take_budget`); UDP waits for the next step before it reads more (the
kernel's receive buffer takes the rest, and drops what does not fit), CAN drops the frames
beyond the budget; dropped packets are not answered and are counted in ``dropped_budget``. Every buffer is bounded: the UNLOCK key buffer (at most 255 bytes, reset when
a packet is not the continuation the last one announced), the staged bytes (one slot per
characteristic), the list of sessions.

Calibration: a DOWNLOAD into the working page is range-checked for every characteristic it
touches (ERR_OUT_OF_RANGE and nothing written when one is outside its range), answered, and applied
to the bench by the loop at the end of the current step, so the next physics step uses it; each
applied change is one entry of ``calibration_log`` (time, name, old, new, how). The reference page
holds the run's start values and is read-only; SET_CAL_PAGE of the ECU access to it (or
COPY_CAL_PAGE of it onto the working page) applies its values the same way.

DAQ: dynamic lists; event channels are the loop's task rates (``events``: name, period); ODT
packets are absolute-ODT-number PIDs, the first ODT of a list with a 4-byte time stamp (1 us
ticks of simulated time: the bench's clock) when its mode asks for one. An ODT entry may read
only memory whose extent never changes during the run (``DAQ_READABLE``: the measurements, the
calibration page, the EPK; not the info region that GET_ID re-points), checked at WRITE_DAQ and
again at START_STOP_DAQ_LIST, so sampling on the loop's thread never fails; a list that still
could not be sampled is stopped and named in ``daq_errors`` (the run goes on). The ODT packets
of all running lists are limited to ``max_odt_per_s`` per simulated second (``MAX_ODT_PER_S``
on UDP, ``MAX_ODT_PER_S_CAN`` on CAN): a start that would exceed it is refused with
ERR_MEMORY_OVERFLOW.
"""

from __future__ import annotations

import logging
import os
import struct
import threading
import zlib
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from bench.xcp import memory
from bench.xcp.a2ml import CHECKSUM_TYPES
from bench.xcp.calibration import Characteristic, OutOfRange, characteristics
from bench.xcp.memory import (CALIBRATION_BASE, EPK_ADDRESS, INFO_BASE, INFO_SIZE, SLOT, MeasurementImage, Region,
                              pack_value, unpack_value)
from bench.xcp.protocol import (PID_ERR, TS_UNIT_1US, Cmd, Err, Resource, XcpError, err, need, res, time_cycle,
                                u16, u32)
from bench.version import __version__
from bench.xcp.seedkey import as_plugin

log = logging.getLogger("bench.xcp")

MAX_ODT_ENTRY_SIZE = 8  # bytes per ODT entry (a float64)
MAX_ENTRIES = 4096  # ODT entries over all DAQ lists (ERR_MEMORY_OVERFLOW beyond)
MAX_DAQ = 64
CHECKSUM_TYPE = "XCP_CRC_32"  # BUILD_CHECKSUM's type (XCP 1.x: 0x09, CRC-32 as zlib/ISO-HDLC computes it)
MAX_CHECKSUM_BLOCK = INFO_SIZE  # bytes one BUILD_CHECKSUM may cover (the largest readable region)
MAX_ODT_PER_DAQ = 252
MAX_KEY = 255  # bytes of an UNLOCK key (its "remaining" is one byte)
COMMANDS_PER_S = 8000  # command packets handled per simulated second (per step: at least 1)
MAX_ODT_PER_S = 20_000  # ODT packets per simulated second, all running DAQ lists (UDP; 20 per 1 ms step)
MAX_ODT_PER_S_CAN = 4_000  # on CAN (one frame each; a 500 kbit/s bus carries about 4,000 8-byte frames/s)
MAX_SESSIONS_KEPT = 100  # sessions recorded in stats() (the rest counted)
MAX_FOREIGN_SOURCES = 16  # sources named in foreign_packets (the rest under "other")
XCP_DRIVER_VERSION = 0x10
DAQ_TIMESTAMP = 0x10  # SET_DAQ_LIST_MODE bits
DAQ_PID_OFF = 0x20
DAQ_DIRECTION_STIM = 0x02
DAQ_ALTERNATING = 0x01


@dataclass(frozen=True)
class EventChannel:
    name: str
    period_s: float
    every: int  # physics steps per event


@dataclass
class DaqList:
    odts: list[list[tuple[int, int]]] = field(default_factory=list)  # per ODT: (address, size) entries
    mode: int = 0
    event: int = 0xFFFF
    prescaler: int = 1
    priority: int = 0
    selected: bool = False
    running: bool = False
    first_pid: int = 0
    count: int = 0  # events seen (prescaler)
    gather: list = field(default_factory=list)  # per ODT: the image byte indexes (or None: slow path)


def default_events(dt_s: float, log_rate_Hz: float) -> tuple[EventChannel, ...]:
    """The loop's task rates: the physics step, 100 Hz (where it is a multiple of the step), the
    logging rate."""
    out = [EventChannel(f"physics_{_hz(1.0 / dt_s)}", dt_s, 1)]
    for name, period in (("task_100Hz", 0.01), (f"log_{_hz(log_rate_Hz)}", 1.0 / log_rate_Hz)):
        every = round(period / dt_s)
        if every >= 1 and abs(every * dt_s - period) < 1e-9 and every not in [e.every for e in out]:
            out.append(EventChannel(name, every * dt_s, every))
    return tuple(out)


def _hz(f: float) -> str:
    return f"{f / 1000:g}kHz" if f >= 1000 and f % 1000 == 0 else f"{f:g}Hz"


class XcpSlave:
    """One XCP slave for one bench (see the module docstring)."""

    def __init__(self, bench, *, dt_s: float, log_rate_Hz: float = 20.0, max_cto: int = 255, max_dto: int = 1024,
                 a2l_name: str = "bench", seed_key=None, events: tuple[EventChannel, ...] | None = None,
                 transport: str = "UDP", max_odt_per_s: float | None = None) -> None:
        self.bench = bench
        self.dt_s = float(dt_s)
        self.max_cto, self.max_dto = int(max_cto), int(max_dto)
        self.a2l_name = a2l_name
        self.transport_name = transport
        self.events = events or default_events(self.dt_s, log_rate_Hz)
        self.image = MeasurementImage(bench)
        self.chars: list[Characteristic] = characteristics(bench)
        self.cal_region = Region(CALIBRATION_BASE, SLOT * len(self.chars))
        ref = b"".join(pack_value(c.kind, c.get(bench)) for c in self.chars)
        self.pages = [bytearray(ref), bytes(ref)]  # 0 working (RAM), 1 reference (start values)
        self.ecu_page = 0
        self.xcp_page = 0
        self.seed_key = as_plugin(seed_key, getattr(seed_key, "__name__", repr(seed_key))) if seed_key is not None \
            else None
        self.lock = threading.RLock()
        self.send_dto: Callable[[list[bytes]], int] | None = None  # set by the transport; returns packets lost
        self.a2l: Callable[[], str] | None = None  # the A2L text for GET_ID type 4 (set by XcpServer)
        self.connected = False
        self.mta = 0
        self._epk = memory.epk().encode("ascii")
        self.info = b""  # what the MTA points at in INFO_BASE (GET_ID, event names)
        self.protected = Resource.CAL_PAG if seed_key is not None else 0
        self._seed: tuple[int, bytes] | None = None
        self.daq: list[DaqList] = []
        self._alloc_state = 0  # 0 freed, 1 DAQ allocated, 2 ODTs, 3 entries
        self._ptr: tuple[int, int, int] | None = None
        self._entries = 0
        self._pending: list[tuple[str, float, str]] = []  # calibration changes for the loop to apply
        self._staged: dict[int, tuple[bytearray, set]] = {}  # characteristics written in part (slot -> bytes)
        self.calibration_log: list[dict] = []
        self.apply_errors: list[str] = []  # changes a part refused (none expected: values are range-checked)
        self.t_s = 0.0
        self.steps = 0
        self.counts: Counter = Counter()  # commands by name
        self.errors: Counter = Counter()  # error packets by code name
        self.odts_sent = 0
        self.odts_lost = 0
        self.ignored_disconnected = 0
        self.master = None  # the source the session is bound to (transport's address; None: in-process)
        self.sessions: list[dict] = []  # who connected, when, how it ended (MAX_SESSIONS_KEPT kept)
        self.sessions_total = 0
        self.foreign_packets: Counter = Counter()  # packets from a source other than the master, by source
        self._key_buf = b""
        self._key_left = 0  # key bytes the last partial UNLOCK announced
        self.commands_per_step = max(1, round(COMMANDS_PER_S * self.dt_s))
        self._budget = self.commands_per_step
        self.dropped_budget = 0
        self.step_event = threading.Event()  # set by every loop step (the transport waits on it when over budget)
        self.max_odt_per_s = float(max_odt_per_s if max_odt_per_s is not None
                                   else MAX_ODT_PER_S_CAN if transport == "CAN" else MAX_ODT_PER_S)
        self.daq_errors: list[str] = []
        self.transport_drops: Callable[[], int] | None = None  # packets the transport's kernel buffer dropped

    # ------------------------------------------------------------------ loop side
    def on_step(self, t_s: float, values=None) -> None:
        """After each physics step (a loop task at the physics rate): apply the calibration changes
        DOWNLOADed since, refresh the measurement image, sample the DAQ lists of the due events."""
        with self.lock:
            self.t_s = float(t_s)
            self.steps += 1
            self._budget = self.commands_per_step
            self.step_event.set()
            if self._pending:
                self._apply_pending()
            self.image.update(values)
            if not any(d.running for d in self.daq):
                return
            packets: list[bytes] = []
            ts = u32(round(self.t_s * 1e6))
            k = round(self.t_s / self.dt_s)  # the step count at the end of this step (the loop's tasks are due so)
            for e, ev in enumerate(self.events):
                if k % ev.every:
                    continue
                for d in self.daq:
                    if d.running and d.event == e:
                        d.count += 1
                        if d.count % d.prescaler == 0:
                            try:
                                self._sample(d, ts, packets)
                            except XcpError as exc:  # (not expected: entries are checked at WRITE_DAQ and START)
                                d.running = d.selected = False
                                self.daq_errors.append(f"t = {self.t_s:.4f} s DAQ list {self.daq.index(d)} stopped: {exc}")
                                log.warning("XCP %s", self.daq_errors[-1])
        if packets and self.send_dto is not None:
            lost = self.send_dto(packets)
            self.odts_sent += len(packets) - lost
            self.odts_lost += lost

    def _sample(self, d: DaqList, ts: bytes, out: list[bytes]) -> None:
        img = self.image.bytes
        for j, odt in enumerate(d.odts):
            g = d.gather[j]
            data = img[g].tobytes() if g is not None else b"".join(self._read(a, n) for a, n in odt)
            if j == 0 and d.mode & DAQ_TIMESTAMP:
                out.append(bytes([d.first_pid]) + ts + data)
            else:
                out.append(bytes([d.first_pid + j]) + data)

    def _apply_pending(self) -> None:
        chars = {c.name: c for c in self.chars}
        for name, value, how, by in self._pending:
            c = chars[name]
            old = c.get(self.bench)
            if old == value:
                continue
            try:
                c.set(self.bench, value)
            except Exception as e:  # noqa: BLE001 - a part refusing a value must not stop the run
                self.apply_errors.append(f"t = {self.t_s:.4f} s {name} = {value!r}: {type(e).__name__}: {e}")
                log.warning("calibration %s = %r not applied: %s", name, value, e)
                continue
            self.calibration_log.append({"t_s": self.t_s, "name": name, "old": old, "new": value, "how": how,
                                         "by": by})
            log.info("calibration %s: %r -> %r at t = %.4f s (%s)", name, old, value, self.t_s, how)
        self._pending.clear()

    # ------------------------------------------------------------------ command side
    def handle(self, cto: bytes, source=None) -> list[bytes]:
        """The response packets to one command packet from ``source`` (the transport's address of
        the sender; None in-process): none in the disconnected state, ERR_ACCESS_DENIED for a
        source other than the session's master. (The transports call :meth:`take_budget` first.)"""
        if not cto:
            return []
        code = cto[0]
        with self.lock:
            if not self.connected and code != Cmd.CONNECT:
                self.ignored_disconnected += 1
                return []
            if self.connected and source != self.master:
                self._foreign(source, code)
                return [err(Err.ACCESS_DENIED)]
            try:
                name = Cmd(code).name
            except ValueError:
                name = f"0x{code:02X}"
            self.counts[name] += 1
            try:
                fn = getattr(self, f"_cmd_{name.lower()}", None)
                if fn is None:
                    raise XcpError(Err.CMD_UNKNOWN, name)
                out = fn(cto, source) if code == Cmd.CONNECT else fn(cto)
                return out if isinstance(out, list) else [out]
            except XcpError as e:
                if e.code != Err.CMD_SYNCH:
                    self.errors[e.code.name] += 1
                    log.debug("XCP %s -> %s", name, e)
                return [err(e.code)]
            except OutOfRange as e:
                self.errors[Err.OUT_OF_RANGE.name] += 1
                log.info("XCP %s refused: %s", name, e)
                return [err(Err.OUT_OF_RANGE)]
            except Exception as e:  # noqa: BLE001 - a bad packet must never stop the bench
                self.errors[Err.GENERIC.name] += 1
                log.warning("XCP %s: %s: %s", name, type(e).__name__, e)
                return [err(Err.GENERIC)]

    def _who(self, source) -> str:
        if isinstance(source, tuple) and len(source) >= 2:
            return f"{self.transport_name} {source[0]}:{source[1]}"
        return f"{self.transport_name} master" if source is None else f"{self.transport_name} {source}"

    def _foreign(self, source, code: int) -> None:
        who = self._who(source)
        if who not in self.foreign_packets and len(self.foreign_packets) >= MAX_FOREIGN_SOURCES:
            who = "other sources"
        self.foreign_packets[who] += 1
        if self.foreign_packets[who] == 1:
            log.warning("XCP: packet 0x%02X from %s refused (ERR_ACCESS_DENIED): the session belongs to %s", code, who,
                        self._who(self.master))

    def _end_session(self, how: str) -> None:
        if self.connected and self.sessions and self.sessions[-1]["disconnected_t_s"] is None:
            self.sessions[-1].update(disconnected_t_s=self.t_s, ended=how)
        self.connected = False
        self.master = None
        self._stop_all()
        self._staged = {}
        self._seed = None
        self._key_buf, self._key_left = b"", 0

    def end_session_of(self, source, how: str) -> None:
        """The transport lost ``source`` (a TCP connection closed): its session, if it has one, ends."""
        with self.lock:
            if self.connected and source == self.master:
                self._end_session(how)

    def close_sessions(self) -> None:
        """The run ends: a session still open is recorded as ended by it."""
        with self.lock:
            if self.connected:
                self._end_session("run end")

    def take_budget(self) -> bool:
        """One packet of this step's input budget; False (counted in ``dropped_budget``: the
        transport drops the packet unanswered) when it is spent."""
        with self.lock:
            if self._budget <= 0:
                self.dropped_budget += 1
                return False
            self._budget -= 1
            return True

    def wait_for_budget(self, timeout_s: float) -> None:
        """On the transport's thread: when this step's budget is spent, wait for the next step (at
        most ``timeout_s``: the loop may have ended), so what is not read stays in the kernel."""
        if self._budget <= 0:
            self.step_event.clear()
            if self._budget <= 0 and not self.step_event.wait(timeout_s):
                with self.lock:
                    self._budget = self.commands_per_step

    def characteristic_address(self, name: str) -> int:
        """The calibration address of a characteristic (as the A2L gives it)."""
        return CALIBRATION_BASE + SLOT * [c.name for c in self.chars].index(name)

    def stats(self) -> dict:
        return {"commands": dict(self.counts), "errors": dict(self.errors), "odts_sent": self.odts_sent,
                "odts_lost": self.odts_lost, "ignored_disconnected": self.ignored_disconnected,
                "calibrations": len(self.calibration_log), "apply_errors": list(self.apply_errors),
                "sessions": [dict(x) for x in self.sessions], "sessions_total": self.sessions_total,
                "foreign_packets": dict(self.foreign_packets), "dropped_budget": self.dropped_budget,
                "commands_per_step": self.commands_per_step, "max_odt_per_s": self.max_odt_per_s,
                "daq_errors": list(self.daq_errors)}

    def input_stats(self) -> dict:
        """For the loop's overload state: command packets handled, and dropped (over the budget, or
        by the transport's kernel buffer while the transport waited for the next step)."""
        kernel = self.transport_drops() if self.transport_drops is not None else 0
        return {"handled": sum(self.counts.values()), "dropped": self.dropped_budget + kernel,
                "budget_per_step": self.commands_per_step}

    # ---- standard commands
    def _cmd_connect(self, p: bytes, source=None) -> bytes:
        need(p, 2)
        if p[1] not in (0, 1):
            raise XcpError(Err.MODE_NOT_VALID)
        if not self.connected:
            self.protected = Resource.CAL_PAG if self.seed_key is not None else 0
            self.master = source
            self.sessions_total += 1
            if len(self.sessions) < MAX_SESSIONS_KEPT:
                self.sessions.append({"master": self._who(source), "connected_t_s": self.t_s,
                                      "disconnected_t_s": None, "ended": None, "unlocked": []})
        self.connected = True
        resource = Resource.CAL_PAG | Resource.DAQ
        comm_basic = 0x80  # Intel byte order, byte granularity, no slave block mode, GET_COMM_MODE_INFO
        return res(resource, comm_basic, self.max_cto, u16(self.max_dto), 0x01, 0x01)

    def _cmd_disconnect(self, p: bytes) -> bytes:
        self._end_session("DISCONNECT")
        return res()

    def _cmd_get_status(self, p: bytes) -> bytes:
        status = 0x40 if any(d.running for d in self.daq) else 0
        return res(status, int(self.protected), 0, u16(0))

    def _cmd_synch(self, p: bytes) -> bytes:
        raise XcpError(Err.CMD_SYNCH)

    def _cmd_get_comm_mode_info(self, p: bytes) -> bytes:
        return res(0, 0, 0, 0, 0, 0, XCP_DRIVER_VERSION)

    def _cmd_get_id(self, p: bytes) -> bytes:
        need(p, 2)

        texts = {0: f"bench {__version__} {self.bench.p.experiment.name} XCP on {self.transport_name}",
                 1: self.a2l_name, 2: f"{self.a2l_name}.a2l"}
        text = texts.get(p[1])
        if p[1] == 4 and self.a2l is not None:  # the A2L file itself, uploaded through the MTA
            self._point_mta(self.a2l().encode("latin-1"))
            return res(0, u16(0), u32(len(self.info)))
        if text is None:
            return res(0, u16(0), u32(0))  # a type the slave does not have: length 0
        self._point_mta(text.encode("ascii"))
        return res(0, u16(0), u32(len(self.info)))

    def _point_mta(self, data: bytes) -> None:
        self.info = data
        self.mta = INFO_BASE

    def _cmd_get_seed(self, p: bytes) -> bytes:
        need(p, 3)
        mode, resource = p[1], p[2]
        if mode != 0:  # the whole seed fits one packet
            raise XcpError(Err.OUT_OF_RANGE, "GET_SEED remaining part: the seed fits one packet")
        if resource not in (r.value for r in Resource):
            raise XcpError(Err.OUT_OF_RANGE, f"resource 0x{resource:02X}")
        self._key_buf, self._key_left = b"", 0
        if not self.protected & resource:
            self._seed = None
            return res(0)
        seed = os.urandom(min(8, self.max_cto - 2))
        self._seed = (resource, seed)
        return res(len(seed), seed)

    def _cmd_unlock(self, p: bytes) -> bytes:
        """The key in one or more packets: the first one's ``remaining`` is the key's length, each
        next one's what the previous left; anything else starts over (GET_SEED again)."""
        need(p, 2)
        if self._seed is None:
            raise XcpError(Err.SEQUENCE, "UNLOCK without GET_SEED")
        resource, seed = self._seed
        remaining = p[1]
        part = bytes(p[2:2 + min(remaining, self.max_cto - 2)])
        if remaining == 0 or (self._key_buf and remaining != self._key_left):
            expected = self._key_left
            self._key_buf, self._key_left, self._seed = b"", 0, None
            raise XcpError(Err.SEQUENCE, f"UNLOCK announces {remaining} key bytes, {expected or '1..255'} expected; "
                                         "GET_SEED again")
        if len(part) < min(remaining, self.max_cto - 2):
            raise XcpError(Err.CMD_SYNTAX, f"UNLOCK: {len(part)} key bytes in a packet that announces {remaining}")
        buf = self._key_buf + part  # at most MAX_KEY bytes: remaining is one byte and only decreases
        if remaining > len(part):
            self._key_buf, self._key_left = buf, remaining - len(part)
            return res(int(self.protected))
        self._key_buf, self._key_left = b"", 0
        self._seed = None
        if buf != bytes(self.seed_key.key(resource, seed)):
            self._end_session("wrong key")  # a wrong key ends the session (the standard)
            raise XcpError(Err.ACCESS_LOCKED, "wrong key")
        self.protected &= ~resource
        if self.sessions and self.sessions[-1]["disconnected_t_s"] is None:
            self.sessions[-1]["unlocked"].append(Resource(resource).name)
        return res(int(self.protected))

    def _cmd_set_mta(self, p: bytes) -> bytes:
        need(p, 8)
        if p[3] != 0:
            raise XcpError(Err.OUT_OF_RANGE, "address extension")
        self.mta = struct.unpack_from("<I", p, 4)[0]
        return res()

    def _read(self, address: int, n: int) -> bytes:
        if self.image.offset(address, n) is not None:
            return self.image.read(address, n)
        if self.cal_region.holds(address, n):
            off = address - CALIBRATION_BASE
            return bytes(self.pages[self.xcp_page][off:off + n])
        if EPK_ADDRESS <= address and address + n <= EPK_ADDRESS + len(self._epk):
            off = address - EPK_ADDRESS
            return self._epk[off:off + n]
        if INFO_BASE <= address and address + n <= INFO_BASE + len(self.info):
            off = address - INFO_BASE
            return self.info[off:off + n]
        raise XcpError(Err.ACCESS_DENIED, f"0x{address:08X}+{n}: no readable memory there")

    def _daq_readable(self, address: int, n: int) -> None:
        """ERR_ACCESS_DENIED unless ``address``..+n lies in memory whose extent never changes during
        the run (what DAQ may sample on the loop's thread): the measurements, the calibration
        page, the EPK."""
        if (self.image.offset(address, n) is None and not self.cal_region.holds(address, n)
                and not (EPK_ADDRESS <= address and address + n <= EPK_ADDRESS + len(self._epk))):
            self._read(address, n)  # nothing there at all: its own message
            raise XcpError(Err.ACCESS_DENIED, f"0x{address:08X}+{n}: DAQ samples measurements, characteristics and "
                                              "the EPK only (this memory changes with GET_ID / GET_DAQ_EVENT_INFO)")

    def _cmd_upload(self, p: bytes) -> bytes:
        need(p, 2)
        n = p[1]
        if not 1 <= n <= self.max_cto - 1:
            raise XcpError(Err.OUT_OF_RANGE, f"UPLOAD of {n} bytes (1..{self.max_cto - 1})")
        data = self._read(self.mta, n)
        self.mta += n
        return res(data)

    def _cmd_short_upload(self, p: bytes) -> bytes:
        need(p, 8)
        if p[3] != 0:
            raise XcpError(Err.OUT_OF_RANGE, "address extension")
        n = p[1]
        if not 1 <= n <= self.max_cto - 1:
            raise XcpError(Err.OUT_OF_RANGE, f"SHORT_UPLOAD of {n} bytes (1..{self.max_cto - 1})")
        address = struct.unpack_from("<I", p, 4)[0]
        data = self._read(address, n)
        self.mta = address + n
        return res(data)

    def _cmd_build_checksum(self, p: bytes) -> bytes:
        """The CRC-32 (XCP_CRC_32) of the block of ``size`` bytes at the MTA, as the current XCP page
        holds it (a tool compares the calibration page with its own copy); the MTA moves past the
        block. A block over MAX_CHECKSUM_BLOCK is ERR_OUT_OF_RANGE with the limit in the packet (as
        the standard says); memory that is not readable throughout is ERR_ACCESS_DENIED."""
        need(p, 8)
        size = struct.unpack_from("<I", p, 4)[0]
        if not 1 <= size <= MAX_CHECKSUM_BLOCK:
            self.errors[Err.OUT_OF_RANGE.name] += 1
            return bytes([PID_ERR, Err.OUT_OF_RANGE, 0, 0]) + u32(MAX_CHECKSUM_BLOCK)
        crc = zlib.crc32(self._read(self.mta, size)) & 0xFFFFFFFF
        self.mta += size
        return res(CHECKSUM_TYPES[CHECKSUM_TYPE], u16(0), u32(crc))

    def _write(self, address: int, data: bytes, how: str) -> None:
        """A calibration write. A characteristic is checked and takes its new value once all of its
        bytes are written (8 for a FLOAT64, 1 for a UBYTE switch), also across several DOWNLOADs (on
        CAN a DOWNLOAD carries at most 6 bytes); until then its bytes wait, staged."""
        if self.protected & Resource.CAL_PAG:
            raise XcpError(Err.ACCESS_LOCKED, "calibration is locked (GET_SEED/UNLOCK)")
        n = len(data)
        if not self.cal_region.holds(address, n):
            if (self.image.offset(address, n) is not None or INFO_BASE <= address < INFO_BASE + INFO_SIZE
                    or EPK_ADDRESS <= address < EPK_ADDRESS + len(self._epk)):
                raise XcpError(Err.WRITE_PROTECTED, f"0x{address:08X}: read-only memory")
            raise XcpError(Err.ACCESS_DENIED, f"0x{address:08X}+{n}: no memory there")
        if self.xcp_page != 0:
            raise XcpError(Err.WRITE_PROTECTED, "the XCP access is on the reference page (read-only)")
        off = address - CALIBRATION_BASE
        staged = {i: (bytearray(b), set(w)) for i, (b, w) in self._staged.items()}
        for j, byte in enumerate(data):
            i, k = divmod(off + j, SLOT)
            buf, written = staged.setdefault(i, (bytearray(self.pages[0][i * SLOT:(i + 1) * SLOT]), set()))
            buf[k] = byte
            written.add(k)
        done = []
        for i, (buf, written) in staged.items():
            c = self.chars[i]
            if written >= set(range(1 if c.kind == "u1" else SLOT)):
                try:
                    done.append((i, c, c.check(unpack_value(c.kind, buf))))
                except OutOfRange:  # ERR_OUT_OF_RANGE, nothing of this write kept
                    self._staged.pop(i, None)
                    raise
        for i, c, v in done:  # every completed one in range: written, applied at the end of this step
            self.pages[0][i * SLOT:(i + 1) * SLOT] = pack_value(c.kind, v)
            del staged[i]
            if self.ecu_page == 0:
                self._pending.append((c.name, v, how, self._who(self.master)))
        self._staged = staged

    def _cmd_download(self, p: bytes) -> bytes:
        need(p, 2)
        n = p[1]
        if not 1 <= n <= self.max_cto - 2 or len(p) < 2 + n:
            raise XcpError(Err.OUT_OF_RANGE if n > self.max_cto - 2 else Err.CMD_SYNTAX, f"DOWNLOAD of {n} bytes")
        self._write(self.mta, bytes(p[2:2 + n]), "DOWNLOAD")
        self.mta += n
        return res()

    def _cmd_short_download(self, p: bytes) -> bytes:
        need(p, 8)
        n = p[1]
        if p[3] != 0:
            raise XcpError(Err.OUT_OF_RANGE, "address extension")
        if not 1 <= n <= self.max_cto - 8 or len(p) < 8 + n:
            raise XcpError(Err.OUT_OF_RANGE if n > self.max_cto - 8 else Err.CMD_SYNTAX, f"SHORT_DOWNLOAD of {n}")
        address = struct.unpack_from("<I", p, 4)[0]
        self._write(address, bytes(p[8:8 + n]), "SHORT_DOWNLOAD")
        self.mta = address + n
        return res()

    # ---- calibration pages
    def _switch_ecu_page(self, page: int, how: str) -> None:
        if page == self.ecu_page:
            return
        self.ecu_page = page
        self._queue_page(how)

    def _queue_page(self, how: str) -> None:
        """Apply the ECU page's values where they differ from what the bench uses."""
        src = self.pages[self.ecu_page]
        for i, c in enumerate(self.chars):
            v = unpack_value(c.kind, src[i * SLOT:(i + 1) * SLOT])
            self._pending.append((c.name, v, how, self._who(self.master)))

    def _cmd_get_pag_processor_info(self, p: bytes) -> bytes:
        return res(1, 0)  # one segment, no FREEZE

    def _cmd_set_cal_page(self, p: bytes) -> bytes:
        need(p, 4)
        mode, segment, page = p[1], p[2], p[3]
        if not mode & 0x03 or mode & ~0x83:
            raise XcpError(Err.MODE_NOT_VALID, f"SET_CAL_PAGE mode 0x{mode:02X}")
        if segment != 0 and not mode & 0x80:
            raise XcpError(Err.SEGMENT_NOT_VALID, f"segment {segment}")
        if page not in (0, 1):
            raise XcpError(Err.PAGE_NOT_VALID, f"page {page} (0 working, 1 reference)")
        if self.protected & Resource.CAL_PAG:
            raise XcpError(Err.ACCESS_LOCKED, "calibration is locked")
        if mode & 0x02:
            self.xcp_page = page
        if mode & 0x01:
            self._switch_ecu_page(page, f"SET_CAL_PAGE {page}")
        return res()

    def _cmd_get_cal_page(self, p: bytes) -> bytes:
        need(p, 3)
        mode, segment = p[1], p[2]
        if mode not in (0x01, 0x02):
            raise XcpError(Err.MODE_NOT_VALID)
        if segment != 0:
            raise XcpError(Err.SEGMENT_NOT_VALID)
        return res(0, 0, self.ecu_page if mode == 0x01 else self.xcp_page)

    def _cmd_copy_cal_page(self, p: bytes) -> bytes:
        need(p, 5)
        ss, sp, ds, dp = p[1], p[2], p[3], p[4]
        if ss != 0 or ds != 0:
            raise XcpError(Err.SEGMENT_NOT_VALID)
        if sp not in (0, 1) or dp not in (0, 1):
            raise XcpError(Err.PAGE_NOT_VALID)
        if dp == 1:
            raise XcpError(Err.WRITE_PROTECTED, "the reference page is read-only")
        if self.protected & Resource.CAL_PAG:
            raise XcpError(Err.ACCESS_LOCKED, "calibration is locked")
        if sp != dp:
            self.pages[0][:] = self.pages[sp]
            if self.ecu_page == 0:
                self._queue_page("COPY_CAL_PAGE")
        return res()

    # ---- DAQ
    def _stop_all(self) -> None:
        for d in self.daq:
            d.running = d.selected = False

    def _list(self, p: bytes, at: int = 2) -> DaqList:
        i = struct.unpack_from("<H", p, at)[0]
        if i >= len(self.daq):
            raise XcpError(Err.OUT_OF_RANGE, f"DAQ list {i} of {len(self.daq)}")
        return self.daq[i]

    def _cmd_free_daq(self, p: bytes) -> bytes:
        self._stop_all()
        self.daq, self._alloc_state, self._ptr, self._entries = [], 0, None, 0
        return res()

    def _cmd_alloc_daq(self, p: bytes) -> bytes:
        need(p, 4)
        if self._alloc_state != 0 or self.daq:
            raise XcpError(Err.SEQUENCE, "ALLOC_DAQ after ALLOC_DAQ/ODT without FREE_DAQ")
        n = struct.unpack_from("<H", p, 2)[0]
        if n > MAX_DAQ:
            raise XcpError(Err.MEMORY_OVERFLOW, f"{n} DAQ lists (at most {MAX_DAQ})")
        self.daq = [DaqList() for _ in range(n)]
        self._alloc_state = 1
        return res()

    def _cmd_alloc_odt(self, p: bytes) -> bytes:
        need(p, 5)
        if self._alloc_state not in (1, 2):
            raise XcpError(Err.SEQUENCE, "ALLOC_ODT needs ALLOC_DAQ first (and comes before ALLOC_ODT_ENTRY)")
        d = self._list(p)
        n = p[4]
        if d.odts:
            raise XcpError(Err.SEQUENCE, "ODTs of this DAQ list already allocated")
        if n > MAX_ODT_PER_DAQ or sum(len(x.odts) for x in self.daq) + n > 0xFB:
            raise XcpError(Err.MEMORY_OVERFLOW, f"{n} ODTs")
        d.odts = [[] for _ in range(n)]
        d.gather = [None] * n
        self._alloc_state = 2
        pid = 0
        for x in self.daq:
            x.first_pid = pid
            pid += len(x.odts)
        return res()

    def _cmd_alloc_odt_entry(self, p: bytes) -> bytes:
        need(p, 6)
        if self._alloc_state not in (2, 3):
            raise XcpError(Err.SEQUENCE, "ALLOC_ODT_ENTRY needs ALLOC_ODT first")
        d = self._list(p)
        j, n = p[4], p[5]
        if j >= len(d.odts):
            raise XcpError(Err.OUT_OF_RANGE, f"ODT {j} of {len(d.odts)}")
        total = self._entries - len(d.odts[j]) + n  # (a second ALLOC_ODT_ENTRY of this ODT replaces its entries)
        if total > MAX_ENTRIES:
            raise XcpError(Err.MEMORY_OVERFLOW, f"{total} ODT entries (at most {MAX_ENTRIES} over all DAQ lists)")
        d.odts[j] = [(0, 0)] * n
        self._entries = total
        self._alloc_state = 3
        return res()

    def _cmd_set_daq_ptr(self, p: bytes) -> bytes:
        need(p, 6)
        d = self._list(p)
        i = struct.unpack_from("<H", p, 2)[0]
        j, k = p[4], p[5]
        if j >= len(d.odts) or k >= len(d.odts[j]):
            raise XcpError(Err.OUT_OF_RANGE, f"DAQ {i} ODT {j} entry {k}")
        if d.running:
            raise XcpError(Err.DAQ_ACTIVE)
        self._ptr = (i, j, k)
        return res()

    def _cmd_write_daq(self, p: bytes) -> bytes:
        need(p, 8)
        if self._ptr is None:
            raise XcpError(Err.SEQUENCE, "WRITE_DAQ without SET_DAQ_PTR")
        bit, size, ext = p[1], p[2], p[3]
        address = struct.unpack_from("<I", p, 4)[0]
        if bit != 0xFF:
            raise XcpError(Err.OUT_OF_RANGE, "bit-wise ODT entries are not supported")
        if ext != 0 or not 1 <= size <= MAX_ODT_ENTRY_SIZE:
            raise XcpError(Err.OUT_OF_RANGE, f"entry size {size} (1..{MAX_ODT_ENTRY_SIZE}) / address extension")
        i, j, k = self._ptr
        d = self.daq[i]
        if k >= len(d.odts[j]):
            raise XcpError(Err.OUT_OF_RANGE, "past the last entry of the ODT")
        self._daq_readable(address, size)  # ERR_ACCESS_DENIED where DAQ cannot sample for the whole run
        room = self.max_dto - 1  # (ODT 0 of a time-stamped list is checked at the start: 4 bytes less)
        used = sum(n for _, n in d.odts[j][:k]) + sum(n for _, n in d.odts[j][k + 1:])
        if used + size > room:
            raise XcpError(Err.DAQ_CONFIG, f"ODT {j} would hold {used + size} bytes (at most {room})")
        d.odts[j][k] = (address, size)
        self._ptr = (i, j, k + 1)
        return res()

    def _cmd_set_daq_list_mode(self, p: bytes) -> bytes:
        need(p, 8)
        d = self._list(p)
        mode = p[1]
        event = struct.unpack_from("<H", p, 4)[0]
        if d.running:
            raise XcpError(Err.DAQ_ACTIVE)
        if mode & (DAQ_DIRECTION_STIM | DAQ_PID_OFF | DAQ_ALTERNATING):
            raise XcpError(Err.MODE_NOT_VALID, "STIM, PID_OFF and alternating are not supported")
        if event >= len(self.events):
            raise XcpError(Err.OUT_OF_RANGE, f"event channel {event} of {len(self.events)}")
        d.mode, d.event, d.prescaler, d.priority = mode, event, max(1, p[6]), p[7]
        return res()

    def _cmd_get_daq_list_mode(self, p: bytes) -> bytes:
        need(p, 4)
        d = self._list(p)
        status = (0x01 if d.selected else 0) | (0x10 if d.running else 0) | (d.mode & DAQ_TIMESTAMP)
        return res(status, u16(0), u16(d.event), d.prescaler, d.priority)

    def _compile(self, d: DaqList) -> None:
        for j, odt in enumerate(d.odts):
            if not odt or any(n == 0 for _, n in odt):
                raise XcpError(Err.DAQ_CONFIG, f"ODT {j} has entries not written")
            for a, n in odt:
                self._daq_readable(a, n)
            size = sum(n for _, n in odt) + 1 + (4 if j == 0 and d.mode & DAQ_TIMESTAMP else 0)
            if size > self.max_dto:
                raise XcpError(Err.DAQ_CONFIG, f"ODT {j} needs {size} bytes with its PID and time stamp "
                                               f"(MAX_DTO {self.max_dto})")
            offsets = [self.image.offset(a, n) for a, n in odt]
            if all(o is not None for o in offsets):
                d.gather[j] = np.concatenate([np.arange(o, o + n) for o, (_, n) in zip(offsets, odt)]).astype(np.intp)
            else:
                d.gather[j] = None

    def _odt_rate(self, d: DaqList) -> float:
        """ODT packets per simulated second that ``d`` sends while it runs."""
        return len(d.odts) / (self.events[d.event].period_s * d.prescaler)

    def _check_output(self, starting: list[DaqList]) -> None:
        """ERR_MEMORY_OVERFLOW when the running lists and ``starting`` would send more than
        ``max_odt_per_s`` ODT packets per simulated second."""
        lists = [x for x in self.daq if x.running and x not in starting] + starting
        rate = sum(self._odt_rate(x) for x in lists)
        if rate > self.max_odt_per_s * (1 + 1e-9):
            raise XcpError(Err.MEMORY_OVERFLOW, f"{len(lists)} running DAQ lists would send {rate:,.0f} ODT packets/s "
                                                f"(at most {self.max_odt_per_s:,.0f} per simulated second)")

    def _cmd_start_stop_daq_list(self, p: bytes) -> bytes:
        need(p, 4)
        d = self._list(p)
        mode = p[1]
        if mode not in (0, 1, 2):
            raise XcpError(Err.MODE_NOT_VALID)
        if mode in (1, 2):
            if d.event == 0xFFFF or not d.odts:
                raise XcpError(Err.DAQ_CONFIG, "DAQ list without event channel or ODTs")
            self._compile(d)
        if mode == 1:
            self._check_output([d])
        if mode == 0:
            d.running = False
        elif mode == 1:
            d.count = 0
            d.running = True
        else:
            d.selected = True
        return res(d.first_pid)

    def _cmd_start_stop_synch(self, p: bytes) -> bytes:
        need(p, 2)
        mode = p[1]
        if mode == 0:
            self._stop_all()
        elif mode in (1, 2):
            if mode == 1:
                self._check_output([d for d in self.daq if d.selected])
            for d in self.daq:
                if d.selected:
                    d.running, d.count = mode == 1, 0
                    d.selected = False
        else:
            raise XcpError(Err.MODE_NOT_VALID)
        return res()

    def _cmd_get_daq_clock(self, p: bytes) -> bytes:
        return res(0, 0, 0, u32(round(self.t_s * 1e6)))

    def _cmd_get_daq_processor_info(self, p: bytes) -> bytes:
        props = 0x01 | 0x02 | 0x10  # dynamic, prescaler, time stamps; no resume, no PID_OFF, no overload bits
        key = 0x00  # no optimisation, no address extension, absolute ODT number
        return res(props, u16(MAX_DAQ), u16(len(self.events)), 0, key)

    def _cmd_get_daq_resolution_info(self, p: bytes) -> bytes:
        mode = 0x04 | 0x08 | (TS_UNIT_1US << 4)  # 4 bytes, fixed, 1 us
        return res(1, MAX_ODT_ENTRY_SIZE, 1, 0, mode, u16(1))

    def _cmd_get_daq_event_info(self, p: bytes) -> bytes:
        need(p, 4)
        e = struct.unpack_from("<H", p, 2)[0]
        if e >= len(self.events):
            raise XcpError(Err.OUT_OF_RANGE, f"event channel {e}")
        ev = self.events[e]
        cycle, unit = time_cycle(ev.period_s)
        name = ev.name.encode("ascii")
        self._point_mta(name)
        return res(0x04, 0xFF, len(name), cycle, unit, 0xFF - e)
