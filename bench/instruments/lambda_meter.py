"""Broadband lambda meter (SPEC 7; thesis 6.3 "ETAS Broad band lambda sensor"), logged at 20 Hz.

Distinct from the ECU's switching sensor (that one lives in the engine). Model: the lambda at
the probe, clipped to the measuring range [lambda_min, lambda_max] (Bosch LSU 4.9: 0.65 .. air;
"air" — no fuel or very lean — reads lambda_max = 10, the catalogue's "no fuel" value), a pure
dead time (gas transport to the sensing cell and the meter's processing), then a first-order
lag (exact discretisation), and the display resolution.

Numerics: the named state (filtered reading, held input) and the dead-time queue
(``bench.numerics.ring``: (start time, clipped lambda) rows) are advanced by :func:`lambda_step`,
the one step function (the bench's compiled loop and :meth:`BroadbandLambdaMeter.step` call it).
When the queue is full after a step it says so (event ``full``) and grows before the next.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bench._jit import njit, py
from bench.component import Component, Input, OperatingPoint, record
from bench.config import ConfigError, rng
from bench.settings import constant_fields, fill_constants, setting
from bench.numerics.ring import dead_time_push_read, new_ring, ring_full, ring_grown


@dataclass(frozen=True)
class LambdaMeterParams:
    tau_s: float = field(default=0.1, metadata=rng(gt=0.0, hi=10.0))  # E: estimate (SPEC 16)
    dead_time_s: float = setting(0.02, lo=0.0, hi=2.0, const='dead_time_s')  # E: estimate
    lambda_min: float = setting(0.65, lo=0.0, hi=1.0, const='lambda_min')  # E: LSU 4.9 range
    lambda_max: float = setting(10.0, lo=1.0, hi=100.0, const='lambda_max')  # E: reading for "air"
    resolution: float = setting(0.001, lo=0.0, hi=0.1, const='resolution')  # E: estimate, 0 = none

    def __post_init__(self) -> None:
        if self.lambda_max <= self.lambda_min:
            raise ConfigError(f"lambda_meter.lambda_max ({self.lambda_max}) must exceed lambda_min ({self.lambda_min})")


State = np.dtype([
    ("reading", "f8"),  # filtered reading (before the display resolution)
    ("held", "f8"),  # delayed input older than the queue
])
Constants = np.dtype(constant_fields(LambdaMeterParams))  # the display range, dead time, resolution
Coeffs = np.dtype([("lag", "f8")])  # 1 - exp(-dt / tau)
Outputs = np.dtype([("lambda_", "f8")])
FULL = 1  # event: the dead-time queue is full


@njit(cache=True, inline="always")
def clip_lambda(k, lam: float) -> float:
    if math.isnan(lam):  # no gas information: hold the air reading rather than propagate NaN
        return k.lambda_max
    return min(max(lam, k.lambda_min), k.lambda_max)


@njit(cache=True, inline="always")
def displayed(k, reading: float) -> float:
    """The reading at the display resolution (round half to even, as Python's round)."""
    r = k.resolution
    return np.rint(reading / r) * r if r > 0.0 else reading


@njit(cache=True, _nrt=False)
def lambda_step(t_s: float, dt_s: float, s, k, c, queue: np.ndarray, queue_hdr, y, lambda_at_probe: float) -> int:
    """Advance over [t, t+dt] with ``lambda_at_probe`` held over it. The queue must have room for
    one row; returns FULL when it has none left."""
    # the delayed (zero-order-held) input at the step midpoint, t + dt/2 - dead time
    s.held = dead_time_push_read(queue, queue_hdr, s.held, t_s, clip_lambda(k, lambda_at_probe),
                                 t_s + 0.5 * dt_s - k.dead_time_s)
    s.reading += (s.held - s.reading) * c.lag  # first order, exact
    y.lambda_ = displayed(k, s.reading)
    return FULL if ring_full(queue, queue_hdr) else 0


class BroadbandLambdaMeter(Component):
    """The ETAS-type broadband meter at the sensor position (``lambda_meter.lambda``)."""

    State, Outputs = State, Outputs
    signals = {"lambda_": "lambda_meter.lambda"}
    inputs = (Input("lambda_at_probe", "engine.lambda_at_sensor"),)
    data = ("state", "constants", "coeffs", "queue", "queue_hdr", "y")
    events = ("full",)
    step_function = staticmethod(lambda_step)

    def __init__(self, params: LambdaMeterParams | None = None) -> None:
        self.params = p = params or LambdaMeterParams()
        self.constants = fill_constants(record(Constants), p)
        self.state = record(State)
        self.coeffs = record(Coeffs)
        self.queue, self.queue_hdr = new_ring(64)
        self.y = record(Outputs)
        self._lag_dt = math.nan
        self.reset(1.0)

    @classmethod
    def build(cls, params, ctx) -> "BroadbandLambdaMeter":
        return cls(params.lambda_meter)

    def reset(self, lambda_: float) -> None:
        """Settled at ``lambda_`` (clipped to the range); the dead-time queue is empty."""
        y = float(py(clip_lambda)(self.constants, float(lambda_)))
        self.state.reading = y
        self.state.held = y  # delayed input older than the queue
        self.queue_hdr.first = self.queue_hdr.count = 0
        self.y.lambda_ = py(displayed)(self.constants, y)

    def settle(self, point: OperatingPoint, inputs: dict) -> None:
        self.reset(inputs["lambda_at_probe"])

    def prepare(self, dt_s: float) -> None:
        """1 - exp(-dt/tau) for a step of ``dt_s``."""
        if dt_s != self._lag_dt:
            self.coeffs.lag = 1.0 - math.exp(-dt_s / self.params.tau_s)
            self._lag_dt = dt_s

    def on_event(self, mask: int, t_s: float, dt_s: float) -> None:
        if mask & FULL:
            self.queue = ring_grown(self.queue, self.queue_hdr)
            self.data_changed()

    def step(self, t_s: float, dt_s: float, lambda_at_probe: float) -> None:
        """Advance over [t, t+dt] with ``lambda_at_probe`` held over the step."""
        self.call_step(t_s, dt_s, lambda_at_probe)

    @property
    def lambda_(self) -> float:
        return float(self.y.lambda_)

    def outputs(self) -> dict[str, float]:
        return self.values()
