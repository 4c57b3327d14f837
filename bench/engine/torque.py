"""Engine torque from the air map corrected for lambda (thesis eq. 5.9-5.11; app. E eq. 10, Fig. 5.3).

The stationary map gives the brake torque at lambda = 1 over (air flow, speed) (eq. 5.11) and the
motoring loss (friction + pumping). The indicated part, map torque + loss, is corrected for the
actual lambda; the loss stays:

    M = (M_map + M_loss) f(lambda) (1 - misfire) - M_loss

f: slight gain just rich of 1 (a parabola peaking at ``rich_peak_lambda``), fuel-limited fall
lean (1/lambda with an efficiency gain), times the share of cycles that fire (misfire rises
logistically around lambda ~ 1.5 and below the rich limit ~ 0.55,
``bench.engine.chemistry.misfire_fraction``). A stalled engine
(or one at standstill) gives the loss only (or nothing at standstill).
"""

from __future__ import annotations

import numpy as np

from bench._jit import njit
from bench.engine.chemistry import misfire_fraction

TORQUE = np.dtype([
    ("rich_peak_lambda", "f8"), ("rich_peak_gain", "f8"),  # E: Fig. 5.3 shape
    ("lean_gain", "f8"),  # lean-side efficiency gain
    ("misfire_lambda", "f8"), ("misfire_width", "f8"),  # misfire: 50 % at this lambda, logistic width
    ("misfire_rich_lambda", "f8"), ("misfire_rich_width", "f8"),  # and the rich limit's
    ("lhv_J_per_kg", "f8"),  # the fuel's lower heating value (brake efficiency)
])


@njit(cache=True)
def lambda_factor(lam: float, mis: float, q) -> float:
    """f(lambda) (1 - misfire) with the misfire share ``mis`` at ``lam`` given."""
    if lam <= 1.0:
        lp = q.rich_peak_lambda
        s = (lam - lp) / (1.0 - lp)
        f = 1.0 + q.rich_peak_gain * (1.0 - s * s)
        f = max(f, 0.0)
    else:
        f = (1.0 / lam) * (1.0 + q.lean_gain * (1.0 - 1.0 / lam))
    return f * (1.0 - mis)


@njit(cache=True)
def lambda_torque_factor(lam: float, q) -> float:
    """Fig. 5.3 / app. E eq. 10: slight gain just rich of 1, fuel-limited fall lean, fast drop from
    misfire near lambda 1.5. Multiplies the indicated torque."""
    return lambda_factor(lam, misfire_share(lam, q), q)


@njit(cache=True, inline="always")
def misfire_share(lam: float, q) -> float:
    """The share of cycles that misfire at ``lam`` (lean and rich limits of the TORQUE record)."""
    return misfire_fraction(lam, q.misfire_lambda, q.misfire_width, q.misfire_rich_lambda, q.misfire_rich_width)


@njit(cache=True, inline="always")
def engine_torque_Nm(m_map: float, loss: float, lam: float, mis: float, omega: float, stalled: bool, q) -> float:
    """The brake-side engine torque (eq. 5.11 + eq. 10)."""
    if stalled or omega <= 0.0:
        return -loss if omega > 0.0 else 0.0
    return (m_map + loss) * lambda_factor(lam, mis, q) - loss


@njit(cache=True, inline="always")
def brake_efficiency(torque_Nm: float, omega: float, m_fuel_kgps: float, q) -> float:
    """Brake power over the fuel's heat flow, M omega / (m_fuel LHV); 0 without fuel or power."""
    fuel_W = m_fuel_kgps * q.lhv_J_per_kg
    power_W = torque_Nm * omega
    return power_W / fuel_W if fuel_W > 0.0 and power_W > 0.0 else 0.0
