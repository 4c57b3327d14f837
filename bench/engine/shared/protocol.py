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

import math
from typing import Protocol, runtime_checkable

import numpy as np

from bench.gas import GAS, PortGas, from_record, new_gas
from bench.numerics.delay import new_header

CYCLE_ROWS = 8192  # ring rows of the engine-cycle line (4 pi / 4000 apart: 6.5 cycles)
EXHAUST_ROWS = 8192  # ring rows of the plug-flow line (V / 2000 apart: 4 volumes)


@runtime_checkable
class Engine(Protocol):
    def reset(self, speed_rpm: float, throttle_deg: float | None = None, torque_Nm: float | None = None) -> None: ...

    def steady_point(self, throttle_deg: float, speed_rpm: float): ...

    def throttle_for_torque(self, torque_Nm: float, speed_rpm: float) -> float: ...

    def port_gas(self) -> PortGas: ...

    def restart(self) -> None: ...

    @property
    def speed_rpm(self) -> float: ...


class EngineReadings:
    """What every engine reads out the same way from its records (one copy for the SI engine and
    the Diesel): ``state.omega_rad_s``, ``state.throttle_deg``, ``state.stalled``, the outputs
    ``y.torque_Nm``, ``y.map_kPa``, the port gas record ``port`` and ``params.crank``."""

    def _new_gas_lines(self) -> None:
        """The charge and port gas records and the two delay lines both engines keep: the engine
        cycle (intake to exhaust port, in crank angle) and the plug flow to the lambda sensor."""
        self.charge, self.port = new_gas(), new_gas()
        self.cycle_coords = np.zeros(CYCLE_ROWS)
        self.cycle_rows = np.zeros(CYCLE_ROWS, GAS).view(np.recarray)
        self.cycle_hdr = new_header()
        self.exhaust_coords = np.zeros(EXHAUST_ROWS)
        self.exhaust_lambda = np.zeros(EXHAUST_ROWS)
        self.exhaust_hdr = new_header()

    @property
    def speed_rpm(self) -> float:
        return float(self.state.omega_rad_s * 30.0 / math.pi)

    @property
    def throttle_deg(self) -> float:
        """The plate (SI) or pedal (Diesel) angle of the last step (or of the reset)."""
        return float(self.state.throttle_deg)

    @property
    def torque_Nm(self) -> float:
        return float(self.y.torque_Nm)

    @property
    def map_kPa(self) -> float:
        return float(self.y.map_kPa)

    @property
    def stalled(self) -> bool:
        return bool(self.state.stalled)

    def restart(self) -> None:
        """Start a stalled engine: the starter cranks it and it runs up to
        ``engine.crank.start_speed_rpm`` (E) from the state it stopped in (the manifold, the film
        and the ECU as they are); the dyno then loads it as before. A running engine is left alone."""
        s = self.state
        if not s.stalled:
            return
        s.stalled = 0
        s.omega_rad_s = max(s.omega_rad_s, self.params.crank.start_speed_rpm * math.pi / 30.0)
        self.y.stalled = 0.0
        self.y.speed_rpm = s.omega_rad_s * 30.0 / math.pi

    def outputs(self) -> dict[str, float]:
        return self.values()

    def port_gas(self) -> PortGas:
        """The gas leaving the exhaust port now (input of the TES exhaust transport and the analyser)."""
        return from_record(self.port)
