"""AK telegrams: framing, parsing and the answer format (no sockets, no bench).

The AK protocol (Arbeitskreis of the German automotive industry for test-bench automation) is
ASCII over RS-232 or TCP. A request is ``STX, don't-care byte, four-letter function code, blank,
channel Kn, [blank, data ...], ETX``; the answer echoes the function code and carries an error
status digit: ``STX, don't-care, CODE, blank, status 0..9, [blank, data ...], ETX``. A function
code that is unknown or malformed, or a request shorter than 10 bytes, is answered with the code
``????`` (as the analyser manuals of CAI, Servomex and Testo describe it). Groups by the first
letter: ``S`` control, ``A`` read, ``E`` write.

:class:`Deframer` turns a byte stream into telegrams: bytes outside ``STX..ETX`` are garbage
(counted, dropped), a new STX starts a new telegram (the unfinished one is dropped as garbage), a
telegram longer than ``MAX_TELEGRAM`` bytes is dropped whole (counted as ``overlong``) so the
buffer is bounded.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

STX, ETX = 0x02, 0x03
MAX_TELEGRAM = 256  # bytes between STX and ETX; a longer one is dropped (the buffer stays bounded)
UNKNOWN = "????"  # the echo of an unknown or malformed function code
_CODE = re.compile(r"[A-Z]{4}")
_CHANNEL = re.compile(r"K(\d{1,2})")


@dataclass(frozen=True)
class Request:
    """One parsed request: ``code`` (four letters, or ``????`` when unknown/malformed), the
    channel number (None: missing or malformed) and the data words."""

    code: str
    channel: int | None
    data: tuple[str, ...]
    raw: bytes


def parse(body: bytes) -> Request:
    """The bytes between STX and ETX -> a Request; never raises."""
    text = body.decode("ascii", errors="replace")
    code = text[1:5] if len(text) >= 5 else ""
    if len(body) < 8 or not _CODE.fullmatch(code) or text[5:6] != " ":
        return Request(UNKNOWN, None, (), body)
    words = text[6:].split()
    m = _CHANNEL.fullmatch(words[0]) if words else None
    return Request(code, int(m.group(1)) if m else None, tuple(words[1:]), body)


def answer(code: str, status: int, *data: str) -> bytes:
    """An answer telegram: STX, blank (don't care), code, blank, status digit, [blank data], ETX."""
    words = " ".join(str(d) for d in data)
    text = f" {code} {max(0, min(9, int(status)))}" + (f" {words}" if words else "")
    return bytes((STX,)) + text.encode("ascii", errors="replace") + bytes((ETX,))


def request(code: str, channel: int = 0, *data: str) -> bytes:
    """A request telegram (the client side, for tests and scripts)."""
    words = " ".join(str(d) for d in data)
    return bytes((STX,)) + f" {code} K{channel}".encode("ascii") + (f" {words}".encode("ascii") if words else b"") \
        + bytes((ETX,))


class Deframer:
    """Bytes in, complete telegram bodies out (module docstring); counts what it drops."""

    def __init__(self, max_len: int = MAX_TELEGRAM) -> None:
        self.max_len = max_len
        self._buf = bytearray()
        self._in = False  # inside STX..ETX
        self._skip = False  # inside an overlong telegram: drop up to its ETX
        self.garbage_bytes = 0
        self.overlong = 0

    def feed(self, data: bytes) -> list[bytes]:
        out: list[bytes] = []
        for b in data:
            if b == STX:
                if self._in and not self._skip:
                    self.garbage_bytes += 1 + len(self._buf)  # an unfinished telegram and its STX
                self._buf.clear()
                self._in, self._skip = True, False
            elif not self._in:
                self.garbage_bytes += 1
            elif b == ETX:
                if not self._skip:
                    out.append(bytes(self._buf))
                self._buf.clear()
                self._in = self._skip = False
            elif not self._skip:
                if len(self._buf) >= self.max_len:
                    self.overlong += 1
                    self._buf.clear()
                    self._skip = True
                else:
                    self._buf.append(b)
        return out
