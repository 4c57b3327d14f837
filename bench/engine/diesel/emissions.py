"""Diesel exhaust emissions with the transient correction of thesis section 4.4.

The thesis's correction: emission indices EI [g per kg fuel] are functions of lambda and the EGR
rate, found as trends in steady-state data (Figs. 4.7-4.10), so that a transient -- lambda and EGR
away from their stationary values at that speed and load (turbo lag, EGR shut in a load step) --
gives the emissions of the lambda and EGR it actually has, not of the stationary map point.
Here the indices are evaluated at the engine's instantaneous in-cylinder lambda and EGR_1
(eq. 4.13); the trend functions are ESTIMATES (E) shaped as the figures' text describes:

* CO  (Fig. 4.7): up below lambda 1.5 (too little oxygen) and up at high lambda (cold, poor
  oxidation), the high-lambda rise steeper with EGR;
* NOx (Fig. 4.8): down with EGR (lower combustion temperature and oxygen), highest at moderate lambda;
* HC  (Fig. 4.9): up at high lambda (over-leaning) and with EGR;
* PM  (Fig. 4.10): up at low lambda and at high EGR; at low EGR the trend of CO at low lambda.

Magnitudes (E): Euro 3-era passenger-car Diesel, e.g. EI_NOx ~ 10-30 g/kg without EGR,
EI_PM ~ 0.5-2 g/kg near the smoke limit (Heywood 1988 ch. 11; Stone, Introduction to IC Engines,
1999, ch. 4).

The gas record (``bench.gas.GAS``) takes the lean complete-combustion products of CH_y at lambda
(element balance, Heywood 1988 eq. 3.7 with lambda > 1) with CO and HC taken out of the CO2 (the
carbon they hold) and NOx as a trace, so the bench's analyser and TES bag read it as they read
the SI engine's gas.
"""

from __future__ import annotations

import math

from bench._jit import njit
from bench.engine.chemistry import stoich_o2
from bench.gas import M_C_KGPMOL as M_C
from bench.gas import M_H_KGPMOL as M_H
from bench.gas import M_N2_ATM_KGPMOL as M_N2  # (atmospheric nitrogen, Heywood 3.2: the 3.773 of air)
from bench.gas import M_NO_KGPMOL as M_NO
from bench.gas import M_O2_KGPMOL as M_O2
from bench.gas import M_O_KGPMOL as M_O
from bench.gas import N2_PER_O2
from bench.gas import CO, CO2, H2, H2O, HC, N2, NOX, O2

# kg/mol, from the element masses of bench.engine.chemistry (the SI engine's element balance)
M_CO, M_CO2, M_H2O = M_C + M_O, M_C + M_O2, 2.0 * M_H + M_O
M_NO2 = M_NO + M_O  # the EI of NOx counts it as NO2 (EU convention)


@njit(cache=True, inline="always")
def ei_co(lam: float, egr: float) -> float:
    """CO emission index, g/kg fuel (E; Fig. 4.7's trend)."""
    hi = max(lam - 1.5, 0.0)
    return 3.0 + 90.0 * math.exp(-(lam - 1.0) / 0.15) + 4.0 * (1.0 + 4.0 * egr) * hi ** 1.3


@njit(cache=True, inline="always")
def ei_nox(lam: float, egr: float) -> float:
    """NOx emission index (as NO2), g/kg fuel (E; Fig. 4.8's trend)."""
    r = lam / 1.8
    return 28.0 * r * math.exp(1.0 - r) * math.exp(-6.0 * egr)


@njit(cache=True, inline="always")
def ei_hc(lam: float, egr: float) -> float:
    """HC emission index (C1 basis, CH_y), g/kg fuel (E; Fig. 4.9's trend)."""
    return 0.6 + 0.35 * (1.0 + 5.0 * egr) * max(lam - 1.5, 0.0) ** 1.2


@njit(cache=True, inline="always")
def ei_pm(lam: float, egr: float) -> float:
    """Particulate emission index, g/kg fuel (E; Fig. 4.10's trend)."""
    return (0.12 + 2.5 * math.exp(-(lam - 1.1) / 0.25)) * (1.0 + 6.0 * egr * egr + 1.5 * egr)


@njit(cache=True)
def charge_gas(lam: float, egr: float, y_hc: float, out) -> float:
    """Fill the GAS record ``out`` (mole fractions, molar mass, lambda) for Diesel fuel CH_y burnt
    at ``lam`` (> 1 expected; richer is clipped to 1) with the emission indices at (lam, egr);
    returns the exhaust moles per kg of fuel."""
    lm = max(lam, 1.0)
    m_fuel_c1 = M_C + y_hc * M_H  # kg per mol C1
    per_kg = 1.0 / m_fuel_c1  # mol C per kg fuel
    a = stoich_o2(y_hc, 0.0)  # O2 per C1 of CH_y
    n_o2 = per_kg * (lm - 1.0) * a
    n_n2 = per_kg * N2_PER_O2 * lm * a
    n_co = ei_co(lam, egr) * 1e-3 / M_CO
    n_hc = ei_hc(lam, egr) * 1e-3 / m_fuel_c1
    n_nox = ei_nox(lam, egr) * 1e-3 / M_NO2
    n_co2 = max(per_kg - n_co - n_hc, 0.0)
    n_h2o = (per_kg - n_hc) * y_hc / 2.0  # the unburnt HC keeps its hydrogen ...
    n_o2 = n_o2 + 0.5 * n_co + n_hc * a  # ... and CO and HC their unused oxygen
    total = n_co2 + n_h2o + n_o2 + n_n2 + n_co + n_hc + n_nox
    for i in range(out.x.shape[0]):
        out.x[i] = 0.0
    out.x[CO2] = n_co2 / total
    out.x[H2O] = n_h2o / total
    out.x[O2] = n_o2 / total
    out.x[N2] = n_n2 / total
    out.x[CO] = n_co / total
    out.x[HC] = n_hc / total
    out.x[NOX] = n_nox / total
    out.x[H2] = 0.0
    mm = (n_co2 * M_CO2 + n_h2o * M_H2O + n_o2 * M_O2 + n_n2 * M_N2 + n_co * M_CO
          + n_hc * m_fuel_c1 + n_nox * M_NO) / total  # (the gas carries NOx as NO)
    out.molar_mass_kgpmol = mm
    out.lambda_ = lam
    return total
