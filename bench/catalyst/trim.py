"""The ECU's outer lambda trim on the post-catalyst sensor (SPEC 20).

Production ECUs run two loops: the fast switching loop on the pre-catalyst sensor (here the
thesis's controller, bench.engine.ecu) and a slow integral loop on the post-catalyst sensor that
shifts the fast loop's set point so that the catalyst's output sits at the voltage of best
conversion (e.g. Heywood 1988 section 11.6; Guzzella and Onder, Introduction to Modeling and
Control of IC Engine Systems, 2nd ed. 2010, section 3.3 on the cascaded lambda loops)::

    d(trim)/dt = -gain (V_post - V_target),   |trim| <= limit,  no change while |V_post - V_target| <= deadband

The trim is a lambda offset on what the fast loop sees (it regulates lambda_seen = lambda + trim
to 1, so lambda settles near 1 - trim): a rich catalyst output (V above the target) leans the
engine. The engine reads it from the step before (``SIEngine`` with a trim input,
``bench.engine.model.TrimmedSIEngine``). Off by default.
"""

from __future__ import annotations

import numpy as np

from bench._jit import njit
from bench.catalyst.params import PostCatTrimParams
from bench.component import Component, Input, OperatingPoint, record
from bench.config import ConfigError

State = np.dtype([("trim", "f8")])
Constants = np.dtype([("target_V", "f8"), ("gain", "f8"), ("limit", "f8"), ("deadband_V", "f8")])
Outputs = np.dtype([("trim", "f8")])


@njit(cache=True, _nrt=False)
def trim_step(t_s: float, dt_s: float, s, k, y, sensor_V: float) -> int:
    err = sensor_V - k.target_V
    if abs(err) > k.deadband_V:  # integral action outside the window, clamped (no windup)
        tr = s.trim - k.gain * err * dt_s
        s.trim = min(max(tr, -k.limit), k.limit)
    y.trim = s.trim
    return 0


class PostCatTrim(Component):
    State, Outputs = State, Outputs
    signals = {"trim": "ecu.post_cat_trim"}
    inputs = (Input("sensor_V", "ecu.post_cat_sensor_V"),)
    data = ("state", "constants", "y")
    step_function = staticmethod(trim_step)

    def __init__(self, params=None) -> None:
        p = params or PostCatTrimParams()
        self.constants = record(Constants, target_V=p.target_V, gain=p.gain_per_V_s, limit=p.limit,
                                deadband_V=p.deadband_V)
        self.state, self.y = record(State), record(Outputs)

    @classmethod
    def build(cls, params, ctx) -> "PostCatTrim":
        if not params.catalyst.enabled:
            raise ConfigError("catalyst.ecu_trim.enabled = true trims on the post-catalyst sensor, but "
                              "catalyst.enabled = false; set catalyst.enabled = true")
        return cls(params.catalyst.ecu_trim)

    def settle(self, point: OperatingPoint, inputs: dict) -> None:
        self.state.trim = 0.0
        self.y.trim = 0.0
