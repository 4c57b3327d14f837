"""The run's summary: running extremes of every physics step since the bench settled.

Lambda excursion (min/max of the in-cylinder lambda while the engine runs), torque reached (max, last), speed band
and whether the engine stalled -- over every step, whether the loop runs step by step or in runs
of steps, so ``bench run`` can print them and write them to ``run.json``.
"""

from __future__ import annotations

import math

import numpy as np

from bench._jit import njit
from bench.component import Component, Input, OperatingPoint, as_dict, record

State = np.dtype([
    ("lambda_min", "f8"), ("lambda_max", "f8"),
    ("torque_max_Nm", "f8"), ("torque_final_Nm", "f8"),
    ("speed_min_rpm", "f8"), ("speed_max_rpm", "f8"),
    ("stalled", np.int64),
])


@njit(cache=True, _nrt=False)
def summary_step(t_s: float, dt_s: float, s, lambda_: float, torque_Nm: float, speed_rpm: float,
                 stalled: float) -> int:
    if lambda_ == lambda_:  # NaN while the engine is off (stalled): no combustion, no lambda
        s.lambda_min = min(s.lambda_min, lambda_)
        s.lambda_max = max(s.lambda_max, lambda_)
    s.torque_max_Nm = max(s.torque_max_Nm, torque_Nm)
    s.torque_final_Nm = torque_Nm
    s.speed_min_rpm = min(s.speed_min_rpm, speed_rpm)
    s.speed_max_rpm = max(s.speed_max_rpm, speed_rpm)
    if stalled > 0.5:
        s.stalled = 1
    return 0


class RunSummary(Component):
    State = State
    inputs = (Input("lambda_", "engine.lambda"), Input("torque_Nm", "engine.torque_Nm"),
              Input("speed_rpm", "engine.speed_rpm"), Input("stalled", "engine.stalled"))
    data = ("state",)
    step_function = staticmethod(summary_step)

    def __init__(self) -> None:
        self.state = record(State)
        self.restart()

    @classmethod
    def build(cls, params, ctx) -> "RunSummary":
        return cls()

    def restart(self) -> None:
        """Start the running extremes again."""
        s = self.state
        s.lambda_min, s.lambda_max, s.torque_max_Nm = math.inf, -math.inf, -math.inf
        s.torque_final_Nm, s.speed_min_rpm, s.speed_max_rpm, s.stalled = math.nan, math.inf, -math.inf, 0

    def settle(self, point: OperatingPoint, inputs: dict) -> None:
        self.restart()

    def as_dict(self) -> dict:
        d = as_dict(self.state)
        d["stalled"] = bool(d["stalled"])
        return d

    def summary_values(self) -> dict:
        return self.as_dict()

    def restart_summary(self) -> None:
        self.restart()
