"""The crank: J dw/dt = M_engine - M_brake (SPEC 3), never backwards, stall below a speed.

J is the whole rotating inertia on the crank (engine + brake on the bench). An ideal dyno holds
the speed instead (``held_speed_rpm`` not NaN). Below ``stall_omega`` a free-running engine
stalls: it stays stalled (no fuel, no combustion torque) until it is reset.
Explicit Euler on the torques of the step (the manifold, the stiff part, is implicit).
"""

from __future__ import annotations

import math

import numpy as np

from bench._jit import njit

CRANK = np.dtype([
    ("stall_omega", "f8"),  # rad/s
    ("inertia_kgm2", "f8"),  # engine + brake
    ("max_omega", "f8"),  # rad/s: beyond it the step reports a numerical fault
])


@njit(cache=True, inline="always")
def crank_step(omega: float, torque_Nm: float, load_Nm: float, held_speed_rpm: float, dt: float, stalled: bool, k):
    """(speed after the step in rad/s, stalled)."""
    if held_speed_rpm == held_speed_rpm:  # not NaN: ideal speed
        omega_new = held_speed_rpm * math.pi / 30.0
    else:
        omega_new = omega + dt * (torque_Nm - load_Nm) / k.inertia_kgm2
        if omega_new < 0.0:
            omega_new = 0.0
    if not stalled and omega_new < k.stall_omega and held_speed_rpm != held_speed_rpm:
        stalled = True
    return omega_new, stalled
