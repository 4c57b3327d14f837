"""Air path of the SI engine: throttle, intake manifold, pumping (thesis eq. 5.1-5.8).

* throttle flow, eq. 5.1-5.3: m_dot = C_D A p_up / sqrt(R T_up) Psi(p_down / p_up), choked below
  the critical ratio (0.5283 for kappa 1.4), subcritical above, and above ``lin_ratio`` the
  tangent through (1, 0) so the slope stays finite at pressure ratio 1; reverse flow (manifold
  above ambient) by the same law with the roles swapped;
* plate area, SPEC 3: A(phi) = (pi D^2 / 4)(1 - cos phi / cos phi0) + the leak (idle) area;
* pumping, eq. 5.4-5.5 and 5.7: m_dot = rho eta_v V_d omega / (4 pi), rho = p / (R T), with
  eta_v = the WOT table over speed x the ideal-cycle residual-gas factor over MAP,
  (r_c - (p_e / p_i)^(1/kappa)) / (r_c - 1) (Heywood 6.2);
* manifold, eq. 5.6-5.8: dm/dt = m_throttle - m_engine with m = p V / (R T), integrated by
  backward Euler (stiff near pressure ratio 1), solved by safeguarded Newton.

The constants are an :data:`AIR` record; :func:`derive` fills its derived part (the Psi
constants, sqrt(R T), V / (R T), ...) once, so the step evaluates none of them.
"""

from __future__ import annotations

import math

import numpy as np

from bench._jit import njit

AIR = np.dtype([
    ("p_amb_Pa", "f8"), ("t_amb_K", "f8"), ("r_air_J_per_kgK", "f8"), ("kappa", "f8"),
    ("v_man_m3", "f8"), ("t_man_K", "f8"), ("v_d_m3", "f8"),
    ("area_full_m2", "f8"), ("cos_phi0", "f8"), ("phi0_rad", "f8"), ("leak_area_m2", "f8"),
    ("cd", "f8"), ("lin_ratio", "f8"), ("pe_residual_Pa", "f8"), ("r_c", "f8"),
    # derived by derive():
    ("psi_crit", "f8"),  # critical pressure ratio (eq. 5.1)
    ("psi_choked", "f8"),  # Psi below it (eq. 5.2)
    ("inv_kappa", "f8"),  # 1 / kappa
    ("sub_exp", "f8"),  # (kappa - 1) / kappa
    ("sub_fac", "f8"),  # 2 kappa / (kappa - 1)
    ("psi_lin", "f8"),  # Psi(lin_ratio), start of the tangent through (1, 0)
    ("r_c_m1", "f8"),  # r_c - 1
    ("sqrt_rt_amb", "f8"),  # sqrt(R T) upstream, forward flow (eq. 5.2)
    ("sqrt_rt_man", "f8"),  # sqrt(R T) upstream, reverse flow
    ("rt_man", "f8"),  # R T_man: rho = p / (R T) (eq. 5.7)
    ("k_man_kg_per_Pa", "f8"),  # V / (R T): manifold mass per Pa (eq. 5.8)
])


@njit(cache=True)
def derive(a) -> None:
    """Fill the derived constants of the AIR record ``a`` from its parameters."""
    kappa = a.kappa
    r = a.lin_ratio
    a.psi_crit = (2.0 / (kappa + 1.0)) ** (kappa / (kappa - 1.0))
    a.psi_choked = math.sqrt(kappa) * (2.0 / (kappa + 1.0)) ** ((kappa + 1.0) / (2.0 * (kappa - 1.0)))
    a.inv_kappa = 1.0 / kappa
    a.sub_exp = (kappa - 1.0) / kappa
    a.sub_fac = 2.0 * kappa / (kappa - 1.0)
    a.psi_lin = r ** (1.0 / kappa) * math.sqrt(2.0 * kappa / (kappa - 1.0) * (1.0 - r ** ((kappa - 1.0) / kappa)))
    a.r_c_m1 = a.r_c - 1.0
    a.sqrt_rt_amb = math.sqrt(a.r_air_J_per_kgK * a.t_amb_K)
    a.sqrt_rt_man = math.sqrt(a.r_air_J_per_kgK * a.t_man_K)
    a.rt_man = a.r_air_J_per_kgK * a.t_man_K
    a.k_man_kg_per_Pa = a.v_man_m3 / (a.r_air_J_per_kgK * a.t_man_K)


@njit(cache=True)
def throttle_area_m2(phi_deg: float, a) -> float:
    """A(phi) = (pi D^2/4)(1 - cos(phi)/cos(phi0)) + leak (SPEC 3 plate-area law)."""
    phi = max(math.radians(phi_deg), a.phi0_rad)
    phi = min(phi, 0.5 * math.pi)
    return a.area_full_m2 * (1.0 - math.cos(phi) / a.cos_phi0) + a.leak_area_m2


@njit(cache=True)
def psi(ratio: float, a) -> float:
    """Psi(Pi) of eq. 5.2/5.3 so that m_dot = C_D A p_up / sqrt(R T) Psi: choked below the critical
    ratio (eq. 5.1), subcritical above; above ``lin_ratio`` the tangent through (1, 0); 0 at 1."""
    if ratio >= 1.0:
        return 0.0
    if ratio <= a.psi_crit:
        return a.psi_choked
    if ratio > a.lin_ratio:
        return a.psi_lin * (1.0 - ratio) / (1.0 - a.lin_ratio)
    return ratio ** a.inv_kappa * math.sqrt(a.sub_fac * (1.0 - ratio ** a.sub_exp))


@njit(cache=True)
def throttle_flow_kgps(area_m2: float, p_up: float, p_down: float, a) -> float:
    """Mass flow through the throttle (eq. 5.2/5.3); negative (reverse) when p_down > p_up."""
    if p_down <= p_up:
        return a.cd * area_m2 * p_up / a.sqrt_rt_amb * psi(p_down / p_up, a)
    return -a.cd * area_m2 * p_down / a.sqrt_rt_man * psi(p_up / p_down, a)


@njit(cache=True)
def eta_v(wot: float, p_man: float, a) -> float:
    """Volumetric efficiency from its WOT value ``wot`` at this speed and the residual-gas factor
    over MAP, (r_c - (p_e/p_i)^(1/kappa)) / (r_c - 1) (Heywood 6.2), = wot at p_i = p_e."""
    pr = a.pe_residual_Pa / max(p_man, 1.0)
    f = (a.r_c - pr ** a.inv_kappa) / a.r_c_m1
    return wot * max(f, 0.05)


@njit(cache=True)
def charge_flow_kgps(omega: float, p_man: float, eta: float, a) -> float:
    """m_dot = rho eta_v V_d omega / (4 pi), rho = p / (R T) (eq. 5.4-5.5) at the volumetric
    efficiency ``eta`` (the engine's, :func:`eta_v`, or an ECU's logged VE)."""
    rho = p_man / a.rt_man
    return rho * eta * a.v_d_m3 * omega / (4.0 * math.pi)


@njit(cache=True)
def pumping_flow_kgps(omega: float, p_man: float, wot: float, a) -> float:
    """The engine's pumping flow (eq. 5.4-5.5, 5.7), ``wot`` the WOT eta_v at ``omega``."""
    return charge_flow_kgps(omega, p_man, eta_v(wot, p_man, a), a)


@njit(cache=True, inline="always")
def solve_manifold(p_old: float, area: float, omega: float, dt: float, a, wot: float):
    """Backward Euler of eq. 5.6/5.8: (p - p_old) V/(R T) = dt (m_th(p) - m_e(p)), g increasing in
    p; returns (p, throttle flow at p, pumping flow at p). The flows of the last residual are
    reused when it converged there."""
    k = a.k_man_kg_per_Pa
    lo = 1.0
    hi = max(p_old, a.p_amb_Pa) * 1.5 + 1000.0
    p = p_old
    for _ in range(60):
        m_th = throttle_flow_kgps(area, a.p_amb_Pa, p, a)
        m_e = pumping_flow_kgps(omega, p, wot, a)
        g = (p - p_old) * k - dt * (m_th - m_e)
        if abs(g) < 1e-13:
            return p, m_th, m_e
        if g > 0.0:
            hi = p
        else:
            lo = p
        h = max(1e-3, 1e-6 * p)
        g2 = (p + h - p_old) * k - dt * (throttle_flow_kgps(area, a.p_amb_Pa, p + h, a)
                                         - pumping_flow_kgps(omega, p + h, wot, a))
        dg = (g2 - g) / h
        pn = p - g / dg if dg > 0.0 else 0.5 * (lo + hi)
        if pn <= lo or pn >= hi:
            pn = 0.5 * (lo + hi)
        if abs(pn - p) < 1e-9 * max(p, 1.0):
            p = pn
            break
        p = pn
    return p, throttle_flow_kgps(area, a.p_amb_Pa, p, a), pumping_flow_kgps(omega, p, wot, a)


def flow_function(ratio: float, kappa: float, lin_ratio: float) -> float:
    """Psi(Pi) of eq. 5.2/5.3 for a ``kappa`` and ``lin_ratio`` (Python convenience: :func:`psi`
    on an AIR record with those constants)."""
    a = np.zeros(1, AIR).view(np.recarray)[0]
    a.kappa, a.lin_ratio = kappa, lin_ratio
    a.r_air_J_per_kgK = a.t_amb_K = a.t_man_K = a.r_c = 1.0
    derive(a)
    return float(psi(ratio, a))
