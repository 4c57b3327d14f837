"""Status frames: clamp, then encode through the DBC (SPEC 10: cantools raises on overflow).

Schedule: a frame with cycle time P is due at the instants k*P of the bench's simulated time
(P in whole microseconds, so the grid never drifts); ``encode_status(signals, t_s, since_s)``
returns the frames with a grid instant in ``(since_s, t_s]`` (all periodic frames when
``since_s`` is None), one message per frame even when several instants were skipped.

Missing signals: a frame none of whose signals is in ``signals`` is not sent (a signal a run
does not have is absent), nor a frame whose ``Frame.requires`` signal is absent (the Diesel's
``bench_diesel_exhaust`` in an SI run, which has only its port temperature). A value signal (see :mod:`bench.can.dbc`) that is NaN or missing in a
sent frame encodes as *not available* (all bits set, J1939; ``engine.lambda`` of a stalled
engine is NaN, not 0); flags, enumerations and counters have no such value and encode a NaN or a
missing value as 0 (the bench always has them). Values are clamped into the DBC [min, max]
(+-inf too), so a number never encodes as not available. Wrapping counters (``Field.wrap``, the
health frames' event counts) encode their value modulo 2**length instead of saturating. Alive
counters of the health frames are ``k mod 16`` of the grid instant, so the function is pure:
same inputs, same frames.

:func:`decode_status` is the receiving side the bench's tools use (``bench can monitor``,
``examples/tes_client.py``): cantools' decode, with not available as NaN.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, Mapping

import can
from cantools.database.can import Database

from bench.can.dbc import FIELDS_BY_DBC_NAME, NOT_AVAILABLE, STATUS_FRAMES, load_dbc


@dataclass(frozen=True)
class _Slot:
    dbc_name: str
    key: str | None  # catalogue (or frame-local) name; None for the frame's alive counter
    minimum: float
    maximum: float
    modulus: int = 0  # wrapping counter: encode value mod this (0: clamp)
    not_available: bool = False  # a value signal: NaN / missing encode as all bits set


@dataclass(frozen=True)
class _Plan:
    message: object  # cantools Message
    period_us: int
    slots: tuple[_Slot, ...]
    requires: str | None = None  # sent only when this signal is present (Frame.requires)


def clamp_value(value: float | None, lo: float, hi: float) -> float:
    """``value`` clamped into [lo, hi]; None and NaN as 0 (flags, enumerations, counters: a value
    signal encodes them as not available instead, see :func:`encode_frame`)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        value = 0.0
    return min(max(float(value), lo), hi)


def _has_na(sig: Any) -> bool:
    ch = sig.choices
    return bool(ch) and len(ch) == 1 and str(next(iter(ch.values()))) == NOT_AVAILABLE


_PLANS: dict[int, tuple[Database, tuple[_Plan, ...]]] = {}


def _plans(dbc: Database) -> tuple[_Plan, ...]:
    key = id(dbc)
    if key not in _PLANS or _PLANS[key][0] is not dbc:
        by_id = {fr.frame_id: fr for fr in STATUS_FRAMES}
        plans = []
        for msg in dbc.messages:
            if msg.frame_id not in by_id or not msg.cycle_time:
                continue
            slots = []
            for s in msg.signals:
                f = FIELDS_BY_DBC_NAME.get(s.name)
                name = None if s.name.endswith("alive_counter") else (f.name if f else s.name)
                modulus = 2**s.length if f is not None and f.wrap else 0
                slots.append(_Slot(s.name, name, float(s.minimum), float(s.maximum), modulus, _has_na(s)))
            plans.append(_Plan(msg, int(msg.cycle_time) * 1000, tuple(slots), by_id[msg.frame_id].requires))
        _PLANS[key] = (dbc, tuple(plans))
    return _PLANS[key][1]


def encode_frame(plan: _Plan, signals: Mapping[str, float], alive: int) -> bytes | None:
    if plan.requires is not None and plan.requires not in signals:
        return None
    if not any(sl.key in signals for sl in plan.slots if sl.key):
        return None
    data = {}
    for sl in plan.slots:
        v = alive % 16 if sl.key is None else signals.get(sl.key)
        if sl.not_available and (v is None or v != v):  # (v != v: NaN)
            data[sl.dbc_name] = NOT_AVAILABLE  # the value-table entry: all bits set
            continue
        if sl.modulus and v is not None and math.isfinite(v) and v >= 0:
            v = float(int(v) % sl.modulus)
        data[sl.dbc_name] = clamp_value(v, sl.minimum, sl.maximum)
    return plan.message.encode(data, scaling=True, padding=False, strict=True)  # type: ignore[attr-defined]


def encode_status(
    signals: Mapping[str, float], t_s: float, since_s: float | None = None, dbc: Database | None = None
) -> list[can.Message]:
    """The status frames due in ``(since_s, t_s]`` (all when ``since_s`` is None), clamped and
    encoded; ``timestamp`` is ``t_s``. Pure: no clock, no I/O."""
    dbc = dbc or load_dbc()
    t_us = round(t_s * 1e6)
    a_us = None if since_s is None else round(since_s * 1e6)
    out = []
    for plan in _plans(dbc):
        k = t_us // plan.period_us
        if a_us is not None and k <= a_us // plan.period_us:
            continue
        data = encode_frame(plan, signals, k)
        if data is not None:
            out.append(can.Message(timestamp=t_s, arbitration_id=plan.message.frame_id,  # type: ignore[attr-defined]
                                   is_extended_id=False, data=data, dlc=8))
    return out


@functools.lru_cache(maxsize=256)
def _na_names(message: Any) -> tuple[str, ...]:
    return tuple(s.name for s in message.signals if _has_na(s))


def decode_status(msg: can.Message, dbc: Database | None = None, decode_choices: bool = True) -> dict[str, Any]:
    """A frame of the DBC decoded by cantools, with a value signal's *not available* (all bits
    set) as NaN instead of its value-table text. ``decode_choices``: flags and enumerations as
    their value-table text (cantools' ``NamedSignalValue``), else as numbers. KeyError for an id
    the DBC does not have; cantools' DecodeError for a frame too short for its signals."""
    dbc = dbc or load_dbc()
    m = dbc.get_message_by_frame_id(msg.arbitration_id)
    out = m.decode(bytes(msg.data), decode_choices=True)
    for name in _na_names(m):
        if not isinstance(out[name], (int, float)):  # the value-table entry, not a number
            out[name] = math.nan
    if not decode_choices:
        out = {k: (v.value if hasattr(v, "value") else v) for k, v in out.items()}
    return out
