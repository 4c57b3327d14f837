"""What the bench asks of an engine (``engine.kind``): the SI engine of this package implements it,
and a second engine type (a Diesel, SPEC 21) implements it as a sibling package.

An engine is a bench part (``bench.component.Component``) that

* reads ``throttle.angle_deg`` (its load command), ``brake.absorbed_torque_Nm`` and
  ``brake.held_speed_rpm`` (the dyno), and publishes at least ``engine.speed_rpm``,
  ``engine.torque_Nm``, ``engine.map_kPa``, ``engine.lambda``, ``engine.stalled``,
  ``engine.lambda_at_sensor`` and the exhaust gas at the port, ``engine.port_gas`` (a
  ``bench.gas.GAS`` record);
* settles at an operating point (``settle``; ``reset(speed_rpm, throttle_deg=...)``);
* answers the stationary questions a dyno program asks: :meth:`steady_point` (the steady state at a
  throttle and speed, with its torque at lambda = 1) and :meth:`throttle_for_torque` (the inverse);
* gives the gas at its port as a named tuple (:meth:`port_gas`);
* starts again after a stall (:meth:`restart`); while stalled it burns nothing and its
  ``engine.lambda`` is NaN (no combustion: lambda is undefined).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from bench.gas import PortGas


@runtime_checkable
class Engine(Protocol):
    def reset(self, speed_rpm: float, throttle_deg: float | None = None, torque_Nm: float | None = None) -> None: ...

    def steady_point(self, throttle_deg: float, speed_rpm: float): ...

    def throttle_for_torque(self, torque_Nm: float, speed_rpm: float) -> float: ...

    def port_gas(self) -> PortGas: ...

    def restart(self) -> None: ...

    @property
    def speed_rpm(self) -> float: ...
