"""Engine-out exhaust composition from lambda by element balance (SPEC 3, Emissions).

Fuel CH_y O_z burns with air, O2 + 3.773 N2 with N2 Heywood's "atmospheric nitrogen" (N2 and
the argon of air, 28.16 g/mol; Heywood, Internal Combustion Engine Fundamentals, 1988, sec. 3.2):
AFs = 14.60 for CH1.87. Per mole of fuel carbon the stoichiometric O2 demand is
``a_s = 1 + y/4 - z/2`` (Heywood, eq. 3.5).

* lean parcel (lambda >= 1): CO2 = 1, H2O = y/2, O2 = (lambda - 1) a_s
* rich parcel: the O2 deficit leaves CO + H2 = 2 a_s (1 - lambda), split by the
  water-gas shift equilibrium K = [CO][H2O] / ([CO2][H2]) = 3.5 (frozen near
  1700 K; Heywood section 4.9.2), a quadratic in CO.

A real engine at lambda = 1 shows CO and O2 at once, because cylinders and cycles
do not all burn at the mean lambda. That spread is modelled as a normal
distribution of parcel lambda (std ``sigma``) integrated with 7-point
Gauss-Hermite quadrature (parcels richer than ``LAMBDA_RICH_LIMIT`` are left out together
with their mirror node and the weights renormalised over the rest: the quadrature stays
symmetric, so its mean lambda, and with it the oxygen, stays exact), plus a fraction ``slip``
of the air that passes the cylinder unburnt (valve-overlap scavenging and leaks: the thesis's own
explanation of O2 in Table 6.1; zero in the shipped model). The spread and the
unburnt share are fitted per map point so that CO and HC at lambda = 1 equal the
stationary table; O2 follows from the balance (see stationary_map.py). HC is
carried on a C1 basis and reported as ppm C3 (propane equivalent), the way an
FID analyser is calibrated.
Misfire (lean limit, Fig. 5.3) passes both the air and the fuel of the misfired
share: the fuel as HC, the air as O2. Every parcel is balanced, so every mixture is.

All functions are scalar and numba-compatible.
"""

from __future__ import annotations

import math

import numpy as np

from bench._jit import njit
from bench.gas import M_AIR_KGPMOL, M_N2_ATM_KGPMOL, M_O2_KGPMOL, N2_PER_O2, hc_molar_mass_kgpmol

K_WGS = 3.5  # water-gas shift equilibrium constant [CO][H2O] / ([CO2][H2]) (Heywood 4.9.2)
# the rich limit of a burning parcel, lambda (E: an estimate, the rich end of SI combustion; the
# same value as the default of engine.torque.misfire_rich_lambda, where whole charges misfire).
# The element balance itself holds down to lambda = (1 - z) / (2 a_s) (0.34 for CH1.87: all the
# oxygen in CO, no H2O); the spread's tail is cut here, well above that. Parcels richer than
# this are left out of the quadrature (burned_gas).
LAMBDA_RICH_LIMIT = 0.55

# 7-point Gauss-Hermite (probabilists' normalisation: weights sum to 1, nodes in std units)
_GH_NODES = np.array([-3.7504397, -2.3667594, -1.1544054, 0.0, 1.1544054, 2.3667594, 3.7504397])
_GH_WEIGHTS = np.array([0.000548269810, 0.0307571239, 0.240123179, 0.457142857, 0.240123179, 0.0307571239, 0.000548269810])
_GH_WEIGHTS = _GH_WEIGHTS / _GH_WEIGHTS.sum()  # exactly 1, so the quadrature keeps the element balance

# the product vectors are in the bench's one species order (bench.gas.Species), NOx left out
# (a trace from the map, not part of the element balance)
from bench.gas import CO, CO2, DRY_UNIT_FACTOR, H2, H2O, HC, N2, O2  # noqa: E402
from bench.gas import N_BURNED as N_SPECIES  # noqa: E402


@njit(cache=True)
def stoich_o2(y: float, z: float) -> float:
    return 1.0 + y / 4.0 - z / 2.0


@njit(cache=True)
def afr_stoich(y: float, z: float) -> float:
    """Stoichiometric air/fuel mass ratio of CH_yO_z (about 14.6 for y = 1.87, z = 0)."""
    a = stoich_o2(y, z)
    return a * (M_O2_KGPMOL + N2_PER_O2 * M_N2_ATM_KGPMOL) / hc_molar_mass_kgpmol(y, z)


@njit(cache=True)
def _wgs_co(d: float, y: float) -> float:
    """CO of a rich parcel (per mole fuel C) whose O2 deficit leaves ``d`` = CO + H2.

    Water-gas shift equilibrium c (y/2 - d + c) = K (1 - c)(d - c):
    (1-K) c^2 + (y/2 - d + K + K d) c - K d = 0, root in [0, min(1, d)].
    """
    qa = 1.0 - K_WGS
    qb = y / 2.0 - d + K_WGS + K_WGS * d
    qc = -K_WGS * d
    disc = qb * qb - 4.0 * qa * qc
    c = (-qb - math.sqrt(max(disc, 0.0))) / (2.0 * qa)
    if c < 0.0 or c > min(1.0, d):
        c = (-qb + math.sqrt(max(disc, 0.0))) / (2.0 * qa)
    return min(max(c, 0.0), min(1.0, d))


@njit(cache=True)
def misfire_fraction(lam: float, lam_50: float, width: float, rich_lam_50: float = 0.0,
                     rich_width: float = 1.0) -> float:
    """Share of misfiring cycles: a logistic rise lean around ``lam_50`` (Fig. 5.3: lambda ~ 1.5)
    and, independently, rich below ``rich_lam_50`` (a charge too rich to ignite):
    1 - (1 - lean)(1 - rich)."""
    lean = 1.0 / (1.0 + math.exp(-(lam - lam_50) / width))
    rich = 1.0 / (1.0 + math.exp((lam - rich_lam_50) / rich_width)) if rich_lam_50 > 0.0 else 0.0
    return 1.0 - (1.0 - lean) * (1.0 - rich)


@njit(cache=True)
def burned_gas(lam: float, sigma: float, slip: float, hc_frac: float, misfire: float, y: float,
               z: float) -> tuple[float, float, float, float, float, float, float]:
    """``products`` as a tuple (CO, CO2, H2, H2O, O2, N2, HC) instead of into an array (the
    engine step uses it: nothing allocated, no array passed)."""
    a_s = stoich_o2(y, z)
    air_o2 = lam * a_s  # O2 supplied per mole fuel C
    n2 = air_o2 * N2_PER_O2
    # misfired share: its fuel as HC, its air as O2
    hc = misfire
    o2 = misfire * air_o2
    fire = 1.0 - misfire
    # air slipping past combustion stays O2
    o2 += fire * slip * air_o2
    # fuel escaping as HC in firing cycles does not consume its oxygen
    burn_c = fire * (1.0 - hc_frac)
    hc += fire * hc_frac
    if burn_c <= 0.0:
        o2 += fire * (1.0 - slip) * air_o2
        return 0.0, 0.0, 0.0, 0.0, o2, n2, hc
    lam_b = lam * (1.0 - slip) / (1.0 - hc_frac)
    # burned products of the parcels, summed with the Gauss-Hermite weights
    # a parcel richer than LAMBDA_RICH_LIMIT leaves out itself and its mirror node (the centre
    # stays); the weights of the rest are renormalised: symmetric, so sum w lam_k = lam_b exactly
    w_sum = 0.0
    for k in range(7):
        if k == 3 or lam_b * (1.0 - sigma * abs(_GH_NODES[k])) >= LAMBDA_RICH_LIMIT:
            w_sum += _GH_WEIGHTS[k]
    b_co = b_co2 = b_h2 = b_h2o = b_o2 = 0.0
    for k in range(7):
        if k != 3 and lam_b * (1.0 - sigma * abs(_GH_NODES[k])) < LAMBDA_RICH_LIMIT:
            continue
        lam_k = lam_b * (1.0 + sigma * _GH_NODES[k])
        w = _GH_WEIGHTS[k] / w_sum
        if lam_k >= 1.0:  # lean parcel: CO2, H2O and the O2 left over
            b_co2 += w
            b_h2o += w * y / 2.0
            b_o2 += w * (lam_k - 1.0) * a_s
        else:  # rich parcel: the O2 deficit leaves CO + H2, split by the water-gas shift
            d = 2.0 * a_s * (1.0 - lam_k)
            c = _wgs_co(d, y)
            h = d - c
            b_co += w * c
            b_co2 += w * (1.0 - c)
            b_h2 += w * h
            b_h2o += w * (y / 2.0 - h)
    # N2 already counted
    # z: oxygen in the fuel is part of a_s; hydrogen of the HC share is carried with HC
    return burn_c * b_co, burn_c * b_co2, burn_c * b_h2, burn_c * b_h2o, o2 + burn_c * b_o2, n2, hc


@njit(cache=True)
def products(lam: float, sigma: float, slip: float, hc_frac: float, misfire: float, y: float, z: float,
             out: np.ndarray) -> None:
    """Moles of CO, CO2, H2, H2O, O2, N2, HC(C1) per mole of fuel carbon, wet.

    ``hc_frac`` is the share of fuel carbon leaving unburnt as HC in firing cycles,
    ``misfire`` the share of cycles that do not burn at all.
    """
    p = burned_gas(lam, sigma, slip, hc_frac, misfire, y, z)
    for i in range(N_SPECIES):
        out[i] = p[i]


@njit(cache=True)
def dry_fractions(p: np.ndarray, out: np.ndarray) -> float:
    """Dry mole fractions (water removed) of ``p``; returns the dry moles per mole C."""
    dry = 0.0
    for i in range(N_SPECIES):
        if i != H2O:
            dry += p[i]
    for i in range(N_SPECIES):
        out[i] = 0.0 if i == H2O else p[i] / dry
    return dry


def composition(lam: float, sigma: float = 0.0, slip: float = 0.0, hc_frac: float = 0.0, misfire: float = 0.0,
                y: float = 1.87, z: float = 0.0) -> dict[str, float]:
    """Python helper: dry composition in %/ppm (for tests, calibration and reports)."""
    p = np.zeros(N_SPECIES)
    products(lam, sigma, slip, hc_frac, misfire, y, z, p)
    d = np.zeros(N_SPECIES)
    dry_fractions(p, d)
    names = {CO: "co_pct", CO2: "co2_pct", H2: "h2_pct", O2: "o2_pct", N2: "n2_pct", HC: "hc_ppm"}
    return {name: DRY_UNIT_FACTOR[i] * d[i] for i, name in names.items()}


@njit(cache=True, inline="always")
def dilute_with_air(g, fraction: float) -> None:
    """Mix ambient (dry) air into the GAS record ``g`` in place: ``fraction`` of the moles are air
    (a leak into a sampling line). Mole fractions and molar mass mix linearly; the density follows
    the molar mass (same pressure and temperature); lambda and made_s stay those of the charge."""
    if fraction <= 0.0:
        return
    keep = 1.0 - fraction
    for i in range(g.x.shape[0]):
        g.x[i] *= keep
    g.x[O2] += fraction / (1.0 + N2_PER_O2)
    g.x[N2] += fraction * N2_PER_O2 / (1.0 + N2_PER_O2)
    m_old = g.molar_mass_kgpmol
    g.molar_mass_kgpmol = keep * m_old + fraction * M_AIR_KGPMOL
    if m_old > 0.0:
        g.density_kgpm3 *= g.molar_mass_kgpmol / m_old
