"""Exhaust transport from the exhaust port through the Y-coupling to the sampling valve.

Plug flow (thesis eq. 5.17) on the cumulative exhaust VOLUME: the gas at the valve is the gas
that left the port when the cumulative volume was ``V_pipe`` less than now. At constant flow this
is the delay t = V rho / m_dot (eq. 5.18), applied here to the sampling pipe (SPEC 6). The pipe
gas is treated as incompressible along the pipe (quasi-steady, no storage): the volume flow that
enters leaves at the valve, carrying the density, composition, λ and made_s of its parcel.

Numerics: :func:`transport_step` (numba via ``bench._jit``; the bench's compiled step loop calls
it too) advances the coordinate and writes the gas at the valve into the state array
(slots ``S_*``, the PortGas fields in their order from ``S_GAS``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bench._jit import njit
from bench.plugflow import PlugFlowDelay
from bench.plugflow import delay_push as _delay_push
from bench.plugflow import delay_read as _delay_read


# the plug-flow line's functions, inlined into this module's step function
delay_push = njit(inline="always")(getattr(_delay_push, "py_func", _delay_push))
delay_read = njit(inline="always")(getattr(_delay_read, "py_func", _delay_read))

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


# ---- state slots (ExhaustTransport._s) ----
S_COORD = 0  # cumulative exhaust volume, m3
S_T = 1  # time at the end of the last step
S_HAS_GAS = 2  # 1 once there is a gas at the valve
S_GAS = 3  # PortGas fields (in PortGas order) of the gas at the valve: 13 slots
N_STATE = S_GAS + len(PortGas._fields)
_FIELD = {f: i for i, f in enumerate(PortGas._fields)}
# index in PortGas order of each carried value
_CARRIED_AT = np.array([_FIELD[k] for k in _CARRIED], dtype=np.int64)


def _pack(gas: PortGas) -> np.ndarray:
    return np.array([getattr(gas, k) for k in _CARRIED], dtype=float)


# not cached: it inlines bench.plugflow's functions, and numba's cache would not see a change there
@njit(_nrt=False)
def transport_step(s: np.ndarray, buf: np.ndarray, meta: np.ndarray, min_step: float, volume_m3: float,
                   t_s: float, dt_s: float, carried: np.ndarray, volume_flow_m3ps: float, out: np.ndarray) -> None:
    """Advance one step (t_s at its start) with the port gas ``carried`` (_CARRIED order) at
    ``volume_flow_m3ps``; the gas at the valve goes to ``s[S_GAS:]`` (``out``: scratch, _CARRIED)."""
    s[S_COORD] += volume_flow_m3ps * dt_s  # cumulative volume, eq. 5.17
    s[S_T] = t_s + dt_s
    delay_push(buf, meta, s[S_COORD], carried, min_step)
    delay_read(buf, meta, s[S_COORD] - volume_m3, out)
    for i in range(out.shape[0]):
        s[S_GAS + _CARRIED_AT[i]] = out[i]
    # the same volume flow leaves at the valve, at the density of the parcel there
    s[S_GAS + 2] = volume_flow_m3ps * out[2]  # mass_flow_kgps = q * density_kgpm3
    s[S_HAS_GAS] = 1.0


def volume_flow_m3ps(mass_flow_kgps: float, density_kgpm3: float) -> float:
    """PortGas.volume_flow_m3ps from the two fields."""
    return mass_flow_kgps / density_kgpm3 if density_kgpm3 > 0 else 0.0


class ExhaustTransport:
    """Plug-flow delay port -> Y-coupling -> valve on the cumulative exhaust volume."""

    def __init__(self, volume_to_valve_l: float = 2.5, resolution: int = 2000) -> None:
        if not volume_to_valve_l > 0:
            raise ValueError(f"volume_to_valve_l must be > 0, got {volume_to_valve_l}")
        self.volume_m3 = volume_to_valve_l * 1e-3
        self._delay = PlugFlowDelay(len(_CARRIED), self.volume_m3, resolution)
        self._s = np.zeros(N_STATE)
        self._in = np.zeros(len(_CARRIED))
        self._out = np.zeros(len(_CARRIED))

    @property
    def at_valve(self) -> PortGas | None:
        """The gas at the valve after the last step (None before the first reset)."""
        s = self._s
        if not s[S_HAS_GAS]:
            return None
        return PortGas(*(float(v) for v in s[S_GAS:]))

    def reset(self, port_gas: PortGas, t_s: float = 0.0) -> PortGas:
        """Fill the pipe with a steady history of ``port_gas`` (made_s shifted by the steady delay)."""
        s = self._s
        s[S_COORD] = 0.0
        s[S_T] = t_s
        self._delay.fill(0.0, _pack(port_gas))
        q = port_gas.volume_flow_m3ps
        age = self.volume_m3 / q if q > 0 else 0.0  # eq. 5.18
        if q > 0:  # steady history: made_s falls linearly along the pipe (row 0 is the oldest)
            span = self._delay.buf[1, 0] - self._delay.buf[0, 0]
            self._delay.buf[0, 1 + _CARRIED.index("made_s")] = port_gas.made_s - span / q
        at_valve = port_gas._replace(made_s=port_gas.made_s - age)
        s[S_GAS:] = at_valve
        s[S_HAS_GAS] = 1.0
        return at_valve

    def step(self, t_s: float, dt_s: float, port_gas: PortGas) -> PortGas:
        """Advance one step (t_s at its start) with ``port_gas`` leaving the port; returns the gas at the valve."""
        d = self._delay
        self._in[:] = _pack(port_gas)
        transport_step(self._s, d.buf, d.meta, d.min_step, self.volume_m3, float(t_s), float(dt_s), self._in,
                       float(port_gas.volume_flow_m3ps), self._out)
        return self.at_valve

    def outputs(self) -> dict[str, float]:
        s = self._s
        if not s[S_HAS_GAS]:
            return {}
        return {"valve.gas_age_s": s[S_T].item() - s[S_GAS].item()}
