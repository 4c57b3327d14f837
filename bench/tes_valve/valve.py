"""The pneumatic sampling valve (thesis 6.2, 6.5) and the assembled TES sampling path.

The command is held for ``open_duration_s`` (0.5 s in Figs 6.2/6.3). The valve follows the
command after a dead time (``open_delay_s`` opening, ``close_delay_s`` closing, SPEC 16) and
then travels in ``stroke_s`` (linear; 0 = instant). Its position is a piecewise-linear function
of time, so the step mean of the position (what the bag integrates) is computed exactly.

Numerics: only the last two openings shape the position; they and the outputs live in the
actuator's state array, advanced by :func:`valve_step` / :func:`valve_command_open` (numba via
``bench._jit``; the bench's compiled step loop calls them too). ``ValveActuator.openings``
(every command, for the report) is kept in Python.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from bench._jit import njit
from bench.config import ConfigError
from bench.brake.libm import libm_pow

from bench.tes_valve.bag import Bag
from bench.tes_valve.params import TesParams, validate_tes
from bench.tes_valve.transport import ExhaustTransport, PortGas
from bench.tes_valve.trigger import ValveTrigger


# ---- state slots (ValveActuator._s) ----
S_COMMAND = 0
S_POSITION = 1
S_MEAN = 2  # mean position over the last step
S_N = 3  # commands so far
S_PREV_OPEN = 4  # the command before the last one: open_s, close_s
S_PREV_CLOSE = 5
S_LAST_OPEN = 6  # the last command
S_LAST_CLOSE = 7
N_STATE = 8

# ---- parameter slots (ValveActuator._k) ----
K_DURATION = 0
K_OPEN_DELAY = 1
K_CLOSE_DELAY = 2
K_STROKE = 3
N_PARAM = 4


@njit(cache=True, inline="always")
def _ramp_integral(t: float, a: float, s: float) -> float:
    """∫_{-inf}^{t} clip((u - a)/s, 0, 1) du (s = 0: a unit step at a)."""
    if t <= a:
        return 0.0
    if s <= 0.0:
        return t - a
    if t <= a + s:
        return libm_pow(t - a, 2.0) / (2.0 * s)
    return 0.5 * s + (t - a - s)


@njit(cache=True, inline="always")
def _ramp(t: float, a: float, s: float) -> float:
    if s <= 0.0:
        return 1.0 if t >= a else 0.0
    return min(max((t - a) / s, 0.0), 1.0)


@njit(cache=True, inline="always")
def _position(v: np.ndarray, k: np.ndarray, t: float) -> float:
    s = k[K_STROKE]
    pos = 0.0
    for j in (S_PREV_OPEN, S_LAST_OPEN):  # the last two commands, oldest first
        if (j == S_PREV_OPEN and v[S_N] >= 2.0) or (j == S_LAST_OPEN and v[S_N] >= 1.0):
            a, b = v[j] + k[K_OPEN_DELAY], v[j + 1] + k[K_CLOSE_DELAY]
            pos += _ramp(t, a, s) - _ramp(t, b, s)
    return min(max(pos, 0.0), 1.0)


@njit(cache=True, _nrt=False)
def valve_command_open(v: np.ndarray, k: np.ndarray, t_s: float) -> bool:
    """Start a command at ``t_s``; ignored (False) while the command is already on."""
    if v[S_N] >= 1.0 and t_s < v[S_LAST_CLOSE]:
        return False
    v[S_PREV_OPEN] = v[S_LAST_OPEN]
    v[S_PREV_CLOSE] = v[S_LAST_CLOSE]
    v[S_LAST_OPEN] = t_s
    v[S_LAST_CLOSE] = t_s + k[K_DURATION]
    v[S_N] += 1.0
    return True


@njit(cache=True, _nrt=False)
def valve_step(v: np.ndarray, k: np.ndarray, t_s: float, dt_s: float) -> None:
    """Advance to t_s + dt_s; the mean position is the exact mean over the step."""
    t1 = t_s + dt_s
    s = k[K_STROKE]
    area = 0.0
    for j in (S_PREV_OPEN, S_LAST_OPEN):
        if (j == S_PREV_OPEN and v[S_N] >= 2.0) or (j == S_LAST_OPEN and v[S_N] >= 1.0):
            a, b = v[j] + k[K_OPEN_DELAY], v[j + 1] + k[K_CLOSE_DELAY]
            area += _ramp_integral(t1, a, s) - _ramp_integral(t_s, a, s)
            area -= _ramp_integral(t1, b, s) - _ramp_integral(t_s, b, s)
    v[S_MEAN] = min(max(area / dt_s, 0.0), 1.0) if dt_s > 0 else _position(v, k, t1)
    v[S_POSITION] = _position(v, k, t1)
    v[S_COMMAND] = 1.0 if v[S_N] >= 1.0 and v[S_LAST_OPEN] <= t1 < v[S_LAST_CLOSE] else 0.0


class ValveActuator:
    """Command held for the open duration; position after the actuator delays and stroke."""

    def __init__(self, params: TesParams) -> None:
        self.p = params
        self._k = np.array([params.open_duration_s, params.open_delay_s, params.close_delay_s, params.stroke_s],
                           dtype=float)
        self._s = np.zeros(N_STATE)
        self.reset()

    def reset(self) -> None:
        self.openings: list[dict[str, float]] = []  # command times {open_s, close_s}
        self._s[:] = 0.0

    @property
    def command(self) -> float:
        return float(self._s[S_COMMAND])

    @property
    def position(self) -> float:
        return float(self._s[S_POSITION])

    @property
    def mean_position(self) -> float:
        """Mean position over the last step."""
        return float(self._s[S_MEAN])

    @property
    def open_duration_s(self) -> float:
        return float(self._k[K_DURATION])

    def set_open_duration(self, duration_s: float) -> None:
        """How long each later command holds the valve open (a command already on keeps its end)."""
        d = float(duration_s)
        if not 0.0 < d <= 60.0:
            raise ConfigError(f"valve open duration {duration_s!r} s is not allowed; use 0 < duration <= 60 s")
        self._k[K_DURATION] = d

    def opened(self) -> None:
        """Record the command :func:`valve_command_open` just started."""
        self.openings.append({"open_s": float(self._s[S_LAST_OPEN]), "close_s": float(self._s[S_LAST_CLOSE])})

    def command_open(self, t_s: float) -> bool:
        """Start a command at ``t_s``; ignored (False) while the command is already on."""
        if valve_command_open(self._s, self._k, float(t_s)):
            self.opened()
            return True
        return False

    def step(self, t_s: float, dt_s: float) -> None:
        """Advance to t_s + dt_s; ``mean_position`` is the exact mean over the step."""
        valve_step(self._s, self._k, float(t_s), float(dt_s))

    def outputs(self) -> dict[str, float]:
        s = self._s.tolist()
        return {"valve.command": s[S_COMMAND], "valve.position": s[S_POSITION]}


class TesSampler:
    """Port -> transport to the valve -> trigger on MAP -> valve -> bag, in one ``step``."""

    def __init__(
        self,
        params: TesParams,
        cycle_period_s: float | None = None,
        phase_of: Callable[[float], float] | None = None,
    ) -> None:
        validate_tes(params, cycle_period_s)
        self.p = params
        self.transport = ExhaustTransport(params.volume_to_valve_l)
        self.trigger = ValveTrigger(params, cycle_period_s)
        self.valve = ValveActuator(params)
        self.bag = Bag(params, phase_of)

    def reset(self, port_gas: PortGas, t_s: float = 0.0) -> None:
        self.transport.reset(port_gas, t_s)
        self.trigger.reset(t_s)
        self.valve.reset()
        self.bag.reset()

    def reset_bag(self) -> None:
        self.trigger.reset_bag()
        self.bag.reset()

    def manual_open(self) -> None:
        self.trigger.manual_open()

    def configure(self, edge: str | None = None, open_duration_s: float | None = None,
                  trigger_enabled: bool | None = None) -> None:
        """Change the trigger edge, the open duration and whether crossings open the valve
        while running (CAN ValveCommand); None leaves a setting as it is."""
        if edge is not None:
            self.trigger.set_edge(edge)
        if open_duration_s is not None:
            self.valve.set_open_duration(open_duration_s)
        if trigger_enabled is not None:
            self.trigger.set_enabled(trigger_enabled)

    def step(self, t_s: float, dt_s: float, map_kPa: float, port_gas: PortGas) -> PortGas:
        gas = self.transport.step(t_s, dt_s, port_gas)
        if self.trigger.step(t_s, dt_s, map_kPa):
            self.valve.command_open(t_s + dt_s)
        self.valve.step(t_s, dt_s)
        self.bag.step(t_s, dt_s, self.valve.mean_position, gas)
        return gas

    def outputs(self) -> dict[str, float]:
        out = self.transport.outputs()
        out.update(self.trigger.outputs())
        out.update(self.valve.outputs())
        out.update(self.bag.outputs())
        return out
