"""The pneumatic sampling valve (thesis 6.2, 6.5) and the assembled TES sampling path.

The command is held for ``open_duration_s`` (0.5 s in Figs 6.2/6.3). The valve follows the
command after a dead time (``open_delay_s`` opening, ``close_delay_s`` closing, SPEC 16) and
then travels in ``stroke_s`` (linear; 0 = instant). Its position is a piecewise-linear function
of time, so the step mean of the position (what the bag integrates) is computed exactly.
"""

from __future__ import annotations

from typing import Callable

from bench.tes_valve.bag import Bag
from bench.tes_valve.params import TesParams, validate_tes
from bench.tes_valve.transport import ExhaustTransport, PortGas
from bench.tes_valve.trigger import ValveTrigger


def _ramp_integral(t: float, a: float, s: float) -> float:
    """∫_{-inf}^{t} clip((u - a)/s, 0, 1) du (s = 0: a unit step at a)."""
    if t <= a:
        return 0.0
    if s <= 0.0:
        return t - a
    if t <= a + s:
        return (t - a) ** 2 / (2.0 * s)
    return 0.5 * s + (t - a - s)


def _ramp(t: float, a: float, s: float) -> float:
    if s <= 0.0:
        return 1.0 if t >= a else 0.0
    return min(max((t - a) / s, 0.0), 1.0)


class ValveActuator:
    """Command held for the open duration; position after the actuator delays and stroke."""

    def __init__(self, params: TesParams) -> None:
        self.p = params
        self.reset()

    def reset(self) -> None:
        self.openings: list[dict[str, float]] = []  # command times {open_s, close_s}
        self.command = 0.0
        self.position = 0.0
        self.mean_position = 0.0  # over the last step

    def command_open(self, t_s: float) -> bool:
        """Start a command at ``t_s``; ignored (False) while the command is already on."""
        if self.openings and t_s < self.openings[-1]["close_s"]:
            return False
        self.openings.append({"open_s": t_s, "close_s": t_s + self.p.open_duration_s})
        return True

    def _edges(self, o: dict[str, float]) -> tuple[float, float]:
        return o["open_s"] + self.p.open_delay_s, o["close_s"] + self.p.close_delay_s

    def _position(self, t: float) -> float:
        s = self.p.stroke_s
        pos = 0.0
        for o in self.openings[-2:]:
            a, b = self._edges(o)
            pos += _ramp(t, a, s) - _ramp(t, b, s)
        return min(max(pos, 0.0), 1.0)

    def step(self, t_s: float, dt_s: float) -> None:
        """Advance to t_s + dt_s; ``mean_position`` is the exact mean over the step."""
        t1 = t_s + dt_s
        s = self.p.stroke_s
        area = 0.0
        for o in self.openings[-2:]:
            a, b = self._edges(o)
            area += _ramp_integral(t1, a, s) - _ramp_integral(t_s, a, s)
            area -= _ramp_integral(t1, b, s) - _ramp_integral(t_s, b, s)
        self.mean_position = min(max(area / dt_s, 0.0), 1.0) if dt_s > 0 else self._position(t1)
        self.position = self._position(t1)
        last = self.openings[-1] if self.openings else None
        self.command = 1.0 if last and last["open_s"] <= t1 < last["close_s"] else 0.0

    def outputs(self) -> dict[str, float]:
        return {"valve.command": self.command, "valve.position": self.position}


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
