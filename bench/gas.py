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


#: the analyser's unit of each species' dry mole fraction (Species order): % for CO, CO2, H2, O2
#: and N2, ppm for NOx, ppm C3 (propane equivalent: the C1 count / 3, as an FID is calibrated) for
#: HC; water has no dry reading
DRY_UNIT_FACTOR = (100.0, 100.0, 100.0, 0.0, 100.0, 100.0, 1e6 / 3.0, 1e6)

R_J_PER_MOLK = 8.314462618  # molar gas constant (CODATA 2018, exact)
# molar masses, kg/mol (IUPAC standard atomic weights)
M_C_KGPMOL, M_H_KGPMOL, M_O_KGPMOL = 12.011e-3, 1.008e-3, 15.999e-3
M_O2_KGPMOL = 31.998e-3
# Air is O2 + 3.773 "atmospheric nitrogen": N2 with the argon and other trace gases of air lumped
# in, M = 28.16 g/mol (Heywood, Internal Combustion Engine Fundamentals, 1988, sec. 3.2). The
# element balance's N2 species is this atmospheric nitrogen.
N2_PER_O2 = 3.773
M_N2_ATM_KGPMOL = 28.16e-3
M_AIR_KGPMOL = (M_O2_KGPMOL + N2_PER_O2 * M_N2_ATM_KGPMOL) / (1.0 + N2_PER_O2)  # 28.96 g/mol
M_NO_KGPMOL = 30.006e-3


@njit(cache=True, inline="always")
def hc_molar_mass_kgpmol(y: float, z: float) -> float:
    """Molar mass of HC on the C1 basis, CH_y O_z per carbon atom (the fuel's)."""
    return M_C_KGPMOL + y * M_H_KGPMOL + z * M_O_KGPMOL


#: molar masses in Species order, kg/mol; HC (0 here) is the fuel's: :func:`molar_mass_kgpmol`
MOLAR_MASS_KGPMOL = (28.010e-3, 44.009e-3, 2.016e-3, 18.015e-3, M_O2_KGPMOL, M_N2_ATM_KGPMOL, 0.0, M_NO_KGPMOL)


@njit(cache=True, inline="always")
def molar_mass_kgpmol(i: int, y: float, z: float) -> float:
    """Molar mass of species ``i`` (HC per C atom as the fuel CH_y O_z, NOx as NO)."""
    return hc_molar_mass_kgpmol(y, z) if i == HC else MOLAR_MASS_KGPMOL[i]


def molar_masses_kgpmol(y: float, z: float) -> np.ndarray:
    """:func:`molar_mass_kgpmol` of every species, Species order."""
    return np.array([molar_mass_kgpmol(i, y, z) for i in range(N_SPECIES)])


@njit(cache=True, inline="always")
def dry_reading(x: np.ndarray, i: int) -> float:
    """The analyser's dry reading of species ``i`` (``DRY_UNIT_FACTOR``) from wet fractions ``x``:
    x_dry = x_wet / (1 - x_H2O), the sample conditioning removes the water."""
    return DRY_UNIT_FACTOR[i] * (x[i] / (1.0 - x[H2O]))


@njit(cache=True, inline="always")
def dry_pct_ppm(x: np.ndarray, out: np.ndarray) -> None:
    """The analyser's dry readings (:func:`dry_reading`) from wet fractions ``x`` (Species order)
    into ``out``: CO, CO2 and O2 in %, HC in ppm C3, NOx in ppm, in the order of
    ``bench.instruments.analyzer.GASES``."""
    out[0] = dry_reading(x, CO)
    out[1] = dry_reading(x, CO2)
    out[2] = dry_reading(x, HC)
    out[3] = dry_reading(x, NOX)
    out[4] = dry_reading(x, O2)
