"""The bench's own parts, for a drive cycle: the dyno holds the ICE speed the hybrid asks for,
the throttle follows the ICE torque demand at the measured speed (SPEC 22).

* :class:`CycleBrake` -- the eddy-current brake in speed control whose set point is
  ``hybrid.ice_speed_setpoint_rpm`` of this step (its step writes the set point, then runs the
  brake's own step: same controller, feed-forward on the demanded torque).
* :class:`CycleThrottleCommand` -- the throttle command whose experiment source is
  ``hybrid.ice_torque_demand_Nm`` through the engine's inverse stationary map over speed and
  torque (a table over both, from ``Engine.throttle_for_torque``; bilinear), at the engine speed
  of the step before. The other sources (CAN, safe state) work as in the base class.
"""

from __future__ import annotations

import math

import numpy as np

from bench._jit import njit
from bench.brake.model import EddyCurrentBrake, brake_step
from bench.component import Input, OperatingPoint
from bench.config import ConfigError
from bench.control.throttle_command import EXPERIMENT, ThrottleCommand, setpoint_deg
from bench.numerics.interp import bilinear

TABLE_SPEEDS_RPM = np.linspace(700.0, 5600.0, 15)
TABLE_TORQUES = 33


@njit(cache=True, _nrt=False)
def cycle_brake_step(t_s, dt_s, s, k, c, y, speed_rpm, engine_torque_Nm, demand_torque_Nm, setpoint_rpm, z):
    s.speed_setpoint_rpm = setpoint_rpm
    return brake_step(t_s, dt_s, s, k, c, y, speed_rpm, engine_torque_Nm, demand_torque_Nm, z)


class CycleBrake(EddyCurrentBrake):
    inputs = EddyCurrentBrake.inputs + (Input("setpoint_rpm", "hybrid.ice_speed_setpoint_rpm"),)
    step_function = staticmethod(cycle_brake_step)

    @classmethod
    def build(cls, params, ctx) -> "CycleBrake":
        if params.experiment.speed_control != "brake" or params.brake.mode != "speed":
            raise ConfigError(f"experiment.speed_control = {params.experiment.speed_control!r}, brake.mode = "
                              f"{params.brake.mode!r}: a drive cycle runs the brake in speed control (speed_control = "
                              "'brake', brake.mode = 'speed'): the dyno holds the ICE speed the hybrid asks for")
        if params.brake.speed_setpoint_rpm is not None:
            raise ConfigError(f"brake.speed_setpoint_rpm = {params.brake.speed_setpoint_rpm:g}: in a drive cycle the "
                              "hybrid sets the brake's speed (hybrid.ice_speed_setpoint_rpm); remove it")
        part = cls(params.brake, rng=ctx.rng(cls.noise_stream))
        part.crank_total_inertia_kgm2 = params.inertia_kgm2  # (its step limit: the whole crank's)
        return part

    def step(self, t_s: float, dt_s: float, speed_rpm: float, engine_torque_Nm: float = math.nan,
             demand_torque_Nm: float = math.nan, setpoint_rpm: float = math.nan) -> None:
        self.call_step(t_s, dt_s, speed_rpm, engine_torque_Nm, demand_torque_Nm, setpoint_rpm)

    def settle(self, point: OperatingPoint, inputs: dict) -> None:
        super().settle(point, inputs)
        self.state.speed_setpoint_rpm = point.speed_rpm


@njit(cache=True, _nrt=False)
def cycle_throttle_step(t_s, dt_s, s, k, demand, table_torque_Nm, table_throttle_deg, speeds_rpm, torques_Nm,
                        table2d_deg, y, siggen_deg, torque_calc_Nm, torque_demand_Nm, speed_rpm):
    if s.source == EXPERIMENT:
        sp = bilinear(speed_rpm, torque_demand_Nm, speeds_rpm, torques_Nm, table2d_deg)
        y.torque_demand_Nm = torque_demand_Nm
    else:
        sp = setpoint_deg(s, k, demand, t_s, dt_s, table_torque_Nm, table_throttle_deg, siggen_deg, torque_calc_Nm,
                          True)
        y.torque_demand_Nm = math.nan
    y.command_deg = min(max(sp, k.travel_min_deg), k.travel_max_deg)
    return 0


class CycleThrottleCommand(ThrottleCommand):
    inputs = ThrottleCommand.inputs + (Input("torque_demand_Nm", "hybrid.ice_torque_demand_Nm"),
                                       Input("speed_rpm", "engine.speed_rpm", feedthrough=False))
    data = ("state", "constants", "demand", "table_torque_Nm", "table_throttle_deg", "speeds_rpm", "torques_Nm",
            "table2d_deg", "y")
    step_function = staticmethod(cycle_throttle_step)

    def __init__(self, experiment, servo, engine) -> None:
        import dataclasses

        # the base class's constant demand (the CAN and safe-state sources use its record)
        super().__init__(dataclasses.replace(experiment, kind="stationary", throttle_deg=-1.0), servo, engine=None,
                         source="experiment")
        self._engine = engine
        self.speeds_rpm = TABLE_SPEEDS_RPM.copy()
        tmax = max(engine.max_torque_Nm(float(n)) for n in self.speeds_rpm)
        self.torques_Nm = np.linspace(-10.0, tmax + 10.0, TABLE_TORQUES)
        self.table2d_deg = np.array([[engine.throttle_for_torque(float(t), float(n), flush=False)
                                      for t in self.torques_Nm] for n in self.speeds_rpm])
        engine.flush_memo()

    def needs_table(self) -> bool:
        return False  # the 2-D table replaces the 1-D one

    @classmethod
    def build(cls, params, ctx) -> "CycleThrottleCommand":
        return cls(params.experiment, params.servo, ctx.part("engine"))

    def throttle_at(self, torque_Nm: float, speed_rpm: float) -> float:
        return float(bilinear(float(speed_rpm), float(torque_Nm), self.speeds_rpm, self.torques_Nm, self.table2d_deg))

    def settle(self, point: OperatingPoint, inputs: dict) -> None:
        self.state.pi_integral_deg = 0.0
        t = float(inputs["torque_demand_Nm"])
        k = self.constants
        self.y.command_deg = min(max(self.throttle_at(t, point.speed_rpm), k.travel_min_deg), k.travel_max_deg)
        self.y.torque_demand_Nm = t
        point.throttle_deg = float(self.y.command_deg)

    def step(self, t_s, dt_s, siggen_deg, torque_calc_Nm, torque_demand_Nm=0.0, speed_rpm=2000.0) -> None:
        self.call_step(t_s, dt_s, siggen_deg, torque_calc_Nm, torque_demand_Nm, speed_rpm)
