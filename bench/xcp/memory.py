"""The slave's address space: where each catalogue signal and each calibratable parameter lives.

Addresses depend only on the build (the signal catalogue and the characteristic list of
``bench.xcp.calibration``), not on the run: the A2L that ``bench xcp a2l`` writes for a build
matches every bench of that build with the same experiment kind.

* ``MEASUREMENT_BASE``: one float64 (8 bytes, Intel) per non-bundle catalogue signal, in catalogue
  order (``bench.signals.SIGNALS``); read-only. The values are those after the last completed
  physics step; a signal this bench does not have reads NaN.
* ``MEASUREMENT32_BASE``: the same values as FLOAT32_IEEE (4 bytes each, same order), for
  transports whose packets cannot carry a float64 in one ODT entry (XCP on CAN: 7 data bytes);
  ``bench xcp a2l --float32`` describes the measurements there.
* ``CALIBRATION_BASE``: segment 0, one 8-byte slot per characteristic (FLOAT64_IEEE, or UBYTE in
  the slot's first byte for a switch), two pages: 0 the working page (RAM, writable), 1 the
  reference page (the run's start values, read-only).
* ``INFO_BASE``: read-only text the slave points the MTA at (GET_ID: also the A2L itself, type 4;
  event channel names);
  ``EPK_ADDRESS``: the build's EPK text, which the A2L's EPK names (a tool checks the two agree).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from bench import signals as catalogue
from bench._jit import KEY
from bench.version import __version__

MEASUREMENT_BASE = 0x0001_0000
MEASUREMENT32_BASE = 0x0004_0000
CALIBRATION_BASE = 0x0008_0000
EPK_ADDRESS = 0x000E_0000  # the build's EPK text (the A2L's EPK / ADDR_EPK)
INFO_BASE = 0x0010_0000  # up to 1 MiB of text (the A2L itself for GET_ID type 4)
INFO_SIZE = 0x0010_0000
SLOT = 8


def epk() -> str:
    """The build identification the A2L and the slave share: version and compiled-sources key."""
    return f"bench {__version__} {KEY}"


def measurement_names() -> tuple[str, ...]:
    """The measured signals in address order (every catalogue signal that is a number)."""
    return tuple(s.name for s in catalogue.SIGNALS if not s.bundle)


def measurement_address(name: str, names: tuple[str, ...] | None = None, *, float32: bool = False) -> int:
    """Where a signal's float64 value (or, ``float32``, its FLOAT32_IEEE copy) is."""
    i = (names or measurement_names()).index(name)
    return MEASUREMENT32_BASE + 4 * i if float32 else MEASUREMENT_BASE + SLOT * i


@dataclass(frozen=True)
class Region:
    start: int
    size: int

    def holds(self, address: int, n: int) -> bool:
        return self.start <= address and address + n <= self.start + self.size


def pack_value(kind: str, v: float) -> bytes:
    if kind == "u1":
        return bytes([int(v)]) + bytes(SLOT - 1)
    return struct.pack("<d", float(v))


def unpack_value(kind: str, b: bytes) -> float:
    if kind == "u1":
        return float(b[0])
    return struct.unpack("<d", bytes(b[:SLOT]))[0]


class MeasurementImage:
    """The measured values after the last completed step, as the bytes UPLOAD and DAQ read: the
    float64 values at MEASUREMENT_BASE and their float32 copies at MEASUREMENT32_BASE, one buffer
    (``bytes``; ``offset(address, n)`` is where an address range lies in it)."""

    def __init__(self, bench) -> None:
        self.names = measurement_names()
        n = len(self.names)
        self.bytes = np.zeros(12 * n, dtype=np.uint8)
        self.values = self.bytes[:8 * n].view(np.float64)
        self.values32 = self.bytes[8 * n:].view(np.float32)
        self.values[:] = np.nan
        bus = list(bench._bus_names)
        pairs = [(i, bus.index(name)) for i, name in enumerate(self.names) if name in bus]
        self._img_idx = np.array([p[0] for p in pairs], dtype=np.intp)
        self._bus_idx = np.array([p[1] for p in pairs], dtype=np.intp)
        self._bus = bench._bus
        self._jitter = self.names.index("loop.jitter_us") if "loop.jitter_us" in self.names else -1
        self._overruns = self.names.index("loop.overruns") if "loop.overruns" in self.names else -1
        self.region = Region(MEASUREMENT_BASE, SLOT * n)
        self.region32 = Region(MEASUREMENT32_BASE, 4 * n)
        self.update()

    def update(self, values=None) -> None:
        """Copy the bus (and the loop's own signals from ``values``) into the image."""
        v = self.values
        v[self._img_idx] = self._bus[self._bus_idx]
        if values is not None:
            if self._jitter >= 0:
                v[self._jitter] = values.get("loop.jitter_us", np.nan)
            if self._overruns >= 0:
                v[self._overruns] = values.get("loop.overruns", np.nan)
        self.values32[:] = v

    def offset(self, address: int, n: int) -> int | None:
        if self.region.holds(address, n):
            return address - MEASUREMENT_BASE
        if self.region32.holds(address, n):
            return self.region.size + address - MEASUREMENT32_BASE
        return None

    def read(self, address: int, n: int) -> bytes:
        off = self.offset(address, n)
        return self.bytes[off:off + n].tobytes()
