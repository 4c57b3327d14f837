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
* ``poll(t_s)``: drains the queue, hands each frame to :meth:`CanBridge.handle` and returns
  the commands to apply, plus ``SafeState`` once when the watchdog trips.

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
    polled    = rx_ignored + accepted + synchronised + unconfirmed + sum(rejected by reason)

plus ``rx_dropped_kernel`` (datagrams the kernel dropped before the bus saw them, udp_multicast
only: ``SO_RXQ_OVFL`` and ``/proc/net/udp``). Warnings are rate-limited: at most one per reason
per ``warn_interval_s`` (default 1 s), the rest counted, and one summary line at ``close``.

BLF time stamps are ``epoch + t_s`` (``epoch`` = wall time at ``open``): the log's time axis
is the bench's simulated time, as in the measurement files; received frames are stamped
with the ``t_s`` of the poll that handled them.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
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
from bench.can.dbc import STATUS_IDS, XCP_IDS, load_dbc
from bench.can.frames import encode_status
from bench.can.interfaces import CanConfig, enlarge_receive_buffer, open_bus, parse_spec
from bench.can.ratelimit import RateLimitedLog
from bench.settings import Setting

log = logging.getLogger("bench.can")


class _Rx(can.Listener):
    def __init__(self, maxsize: int, warnings: RateLimitedLog):
        self.queue: queue.Queue[can.Message] = queue.Queue(maxsize=maxsize)
        self.dropped = 0
        self.errors = 0
        self.warnings = warnings
        self.routes: dict[int, Any] = {}  # standard id -> handler on this thread (XCP on CAN: bench.xcp.can)
        self.routed = 0

    def on_message_received(self, msg: can.Message) -> None:
        fn = self.routes.get(msg.arbitration_id) if not msg.is_extended_id else None
        if fn is not None:
            self.routed += 1
            fn(msg)
            return
        try:
            self.queue.put_nowait(msg)
        except queue.Full:
            self.dropped += 1
            self.warnings.warn("rx_dropped", "CAN RX queue full: frame dropped (%d so far)", self.dropped)

    def on_error(self, exc: Exception) -> bool:  # a bad frame from a driver must not stop the RX thread
        self.errors += 1
        self.warnings.warn("receive_error", "CAN receive error, frame dropped (%d so far): %s", self.errors, exc)
        return True


class CanBridge:
    def __init__(
        self,
        interface: str | CanConfig = "virtual",
        dbc_path: Path | str | None = None,
        blf_path: Path | None = None,
        bitrate: int | None = None,
        params: CanParams = CanParams(),
        settings: tuple[Setting, ...] = (),
    ):
        """``settings``: the bench's live settings in declared order, the ids ``cmd_set_setting``
        writes (``Bench.live_settings``); none: every such frame is refused (``out_of_range``)."""
        self.config = interface if isinstance(interface, CanConfig) else parse_spec(interface, bitrate)  # ConfigError
        self.interface = self.config.spec
        self.bus_kwargs = self.config.bus_kwargs()
        self.dbc = load_dbc(dbc_path)
        self.blf_path = Path(blf_path) if blf_path else None
        self.params = params
        self.warnings = RateLimitedLog(log, params.warn_interval_s)
        self.state = CommandState(max_counter_jump=params.max_counter_jump, settings=tuple(settings),
                                  warnings=self.warnings)
        self.watchdog = Watchdog(params.watchdog_timeout_s)
        self.rx_ignored = 0
        self.tx_frames = 0
        self.tx_errors = 0
        self.tx_suppressed = 0  # status frames not sent under the can_silence fault
        self.tx_silences = 0  # silent spells begun
        self._silent = False
        self._forced_faults: list[str] = []  # faults a CAN client switched on or off (in order)
        self.epoch_s = 0.0
        self.bus: can.BusABC | None = None
        self._rx = _Rx(params.rx_queue_size, self.warnings)
        self._notifier: can.Notifier | None = None
        self._blf: can.BLFWriter | None = None
        self._blf_lock = threading.Lock()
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
        enlarge_receive_buffer(self.bus)  # absorbs scheduling gaps of this process
        if self.blf_path:
            self.blf_path.parent.mkdir(parents=True, exist_ok=True)
            self._blf = can.BLFWriter(self.blf_path)
        self._notifier = can.Notifier(self.bus, [self._rx], timeout=0.05)
        log.info("CAN bridge open on %s", getattr(self.bus, "channel_info", self.config.spec))
        return self

    def close(self) -> None:
        if self._notifier:
            self._notifier.stop()
            self._notifier = None
        stats = self.stats() if self.bus is not None else None
        if self.bus:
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
    def _log(self, msg: can.Message) -> None:
        with self._blf_lock:
            if self._blf:
                self._blf.on_message_received(msg)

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
            self._log(m)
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
        self._log(msg)
        return True

    # ------------------------------------------------------------------ RX
    def poll(self, t_s: float) -> list[Command | SafeState]:
        """Validate what arrived since the last poll; returns the commands to apply, in order."""
        out: list[Command | SafeState] = []
        while True:
            try:
                msg = self._rx.queue.get_nowait()
            except queue.Empty:
                break
            out.extend(self.handle(msg, t_s))
        if self.watchdog.check(t_s):
            self._forget()
            out.append(SafeState())
            out.extend(self._release_faults())
        return out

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
        self._log(msg)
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
        b = bus.stats() if bus is not None and hasattr(bus, "stats") else {}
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
            "rx_routed": self._rx.routed,
            "accepted": self.state.accepted,
            "synchronised": self.state.synchronised,
            "unconfirmed": self.state.unconfirmed,
            "polled": self.rx_ignored + self.state.received,
            "tx_frames": self.tx_frames,
            "tx_errors": self.tx_errors,
            "tx_suppressed": self.tx_suppressed,
            "tx_silences": self.tx_silences,
            "faults_forced": list(self._forced_faults),
            "watchdog_trips": self.watchdog.trips,
            "watchdog_state": self.watchdog.state,
        }
        for reason in REASONS:
            out[f"rx_rejected_{reason}"] = self.state.rejected[reason]
        return out

    @property
    def rx_pending(self) -> int:
        """Frames received by the RX thread and not yet polled."""
        return self._rx.queue.qsize()

    @property
    def received(self) -> int:
        """Command-path frames handled so far (accepted + synchronised + unconfirmed + rejected)."""
        return self.state.received
