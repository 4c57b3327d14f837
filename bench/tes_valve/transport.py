"""Exhaust transport from the exhaust port through the Y-coupling to the sampling valve.

Plug flow (thesis eq. 5.17) on the cumulative exhaust VOLUME: the gas at the valve is the gas
that left the port when the cumulative volume was ``V_pipe`` less than now. At constant flow this
is the delay t = V rho / m_dot (eq. 5.18), applied here to the sampling pipe (SPEC 6). The pipe
gas is treated as incompressible along the pipe (quasi-steady, no storage): the volume flow that
enters leaves at the valve, carrying the density, composition, λ and made_s of its parcel.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bench.plugflow import PlugFlowDelay


class PortGas(NamedTuple):
    """Exhaust gas at a point of the exhaust system (the engine builds it at the port)."""

    made_s: float  # time the gas left the cylinder
    lambda_: float  # in-cylinder λ of the parcel
    mass_flow_kgps: float  # exhaust mass flow (air + fuel)
    density_kgpm3: float  # exhaust density at the pipe, p / (R T)
    molar_mass_kgpmol: float  # wet molar mass
    x_co: float  # WET mole fractions, summing to 1
    x_co2: float
    x_hc: float  # C1 basis
    x_nox: float
    x_o2: float
    x_h2: float
    x_h2o: float
    x_n2: float

    @property
    def molar_flow_molps(self) -> float:
        return self.mass_flow_kgps / self.molar_mass_kgpmol if self.molar_mass_kgpmol > 0 else 0.0

    @property
    def volume_flow_m3ps(self) -> float:
        return self.mass_flow_kgps / self.density_kgpm3 if self.density_kgpm3 > 0 else 0.0


SPECIES: tuple[str, ...] = ("co", "co2", "hc", "nox", "o2", "h2", "h2o", "n2")
_CARRIED = ("made_s", "lambda_", "density_kgpm3", "molar_mass_kgpmol") + tuple(f"x_{s}" for s in SPECIES)


def _pack(gas: PortGas) -> np.ndarray:
    return np.array([getattr(gas, k) for k in _CARRIED], dtype=float)


class ExhaustTransport:
    """Plug-flow delay port -> Y-coupling -> valve on the cumulative exhaust volume."""

    def __init__(self, volume_to_valve_l: float = 2.5, resolution: int = 2000) -> None:
        if not volume_to_valve_l > 0:
            raise ValueError(f"volume_to_valve_l must be > 0, got {volume_to_valve_l}")
        self.volume_m3 = volume_to_valve_l * 1e-3
        self._delay = PlugFlowDelay(len(_CARRIED), self.volume_m3, resolution)
        self._coord_m3 = 0.0
        self._t_s = 0.0
        self.at_valve: PortGas | None = None

    def reset(self, port_gas: PortGas, t_s: float = 0.0) -> PortGas:
        """Fill the pipe with a steady history of ``port_gas`` (made_s shifted by the steady delay)."""
        self._coord_m3 = 0.0
        self._t_s = t_s
        self._delay.fill(0.0, _pack(port_gas))
        q = port_gas.volume_flow_m3ps
        age = self.volume_m3 / q if q > 0 else 0.0  # eq. 5.18
        if q > 0:  # steady history: made_s falls linearly along the pipe (row 0 is the oldest)
            span = self._delay.buf[1, 0] - self._delay.buf[0, 0]
            self._delay.buf[0, 1 + _CARRIED.index("made_s")] = port_gas.made_s - span / q
        self.at_valve = port_gas._replace(made_s=port_gas.made_s - age)
        return self.at_valve

    def step(self, t_s: float, dt_s: float, port_gas: PortGas) -> PortGas:
        """Advance one step (t_s at its start) with ``port_gas`` leaving the port; returns the gas at the valve."""
        q_m3ps = port_gas.volume_flow_m3ps
        self._coord_m3 += q_m3ps * dt_s  # cumulative volume, eq. 5.17
        self._t_s = t_s + dt_s
        self._delay.push(self._coord_m3, _pack(port_gas))
        v = self._delay.read(self._coord_m3 - self.volume_m3)
        d = dict(zip(_CARRIED, v.tolist()))
        # the same volume flow leaves at the valve, at the density of the parcel there
        self.at_valve = PortGas(mass_flow_kgps=q_m3ps * d["density_kgpm3"], **d)
        return self.at_valve

    def outputs(self) -> dict[str, float]:
        if self.at_valve is None:
            return {}
        return {"valve.gas_age_s": self._t_s - self.at_valve.made_s}
