"""Exhaust gas: the one species order and the gas record that parts pass along the exhaust path.

:class:`Species` is the order of every species vector in the bench: the engine's chemistry
(the first seven are the element balance's products, ``bench.engine.chemistry``), the gas at the
port, the plug-flow transport to the TES valve, the bag and the analyser. The gas itself is a
:data:`GAS` record: when it left the cylinder, its in-cylinder lambda, mass flow, density and
wet molar mass, and the wet mole fractions ``x[Species]`` (HC on a C1 basis, NOx wet).

:class:`PortGas` is the same gas as a Python named tuple (``x_co``, ``x_co2``, ...), for tests
and reports; :func:`to_record` / :func:`from_record` convert.
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

import numpy as np

from bench._jit import njit


class Species(IntEnum):
    CO = 0
    CO2 = 1
    H2 = 2
    H2O = 3
    O2 = 4
    N2 = 5
    HC = 6  # C1 basis (moles of carbon); reported as ppm C3 (propane equivalent, FID)
    NOX = 7  # a trace taken from the map, not part of the element balance


N_SPECIES = len(Species)
N_BURNED = 7  # species of the element balance (all but NOx)
NAMES: tuple[str, ...] = tuple(s.name.lower() for s in Species)  # co, co2, h2, h2o, o2, n2, hc, nox
DRY: tuple[Species, ...] = tuple(s for s in Species if s != Species.H2O)
# module constants for compiled code (numba freezes ints; the enum members work too)
CO, CO2, H2, H2O, O2, N2, HC, NOX = (int(s) for s in Species)

GAS = np.dtype([
    ("made_s", "f8"),  # when the gas left the cylinder
    ("lambda_", "f8"),  # in-cylinder lambda of the charge
    ("mass_flow_kgps", "f8"),  # exhaust mass flow (air + fuel)
    ("density_kgpm3", "f8"),  # p / (R T) at the pipe
    ("molar_mass_kgpmol", "f8"),  # wet
    ("x", "f8", (N_SPECIES,)),  # wet mole fractions, Species order, summing to 1
])


def new_gas():
    """A zeroed :data:`GAS` record."""
    return np.zeros(1, GAS).view(np.recarray)[0]


class PortGas(NamedTuple):
    """A :data:`GAS` record as a named tuple (Python side)."""

    made_s: float
    lambda_: float
    mass_flow_kgps: float
    density_kgpm3: float
    molar_mass_kgpmol: float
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


def to_record(gas: PortGas, rec=None):
    """The :data:`GAS` record of ``gas`` (into ``rec`` when given)."""
    rec = new_gas() if rec is None else rec
    rec.made_s, rec.lambda_, rec.mass_flow_kgps = gas.made_s, gas.lambda_, gas.mass_flow_kgps
    rec.density_kgpm3, rec.molar_mass_kgpmol = gas.density_kgpm3, gas.molar_mass_kgpmol
    for s in Species:
        rec.x[s] = getattr(gas, f"x_{s.name.lower()}")
    return rec


def from_record(rec) -> PortGas:
    return PortGas(made_s=float(rec.made_s), lambda_=float(rec.lambda_), mass_flow_kgps=float(rec.mass_flow_kgps),
                   density_kgpm3=float(rec.density_kgpm3), molar_mass_kgpmol=float(rec.molar_mass_kgpmol),
                   **{f"x_{s.name.lower()}": float(rec.x[s]) for s in Species})


@njit(cache=True, inline="always")
def gas_copy(dst, src) -> None:
    dst.made_s = src.made_s
    dst.lambda_ = src.lambda_
    dst.mass_flow_kgps = src.mass_flow_kgps
    dst.density_kgpm3 = src.density_kgpm3
    dst.molar_mass_kgpmol = src.molar_mass_kgpmol
    for i in range(N_SPECIES):
        dst.x[i] = src.x[i]


@njit(cache=True, inline="always")
def gas_lerp(out, rows: np.ndarray, where) -> None:
    """The gas at a ``bench.numerics.delay.delay_locate`` result on a line of GAS rows (NaN when
    the line is empty): every field interpolated like a float row."""
    a, b, w, inside = where
    if a < 0:
        out.made_s = np.nan
        out.lambda_ = np.nan
        out.mass_flow_kgps = np.nan
        out.density_kgpm3 = np.nan
        out.molar_mass_kgpmol = np.nan
        for i in range(N_SPECIES):
            out.x[i] = np.nan
    elif inside:
        ra = rows[a]
        rb = rows[b]
        out.made_s = ra.made_s + w * (rb.made_s - ra.made_s)
        out.lambda_ = ra.lambda_ + w * (rb.lambda_ - ra.lambda_)
        out.mass_flow_kgps = ra.mass_flow_kgps + w * (rb.mass_flow_kgps - ra.mass_flow_kgps)
        out.density_kgpm3 = ra.density_kgpm3 + w * (rb.density_kgpm3 - ra.density_kgpm3)
        out.molar_mass_kgpmol = ra.molar_mass_kgpmol + w * (rb.molar_mass_kgpmol - ra.molar_mass_kgpmol)
        for i in range(N_SPECIES):
            out.x[i] = ra.x[i] + w * (rb.x[i] - ra.x[i])
    else:
        gas_copy(out, rows[a])


@njit(cache=True, inline="always")
def dry_pct_ppm(x: np.ndarray, out: np.ndarray) -> None:
    """The analyser's dry readings from wet fractions ``x`` (Species order) into ``out``: CO, CO2
    and O2 in %, HC in ppm C3 (propane equivalent: the C1 count / 3), NOx in ppm, in the order of
    ``bench.instruments.analyzer.GASES``. x_dry = x_wet / (1 - x_H2O): the sample conditioning
    removes the water."""
    dry = 1.0 - x[H2O]
    out[0] = 100.0 * (x[CO] / dry)
    out[1] = 100.0 * (x[CO2] / dry)
    out[2] = 1e6 * (x[HC] / dry) / 3.0
    out[3] = 1e6 * (x[NOX] / dry)
    out[4] = 100.0 * (x[O2] / dry)
