"""Exhaust transport from the exhaust port through the Y-coupling to the sampling valve.

Plug flow (thesis eq. 5.17) on the cumulative exhaust VOLUME: the gas at the valve is the gas
that left the port when the cumulative volume was ``V_pipe`` less than now. At constant flow this
is the delay t = V rho / m_dot (eq. 5.18), applied here to the sampling pipe (SPEC 6). The pipe
gas is treated as incompressible along the pipe (quasi-steady, no storage): the volume flow that
enters leaves at the valve, carrying the density, composition, λ and made_s of its parcel.

Numerics: the delay line (``bench.numerics.delay``) carries whole gas records (``bench.gas.GAS``);
:func:`transport_step`, the one step function, advances the coordinate and writes the gas at
the valve (``at_valve``, the bundle ``valve.gas`` the bag reads).
"""

from __future__ import annotations

import numpy as np

from bench._jit import njit
from bench.component import Component, Input, OperatingPoint, record
from bench.engine.chemistry import dilute_with_air
from bench.gas import GAS, PortGas, from_record, gas_copy, gas_lerp, new_gas, to_record
from bench.numerics.delay import delay_fill, delay_locate, delay_push, new_header
from bench.tes_valve.params import sample_gas_signal

__all__ = ["ExhaustTransport", "PortGas", "transport_step", "volume_flow_m3ps"]

State = np.dtype([
    ("volume_m3", "f8"),  # cumulative exhaust volume (the plug-flow coordinate)
    ("t_s", "f8"),  # time at the end of the last step
    ("has_gas", np.int64),  # 1 once there is a gas at the valve
])
Constants = np.dtype([("pipe_volume_m3", "f8"), ("min_step_m3", "f8")])
Outputs = np.dtype([("gas_age_s", "f8")])


@njit(cache=True, _nrt=False)
def transport_step(t_s: float, dt_s: float, s, k, line_v: np.ndarray, line_gas: np.ndarray, line_hdr, at_valve, y,
                   gas, leak_fraction: float) -> int:
    """Advance one step (t_s at its start) with the port gas ``gas``; the gas at the valve goes to
    ``at_valve``, with ``leak_fraction`` of its moles ambient air (a sample-line leak, SPEC 18).
    No events."""
    rho = gas.density_kgpm3
    q = gas.mass_flow_kgps / rho if rho > 0 else 0.0  # volume flow
    s.volume_m3 += q * dt_s  # cumulative volume, eq. 5.17
    s.t_s = t_s + dt_s
    i = delay_push(line_v, line_hdr, s.volume_m3, k.min_step_m3)
    gas_copy(line_gas[i], gas)
    gas_lerp(at_valve, line_gas, delay_locate(line_v, line_hdr, s.volume_m3 - k.pipe_volume_m3))
    # the same volume flow leaves at the valve, at the density of the parcel there
    at_valve.mass_flow_kgps = q * at_valve.density_kgpm3
    dilute_with_air(at_valve, leak_fraction)
    s.has_gas = 1
    y.gas_age_s = s.t_s - at_valve.made_s
    return 0


def volume_flow_m3ps(mass_flow_kgps: float, density_kgpm3: float) -> float:
    """PortGas.volume_flow_m3ps from the two fields."""
    return mass_flow_kgps / density_kgpm3 if density_kgpm3 > 0 else 0.0


class ExhaustTransport(Component):
    """Plug-flow delay port -> Y-coupling -> valve on the cumulative exhaust volume."""

    State, Outputs = State, Outputs
    signals = {"gas_age_s": "valve.gas_age_s"}
    bundles = {"at_valve": "valve.gas"}
    inputs = (Input("gas", "engine.port_gas"), Input("leak_fraction", "fault.bag_line_leak_fraction"))
    data = ("state", "constants", "line_v", "line_gas", "line_hdr", "at_valve", "y")
    step_function = staticmethod(transport_step)

    def __init__(self, volume_to_valve_l: float = 2.5, resolution: int = 2000) -> None:
        if not volume_to_valve_l > 0:
            raise ValueError(f"volume_to_valve_l must be > 0, got {volume_to_valve_l}")
        self.volume_m3 = volume_to_valve_l * 1e-3
        self.span_m3 = self.volume_m3
        self.constants = record(Constants, pipe_volume_m3=self.volume_m3, min_step_m3=self.volume_m3 / resolution)
        n = 2 * resolution + 16
        self.line_v = np.zeros(n)
        self.line_gas = np.zeros(n, GAS).view(np.recarray)
        self.line_hdr = new_header()
        self.state = record(State)
        self.at_valve = new_gas()
        self.y = record(Outputs)
        self._in = new_gas()
        self._has_gas = False  # (state.has_gas, read without a record lookup)

    @classmethod
    def build(cls, params, ctx) -> "ExhaustTransport":
        part = cls(params.tes.volume_to_valve_l)
        sig = sample_gas_signal(params.tes.sample_point, params.catalyst.enabled, "tes.sample_point")
        if sig != "engine.port_gas":  # post_cat: the valve's branch takes the gas after the catalyst
            part.inputs = (Input("gas", sig), cls.inputs[1])
        return part

    @property
    def gas_at_valve(self) -> PortGas | None:
        """The gas at the valve after the last step (None before the first reset)."""
        return from_record(self.at_valve) if self.state.has_gas else None

    def reset(self, port_gas: PortGas, t_s: float = 0.0) -> PortGas:
        """Fill the pipe with a steady history of ``port_gas`` (made_s shifted by the steady delay)."""
        s = self.state
        s.volume_m3 = 0.0
        s.t_s = t_s
        delay_fill(self.line_v, self.line_hdr, 0.0, self.span_m3 * 1.5)
        to_record(port_gas, self.line_gas[0])
        to_record(port_gas, self.line_gas[1])
        q = port_gas.volume_flow_m3ps
        age = self.volume_m3 / q if q > 0 else 0.0  # eq. 5.18
        if q > 0:  # steady history: made_s falls linearly along the pipe (row 0 is the oldest)
            span = self.line_v[1] - self.line_v[0]
            self.line_gas[0].made_s = port_gas.made_s - span / q
        at_valve = port_gas._replace(made_s=port_gas.made_s - age)
        to_record(at_valve, self.at_valve)
        s.has_gas = 1
        self._has_gas = True
        self.y.gas_age_s = s.t_s - self.at_valve.made_s
        return at_valve

    def settle(self, point: OperatingPoint, inputs: dict) -> None:
        self.reset(from_record(inputs["gas"]), point.t_s)

    def step(self, t_s: float, dt_s: float, port_gas: PortGas) -> PortGas:
        """Advance one step (t_s at its start) with ``port_gas`` leaving the port; returns the gas at the valve."""
        self.call_step(t_s, dt_s, to_record(port_gas, self._in), 0.0)
        return self.gas_at_valve

    def publishes(self) -> bool:
        return self._has_gas or bool(self.state.has_gas)

    def values(self) -> dict[str, float]:
        return {"valve.gas_age_s": float(self.y.gas_age_s)} if self.state.has_gas else {}

    outputs = values
