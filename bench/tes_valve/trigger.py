"""Valve trigger at the mean manifold pressure (thesis 6.5 "Valve control", SPEC 6).

The logger program learned the maximum and minimum inlet pressure over the load cycle and
opened the valve when the pressure crossed the mean, (max + min) / 2, on rising and/or falling
torque. Here max and min are windowed over the last ``learn_cycles`` load cycles (so they keep
tracking a drifting loop). The period is given, or detected from successive rising crossings of
the running mid level while learning.

A crossing fires at the step where the pressure passes the level, but only once the edge has
been re-armed by a swing beyond the hysteresis band on the other side (level - h before a rising
crossing, level + h before a falling one), and not within ``holdoff_s`` of the last opening: one
crossing gives exactly one opening, however noisy the pressure.

Numerics: the named state (period detector, level, arming, openings) and the two sliding-window
extremes (``bench.numerics.ring.window_push``) are advanced by :func:`trigger_step`, the one step
function; its output ``valve.trigger_fire`` (1 in the step that opens) is what the valve reads.
A firing is an event (``fired``: ``fire_times_s`` is kept in Python, openings are rare), so is a
full window queue (``full``: it grows before the next step).
"""

from __future__ import annotations

import math
from enum import IntEnum

import numpy as np

from bench._jit import njit
from bench.component import Component, Input, OperatingPoint, record
from bench.settings import action
from bench.numerics.ring import new_ring, ring_full, ring_grown, window_push
from bench.tes_valve.params import EDGES, TesParams, check_edge, validate_tes


class Edge(IntEnum):
    RISING = 0
    FALLING = 1
    BOTH = 2


RISING, FALLING = int(Edge.RISING), int(Edge.FALLING)
assert tuple(e.name.lower() for e in Edge) == EDGES

State = np.dtype([
    ("period_s", "f8"),  # NaN: not known yet
    ("learn_from_s", "f8"),  # learning starts here; NaN: not yet
    ("n_cross", np.int64),  # rising crossings seen by the period detector
    ("cross_last_s", "f8"), ("cross_prev_s", "f8"),
    ("detect", np.int64),  # period detector: -1 unset, 0 low, 1 high
    ("level_kPa", "f8"), ("max_kPa", "f8"), ("min_kPa", "f8"),
    ("armed", np.int64), ("arm_rise", np.int64), ("arm_fall", np.int64),
    ("last_fire_s", "f8"),
    ("manual", np.int64),  # 1: open at the next step (CAN)
    ("openings", np.int64),  # into the current bag
])
Constants = np.dtype([
    ("given_period_s", "f8"),  # NaN: detect it
    ("learn_cycles", "f8"), ("hysteresis_kPa", "f8"),
    ("edge", np.int64),  # Edge
    ("openings_per_bag", np.int64), ("holdoff_s", "f8"),
    ("enabled", np.int64),  # 1: crossings open the valve; 0: only manual opens (the level is still learned)
])
Outputs = np.dtype([("level_kPa", "f8"), ("armed", "f8"), ("openings", "f8"), ("fire", "f8")])
FIRED, FULL = 1, 2  # events


@njit(cache=True, inline="always")
def _detect_period(s, k, t_s: float, p_kPa: float) -> None:
    # Schmitt detector on the all-time mid level: successive rising passes are one cycle apart
    h = max(k.hysteresis_kPa, 1e-9)
    if s.max_kPa - s.min_kPa <= 2 * h:
        return
    mid = 0.5 * (s.max_kPa + s.min_kPa)
    if s.detect < 0:
        s.detect = 1 if p_kPa > mid else 0
    elif s.detect == 0 and p_kPa > mid + h:
        s.detect = 1
        s.cross_prev_s = s.cross_last_s
        s.cross_last_s = t_s
        s.n_cross += 1
        if s.n_cross >= 2:
            s.period_s = s.cross_last_s - s.cross_prev_s
            if math.isnan(s.learn_from_s):
                s.learn_from_s = s.cross_prev_s
    elif s.detect == 1 and p_kPa < mid - h:
        s.detect = 0


@njit(cache=True, _nrt=False)
def trigger_step(t_s: float, dt_s: float, s, k, qmax: np.ndarray, qmax_hdr, qmin: np.ndarray, qmin_hdr, y,
                 map_kPa: float) -> int:
    """Advance one step (t_s at its start, ``map_kPa`` at its end); ``y.fire`` = 1 when the valve
    is to open now. The queues must have room for one row."""
    t = t_s + dt_s
    period = s.period_s
    window_s = k.learn_cycles * period if (not math.isnan(period) and period != 0.0) else math.inf
    s.max_kPa = window_push(qmax, qmax_hdr, 1.0, t, map_kPa, window_s)
    s.min_kPa = window_push(qmin, qmin_hdr, -1.0, t, map_kPa, window_s)
    if math.isnan(k.given_period_s):
        _detect_period(s, k, t, map_kPa)
    level = 0.5 * (s.max_kPa + s.min_kPa)
    h = k.hysteresis_kPa
    learned = not math.isnan(s.learn_from_s) and t - s.learn_from_s >= window_s - 0.5 * dt_s
    armed = learned and s.max_kPa - s.min_kPa > 2 * h
    s.armed = 1 if armed else 0
    fire = False
    if armed:
        edge = k.edge
        crossed_up = s.arm_rise != 0 and map_kPa >= level
        crossed_down = s.arm_fall != 0 and map_kPa <= level
        if crossed_up:
            s.arm_rise = 0
        if crossed_down:
            s.arm_fall = 0
        if map_kPa < level - h:
            s.arm_rise = 1
        if map_kPa > level + h:
            s.arm_fall = 1
        fire = ((crossed_up and edge != FALLING) or (crossed_down and edge != RISING)) and k.enabled != 0
    s.level_kPa = level
    if s.manual != 0:
        s.manual = 0
        fire = True
    if fire and (s.openings >= k.openings_per_bag or t - s.last_fire_s < k.holdoff_s):
        fire = False
    if fire:
        s.last_fire_s = t
        s.openings += 1
    y.level_kPa = level
    y.armed = s.armed
    y.openings = s.openings
    y.fire = 1.0 if fire else 0.0
    ev = FIRED if fire else 0
    if ring_full(qmax, qmax_hdr) or ring_full(qmin, qmin_hdr):
        ev |= FULL
    return ev


def tes_cycle_period_s(params, ctx) -> float | None:
    """The TES load cycle: the signal generator's period (None without a frequency), checked
    against the TES settings (``validate_tes``)."""
    sg = ctx.part("signal_generator")
    period = sg.period_s if params.signal_generator.frequency_Hz > 0 else None
    validate_tes(params.tes, period)
    return period


class ValveTrigger(Component):
    """Decides when to open the valve from the manifold pressure."""

    State, Outputs = State, Outputs
    signals = {"level_kPa": "valve.trigger_level_kPa", "armed": "valve.trigger_armed", "openings": "valve.openings",
               "fire": "valve.trigger_fire"}
    inputs = (Input("map_kPa", "engine.map_kPa"),)
    data = ("state", "constants", "qmax", "qmax_hdr", "qmin", "qmin_hdr", "y")
    events = ("fired", "full")
    step_function = staticmethod(trigger_step)

    def __init__(self, params: TesParams, cycle_period_s: float | None = None) -> None:
        check_edge(params.edge)
        if cycle_period_s is not None and not cycle_period_s > 0:
            raise ValueError(f"cycle_period_s must be > 0 or None, got {cycle_period_s}")
        self.p = params
        self.given_period_s = cycle_period_s
        self.constants = record(
            Constants, given_period_s=math.nan if cycle_period_s is None else cycle_period_s,
            learn_cycles=params.learn_cycles, hysteresis_kPa=params.hysteresis_kPa, edge=EDGES.index(params.edge),
            openings_per_bag=params.openings_per_bag, holdoff_s=params.holdoff_s, enabled=1)
        self.state = record(State)
        self.qmax, self.qmax_hdr = new_ring(256)
        self.qmin, self.qmin_hdr = new_ring(256)
        self.y = record(Outputs)
        self.reset()

    @classmethod
    def build(cls, params, ctx) -> "ValveTrigger":
        return cls(params.tes, cycle_period_s=tes_cycle_period_s(params, ctx))

    def reset(self, t_s: float = 0.0) -> None:
        s = self.state
        self._t0_s = t_s
        self.qmax_hdr.first = self.qmax_hdr.count = 0
        self.qmin_hdr.first = self.qmin_hdr.count = 0
        s.period_s = math.nan if self.given_period_s is None else self.given_period_s
        s.learn_from_s = t_s if self.given_period_s else math.nan
        s.n_cross = 0
        s.cross_last_s = s.cross_prev_s = math.nan
        s.detect = -1
        s.level_kPa = 0.0
        s.max_kPa = s.min_kPa = math.nan
        s.armed = 0
        s.arm_rise = s.arm_fall = 0
        s.last_fire_s = -math.inf
        s.manual = 0
        s.openings = 0
        self.fire_times_s: list[float] = []
        y = self.y
        y.level_kPa, y.armed, y.openings, y.fire = 0.0, 0.0, 0.0, 0.0

    def settle(self, point: OperatingPoint, inputs: dict) -> None:
        self.reset(point.t_s)

    # the state as attributes (read-only)
    @property
    def period_s(self) -> float | None:
        v = float(self.state.period_s)
        return None if math.isnan(v) else v

    @property
    def level_kPa(self) -> float:
        return float(self.state.level_kPa)

    @property
    def max_kPa(self) -> float:
        return float(self.state.max_kPa)

    @property
    def min_kPa(self) -> float:
        return float(self.state.min_kPa)

    @property
    def armed(self) -> bool:
        return bool(self.state.armed)

    @property
    def openings(self) -> int:
        return int(self.state.openings)

    def reset_bag(self) -> None:
        """A new bag: the opening count starts again (the learned level is kept)."""
        self.state.openings = 0
        self.y.openings = 0.0

    @property
    def edge(self) -> str:
        return EDGES[int(self.constants.edge)]

    @property
    def enabled(self) -> bool:
        return bool(self.constants.enabled)

    def set_edge(self, edge: str) -> None:
        """Which crossing opens the valve from now on (e.g. a CAN ValveCommand)."""
        check_edge(edge, "valve command edge")
        self.constants.edge = EDGES.index(edge)

    def set_enabled(self, enabled: bool) -> None:
        """Off: crossings no longer open the valve; the level keeps being learned, manual opens still work."""
        self.constants.enabled = 1 if enabled else 0

    # ---- live settings (CAN, XCP)
    @classmethod
    def extra_settings(cls) -> list:
        return [action("trigger.enabled", "crossings open the valve (off: manual openings only)", kind="bool"),
                action("trigger.open_now", "open the valve at the next step")]

    def set_setting(self, key: str, value, by: str = "") -> bool:
        if key == "tes.edge":
            self.set_edge(value)
        elif key in ("tes.hysteresis_kPa", "tes.holdoff_s"):
            setattr(self.constants, key.removeprefix("tes."), float(value))
        elif key == "trigger.enabled":
            self.set_enabled(value)
        elif key == "trigger.open_now":
            if value:
                self.manual_open()
        elif key == "bag.reset":
            self.reset_bag()
        else:
            return False
        return True

    def get_setting(self, key: str):
        if key == "tes.edge":
            return self.edge
        if key in ("tes.hysteresis_kPa", "tes.holdoff_s"):
            return float(self.constants[key.removeprefix("tes.")])
        raise KeyError(key)

    def manual_open(self) -> None:
        """Open at the next step (CAN command); honoured also when not armed, within the N per bag."""
        self.state.manual = 1

    def on_event(self, mask: int, t_s: float, dt_s: float) -> None:
        if mask & FIRED:
            self.fire_times_s.append(float(self.state.last_fire_s))
        if mask & FULL:
            if ring_full(self.qmax, self.qmax_hdr):
                self.qmax = ring_grown(self.qmax, self.qmax_hdr)
            if ring_full(self.qmin, self.qmin_hdr):
                self.qmin = ring_grown(self.qmin, self.qmin_hdr)
            self.data_changed()

    def step(self, t_s: float, dt_s: float, map_kPa: float) -> bool:
        """Advance one step (t_s at its start, ``map_kPa`` at its end); True when the valve is to open now."""
        return bool(self.call_step(t_s, dt_s, map_kPa) & FIRED)

    def outputs(self) -> dict[str, float]:
        """The logged signals (level, armed, openings)."""
        v = self.values()
        return {k: v[k] for k in ("valve.trigger_level_kPa", "valve.trigger_armed", "valve.openings")}
