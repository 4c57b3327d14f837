"""The bench side of CAN (SPEC 10, 14): status frames out on their cycle times, commands in.

``CanBridge`` owns a python-can bus chosen by configuration (``--can``, see
:mod:`bench.can.interfaces`; udp_multicast stays on loopback unless told otherwise), a Notifier
thread that only queues received frames (bounded queue, drops counted), and the BLF log of
every frame sent and received. The loop calls

* ``publish(t_s, signals)`` every physics step (or at 1 kHz): the frames whose cycle instant
  passed (``bench.can.frames.encode_status``) are clamped, encoded and sent -- except while
  ``signals["fault.can_silence"]`` is 1 (the fault ``can_silence``): then nothing is sent (nor
  logged in the BLF: it was not on the bus), the frames left out are counted (``tx_suppressed``,
  ``tx_silences`` = how many silent spells; in ``stats()``, ``run.json`` and, once the bench
  speaks again, the ``bench_health_tx`` frame); receiving, the watchdog and commands go on;
* ``poll(t_s)``: takes at most the step's budget of frames from the queue (``rx_frames_per_s``,
  default ``RX_FRAMES_PER_S``, times the simulated time since the last poll; 8 at 1 ms; the
  rest waits for the next polls, counted in ``rx_deferred``), hands each frame to
  :meth:`CanBridge.handle` and returns the commands to apply, plus ``SafeState`` once when the
  watchdog trips. Once the queue holds ``RX_BACKLOG_S`` of the budget (400 frames) the RX thread
  waits for a poll, so a flood waits in -- and is dropped by -- the kernel's receive buffer
  (``rx_dropped_kernel``; udp_multicast: ``RX_KERNEL_BUFFER_BYTES``, a few hundred datagrams)
  instead of taking the loop's process time; on udp_multicast the bus also reads at most two
  budgets of datagrams (garbage and own echoes included) between two polls.

RX rules (``handle``): frames with a status id (0x200..0x21F: another bench's, or our own
echoed by a stock python-can bus) or an XCP id nobody serves are ignored; frames of an id with a
route (``route(frame_id, fn)``: the XCP slave's command frames, ``--xcp can``) go to it on the RX
thread and are counted as ``rx_routed``; every other frame gets one verdict from the
E2E receiver (:func:`bench.can.commands.decode_command`): accepted, synchronised, unconfirmed
(a changed brake or signal-generator command waiting for its repetition), or rejected by
reason. Of the accepted ones, ``KeepAlive`` frames (run action ``none``, brake mode ``hold``)
only feed the watchdog; a run action and the valve's ``open_now`` request act when they change,
the valve's trigger configuration when it changes (a client repeating the same frame
cyclically does not reset the bag, re-open the valve or re-configure the trigger every cycle);
everything else is applied (a ``FaultCommand`` every time it is accepted: it is a level, the
fault part holds it). While the watchdog is tripped (safe state) nothing is applied until a
frame re-arms it. The faults a CAN client forced on or off go back to their time schedule
(``FaultCommand(name, "release")``, returned after the ``SafeState`` or the ``release``) when the
watchdog trips or the client releases control: a vanished client leaves no fault behind.

Every received datagram is counted (``stats()``; exact totals, also in ``run.json`` via
``health``)::

    datagrams = own_echo + undecodable + fd_dropped + delivered   (udp_multicast bus)
    delivered = rx_dropped (full RX queue) + polled + rx_pending + rx_routed
    polled    = rx_ignored + rx_unauthenticated + accepted + synchronised + unconfirmed
                + sum(rejected by reason)

With a key (``secoc``, ``--can-key``: :mod:`bench.can.secoc`) every command-path frame must be a
secured frame with a valid MAC and a fresh freshness value; one that is not is counted in
``rx_unauthenticated`` and ignored (it does not feed the watchdog either). ``stats()`` after
``close()`` still holds the bus's counts (run.json is written after the bridge closes).

plus ``rx_dropped_kernel`` (datagrams the kernel dropped before the bus saw them, udp_multicast
only: ``SO_RXQ_OVFL`` and ``/proc/net/udp``). Warnings are rate-limited: at most one per reason
per ``warn_interval_s`` (default 1 s), the rest counted, and one summary line at ``close``.

BLF time stamps are ``epoch + t_s`` (``epoch`` = wall time at ``open``): the log's time axis
is the bench's simulated time, as in the measurement files; received frames are stamped
with the ``t_s`` of the poll that handled them.
"""

from __future__ import annotations

import logging
import threading
import time
from array import array
from collections import deque
from dataclasses import replace
from pathlib import Path
from typing import Any, Mapping

import can

from bench.can.commands import (
    REASONS,
    WATCHDOG_CODE,
    CanParams,
    Command,
    CommandState,
    FaultCommand,
    KeepAlive,
    Rejection,
    RunControl,
    SafeState,
    SetSetting,
    Synchronised,
    Unconfirmed,
    ValveCommand,
    Watchdog,
    decode_command,
)
from bench.can.dbc import DBC_PATH, STATUS_IDS, XCP_IDS, load_dbc
from bench.can.frames import encode_status
from bench.can.interfaces import CanConfig, enlarge_receive_buffer, open_bus, parse_spec
from bench.can.ratelimit import RateLimitedLog
from bench.can.secoc import SecOcReceiver
from bench.config import ConfigError
from bench.settings import Setting

log = logging.getLogger("bench.can")


RX_FRAMES_PER_S = 8_000  # command-path frames handled per simulated second (a saturated 1 Mbit/s bus carries about
#                          8,000 8-byte frames/s; a client sends about 100 a second)
RX_FIRST_SPAN_S = 1e-3  # the budget of a poll with no earlier one (or at the same time): this much simulated time
RX_BACKLOG_S = 0.05  # frames queued beyond the budget wait for later polls, up to this much of the budget
RX_WAIT_S = 0.05  # the RX thread waits at most this long for the next poll while the backlog is full
RX_KERNEL_BUFFER_BYTES = 256 << 10  # the udp_multicast socket's receive buffer: a few hundred datagrams, so what
#                                    waits in the kernel during a flood is a few tens of ms old, not seconds


class _Rx(can.Listener):
    """The RX thread's side: a bounded queue of frames for the loop's polls. Once the queue holds
    ``backlog`` frames, the thread waits (at most ``RX_WAIT_S``) for a poll before it takes the
    next frame: a flood stays in the bus's (the kernel's) receive buffer, which drops what does
    not fit, instead of costing the loop's process time."""

    def __init__(self, maxsize: int, warnings: RateLimitedLog):
        self.queue: deque[can.Message] = deque()
        self.maxsize = maxsize
        self.cond = threading.Condition()
        self.polls = 0  # polls so far (the RX thread waits for this to change)
        self.backlog = maxsize  # the RX thread waits while the queue holds this many
        self.dropped = 0
        self.errors = 0
        self.warnings = warnings
        self.routes: dict[int, Any] = {}  # standard id -> handler on this thread (XCP on CAN: bench.xcp.can)
        self.routed = 0
        self.closing = False
        self.read_budget = 2  # datagrams the bus may read between two polls (pace)
        self._read = 0
        self._deferred_left = 0  # frames already counted as deferred that are still queued

    def on_message_received(self, msg: can.Message) -> None:
        fn = self.routes.get(msg.arbitration_id) if not msg.is_extended_id else None
        if fn is not None:
            self.routed += 1
            fn(msg)
            return
        with self.cond:
            if len(self.queue) >= self.maxsize:
                self.dropped += 1
                self.warnings.warn("rx_dropped", "CAN RX queue full: frame dropped (%d so far)", self.dropped)
                return
            self.queue.append(msg)
            if len(self.queue) >= self.backlog and not self.closing:
                polls = self.polls
                self.cond.wait_for(lambda: self.polls != polls or self.closing, RX_WAIT_S)

    def pace(self) -> None:
        """Before the bus reads a datagram (udp_multicast): once ``read_budget`` datagrams were read
        since the last poll (garbage and own echoes too), wait for the next poll."""
        with self.cond:
            self._read += 1
            if self._read > self.read_budget and not self.closing:
                polls = self.polls
                self.cond.wait_for(lambda: self.polls != polls or self.closing, RX_WAIT_S)
                self._read = 1

    def take(self, budget: int) -> tuple[list[can.Message], int]:
        """Up to ``budget`` frames in arrival order, and how many of those that stay queued for
        later polls were not left behind by an earlier poll already (each counted once)."""
        with self.cond:
            q = self.queue
            n = min(budget, len(q))
            out = [q.popleft() for _ in range(n)]
            new = len(q) - max(0, self._deferred_left - n)
            self._deferred_left = len(q)
            self._read = 0
            self.polls += 1
            self.cond.notify_all()
            return out, new

    def release(self) -> None:
        """Closing: the RX thread must not wait for polls any more."""
        with self.cond:
            self.closing = True
            self.cond.notify_all()

    def on_error(self, exc: Exception) -> bool:  # a bad frame from a driver must not stop the RX thread
        self.errors += 1
        self.warnings.warn("receive_error", "CAN receive error, frame dropped (%d so far): %s", self.errors, exc)
        return True


class FrameRecord:
    """The frames the bridge sent and received (those its BLF logs), kept compactly in memory for
    the MF4's bus logging (bench.can.mdf): simulated time, id, flags, payload. About 20 bytes a
    classic frame: a run of an hour at the status frames' few hundred frames a second holds tens of MB."""

    EXTENDED, RX, FD, BRS, ESI = 1, 2, 4, 8, 16  # bits of ``flags``

    def __init__(self) -> None:
        self.t_s = array("d")
        self.ids = array("I")  # (4 bytes: a 29-bit id fits)
        self.flags = array("B")
        self.lengths = array("B")
        self.data = bytearray()  # the payloads, one after another

    def __len__(self) -> int:
        return len(self.t_s)

    def add(self, msg: can.Message, t_s: float) -> None:
        self.t_s.append(float(t_s))
        self.ids.append(msg.arbitration_id)
        self.flags.append(self.EXTENDED * msg.is_extended_id | self.RX * msg.is_rx | self.FD * msg.is_fd
                          | self.BRS * msg.bitrate_switch | self.ESI * msg.error_state_indicator)
        payload = bytes(msg.data)
        self.lengths.append(len(payload))
        self.data += payload


class CanBridge:
    def __init__(
        self,
        interface: str | CanConfig = "virtual",
        dbc_path: Path | str | None = None,
        blf_path: Path | None = None,
        bitrate: int | None = None,
        params: CanParams = CanParams(),
        *,
        rx_frames_per_s: float = RX_FRAMES_PER_S,
        secoc: SecOcReceiver | bytes | None = None,
        record_frames: bool = False,
        settings: tuple[Setting, ...] = (),
    ):
        """``settings``: the bench's live settings in declared order, the ids ``cmd_set_setting``
        writes (``Bench.live_settings``); none: every such frame is refused (``out_of_range``)."""
        self.config = interface if isinstance(interface, CanConfig) else parse_spec(interface, bitrate)  # ConfigError
        self.interface = self.config.spec
        self.bus_kwargs = self.config.bus_kwargs()
        self.dbc = load_dbc(dbc_path)
        self.dbc_path = Path(dbc_path) if dbc_path else DBC_PATH  # (attached to the MF4's bus logging)
        self.blf_path = Path(blf_path) if blf_path else None
        self.params = params
        self.warnings = RateLimitedLog(log, params.warn_interval_s)
        self.state = CommandState(max_counter_jump=params.max_counter_jump, settings=tuple(settings),
                                  warnings=self.warnings)
        self.watchdog = Watchdog(params.watchdog_timeout_s)
        if not rx_frames_per_s > 0:
            raise ConfigError(f"rx_frames_per_s {rx_frames_per_s!r}: must be > 0 (frames per simulated second)")
        self.rx_frames_per_s = float(rx_frames_per_s)
        self.secoc = SecOcReceiver(secoc) if isinstance(secoc, (bytes, bytearray)) else secoc  # (a key: --can-key)
        self.rx_ignored = 0
        self.rx_deferred = 0  # frames a poll left queued for a later one (beyond its budget)
        self.rx_unauthenticated = 0  # frames that failed --can-key authentication (dropped)
        self.rx_budget_last = 0  # the last poll's budget
        self._poll_t: float | None = None
        self._bus_stats: dict[str, int] = {}  # the bus's counts when it closed
        self.tx_frames = 0
        self.tx_errors = 0
        self.tx_suppressed = 0  # status frames not sent under the can_silence fault
        self.tx_silences = 0  # silent spells begun
        self._silent = False
        self._forced_faults: list[str] = []  # faults a CAN client switched on or off (in order)
        self.epoch_s = 0.0
        self.bus: can.BusABC | None = None
        self._rx = _Rx(params.rx_queue_size, self.warnings)
        self._rx.backlog = max(1, min(params.rx_queue_size, round(self.rx_frames_per_s * RX_BACKLOG_S)))
        self._rx.read_budget = 2 * max(1, round(self.rx_frames_per_s * RX_FIRST_SPAN_S))
        self._notifier: can.Notifier | None = None
        self._blf: can.BLFWriter | None = None
        self._blf_lock = threading.Lock()
        self.frames = FrameRecord() if record_frames else None  # every frame the BLF logs, for the MF4's bus logging
        self._last_pub_t: float | None = None
        self._last_action: str | None = None  # edge memory of the run action
        self._valve_open_requested = False  # edge memory of the valve's open_now
        self._valve_config: ValveCommand | None = None  # the trigger configuration last applied
        self._setting_values: dict[int, float] = {}  # edge memory of cmd_set_setting: the value per id
        self._health_period_us = min(int(m.cycle_time) * 1000 for m in self.dbc.messages
                                     if any(sg.name.startswith("can_") for sg in m.signals))

    # ------------------------------------------------------------------ life cycle
    def open(self) -> CanBridge:
        self.epoch_s = time.time()
        extra = {"warn_interval_s": self.params.warn_interval_s} if self.config.interface == "udp_multicast" else {}
        self.bus = open_bus(self.config, **extra)
        if self.config.interface == "udp_multicast":
            self.bus.warnings = self.warnings  # type: ignore[attr-defined]  # one rate limit for the whole RX path
            self.bus.pace = self._rx.pace  # type: ignore[attr-defined]  # the bus reads at most 2 budgets per poll
        # a receive buffer of a few hundred datagrams: what the RX thread leaves in the kernel during a
        # flood is dropped there (counted), never seconds old when it is read
        enlarge_receive_buffer(self.bus, RX_KERNEL_BUFFER_BYTES)
        if self.blf_path:
            self.blf_path.parent.mkdir(parents=True, exist_ok=True)
            self._blf = can.BLFWriter(self.blf_path)
        self._notifier = can.Notifier(self.bus, [self._rx], timeout=0.05)
        log.info("CAN bridge open on %s", getattr(self.bus, "channel_info", self.config.spec))
        return self

    def close(self) -> None:
        self._rx.release()
        if self._notifier:
            self._notifier.stop()
            self._notifier = None
        stats = self.stats() if self.bus is not None else None
        if self.bus:
            if hasattr(self.bus, "stats"):  # kept: stats() after close still holds the bus's counts
                self._bus_stats = dict(self.bus.stats())
            self.bus.shutdown()
            self.bus = None
        with self._blf_lock:
            if self._blf:
                self._blf.stop()
                self._blf = None
        if stats is not None and (stats["datagrams"] or stats["polled"]):
            rejected = {k[len("rx_rejected_"):]: v for k, v in stats.items() if k.startswith("rx_rejected_") and v}
            log.info("CAN receive summary: %d received, %d accepted, %d synchronised, %d unconfirmed, rejected %s, "
                     "%d undecodable, %d dropped (queue), %d dropped (kernel), %d ignored; warnings: %s",
                     stats["datagrams"] or stats["polled"], stats["accepted"], stats["synchronised"],
                     stats["unconfirmed"], rejected or "none",
                     stats["undecodable"], stats["rx_dropped"], stats["rx_dropped_kernel"], stats["rx_ignored"],
                     self.warnings.summary())

    def __enter__(self) -> CanBridge:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ TX
    def _log(self, msg: can.Message, t_s: float) -> None:
        with self._blf_lock:
            if self._blf:
                self._blf.on_message_received(msg)
            if self.frames is not None:
                self.frames.add(msg, t_s)

    def publish(self, t_s: float, signals: Mapping[str, float]) -> int:
        """Send the status frames due at ``t_s`` (bench health added); returns how many were sent
        (0 while the fault ``can_silence`` acts: they are counted in ``tx_suppressed``)."""
        if self.bus is None:
            raise RuntimeError("CanBridge.publish before open()")
        if self._last_pub_t is not None and t_s < self._last_pub_t:
            self._last_pub_t = None  # time went back (reset): start the schedule again
        since = self._last_pub_t
        self._last_pub_t = t_s
        health = self.health if self._health_due(t_s, since) else {}
        msgs = encode_status({**signals, **health}, t_s, since, self.dbc)
        silent = signals.get("fault.can_silence", 0.0) >= 0.5  # (NaN: not silent)
        if silent != self._silent:
            self._silent = silent
            self.tx_silences += silent
            log.info("CAN silence (fault can_silence) %s at t=%.3f s", "begins" if silent else "ends", t_s)
        if silent:
            self.tx_suppressed += len(msgs)
            return 0
        for m in msgs:
            m.timestamp = self.epoch_s + t_s
            m.is_rx = False
            try:
                self.bus.send(m)
                self.tx_frames += 1
            except (can.CanError, OSError) as exc:
                self.tx_errors += 1
                self.warnings.warn("send_error", "CAN send failed (%d so far): %s", self.tx_errors, exc)
            self._log(m, t_s)
        return len(msgs)

    def _health_due(self, t_s: float, since: float | None) -> bool:
        """Whether a health frame is due in (since, t_s] (health is not built every step)."""
        p = self._health_period_us
        return since is None or round(t_s * 1e6) // p > round(since * 1e6) // p

    def route(self, frame_id: int, fn) -> None:
        """Hand received frames of standard id ``frame_id`` to ``fn(msg)`` on the RX thread, not to
        the command path (XCP on CAN)."""
        self._rx.routes[frame_id] = fn

    def send_frame(self, msg: can.Message, t_s: float) -> bool:
        """Send one frame that is not a status frame (XCP on CAN), logged in the BLF at ``t_s``;
        False when the bus refused it (counted in ``tx_errors``)."""
        if self.bus is None:
            return False
        msg.timestamp = self.epoch_s + t_s
        msg.is_rx = False
        try:
            self.bus.send(msg)
        except (can.CanError, OSError) as exc:
            self.tx_errors += 1
            self.warnings.warn("send_error", "CAN send failed (%d so far): %s", self.tx_errors, exc)
            return False
        self._log(msg, t_s)
        return True

    # ------------------------------------------------------------------ RX
    def step_budget(self, t_s: float) -> int:
        """Frames the poll at ``t_s`` may handle: ``rx_frames_per_s`` over the simulated time since
        the last poll (at least 1)."""
        since = self._poll_t
        self._poll_t = t_s
        span = t_s - since if since is not None and t_s > since else RX_FIRST_SPAN_S
        return max(1, min(self.params.rx_queue_size, round(self.rx_frames_per_s * span)))

    def poll(self, t_s: float) -> list[Command | SafeState]:
        """Validate what arrived since the last poll, at most the step's budget (``step_budget``;
        the rest waits for later polls, counted in ``rx_deferred``); returns the commands to
        apply, in order."""
        budget = self.step_budget(t_s)
        self.rx_budget_last = budget
        self._rx.read_budget = 2 * budget
        msgs, deferred = self._rx.take(budget)
        if deferred:
            self.rx_deferred += deferred
            self.warnings.warn("rx_over_budget", "CAN: more frames than the step's budget of %d: %d more wait for a "
                               "later step (%d so far)", budget, deferred, self.rx_deferred)
        out: list[Command | SafeState] = []
        for msg in msgs:
            out.extend(self.handle(msg, t_s))
        if self.watchdog.check(t_s):
            self._forget()
            out.append(SafeState())
            out.extend(self._release_faults())
        return out

    def input_stats(self) -> dict[str, Any]:
        """For the loop's overload state: command-path frames handled, and dropped (queue full,
        over the step's budget, by the kernel)."""
        s = self.stats()
        return {"handled": s["polled"], "dropped": s["rx_dropped"] + s["rx_dropped_kernel"],
                "deferred": s["rx_deferred"], "unauthenticated": s["rx_unauthenticated"],
                "budget_per_step": self.rx_budget_last}

    def _release_faults(self) -> list[Command]:
        """The faults a client forced, back to their schedule (after a trip or a release)."""
        out: list[Command] = [FaultCommand(name, "release") for name in self._forced_faults]
        self._forced_faults.clear()
        return out

    def _forget(self) -> None:
        """After a trip or a release: counters resynchronise, requests act on their next value."""
        self.state.resync()
        self._last_action = None
        self._valve_open_requested = False
        self._valve_config = None
        self._setting_values.clear()

    def handle(self, msg: can.Message, t_s: float) -> list[Command]:
        """One received frame at simulated time ``t_s``: its verdict counted, the commands to
        apply returned (none, one, or a changed request). What ``poll`` does per frame."""
        if not msg.is_extended_id and (msg.arbitration_id in STATUS_IDS or msg.arbitration_id in XCP_IDS):
            self.rx_ignored += 1
            return []
        msg.timestamp = self.epoch_s + t_s
        msg.is_rx = True
        msg.channel = None  # BLF numbers channels; one bus per bridge
        self._log(msg, t_s)
        if self.secoc is not None:
            authentic = self.secoc.verify(msg)
            if authentic is None:  # no valid MAC or a stale freshness value: ignored, not even the watchdog's
                self.rx_unauthenticated += 1
                self.warnings.warn("unauthenticated", "CAN: frame 0x%X failed authentication (%s; %d so far)",
                                   msg.arbitration_id, self.secoc.last_failure, self.rx_unauthenticated)
                return []
            msg = authentic
        r = decode_command(msg, self.dbc, self.state)
        if isinstance(r, (Rejection, Synchronised, Unconfirmed)):
            return []
        self.watchdog.accept(t_s)
        if isinstance(r, KeepAlive):
            if r.frame == "cmd_run_control":
                self._last_action = "none"
            return []
        if isinstance(r, RunControl):
            if r.action == self._last_action:
                return []
            self._last_action = r.action
            if r.action == "release":  # control handed back: a new session starts from scratch
                self.watchdog.release()
                self._forget()
                return [r, *self._release_faults()]
            return [r]
        if isinstance(r, FaultCommand):
            if r.fault in self._forced_faults:
                self._forced_faults.remove(r.fault)
            if r.action != "release":
                self._forced_faults.append(r.fault)
            return [r]
        if isinstance(r, SetSetting):  # acted on when its value changes (a cyclic sender repeats it)
            if self._setting_values.get(r.setting_id) == r.value:
                return []
            self._setting_values[r.setting_id] = r.value
        if isinstance(r, ValveCommand):
            was, self._valve_open_requested = self._valve_open_requested, r.open_now
            if r.open_now and was:
                r = replace(r, open_now=False)  # the request is still set: configuration only
            config = replace(r, open_now=False)
            if not r.open_now and config == self._valve_config:
                return []  # nothing changes: the same configuration again
            self._valve_config = config
        return [r]

    # ------------------------------------------------------------------ health
    @property
    def health(self) -> dict[str, float]:
        """Bench-health values (exact totals, never wrapped) keyed by the names the DBC's health
        frames carry (``can.*``)."""
        s = self.stats()
        h = {
            "can.watchdog_state": float(WATCHDOG_CODE[self.watchdog.state]),
            "can.control_owner": 0.0 if self.watchdog.state == "off" else 1.0,
            "can.safe_state": 1.0 if self.watchdog.safe_state else 0.0,
            "can.watchdog_trips": float(self.watchdog.trips),
            "can.tx_frames": float(self.tx_frames),
            "can.tx_suppressed": float(self.tx_suppressed),
            "can.tx_errors": float(self.tx_errors),
        }
        for k in ("accepted", "synchronised", "unconfirmed", "undecodable", "rx_dropped", "rx_dropped_kernel",
                  "rx_ignored"):
            h["can." + (k if k.startswith("rx_") else "rx_" + k)] = float(s[k])
        for reason in REASONS:
            h[f"can.rx_rejected_{reason}"] = float(s[f"rx_rejected_{reason}"])
        return h

    def stats(self) -> dict[str, Any]:
        """Exact counts of everything received (identities in the module docstring)."""
        bus = self.bus
        b = bus.stats() if bus is not None and hasattr(bus, "stats") else self._bus_stats
        out: dict[str, Any] = {
            "interface": self.config.spec,
            "datagrams": b.get("datagrams", 0),
            "own_echo": b.get("own_echo", 0),
            "undecodable": b.get("undecodable", 0) + self._rx.errors,
            "fd_dropped": b.get("fd_dropped", 0),
            "rx_dropped": self._rx.dropped,
            "rx_dropped_kernel": b.get("kernel_drops", 0),
            "rx_pending": self.rx_pending,
            "rx_ignored": self.rx_ignored,
            "rx_deferred": self.rx_deferred,
            "rx_unauthenticated": self.rx_unauthenticated,
            "rx_budget_per_step": self.rx_budget_last,
            "rx_routed": self._rx.routed,
            "accepted": self.state.accepted,
            "synchronised": self.state.synchronised,
            "unconfirmed": self.state.unconfirmed,
            "polled": self.rx_ignored + self.rx_unauthenticated + self.state.received,
            "tx_frames": self.tx_frames,
            "tx_errors": self.tx_errors,
            "tx_suppressed": self.tx_suppressed,
            "tx_silences": self.tx_silences,
            "faults_forced": list(self._forced_faults),
            "watchdog_trips": self.watchdog.trips,
            "watchdog_trips_s": list(self.watchdog.trip_times_s),
            "watchdog_state": self.watchdog.state,
        }
        for reason in REASONS:
            out[f"rx_rejected_{reason}"] = self.state.rejected[reason]
        if self.secoc is not None:
            out["secoc"] = self.secoc.stats()
        return out

    @property
    def rx_pending(self) -> int:
        """Frames received by the RX thread and not yet polled."""
        return len(self._rx.queue)

    @property
    def received(self) -> int:
        """Command-path frames handled so far (accepted + synchronised + unconfirmed + rejected)."""
        return self.state.received
