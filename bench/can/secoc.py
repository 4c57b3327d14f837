"""Authenticated CAN commands (``--can-key FILE``): an AUTOSAR SecOC-style secured frame.

The command frames' CRC and alive counter (bench.can.commands, AUTOSAR E2E) protect against
corruption, not against a sender: any process on the bus can compute them. With a key, the
bench accepts a command only as a *secured frame* (AUTOSAR SecOC's secured I-PDU: the
authentic PDU, a freshness value, a truncated MAC) that only a holder of the key can make:

    bytes 0..7    the command frame's 8 data bytes as the DBC defines them (CRC, alive counter, ...)
    bytes 8..11   freshness value: a 32-bit big-endian count of milliseconds of the sender's
                  wall clock (``time.time()``, modulo 2**32), strictly increasing per identifier
    bytes 12..19  authenticator: HMAC-SHA256(key, id (2 bytes, big-endian) | bytes 0..11)[:8]

sent as a 20-byte CAN FD frame on the command's identifier (the bus must carry CAN FD:
udp_multicast and virtual do; socketcan with ``,fd=True`` on an FD interface). The bench
(:class:`SecOcReceiver`) accepts a frame when its length is 20, its MAC is right (compared in
constant time), its freshness value is later than the last accepted one of that identifier and
within ``window_s`` (default 2 s) of the bench's own wall clock -- so a recorded frame cannot
be replayed, in this run or another; then the 8 authentic bytes go on to the E2E checks as an
ordinary command frame. Anything else is counted by reason (``stats()``) and ignored. Sender
and bench need clocks that agree within the window (one host, or NTP on a test-cell network).

Key file: 16..64 bytes, as hex text (``openssl rand -hex 32 > bench.key``) or raw bytes, which
only its owner may read (``chmod 600``): a key other local users can read authenticates nobody.

:class:`SecOcSender` is the client's side (scripts, tests, ``benchmarks/flood.py``).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import stat
import struct
import time
from collections import Counter
from pathlib import Path
from typing import Callable

import can

from bench.config import ConfigError

AUTHENTIC_BYTES = 8
FRESHNESS_BYTES = 4
MAC_BYTES = 8
SECURED_BYTES = AUTHENTIC_BYTES + FRESHNESS_BYTES + MAC_BYTES  # 20: a CAN FD length
KEY_BYTES = (16, 64)
WINDOW_S = 2.0
_MOD = 1 << 32


def load_key(path: Path | str) -> bytes:
    """The key in ``path`` (hex text or raw bytes, 16..64 bytes, readable by its owner only);
    ConfigError naming what is wrong."""
    p = Path(path)
    try:
        st = p.stat()
        data = p.read_bytes()
    except OSError as e:
        raise ConfigError(f"--can-key {path}: cannot read the key file ({e.strerror or e})") from None
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(f"--can-key {path}: not a regular file")
    if os.name == "posix" and st.st_mode & 0o077:
        raise ConfigError(f"--can-key {path}: other users can read or write it (mode {stat.S_IMODE(st.st_mode):o}); "
                          f"a shared key authenticates nobody: chmod 600 {path}")
    text = data.strip()
    try:
        key = bytes.fromhex(text.decode("ascii")) if text else b""
    except (UnicodeDecodeError, ValueError):
        key = data  # raw bytes
    lo, hi = KEY_BYTES
    if not lo <= len(key) <= hi:
        raise ConfigError(f"--can-key {path}: the key has {len(key)} bytes; use {lo}..{hi} bytes, as hex text "
                          "(e.g. openssl rand -hex 32) or raw bytes")
    return key


def _mac(key: bytes, frame_id: int, head: bytes) -> bytes:
    return hmac.new(key, struct.pack(">H", frame_id & 0xFFFF) + head, hashlib.sha256).digest()[:MAC_BYTES]


def _now_ms(clock: Callable[[], float]) -> int:
    return int(clock() * 1000) % _MOD


class SecOcSender:
    """Makes secured frames of command frames (the client's side)."""

    def __init__(self, key: bytes, clock: Callable[[], float] = time.time) -> None:
        self.key, self.clock = bytes(key), clock
        self._last: dict[int, int] = {}

    def secure(self, msg: can.Message, freshness: int | None = None) -> can.Message:
        """The secured 20-byte CAN FD frame of an 8-byte command frame ``msg``."""
        data = bytes(msg.data)
        if len(data) != AUTHENTIC_BYTES:
            raise ValueError(f"a command frame has {AUTHENTIC_BYTES} data bytes, this one {len(data)}")
        if freshness is None:
            freshness = _now_ms(self.clock)
            last = self._last.get(msg.arbitration_id)
            if last is not None and not 0 < (freshness - last) % _MOD < _MOD // 2:
                freshness = (last + 1) % _MOD  # two frames in one millisecond: still strictly increasing
        self._last[msg.arbitration_id] = freshness
        head = data + struct.pack(">I", freshness % _MOD)
        return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, is_fd=True,
                           data=head + _mac(self.key, msg.arbitration_id, head), timestamp=msg.timestamp)


class SecOcReceiver:
    """Checks secured frames (the bench's side; module docstring)."""

    def __init__(self, key: bytes, window_s: float = WINDOW_S, clock: Callable[[], float] = time.time) -> None:
        self.key, self.clock = bytes(key), clock
        self.window_ms = int(window_s * 1000)
        self._last: dict[int, int] = {}
        self.accepted = 0
        self.rejected: Counter[str] = Counter()
        self.last_failure = ""

    def _fail(self, reason: str) -> None:
        self.rejected[reason] += 1
        self.last_failure = reason

    def verify(self, msg: can.Message) -> can.Message | None:
        """The authentic 8-byte command frame of a valid secured frame, None otherwise (counted)."""
        data = bytes(msg.data)
        if len(data) != SECURED_BYTES:
            self._fail("not_secured")  # (a plain 8-byte command frame, or another length)
            return None
        head, mac = data[:AUTHENTIC_BYTES + FRESHNESS_BYTES], data[AUTHENTIC_BYTES + FRESHNESS_BYTES:]
        if not hmac.compare_digest(mac, _mac(self.key, msg.arbitration_id, head)):
            self._fail("bad_mac")
            return None
        fv = struct.unpack_from(">I", head, AUTHENTIC_BYTES)[0]
        off = (fv - _now_ms(self.clock)) % _MOD
        if min(off, _MOD - off) > self.window_ms:
            self._fail("outside_window")
            return None
        last = self._last.get(msg.arbitration_id)
        if last is not None and not 0 < (fv - last) % _MOD < _MOD // 2:
            self._fail("replayed")
            return None
        self._last[msg.arbitration_id] = fv
        self.accepted += 1
        return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                           data=data[:AUTHENTIC_BYTES], dlc=AUTHENTIC_BYTES, timestamp=msg.timestamp, is_rx=msg.is_rx)

    def stats(self) -> dict:
        return {"accepted": self.accepted, "rejected": dict(self.rejected), "window_s": self.window_ms / 1000,
                "mac_bytes": MAC_BYTES}
