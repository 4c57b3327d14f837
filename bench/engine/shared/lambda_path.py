"""The lambda delays from the cylinder to the sensor (thesis eq. 5.15-5.18).

* engine cycle (eq. 5.16): a charge leaves the cylinder 4 pi of crank angle after it was inducted,
  so the delay is 4 pi / omega at constant speed -- here a delay line on the cumulative crank
  angle carrying the charge's whole gas record (lambda, composition, molar mass, mass flow);
* plug flow to the sensor (eq. 5.17-5.18): a parcel reaches the sensor when the exhaust volume
  that left the port since equals the volume ``V`` between them, t = V rho / m_dot at constant
  flow -- a delay line on the cumulative exhaust volume (a true variable delay: a parcel keeps
  its lambda until it arrives). Eq. 5.18 defines rho as the inlet-manifold density (its V a fitted,
  effective volume); by default V is the pipe's own volume, filled with exhaust gas, so the engine
  uses the exhaust density at the pipe (``exhaust_gas.density_kgpm3``: its pressure and molar mass and a
  fixed temperature, ``engine.lambda_path.exhaust_temperature_K`` = 900 K, the step having no
  pipe-gas temperature). ``engine.lambda_path.plug_flow_density = "inlet_manifold"`` takes eq. 5.18
  as printed: rho = p_im / (R T_im) (:func:`plug_flow_density_kgpm3`).

Both are ``bench.numerics.delay`` lines; the first-order sensor that follows is the ECU's
(``bench.engine.ecu.lambda_control``) or the broadband meter's (``bench.instruments``).
"""

from __future__ import annotations

import math

import numpy as np

from bench._jit import njit
from bench.gas import gas_copy, gas_lerp
from bench.numerics.delay import delay_lerp1, delay_locate, delay_push

CYCLE_RAD = 4.0 * math.pi  # one four-stroke cycle of crank angle
CYCLE_MIN_STEP_RAD = 4.0 * math.pi / 4000.0  # row spacing of the cycle line
EXHAUST_ROWS_PER_VOLUME = 2000.0  # row spacing of the plug-flow line: volume / 2000


@njit(cache=True, inline="always")
def cycle_delay(coords: np.ndarray, rows: np.ndarray, hdr, theta: float, omega: float, dt: float, charge,
                out) -> float:
    """Push the charge inducted at crank angle ``theta``, advance the crank over the step and read
    the gas that leaves the cylinder now (inducted one cycle earlier) into ``out``; returns the crank
    angle after the step."""
    i = delay_push(coords, hdr, theta, CYCLE_MIN_STEP_RAD)
    gas_copy(rows[i], charge)
    theta += omega * dt
    gas_lerp(out, rows, delay_locate(coords, hdr, theta - CYCLE_RAD))
    return theta


@njit(cache=True, inline="always")
def plug_flow_density_kgpm3(inlet_manifold: int, manifold_pressure_Pa: float, rt_manifold_J_per_kg: float,
                            exhaust_density_kgpm3: float) -> float:
    """The rho of eq. 5.18, t = V rho / m_dot: the inlet manifold's p / (R T) (eq. 5.7) as the thesis
    prints it when ``inlet_manifold`` is 1, else the exhaust gas's own density."""
    if inlet_manifold != 0:
        return manifold_pressure_Pa / rt_manifold_J_per_kg
    return exhaust_density_kgpm3


@njit(cache=True, inline="always")
def plug_flow(coords: np.ndarray, values: np.ndarray, hdr, volume_m3: float, volume_flow_m3ps: float, dt: float,
              value: float, pipe_m3: float):
    """Advance the cumulative exhaust volume by the step's volume flow, push ``value`` (leaving the
    port now) and read the value arriving at the end of a pipe of ``pipe_m3``: (volume, value)."""
    v = volume_m3 + volume_flow_m3ps * dt
    i = delay_push(coords, hdr, v, pipe_m3 / EXHAUST_ROWS_PER_VOLUME)
    values[i] = value
    return v, delay_lerp1(values, delay_locate(coords, hdr, v - pipe_m3))
