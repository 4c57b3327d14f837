"""The experiment's torque demand (thesis 5.6, app. E Figs. 8-11): one function, compiled and
called from Python alike (``ExperimentParams.torque_demand_Nm`` and the bench's throttle command).

* torque step / ramp: ``torque_Nm`` until ``step_time_s``, then ``torque_to_Nm`` (reached linearly
  over ``ramp_s`` when ``ramp_s`` > 0);
* sine load: ``torque_Nm + amplitude_Nm sin(2 pi frequency_Hz t)``;
* otherwise (stationary, TES): ``torque_Nm``.
"""

from __future__ import annotations

import math
from enum import IntEnum
from functools import lru_cache

import numpy as np

from bench._jit import njit
from bench.component import record


class DemandKind(IntEnum):
    TORQUE_STEP = 0
    SINE_LOAD = 1
    CONSTANT = 2


KIND = {"torque_step": DemandKind.TORQUE_STEP, "sine_load": DemandKind.SINE_LOAD,
        "stationary": DemandKind.CONSTANT, "tes": DemandKind.CONSTANT}
TORQUE_STEP, SINE_LOAD = int(DemandKind.TORQUE_STEP), int(DemandKind.SINE_LOAD)

Demand = np.dtype([
    ("kind", np.int64),  # DemandKind
    ("torque_Nm", "f8"), ("torque_to_Nm", "f8"), ("step_time_s", "f8"), ("ramp_s", "f8"),
    ("amplitude_Nm", "f8"), ("frequency_Hz", "f8"),
])


@njit(cache=True, inline="always")
def torque_demand_Nm(d, t_s: float) -> float:
    """The torque demand of the Demand record ``d`` at ``t_s``."""
    if d.kind == TORQUE_STEP:
        if t_s < d.step_time_s:
            return d.torque_Nm
        if d.ramp_s > 0.0 and t_s < d.step_time_s + d.ramp_s:
            return d.torque_Nm + (d.torque_to_Nm - d.torque_Nm) * (t_s - d.step_time_s) / d.ramp_s
        return d.torque_to_Nm
    if d.kind == SINE_LOAD:
        return d.torque_Nm + d.amplitude_Nm * math.sin(2.0 * math.pi * d.frequency_Hz * t_s)
    return d.torque_Nm


@lru_cache(maxsize=256)
def demand_record(exp):
    """The Demand record of an ``ExperimentParams`` (frozen, so cached)."""
    return record(Demand, kind=int(KIND[exp.kind]), torque_Nm=exp.torque_Nm, torque_to_Nm=exp.torque_to_Nm,
                  step_time_s=exp.step_time_s, ramp_s=exp.ramp_s, amplitude_Nm=exp.amplitude_Nm,
                  frequency_Hz=exp.frequency_Hz)
