"""The exhaust gas a charge makes (SPEC 3 Emissions; thesis Table 6.1/6.2 units).

CO, CO2, H2, H2O, O2, N2 and HC follow from the element balance of the fuel at the charge's
lambda (``bench.engine.chemistry``), with the lambda spread ``sigma`` and the unburnt share
``hc_frac`` of the map point (fitted so that CO and HC at lambda = 1 are the stationary table's).
HC in firing cycles relative to lambda = 1 rises rich and dips shallowly lean; NOx relative to
lambda = 1 peaks slightly lean and falls both ways (a Gaussian in lambda with different widths on
the two sides). These are the shapes of Heywood, Internal Combustion Engine Fundamentals (1988),
chapter 11 (NO and HC over the equivalence ratio); the widths, slope and dip are estimates.
Misfire passes the misfired share's air and fuel unburnt. NOx is a wet trace added from the map.

:func:`charge_gas` writes a ``bench.gas.GAS`` record (lambda, wet fractions, molar mass); the dry
values the engine publishes (``exhaust.*``) and the gas's density at the pipe are
``bench.engine.shared.exhaust_gas``'s, as the Diesel's are.
"""

from __future__ import annotations

import math

import numpy as np

from bench._jit import njit
from bench.engine import chemistry as chem
from bench.gas import CO, CO2, H2, H2O, HC, N2, NOX, O2, molar_mass_kgpmol

EXHAUST = np.dtype([
    ("fuel_y", "f8"), ("fuel_z", "f8"),  # CH_y O_z
    ("lambda_max", "f8"),  # lambda reported for a charge with (almost) no fuel
    ("nox_peak_lambda", "f8"), ("nox_rich_width", "f8"), ("nox_lean_width", "f8"),
    ("nox_norm", "f8"),  # derived: the NOx shape at lambda = 1 (derive())
    ("hc_rich_slope", "f8"), ("hc_lean_dip", "f8"),
    ("pressure_Pa", "f8"), ("temperature_K", "f8"),  # exhaust at the pipes (plug-flow density)
    ("volume_to_sensor_m3", "f8"),  # port -> lambda sensor (eq. 5.17)
    ("plug_inlet_manifold", "i8"),  # 1: eq. 5.18's rho is the inlet manifold's (thesis), 0: the exhaust's
])

# the lean HC dip (hc_factor): deepest at lambda = 1 + HC_DIP_CENTRE, gone from 1 + 2 x HC_DIP_CENTRE
# (E: the shape of Heywood 1988 ch. 11, HC lowest slightly lean of stoichiometric)
HC_DIP_CENTRE = 0.15


@njit(cache=True)
def derive(x) -> None:
    """Fill the derived constants of the EXHAUST record ``x``."""
    w0 = x.nox_rich_width if 1.0 < x.nox_peak_lambda else x.nox_lean_width
    x.nox_norm = math.exp(-((1.0 - x.nox_peak_lambda) / w0) ** 2)


@njit(cache=True, inline="always")
def charge_lambda(m_air: float, m_fuel: float, afs: float, lambda_max: float) -> float:
    """In-cylinder lambda of a charge, m_air / (AFs m_fuel) (eq. 5.15); ``lambda_max`` for a charge
    with (almost) no fuel."""
    if m_fuel * afs * lambda_max > m_air:
        return m_air / (afs * m_fuel)
    return lambda_max


@njit(cache=True)
def nox_factor(lam: float, mis: float, x) -> float:
    """NOx relative to lambda = 1, with the misfire share ``mis`` at ``lam``."""
    w = x.nox_rich_width if lam < x.nox_peak_lambda else x.nox_lean_width
    f = math.exp(-((lam - x.nox_peak_lambda) / w) ** 2) / x.nox_norm
    return f * (1.0 - mis)


@njit(cache=True)
def hc_factor(lam: float, x) -> float:
    """HC in firing cycles relative to lambda = 1: rises rich, shallow dip lean."""
    if lam < 1.0:
        return 1.0 + x.hc_rich_slope * (1.0 - lam)
    d = lam - 1.0
    if d >= 2.0 * HC_DIP_CENTRE:
        return 1.0
    return 1.0 - x.hc_lean_dip * (1.0 - ((d - HC_DIP_CENTRE) / HC_DIP_CENTRE) ** 2)


@njit(cache=True)
def burned(lam: float, mis: float, sigma: float, hc_map: float, x):
    """Moles per mole fuel C (chem.products order) made at ``lam`` with the misfire share ``mis`` and
    the map's spread ``sigma`` and unburnt share ``hc_map`` at this point."""
    hcf = hc_map * hc_factor(lam, x)
    return chem.burned_gas(min(lam, x.lambda_max), sigma, 0.0, min(hcf, 0.9), mis, x.fuel_y, x.fuel_z)


@njit(cache=True, inline="always")
def charge_gas(lam: float, mis: float, sigma: float, hc_map: float, nox_map_ppm: float, x, out) -> None:
    """The gas of a charge at ``lam`` into the GAS record ``out``: lambda, wet fractions (NOx the
    map's dry ppm corrected for lambda, as a wet fraction) and molar mass."""
    gas = burned(lam, mis, sigma, hc_map, x)
    tot = 0.0
    for i in range(chem.N_SPECIES):
        tot += gas[i]
    out.lambda_ = lam
    out.x[CO] = gas[CO] / tot
    out.x[CO2] = gas[CO2] / tot
    out.x[H2] = gas[H2] / tot
    out.x[H2O] = gas[H2O] / tot
    out.x[O2] = gas[O2] / tot
    out.x[N2] = gas[N2] / tot
    out.x[HC] = gas[HC] / tot
    mm = 0.0
    for i in range(chem.N_SPECIES):
        mm += out.x[i] * molar_mass_kgpmol(i, x.fuel_y, x.fuel_z)
    out.x[NOX] = nox_map_ppm * nox_factor(lam, mis, x) * 1e-6 * (1.0 - out.x[H2O])  # wet NOx fraction (trace)
    out.molar_mass_kgpmol = mm
