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
"""

from __future__ import annotations

from collections import deque

from bench.tes_valve.params import TesParams, check_edge


class _WindowExtreme:
    """Sliding-window maximum (sign=+1) or minimum (sign=-1) with a monotonic deque."""

    def __init__(self, sign: float) -> None:
        self.sign = sign
        self.q: deque[tuple[float, float]] = deque()

    def clear(self) -> None:
        self.q.clear()

    def push(self, t_s: float, v: float, window_s: float) -> float:
        q, s = self.q, self.sign
        while q and s * q[-1][1] <= s * v:
            q.pop()
        q.append((t_s, v))
        while q[0][0] < t_s - window_s:
            q.popleft()
        return q[0][1]


class ValveTrigger:
    """Decides when to open the valve from the manifold pressure."""

    def __init__(self, params: TesParams, cycle_period_s: float | None = None) -> None:
        check_edge(params.edge)
        if cycle_period_s is not None and not cycle_period_s > 0:
            raise ValueError(f"cycle_period_s must be > 0 or None, got {cycle_period_s}")
        self.p = params
        self.given_period_s = cycle_period_s
        self._max = _WindowExtreme(+1.0)
        self._min = _WindowExtreme(-1.0)
        self.reset()

    def reset(self, t_s: float = 0.0) -> None:
        self._t0_s = t_s
        self._max.clear()
        self._min.clear()
        self.period_s: float | None = self.given_period_s
        self._learn_from_s: float | None = t_s if self.given_period_s else None
        self._rising_crossings: list[float] = []
        self._detect_high: bool | None = None
        self.level_kPa = 0.0
        self.max_kPa = self.min_kPa = float("nan")
        self.armed = False
        self._arm_rise = self._arm_fall = False
        self._last_fire_s = -float("inf")
        self._manual = False
        self.openings = 0
        self.fire_times_s: list[float] = []

    def reset_bag(self) -> None:
        """A new bag: the opening count starts again (the learned level is kept)."""
        self.openings = 0

    def manual_open(self) -> None:
        """Open at the next step (CAN command); honoured also when not armed, within the N per bag."""
        self._manual = True

    def _detect_period(self, t_s: float, p_kPa: float) -> None:
        # Schmitt detector on the all-time mid level: successive rising passes are one cycle apart
        h = max(self.p.hysteresis_kPa, 1e-9)
        if self.max_kPa - self.min_kPa <= 2 * h:
            return
        mid = 0.5 * (self.max_kPa + self.min_kPa)
        if self._detect_high is None:
            self._detect_high = p_kPa > mid
        elif not self._detect_high and p_kPa > mid + h:
            self._detect_high = True
            self._rising_crossings.append(t_s)
            if len(self._rising_crossings) >= 2:
                self.period_s = self._rising_crossings[-1] - self._rising_crossings[-2]
                if self._learn_from_s is None:
                    self._learn_from_s = self._rising_crossings[-2]
        elif self._detect_high and p_kPa < mid - h:
            self._detect_high = False

    def step(self, t_s: float, dt_s: float, map_kPa: float) -> bool:
        """Advance one step (t_s at its start, ``map_kPa`` at its end); True when the valve is to open now."""
        t = t_s + dt_s
        window_s = self.p.learn_cycles * self.period_s if self.period_s else float("inf")
        self.max_kPa = self._max.push(t, map_kPa, window_s)
        self.min_kPa = self._min.push(t, map_kPa, window_s)
        if self.given_period_s is None:
            self._detect_period(t, map_kPa)
        level = 0.5 * (self.max_kPa + self.min_kPa)
        h = self.p.hysteresis_kPa
        learned = self._learn_from_s is not None and t - self._learn_from_s >= window_s - 0.5 * dt_s
        self.armed = learned and self.max_kPa - self.min_kPa > 2 * h
        fire = False
        if self.armed:
            edge = self.p.edge
            crossed_up = self._arm_rise and map_kPa >= level
            crossed_down = self._arm_fall and map_kPa <= level
            if crossed_up:
                self._arm_rise = False
            if crossed_down:
                self._arm_fall = False
            if map_kPa < level - h:
                self._arm_rise = True
            if map_kPa > level + h:
                self._arm_fall = True
            fire = (crossed_up and edge in ("rising", "both")) or (crossed_down and edge in ("falling", "both"))
        self.level_kPa = level
        if self._manual:
            self._manual = False
            fire = True
        if fire and (self.openings >= self.p.openings_per_bag or t - self._last_fire_s < self.p.holdoff_s):
            fire = False
        if fire:
            self._last_fire_s = t
            self.openings += 1
            self.fire_times_s.append(t)
        return fire

    def outputs(self) -> dict[str, float]:
        return {
            "valve.trigger_level_kPa": self.level_kPa,
            "valve.trigger_armed": 1.0 if self.armed else 0.0,
            "valve.openings": float(self.openings),
        }
