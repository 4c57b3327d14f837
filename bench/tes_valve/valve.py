"""The pneumatic sampling valve (thesis 6.2, 6.5) and the assembled TES sampling path.

The command is held for ``open_duration_s`` (0.5 s in Figs 6.2/6.3). The valve follows the
command after a dead time (``open_delay_s`` opening, ``close_delay_s`` closing, SPEC 16) and
then travels in ``stroke_s`` (linear; 0 = instant). Its position is a piecewise-linear function
of time, so the step mean of the position (what the bag integrates) is computed exactly.

Numerics: only the last two openings shape the position; they live in the actuator's named
state, advanced by :func:`valve_step`, the one step function: it takes the trigger's
``valve.trigger_fire`` and starts a command (event ``opened``: ``ValveActuator.openings``, every
command for the report, is kept in Python), then moves the valve. :class:`TesSampler` groups the
four TES parts (transport, trigger, valve, bag) for Python callers and the report.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from bench._jit import njit
from bench.component import Component, Input, OperatingPoint, record, zero
from bench.config import ConfigError
from bench.gas import PortGas
from bench.numerics.libm import libm_pow
from bench.settings import action
from bench.tes_valve.bag import Bag
from bench.tes_valve.params import TesParams, validate_tes
from bench.tes_valve.transport import ExhaustTransport
from bench.tes_valve.trigger import ValveTrigger

State = np.dtype([
    ("command", "f8"), ("position", "f8"),
    ("mean_position", "f8"),  # mean position over the last step (what the bag integrates)
    ("n", np.int64),  # commands so far
    ("prev_open_s", "f8"), ("prev_close_s", "f8"),  # the command before the last one
    ("last_open_s", "f8"), ("last_close_s", "f8"),  # the last command
    ("prev_stick_s", "f8"), ("last_stick_s", "f8"),  # a sticking valve's extra delay for each (fault)
    ("stick_s", "f8"),  # the sticking delay a command started now gets (fault.valve_delay_s)
])
Constants = np.dtype([("open_duration_s", "f8"), ("open_delay_s", "f8"), ("close_delay_s", "f8"), ("stroke_s", "f8")])
Outputs = np.dtype([("command", "f8"), ("position", "f8"), ("mean_position", "f8")])
OPENED = 1  # event: a command started in this step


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
def _position(v, k, t: float) -> float:
    s = k.stroke_s
    pos = 0.0
    if v.n >= 2:  # the last two commands, oldest first
        d = v.prev_stick_s
        pos += _ramp(t, v.prev_open_s + k.open_delay_s + d, s) - _ramp(t, v.prev_close_s + k.close_delay_s + d, s)
    if v.n >= 1:
        d = v.last_stick_s
        pos += _ramp(t, v.last_open_s + k.open_delay_s + d, s) - _ramp(t, v.last_close_s + k.close_delay_s + d, s)
    return min(max(pos, 0.0), 1.0)


@njit(cache=True, inline="always")
def valve_command_open(v, k, t_s: float) -> bool:
    """Start a command at ``t_s``; ignored (False) while the command is already on."""
    if v.n >= 1 and t_s < v.last_close_s:
        return False
    v.prev_open_s = v.last_open_s
    v.prev_close_s = v.last_close_s
    v.prev_stick_s = v.last_stick_s
    v.last_stick_s = v.stick_s  # a sticking valve opens and closes this much later (SPEC 18)
    v.last_open_s = t_s
    v.last_close_s = t_s + k.open_duration_s
    v.n += 1
    return True


@njit(cache=True, inline="always")
def _move(v, k, t_s: float, dt_s: float) -> None:
    """Advance to t_s + dt_s; the mean position is the exact mean over the step."""
    t1 = t_s + dt_s
    s = k.stroke_s
    area = 0.0
    if v.n >= 2:
        a, b = v.prev_open_s + k.open_delay_s + v.prev_stick_s, v.prev_close_s + k.close_delay_s + v.prev_stick_s
        area += _ramp_integral(t1, a, s) - _ramp_integral(t_s, a, s)
        area -= _ramp_integral(t1, b, s) - _ramp_integral(t_s, b, s)
    if v.n >= 1:
        a, b = v.last_open_s + k.open_delay_s + v.last_stick_s, v.last_close_s + k.close_delay_s + v.last_stick_s
        area += _ramp_integral(t1, a, s) - _ramp_integral(t_s, a, s)
        area -= _ramp_integral(t1, b, s) - _ramp_integral(t_s, b, s)
    v.mean_position = min(max(area / dt_s, 0.0), 1.0) if dt_s > 0 else _position(v, k, t1)
    v.position = _position(v, k, t1)
    v.command = 1.0 if v.n >= 1 and v.last_open_s <= t1 < v.last_close_s else 0.0


@njit(cache=True, _nrt=False)
def valve_step(t_s: float, dt_s: float, v, k, y, fire: float, stick_s: float) -> int:
    """A command starts at the end of the step when the trigger fired in it; then the valve moves.
    ``stick_s``: a sticking valve's extra delay (fault.valve_delay_s) for a command started now."""
    v.stick_s = stick_s
    ev = 0
    if fire != 0.0 and valve_command_open(v, k, t_s + dt_s):
        ev = OPENED
    _move(v, k, t_s, dt_s)
    y.command = v.command
    y.position = v.position
    y.mean_position = v.mean_position
    return ev


class ValveActuator(Component):
    """Command held for the open duration; position after the actuator delays and stroke."""

    State, Outputs = State, Outputs
    signals = {"command": "valve.command", "position": "valve.position", "mean_position": "valve.mean_position"}
    inputs = (Input("fire", "valve.trigger_fire"), Input("stick_s", "fault.valve_delay_s"))
    data = ("state", "constants", "y")
    events = ("opened",)
    step_function = staticmethod(valve_step)

    def __init__(self, params: TesParams) -> None:
        self.p = params
        self.constants = record(Constants, open_duration_s=params.open_duration_s, open_delay_s=params.open_delay_s,
                                close_delay_s=params.close_delay_s, stroke_s=params.stroke_s)
        self.state = record(State)
        self.y = record(Outputs)
        self.reset()

    @classmethod
    def build(cls, params, ctx) -> "ValveActuator":
        return cls(params.tes)

    def reset(self) -> None:
        self.openings: list[dict[str, float]] = []  # command times {open_s, close_s}
        zero(self.state)
        zero(self.y)

    def settle(self, point: OperatingPoint, inputs: dict) -> None:
        self.reset()

    @property
    def command(self) -> float:
        return float(self.state.command)

    @property
    def position(self) -> float:
        return float(self.state.position)

    @property
    def mean_position(self) -> float:
        """Mean position over the last step."""
        return float(self.state.mean_position)

    @property
    def open_duration_s(self) -> float:
        return float(self.constants.open_duration_s)

    # ---- live settings (CAN, XCP)
    @classmethod
    def extra_settings(cls) -> list:
        return [action("valve.close_at_s", "end the command that is on at this time (the safe state)", kind="action")]

    def set_setting(self, key: str, value, by: str = "") -> bool:
        if key == "tes.open_duration_s":
            self.set_open_duration(value)
        elif key == "valve.close_at_s":
            self.close(value)
        else:
            return False
        return True

    def get_setting(self, key: str):
        if key == "tes.open_duration_s":
            return self.open_duration_s
        raise KeyError(key)

    def set_open_duration(self, duration_s: float) -> None:
        """How long each later command holds the valve open (a command already on keeps its end)."""
        d = float(duration_s)
        if not 0.0 < d <= 60.0:
            raise ConfigError(f"valve open duration {duration_s!r} s is not allowed; use 0 < duration <= 60 s")
        self.constants.open_duration_s = d

    def on_event(self, mask: int, t_s: float, dt_s: float) -> None:
        if mask & OPENED:
            self.openings.append({"open_s": float(self.state.last_open_s), "close_s": float(self.state.last_close_s)})

    def command_open(self, t_s: float) -> bool:
        """Start a command at ``t_s``; ignored (False) while the command is already on."""
        if _py_open(self.state, self.constants, float(t_s)):
            self.on_event(OPENED, t_s, 0.0)
            return True
        return False

    def close(self, t_s: float) -> None:
        """End a command that is on at ``t_s`` now (the valve then closes after its delay)."""
        v = self.state
        if v.n >= 1 and v.last_open_s <= t_s < v.last_close_s:
            v.last_close_s = float(t_s)
            if self.openings:
                self.openings[-1]["close_s"] = float(t_s)

    def step(self, t_s: float, dt_s: float) -> None:
        """Advance to t_s + dt_s; ``mean_position`` is the exact mean over the step."""
        self.call_step(t_s, dt_s, 0.0, float(self.state.stick_s))

    def outputs(self) -> dict[str, float]:
        """The logged signals (command, position)."""
        return {"valve.command": float(self.y.command), "valve.position": float(self.y.position)}


def _py_open(v, k, t_s: float) -> bool:
    return bool(valve_command_open(v, k, t_s))


class TesSampler:
    """Port -> transport to the valve -> trigger on MAP -> valve -> bag: the four TES parts of a
    bench grouped (or made here for Python callers), with one ``step`` that runs them in order."""

    def __init__(
        self,
        params: TesParams,
        cycle_period_s: float | None = None,
        phase_of: Callable[[float], float] | None = None,
        *,
        parts: tuple[ExhaustTransport, ValveTrigger, ValveActuator, Bag] | None = None,
    ) -> None:
        validate_tes(params, cycle_period_s)
        self.p = params
        if parts is not None:
            self.transport, self.trigger, self.valve, self.bag = parts
        else:
            self.transport = ExhaustTransport(params.volume_to_valve_l)
            self.trigger = ValveTrigger(params, cycle_period_s)
            self.valve = ValveActuator(params)
            self.bag = Bag(params, phase_of)

    @classmethod
    def of(cls, parts) -> "TesSampler | None":
        """The TES parts among ``parts`` (a bench's: its transport, trigger, valve and bag, found
        by what they are) grouped; None when one of them is missing (a bench that samples nothing)."""
        kinds = (ExhaustTransport, ValveTrigger, ValveActuator, Bag)
        found = [next((p for p in parts if type(p) is k), None) for k in kinds]
        if any(p is None for p in found):
            return None
        trigger = found[1]
        return cls(trigger.p, trigger.given_period_s, parts=tuple(found))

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
        self.trigger.step(t_s, dt_s, map_kPa)
        self.valve.call_step(t_s, dt_s, float(self.trigger.y.fire), 0.0)
        self.bag.call_step(t_s, dt_s, self.valve.mean_position, self.transport.at_valve)
        return gas

    def outputs(self) -> dict[str, float]:
        out = self.transport.outputs()
        out.update(self.trigger.outputs())
        out.update(self.valve.outputs())
        out.update(self.bag.outputs())
        return out
