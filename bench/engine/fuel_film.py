"""Wall wetting: the intake-port fuel film (thesis eq. 5.12-5.13, Aquino type).

A fraction X of the injected fuel lands on the port walls; the film evaporates with time
constant tau:

    dm_f/dt = X m_fi - m_f / tau            (eq. 5.12)
    m_fc    = m_fi - dm_f/dt                (eq. 5.13, fuel into the cylinder by mass balance)

X and tau may depend on manifold pressure and speed (SPEC 16; rusEFI-style multipliers, all
estimates): X = X0 + dX/dp (p - p_ref), clipped to [0, 0.95]; tau = tau0 (p / p_ref)^a (n_ref /
n)^b, at least 1 ms. The step is exact for inputs held over it:
m_f(t + dt) = m_f a + X m_fi tau (1 - a), a = exp(-dt / tau).

Constants: a :data:`FILM` record; per step size a :data:`FILM_COEFFS` record (with both
exponents 0, the thesis baseline, tau is the same everywhere and exp(-dt / tau) is found once).
"""

from __future__ import annotations

import math

import numpy as np

from bench._jit import njit

FILM = np.dtype([
    ("x", "f8"),  # X at p_ref
    ("x_per_Pa", "f8"),  # dX/dp
    ("p_ref_Pa", "f8"),
    ("tau_s", "f8"),  # tau at p_ref, n_ref
    ("speed_ref_rpm", "f8"),
    ("tau_map_exponent", "f8"),  # a
    ("tau_speed_exponent", "f8"),  # b
])
FILM_COEFFS = np.dtype([
    ("constant", np.int64),  # 1: tau independent of MAP and speed (both exponents 0)
    ("tau_s", "f8"),  # that tau ...
    ("decay", "f8"),  # ... and exp(-dt / tau) (0 when not constant)
])


@njit(cache=True)
def film_x(p_man: float, f) -> float:
    """X at manifold pressure ``p_man`` (Pa)."""
    x = f.x + f.x_per_Pa * (p_man - f.p_ref_Pa)
    return min(max(x, 0.0), 0.95)


@njit(cache=True)
def film_tau_s(p_man: float, omega: float, f) -> float:
    """tau at manifold pressure ``p_man`` (Pa) and speed ``omega`` (rad/s)."""
    n_rpm = max(omega, 1.0) * 30.0 / math.pi
    tau = f.tau_s * (max(p_man, 1.0) / f.p_ref_Pa) ** f.tau_map_exponent * (f.speed_ref_rpm / n_rpm) ** f.tau_speed_exponent
    return max(tau, 1e-3)


@njit(cache=True)
def film_coeffs(f, fc, dt: float) -> None:
    """Fill the FILM_COEFFS record ``fc`` for steps of ``dt``."""
    # x ** 0 is exactly 1 for every x, so with both exponents 0 tau is the same at every MAP and speed
    const = f.tau_map_exponent == 0.0 and f.tau_speed_exponent == 0.0
    tau = film_tau_s(f.p_ref_Pa, f.speed_ref_rpm * math.pi / 30.0, f)
    fc.constant = 1 if const else 0
    fc.tau_s = tau
    fc.decay = math.exp(-dt / tau) if const else 0.0


@njit(cache=True, inline="always")
def film_step(film_kg: float, m_inj: float, p_man: float, omega: float, dt: float, f, fc):
    """One step of eq. 5.12-5.13 with the inputs held: (film mass after it, fuel into the
    cylinder over it, >= 0)."""
    xf = film_x(p_man, f)
    if fc.constant != 0:
        tau, a = fc.tau_s, fc.decay
    else:
        tau = film_tau_s(p_man, omega, f)
        a = math.exp(-dt / tau)
    film_new = film_kg * a + xf * m_inj * tau * (1.0 - a)
    m_cyl = m_inj - (film_new - film_kg) / dt  # mass balance: injected = cylinder + change of film
    if m_cyl < 0.0:
        m_cyl = 0.0
    return film_new, m_cyl


@njit(cache=True)
def film_steady_kg(m_inj: float, p_man: float, omega: float, f) -> float:
    """The settled film (dm_f/dt = 0): X m_fi tau."""
    return film_x(p_man, f) * m_inj * film_tau_s(p_man, omega, f)
