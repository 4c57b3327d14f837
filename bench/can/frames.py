"""Status frames: clamp, then encode through the DBC (SPEC 10: cantools raises on overflow).

Schedule: a frame with cycle time P is due at the instants k*P of the bench's simulated time
(P in whole microseconds, so the grid never drifts); ``encode_status(signals, t_s, since_s)``
returns the frames with a grid instant in ``(since_s, t_s]`` (all periodic frames when
``since_s`` is None), one message per frame even when several instants were skipped.

Missing signals: a frame none of whose signals is in ``signals`` is not sent (a signal a run
does not have is absent); a missing signal inside a sent frame encodes as 0 clamped into its
range. Values are clamped into the DBC [min, max]; NaN encodes like missing, +-inf clamps.
Wrapping counters (``Field.wrap``, the health frames' event counts) encode their value modulo
2**length instead of saturating. Alive counters of the health frames are ``k mod 16`` of the
grid instant, so the function is pure: same inputs, same frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import can
from cantools.database.can import Database

from bench.can.dbc import FIELDS_BY_DBC_NAME, STATUS_FRAMES, load_dbc


@dataclass(frozen=True)
class _Slot:
    dbc_name: str
    key: str | None  # catalogue (or frame-local) name; None for the frame's alive counter
    minimum: float
    maximum: float
    modulus: int = 0  # wrapping counter: encode value mod this (0: clamp)


@dataclass(frozen=True)
class _Plan:
    message: object  # cantools Message
    period_us: int
    slots: tuple[_Slot, ...]


def clamp_value(value: float | None, lo: float, hi: float) -> float:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        value = 0.0
    return min(max(float(value), lo), hi)


_PLANS: dict[int, tuple[Database, tuple[_Plan, ...]]] = {}


def _plans(dbc: Database) -> tuple[_Plan, ...]:
    key = id(dbc)
    if key not in _PLANS or _PLANS[key][0] is not dbc:
        status_ids = {fr.frame_id for fr in STATUS_FRAMES}
        plans = []
        for msg in dbc.messages:
            if msg.frame_id not in status_ids or not msg.cycle_time:
                continue
            slots = []
            for s in msg.signals:
                f = FIELDS_BY_DBC_NAME.get(s.name)
                name = None if s.name.endswith("alive_counter") else (f.name if f else s.name)
                modulus = 2**s.length if f is not None and f.wrap else 0
                slots.append(_Slot(s.name, name, float(s.minimum), float(s.maximum), modulus))
            plans.append(_Plan(msg, int(msg.cycle_time) * 1000, tuple(slots)))
        _PLANS[key] = (dbc, tuple(plans))
    return _PLANS[key][1]


def encode_frame(plan: _Plan, signals: Mapping[str, float], alive: int) -> bytes | None:
    if not any(sl.key in signals for sl in plan.slots if sl.key):
        return None
    data = {}
    for sl in plan.slots:
        v = alive % 16 if sl.key is None else signals.get(sl.key)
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
