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

Numerics: the trigger's state is a float array (slots ``S_*``) and the two sliding-window
extremes are monotonic queues in ring buffers; :func:`trigger_step` (numba via ``bench._jit``;
the bench's compiled step loop calls it too) advances them. The queues grow when full
(:meth:`ValveTrigger.make_room`). ``fire_times_s`` is kept in Python (openings are rare).
"""

from __future__ import annotations

import math

import numpy as np

from bench._jit import njit
from bench.tes_valve.params import EDGES, TesParams, check_edge

# ---- state slots (ValveTrigger._s) ----
S_PERIOD = 0  # period_s; NaN: not known yet
S_LEARN_FROM = 1  # learning starts here; NaN: not yet
S_NCROSS = 2  # rising crossings seen by the period detector
S_CROSS_LAST = 3
S_CROSS_PREV = 4
S_DETECT = 5  # period detector state: -1 unset, 0 low, 1 high
S_LEVEL = 6
S_MAX = 7
S_MIN = 8
S_ARMED = 9
S_ARM_RISE = 10
S_ARM_FALL = 11
S_LAST_FIRE = 12
S_MANUAL = 13
S_OPENINGS = 14
N_STATE = 15

# ---- parameter slots (ValveTrigger._k) ----
K_GIVEN = 0  # the given period; NaN: detect it
K_LEARN_CYCLES = 1
K_HYST = 2
K_EDGE = 3  # index in EDGES: rising, falling, both
K_PER_BAG = 4
K_HOLDOFF = 5
K_ENABLED = 6  # 1: crossings open the valve; 0: only manual opens (the level is still learned)
N_PARAM = 7

# the monotonic queues: rows (t, value) in q[(m[0] + i) % len(q)], i < m[1]
M_FIRST = 0
M_COUNT = 1


@njit(cache=True, inline="always")
def window_push(q: np.ndarray, m: np.ndarray, sign: float, t_s: float, v: float, window_s: float) -> float:
    """Sliding-window maximum (sign=+1) or minimum (sign=-1) with a monotonic queue; the queue
    must have room for one row (``m[M_COUNT] < len(q)``)."""
    n = q.shape[0]
    while m[M_COUNT] > 0 and sign * q[(m[M_FIRST] + m[M_COUNT] - 1) % n, 1] <= sign * v:
        m[M_COUNT] -= 1
    i = (m[M_FIRST] + m[M_COUNT]) % n
    q[i, 0] = t_s
    q[i, 1] = v
    m[M_COUNT] += 1
    while q[m[M_FIRST], 0] < t_s - window_s:
        m[M_FIRST] = (m[M_FIRST] + 1) % n
        m[M_COUNT] -= 1
    return q[m[M_FIRST], 1]


@njit(cache=True, inline="always")
def _detect_period(s: np.ndarray, k: np.ndarray, t_s: float, p_kPa: float) -> None:
    # Schmitt detector on the all-time mid level: successive rising passes are one cycle apart
    h = max(k[K_HYST], 1e-9)
    if s[S_MAX] - s[S_MIN] <= 2 * h:
        return
    mid = 0.5 * (s[S_MAX] + s[S_MIN])
    if s[S_DETECT] < 0.0:
        s[S_DETECT] = 1.0 if p_kPa > mid else 0.0
    elif s[S_DETECT] == 0.0 and p_kPa > mid + h:
        s[S_DETECT] = 1.0
        s[S_CROSS_PREV] = s[S_CROSS_LAST]
        s[S_CROSS_LAST] = t_s
        s[S_NCROSS] += 1.0
        if s[S_NCROSS] >= 2.0:
            s[S_PERIOD] = s[S_CROSS_LAST] - s[S_CROSS_PREV]
            if math.isnan(s[S_LEARN_FROM]):
                s[S_LEARN_FROM] = s[S_CROSS_PREV]
    elif s[S_DETECT] == 1.0 and p_kPa < mid - h:
        s[S_DETECT] = 0.0


@njit(cache=True, _nrt=False)
def trigger_step(s: np.ndarray, k: np.ndarray, qmax: np.ndarray, mmax: np.ndarray, qmin: np.ndarray,
                 mmin: np.ndarray, t_s: float, dt_s: float, map_kPa: float) -> bool:
    """Advance one step (t_s at its start, ``map_kPa`` at its end); True when the valve is to open now."""
    t = t_s + dt_s
    period = s[S_PERIOD]
    window_s = k[K_LEARN_CYCLES] * period if (not math.isnan(period) and period != 0.0) else math.inf
    s[S_MAX] = window_push(qmax, mmax, 1.0, t, map_kPa, window_s)
    s[S_MIN] = window_push(qmin, mmin, -1.0, t, map_kPa, window_s)
    if math.isnan(k[K_GIVEN]):
        _detect_period(s, k, t, map_kPa)
    level = 0.5 * (s[S_MAX] + s[S_MIN])
    h = k[K_HYST]
    learned = not math.isnan(s[S_LEARN_FROM]) and t - s[S_LEARN_FROM] >= window_s - 0.5 * dt_s
    armed = learned and s[S_MAX] - s[S_MIN] > 2 * h
    s[S_ARMED] = 1.0 if armed else 0.0
    fire = False
    if armed:
        edge = k[K_EDGE]
        crossed_up = s[S_ARM_RISE] != 0.0 and map_kPa >= level
        crossed_down = s[S_ARM_FALL] != 0.0 and map_kPa <= level
        if crossed_up:
            s[S_ARM_RISE] = 0.0
        if crossed_down:
            s[S_ARM_FALL] = 0.0
        if map_kPa < level - h:
            s[S_ARM_RISE] = 1.0
        if map_kPa > level + h:
            s[S_ARM_FALL] = 1.0
        fire = ((crossed_up and edge != 1.0) or (crossed_down and edge != 0.0)) and k[K_ENABLED] != 0.0
    s[S_LEVEL] = level
    if s[S_MANUAL] != 0.0:
        s[S_MANUAL] = 0.0
        fire = True
    if fire and (s[S_OPENINGS] >= k[K_PER_BAG] or t - s[S_LAST_FIRE] < k[K_HOLDOFF]):
        fire = False
    if fire:
        s[S_LAST_FIRE] = t
        s[S_OPENINGS] += 1.0
    return fire


def _grown(q: np.ndarray, m: np.ndarray) -> np.ndarray:
    n = q.shape[0]
    idx = (m[M_FIRST] + np.arange(m[M_COUNT])) % n
    new = np.zeros((2 * n, 2))
    new[: m[M_COUNT]] = q[idx]
    m[M_FIRST] = 0
    return new


class ValveTrigger:
    """Decides when to open the valve from the manifold pressure."""

    def __init__(self, params: TesParams, cycle_period_s: float | None = None) -> None:
        check_edge(params.edge)
        if cycle_period_s is not None and not cycle_period_s > 0:
            raise ValueError(f"cycle_period_s must be > 0 or None, got {cycle_period_s}")
        self.p = params
        self.given_period_s = cycle_period_s
        k = self._k = np.zeros(N_PARAM)
        k[K_GIVEN] = math.nan if cycle_period_s is None else cycle_period_s
        k[K_LEARN_CYCLES] = params.learn_cycles
        k[K_HYST] = params.hysteresis_kPa
        k[K_EDGE] = EDGES.index(params.edge)
        k[K_PER_BAG] = params.openings_per_bag
        k[K_HOLDOFF] = params.holdoff_s
        k[K_ENABLED] = 1.0
        self._s = np.zeros(N_STATE)
        self._qmax, self._mmax = np.zeros((256, 2)), np.zeros(2, dtype=np.int64)
        self._qmin, self._mmin = np.zeros((256, 2)), np.zeros(2, dtype=np.int64)
        self.reset()

    def reset(self, t_s: float = 0.0) -> None:
        s = self._s
        self._t0_s = t_s
        self._mmax[:] = 0
        self._mmin[:] = 0
        s[S_PERIOD] = math.nan if self.given_period_s is None else self.given_period_s
        s[S_LEARN_FROM] = t_s if self.given_period_s else math.nan
        s[S_NCROSS] = 0.0
        s[S_CROSS_LAST] = s[S_CROSS_PREV] = math.nan
        s[S_DETECT] = -1.0
        s[S_LEVEL] = 0.0
        s[S_MAX] = s[S_MIN] = math.nan
        s[S_ARMED] = 0.0
        s[S_ARM_RISE] = s[S_ARM_FALL] = 0.0
        s[S_LAST_FIRE] = -math.inf
        s[S_MANUAL] = 0.0
        s[S_OPENINGS] = 0.0
        self.fire_times_s: list[float] = []

    # the state as attributes (read-only views of the arrays)
    @property
    def period_s(self) -> float | None:
        v = float(self._s[S_PERIOD])
        return None if math.isnan(v) else v

    @property
    def level_kPa(self) -> float:
        return float(self._s[S_LEVEL])

    @property
    def max_kPa(self) -> float:
        return float(self._s[S_MAX])

    @property
    def min_kPa(self) -> float:
        return float(self._s[S_MIN])

    @property
    def armed(self) -> bool:
        return bool(self._s[S_ARMED])

    @property
    def openings(self) -> int:
        return int(self._s[S_OPENINGS])

    def reset_bag(self) -> None:
        """A new bag: the opening count starts again (the learned level is kept)."""
        self._s[S_OPENINGS] = 0.0

    @property
    def edge(self) -> str:
        return EDGES[int(self._k[K_EDGE])]

    @property
    def enabled(self) -> bool:
        return bool(self._k[K_ENABLED])

    def set_edge(self, edge: str) -> None:
        """Which crossing opens the valve from now on (e.g. a CAN ValveCommand)."""
        check_edge(edge, "valve command edge")
        self._k[K_EDGE] = EDGES.index(edge)

    def set_enabled(self, enabled: bool) -> None:
        """Off: crossings no longer open the valve; the level keeps being learned, manual opens still work."""
        self._k[K_ENABLED] = 1.0 if enabled else 0.0

    def manual_open(self) -> None:
        """Open at the next step (CAN command); honoured also when not armed, within the N per bag."""
        self._s[S_MANUAL] = 1.0

    def make_room(self) -> None:
        """Ensure both window queues have room for one more row (doubles a full one)."""
        if self._mmax[M_COUNT] >= self._qmax.shape[0]:
            self._qmax = _grown(self._qmax, self._mmax)
        if self._mmin[M_COUNT] >= self._qmin.shape[0]:
            self._qmin = _grown(self._qmin, self._mmin)

    def has_room(self) -> bool:
        return self._mmax[M_COUNT] < self._qmax.shape[0] and self._mmin[M_COUNT] < self._qmin.shape[0]

    def fired(self) -> None:
        """Record an opening that :func:`trigger_step` decided (its time is the last fire time)."""
        self.fire_times_s.append(float(self._s[S_LAST_FIRE]))

    def step(self, t_s: float, dt_s: float, map_kPa: float) -> bool:
        """Advance one step (t_s at its start, ``map_kPa`` at its end); True when the valve is to open now."""
        self.make_room()
        fire = trigger_step(self._s, self._k, self._qmax, self._mmax, self._qmin, self._mmin, float(t_s),
                            float(dt_s), float(map_kPa))
        if fire:
            self.fired()
        return bool(fire)

    def outputs(self) -> dict[str, float]:
        s = self._s.tolist()
        return {
            "valve.trigger_level_kPa": s[S_LEVEL],
            "valve.trigger_armed": s[S_ARMED],
            "valve.openings": s[S_OPENINGS],
        }
