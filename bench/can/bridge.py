"""The bench side of CAN (SPEC 10): status frames out on their cycle times, commands in.

``CanBridge`` owns a python-can bus chosen by configuration (``--can``, see
:mod:`bench.can.interfaces`), a Notifier thread that only queues received frames (bounded
queue, drops counted), and the BLF log of every frame sent and received. The loop calls

* ``publish(t_s, signals)`` every physics step (or at 1 kHz): the frames whose cycle instant
  passed (``bench.can.frames.encode_status``) are clamped, encoded and sent;
* ``poll(t_s)``: drains the queue, validates each frame (``decode_command``), feeds the
  watchdog and returns the commands to apply, plus ``SafeState`` once when the watchdog trips.

RX rules: frames with a status id (0x200..0x21F: our own frames echoed by udp_multicast, or
another bench) are ignored and not logged again; every other frame counts as a command frame
(accepted or rejected per reason), so ``received == accepted + sum(rejected)``.

BLF time stamps are ``epoch + t_s`` (``epoch`` = wall time at ``open``): the log's time axis
is the bench's simulated time, as in the measurement files; received frames are stamped
with the ``t_s`` of the poll that handled them.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from pathlib import Path
from typing import Mapping

import can

from bench.can.commands import (
    REASONS,
    WATCHDOG_CODE,
    CanParams,
    Command,
    CommandState,
    Rejection,
    RunControl,
    SafeState,
    Watchdog,
    decode_command,
)
from bench.can.dbc import STATUS_IDS, load_dbc
from bench.can.frames import encode_status
from bench.can.interfaces import enlarge_receive_buffer, parse_interface

log = logging.getLogger("bench.can")


class _Rx(can.Listener):
    def __init__(self, maxsize: int):
        self.queue: queue.Queue[can.Message] = queue.Queue(maxsize=maxsize)
        self.dropped = 0
        self.errors = 0

    def on_message_received(self, msg: can.Message) -> None:
        try:
            self.queue.put_nowait(msg)
        except queue.Full:
            self.dropped += 1

    def on_error(self, exc: Exception) -> bool:  # a malformed datagram must not stop the RX thread
        self.errors += 1
        log.warning("CAN receive error (frame dropped): %s", exc)
        return True


class CanBridge:
    def __init__(
        self,
        interface: str = "virtual",
        dbc_path: Path | str | None = None,
        blf_path: Path | None = None,
        bitrate: int | None = None,
        params: CanParams = CanParams(),
    ):
        self.bus_kwargs = parse_interface(interface, bitrate)  # ConfigError before anything opens
        self.interface = interface
        self.dbc = load_dbc(dbc_path)
        self.blf_path = Path(blf_path) if blf_path else None
        self.params = params
        self.state = CommandState(max_counter_jump=params.max_counter_jump)
        self.watchdog = Watchdog(params.watchdog_timeout_s)
        self.rx_ignored = 0
        self.tx_frames = 0
        self.tx_errors = 0
        self.epoch_s = 0.0
        self.bus: can.BusABC | None = None
        self._rx = _Rx(params.rx_queue_size)
        self._notifier: can.Notifier | None = None
        self._blf: can.BLFWriter | None = None
        self._blf_lock = threading.Lock()
        self._last_pub_t: float | None = None

    # ------------------------------------------------------------------ life cycle
    def open(self) -> CanBridge:
        self.epoch_s = time.time()
        self.bus = can.Bus(**self.bus_kwargs)
        enlarge_receive_buffer(self.bus)  # udp_multicast: our own status frames echo into this socket too
        if self.blf_path:
            self.blf_path.parent.mkdir(parents=True, exist_ok=True)
            self._blf = can.BLFWriter(self.blf_path)
        self._notifier = can.Notifier(self.bus, [self._rx], timeout=0.05)
        log.info("CAN bridge open on %s", self.bus_kwargs)
        return self

    def close(self) -> None:
        if self._notifier:
            self._notifier.stop()
            self._notifier = None
        if self.bus:
            self.bus.shutdown()
            self.bus = None
        with self._blf_lock:
            if self._blf:
                self._blf.stop()
                self._blf = None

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
        """Send the status frames due at ``t_s`` (bench health added); returns how many were sent."""
        if self.bus is None:
            raise RuntimeError("CanBridge.publish before open()")
        if self._last_pub_t is not None and t_s < self._last_pub_t:
            self._last_pub_t = None  # time went back (reset): start the schedule again
        msgs = encode_status({**signals, **self.health}, t_s, self._last_pub_t, self.dbc)
        self._last_pub_t = t_s
        for m in msgs:
            m.timestamp = self.epoch_s + t_s
            m.is_rx = False
            try:
                self.bus.send(m)
                self.tx_frames += 1
            except (can.CanError, OSError) as exc:
                self.tx_errors += 1
                log.debug("CAN send failed: %s", exc)
            self._log(m)
        return len(msgs)

    # ------------------------------------------------------------------ RX
    def poll(self, t_s: float) -> list[Command | SafeState]:
        """Validate what arrived since the last poll; returns the commands to apply, in order."""
        out: list[Command | SafeState] = []
        while True:
            try:
                msg = self._rx.queue.get_nowait()
            except queue.Empty:
                break
            if not msg.is_extended_id and msg.arbitration_id in STATUS_IDS:
                self.rx_ignored += 1
                continue
            msg.timestamp = self.epoch_s + t_s
            msg.is_rx = True
            msg.channel = None  # BLF numbers channels; one bus per bridge
            self._log(msg)
            r = decode_command(msg, self.dbc, self.state)
            if isinstance(r, Rejection):
                continue
            if isinstance(r, RunControl) and r.action == "release":
                self.watchdog.release()
                self.state.resync()
                out.append(r)
            elif self.watchdog.accept(t_s, msg.arbitration_id):
                out.append(r)
        if self.watchdog.check(t_s):
            self.state.resync()
            out.append(SafeState())
        return out

    # ------------------------------------------------------------------ health
    @property
    def health(self) -> dict[str, float]:
        """Bench-health values keyed by bench.signals names (``can.*``)."""
        h = {
            "can.watchdog_state": float(WATCHDOG_CODE[self.watchdog.state]),
            "can.control_owner": 0.0 if self.watchdog.state == "off" else 1.0,
            "can.rx_accepted": float(self.state.accepted),
            "can.rx_dropped": float(self._rx.dropped),
            "can.watchdog_trips": float(self.watchdog.trips),
        }
        for reason in REASONS:
            h[f"can.rx_rejected_{reason}"] = float(self.state.rejected[reason])
        return h

    @property
    def rx_pending(self) -> int:
        """Frames received by the RX thread and not yet polled."""
        return self._rx.queue.qsize()

    @property
    def received(self) -> int:
        """Command-path frames handled so far (accepted + rejected)."""
        return self.state.received
