"""The lambda path driven by a log's inputs (SPEC 12): fuel film, delays, sensor.

Given port air flow, injected fuel (or the ECU's own metering), crank speed and manifold
pressure on a uniform time grid, :func:`simulate` returns the lambda a broadband meter at the
log's sensor would read. It is the engine model's own chain (``bench.engine.core``), with the
air path replaced by the log's measured inputs:

* wall wetting, Aquino type (thesis eq. 5.12-5.13): dm_f/dt = X m_fi - m_f / tau,
  m_fc = m_fi - dm_f/dt, integrated exactly for inputs held over a step; X and tau may
  depend on manifold pressure and speed like ``bench.engine.core.film_params``:
  X = X0 + dX/dp (p - p_ref), tau = tau0 (p / p_ref)^a (n_ref / n)^b;
* in-cylinder lambda = m_air / (AFs m_fc) (eq. 5.15);
* engine-cycle delay 4 pi / omega on the crank-angle coordinate (eq. 5.16);
* variable plug-flow transport delay (eq. 5.17-5.18): a parcel leaves the port and reaches
  the sensor when the exhaust mass that has flowed since equals V rho. With the exhaust
  density held constant (an approximation: it moves with the molar mass, a few % rich) the
  delay is parameterised by its value ``transport_delay_s`` at a reference exhaust flow
  ``m_ref``: the parcel arrives when int m_exh dt / m_ref = transport_delay_s;
* a constant dead time (meter electronics, logging), the meter's measuring range (its input is
  clipped to [meter_min, meter_max], as ``bench.instruments.lambda_meter``) and a first-order
  sensor (eq. 5.19), discretised exactly.

When the log has no injected fuel, fuel is the ECU's: air estimate (speed density,
``eta_v_error`` x the port air) / AFs x fuel_scale x (1 + closed-loop correction), with the
switching controller of appendix E fed by its own first-order sensor on the lambda at the
sensor position. Pure functions: no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from bench._jit import njit

LAMBDA_MAX = 10.0  # lambda reported for a charge without fuel (as bench.engine)


@dataclass(frozen=True)
class PathParams:
    """Parameters of the lambda path. Defaults are the bench's (thesis app. E baseline; E = estimate)."""

    x: float = 0.3  # film fraction X at p_ref (thesis app. E)
    tau_s: float = 1.0  # film evaporation time constant at p_ref, n_ref (thesis app. E)
    sensor_tau_s: float = 0.1  # E: broadband meter first-order lag
    transport_delay_s: float = 0.05  # E: port -> sensor plug-flow delay at the reference exhaust flow
    dead_time_s: float = 0.02  # E: meter processing + logging
    fuel_scale: float = 1.0  # true fuel / logged (or metered) fuel
    fuel_scale_per_kPa: float = 0.0  # load dependence: scale x (1 + this x (p - p_ref)); an air-model (eta_v) error
    x_per_kPa: float = 0.0  # dX/dp
    tau_map_exponent: float = 0.0  # a
    tau_speed_exponent: float = 0.0  # b
    p_ref_kPa: float = 50.0
    speed_ref_rpm: float = 2000.0
    injector_dead_time_ms: float = 0.0  # pulse-width logs only: opening time inside the pulse width
    meter_min: float = 0.65  # the meter's measuring range: its input is clipped to it (lambda_meter)
    meter_max: float = 10.0

    def with_vector(self, names: tuple[str, ...], values: np.ndarray) -> "PathParams":
        return replace(self, **{n: float(v) for n, v in zip(names, values)})

    def as_dict(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class EcuModel:
    """The bench ECU's metering, used when a log has no injected fuel (SPEC 3 fuel path)."""

    afs: float
    eta_v_error: float = 1.0
    closed_loop: bool = False
    ramp_per_s: float = 0.1
    jump: float = 0.02
    limit: float = 0.25
    switch_tau_s: float = 0.1  # switching sensor lag (eq. 5.19)
    switch_lambda: float = 1.0


@njit(cache=True)
def _interp_on(coord: np.ndarray, values: np.ndarray, target: float, j: int, k: int, v0: float):
    """values at ``target`` on a non-decreasing ``coord`` known up to index ``k`` (the present),
    moving the pointer ``j`` forward. Before the first entry: ``v0`` (the settled initial state)."""
    if target <= coord[0]:
        return v0, j
    if target >= coord[k]:  # a delay shorter than one step
        return values[k], j
    while j < k - 1 and coord[j + 1] <= target:
        j += 1
    c0, c1 = coord[j], coord[j + 1]
    if c1 <= c0:
        return values[j + 1], j
    w = (target - c0) / (c1 - c0)
    return values[j] + w * (values[j + 1] - values[j]), j


@njit(cache=True)
def _simulate(t, omega, p_kPa, m_air, m_inj, use_ecu, x0, dx_dkPa, tau0, tau_a, tau_b, p_ref_kPa, n_ref_rpm,
              sensor_tau, transport_s, m_ref, dead_s, fuel_scale, fs_slope, afs, eta_v_error, cl_on, cl_ramp, cl_jump,
              cl_limit, sw_tau, sw_lambda, meter_min, meter_max, lam_cyl, lam_port, lam_at_sensor, lam_meter, m_fc, theta, cexh,
              m_exh_cyl, m_exh_port):
    n = t.shape[0]
    # cumulative crank angle for the cycle delay (eq. 5.16)
    theta[0] = 0.0
    for k in range(1, n):
        theta[k] = theta[k - 1] + 0.5 * (omega[k] + omega[k - 1]) * (t[k] - t[k - 1])
    corr = 0.0
    sw = 1.0
    lean_prev = False
    film = 0.0
    y = 1.0
    j1 = 0
    j1m = 0
    j2 = 0
    j3 = 0
    lam_port0 = 1.0
    mexh0 = 0.0
    cexh[0] = 0.0
    for k in range(n):
        dt = t[k] - t[k - 1] if k > 0 else t[1] - t[0]
        p = p_kPa[k]
        n_rpm = max(omega[k], 1.0) * 30.0 / math.pi
        xf = min(max(x0 + dx_dkPa * (p - p_ref_kPa), 0.0), 0.95)
        tau = max(tau0 * (max(p, 0.1) / p_ref_kPa) ** tau_a * (n_ref_rpm / n_rpm) ** tau_b, 1e-3)
        fs = fuel_scale * max(1.0 + fs_slope * (p - p_ref_kPa), 0.05)
        if use_ecu:
            fi = m_air[k] * eta_v_error / afs * fs * (1.0 + corr)
        else:
            fi = m_inj[k] * fs
        fi = max(fi, 0.0)
        if k == 0:
            film = xf * tau * fi  # settled film (dm_f/dt = 0)
        a = math.exp(-dt / tau)
        film_new = film * a + xf * fi * tau * (1.0 - a)  # eq. 5.12, exact for inputs held over the step
        fc = fi - (film_new - film) / dt if k > 0 else fi  # eq. 5.13 by mass balance
        fc = max(fc, 0.0)
        film = film_new
        m_fc[k] = fc
        if fc * afs * LAMBDA_MAX > m_air[k]:
            lam_cyl[k] = m_air[k] / (afs * fc)
        else:
            lam_cyl[k] = LAMBDA_MAX
        m_exh_cyl[k] = m_air[k] + fc
        if k == 0:
            lam_port0 = lam_cyl[0]
            mexh0 = m_exh_cyl[0]
        # engine-cycle delay: the charge leaves the port 4 pi of crank angle after intake
        lp, j1 = _interp_on(theta, lam_cyl, theta[k] - 4.0 * math.pi, j1, k, lam_port0)
        me, j1m = _interp_on(theta, m_exh_cyl, theta[k] - 4.0 * math.pi, j1m, k, mexh0)
        lam_port[k] = lp
        m_exh_port[k] = me
        if k > 0:
            cexh[k] = cexh[k - 1] + 0.5 * (m_exh_port[k] + m_exh_port[k - 1]) / m_ref * dt
        # plug flow (eq. 5.17-5.18) on the normalised exhaust-flow coordinate
        ls, j2 = _interp_on(cexh, lam_port, cexh[k] - transport_s, j2, k, lam_port0)
        lam_at_sensor[k] = ls
        # ECU switching sensor and controller (app. E pseudo code)
        if use_ecu:
            sw = ls if k == 0 else sw + (ls - sw) * (1.0 - math.exp(-dt / sw_tau))
            lean = sw > sw_lambda
            if cl_on:
                if k > 0 and lean != lean_prev:
                    corr += cl_jump if lean else -cl_jump
                corr += (cl_ramp if lean else -cl_ramp) * dt
                corr = min(max(corr, -cl_limit), cl_limit)
            lean_prev = lean
        # dead time, then the first-order meter (eq. 5.19)
        lprobe, j3 = _interp_on(t, lam_at_sensor, t[k] - dead_s, j3, k, lam_port0)
        lprobe = min(max(lprobe, meter_min), meter_max)  # the meter reads within its range only
        if k == 0:
            y = lprobe
        else:
            y += (lprobe - y) * (1.0 - math.exp(-dt / sensor_tau))
        lam_meter[k] = y


@dataclass
class Trace:
    """Simulated signals on the simulation grid."""

    t_s: np.ndarray
    lambda_cylinder: np.ndarray
    lambda_port: np.ndarray
    lambda_at_sensor: np.ndarray
    lambda_meter: np.ndarray
    fuel_cylinder_kgps: np.ndarray


def simulate(t_s: np.ndarray, omega_radps: np.ndarray, map_kPa: np.ndarray, air_kgps: np.ndarray,
             fuel_kgps: np.ndarray | None, pp: PathParams, m_ref_kgps: float, afs: float,
             ecu: EcuModel | None = None) -> Trace:
    """Run the lambda path on a (uniform or not) increasing grid; ``fuel_kgps=None`` uses ``ecu``."""
    n = t_s.shape[0]
    if n < 2:
        raise ValueError("simulate needs at least two time stamps")
    use_ecu = fuel_kgps is None
    if use_ecu and ecu is None:
        raise ValueError("no injected fuel given and no ECU model to meter it")
    e = ecu or EcuModel(afs=afs)
    fuel = np.zeros(n) if use_ecu else np.asarray(fuel_kgps, dtype=float)
    out = [np.empty(n) for _ in range(9)]
    _simulate(np.asarray(t_s, float), np.asarray(omega_radps, float), np.asarray(map_kPa, float),
              np.asarray(air_kgps, float), fuel, use_ecu, pp.x, pp.x_per_kPa, pp.tau_s, pp.tau_map_exponent,
              pp.tau_speed_exponent, pp.p_ref_kPa, pp.speed_ref_rpm, pp.sensor_tau_s, pp.transport_delay_s,
              float(m_ref_kgps), pp.dead_time_s, pp.fuel_scale, pp.fuel_scale_per_kPa, afs, e.eta_v_error, e.closed_loop, e.ramp_per_s,
              e.jump, e.limit, e.switch_tau_s, e.switch_lambda, pp.meter_min, pp.meter_max, *out)
    return Trace(t_s, out[0], out[1], out[2], out[3], out[4])


def quasi_stationary(air_kgps: np.ndarray, fuel_kgps: np.ndarray | None, fuel_scale, afs: float,
                     eta_v_error: float = 1.0) -> np.ndarray:
    """The map-only baseline: lambda = m_air / (AFs m_fuel) with no film, no delays, no sensor.
    ``fuel_scale``: a number or an array per sample."""
    air = np.asarray(air_kgps, float)
    if fuel_kgps is None:
        fuel = air * eta_v_error / afs * fuel_scale
    else:
        fuel = np.asarray(fuel_kgps, float) * fuel_scale
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.where(fuel * afs * LAMBDA_MAX > air, air / (afs * fuel), LAMBDA_MAX)
    return lam
