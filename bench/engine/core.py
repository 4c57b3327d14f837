"""The SI mean-value engine's step: the sub-models of this package, in the order of one step.

``engine_step(t_s, dt_s, state, constants, coeffs, tables, <delay lines>, charge, port, y,
throttle_deg, load_torque_Nm, held_speed_rpm) -> events`` advances the named ``state``
(:data:`STATE`) over ``dt_s`` and writes the outputs ``y`` (:data:`OUTPUTS`) and the exhaust
gas at the port ``port`` (a ``bench.gas.GAS`` record). It does no I/O, reads no clock and
allocates nothing, so it is compiled without reference counting; the bench's generated loop,
``SIEngine.step`` and :func:`run_steps` call it.

One step (thesis chapter 5 / appendix E; each line is a sub-model of this package):

  air path        air_path.py    throttle eq. 5.1-5.3, manifold eq. 5.6-5.8 (backward Euler),
                                 pumping eq. 5.4-5.5
  ECU             ecu.py         air estimate, fuel cut, enrichment, fuel command eq. 5.14
  fuel film       fuel_film.py   wall wetting eq. 5.12-5.13 (exact discretisation)
  exhaust gas     exhaust.py     lambda eq. 5.15, element balance, HC/NOx over lambda
  lambda delays   shared/lambda_path.py engine cycle eq. 5.16 (crank angle), plug flow eq. 5.17-5.18
                                 (exhaust volume)
  ECU             ecu.py         switching sensor eq. 5.19, switching controller (app. E)
  torque          torque.py      air map eq. 5.9-5.11, lambda correction eq. 10 (app. E)
  crank           shared/crank.py J dw/dt = M_engine - M_brake, stall

A numerical fault (a NaN or a negative manifold pressure, air flow, film or speed, or a speed beyond
``engine.crank.max_speed_rpm``) is the event ``fault``: the step returns it and the bench stops with
a message naming the signal, the time and the likely cause (SPEC 14).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from bench._jit import njit
from bench.component import record
from bench.engine import air_path, ecu, exhaust, fuel_film
from bench.engine.shared import exhaust_gas, lambda_path
from bench.engine.shared.crank import CRANK, crank_step
from bench.engine.torque import TORQUE, brake_efficiency, engine_torque_Nm, misfire_share
from bench.numerics.interp import grid_point, grid_value, interp_w

STATE = np.dtype([
    ("t_s", "f8"),  # simulated time at the end of the last step
    ("manifold_pressure_Pa", "f8"),  # eq. 5.8 state (m = p V / R T)
    ("film_mass_kg", "f8"),  # eq. 5.12
    ("ecu", ecu.ECU_STATE),
    ("omega_rad_s", "f8"),  # crank speed
    ("stalled", np.int64),
    ("crank_angle_rad", "f8"),  # cumulative: the engine-cycle delay's coordinate
    ("exhaust_volume_m3", "f8"),  # cumulative: the plug-flow delay's coordinate
    ("throttle_deg", "f8"),  # the last step's plate angle (for readers)
])
CONSTANTS = np.dtype([
    ("air", air_path.AIR), ("film", fuel_film.FILM), ("ecu", ecu.ECU), ("torque", TORQUE),
    ("exhaust", exhaust.EXHAUST), ("crank", CRANK),
])
COEFFS = np.dtype([("film", fuel_film.FILM_COEFFS), ("ecu", ecu.ECU_COEFFS)])
OUTPUTS = np.dtype([
    ("speed_rpm", "f8"),  # at the end of the step
    ("torque_Nm", "f8"), ("map_kPa", "f8"), ("air_flow_gps", "f8"), ("throttle_air_flow_gps", "f8"),
    ("fuel_injected_gps", "f8"), ("fuel_cylinder_gps", "f8"), ("film_mass_mg", "f8"), ("lambda_", "f8"),
    ("stalled", "f8"),
    ("efficiency", "f8"),  # brake efficiency: torque x speed / (fuel into the cylinders x LHV)
    ("sensor_lambda", "f8"), ("fuel_correction", "f8"), ("air_estimate_gps", "f8"), ("fuel_cut", "f8"),
    ("co_pct", "f8"), ("co2_pct", "f8"), ("hc_ppm", "f8"), ("nox_ppm", "f8"), ("o2_pct", "f8"), ("h2_pct", "f8"),
    ("lambda_at_sensor", "f8"),  # arriving at the sensor position (before the sensor's filter)
    ("transport_delay_s", "f8"),  # plug flow port -> sensor now, V rho / m_dot (eq. 5.18)
    ("cycle_delay_s", "f8"),  # 4 pi / omega (eq. 5.16)
    ("torque_lambda1_Nm", "f8"),  # map torque at lambda = 1
])
FAULT = 1  # event: a numerical fault in this step

# The faults the engine can be given (SPEC 18; the bench's ``faults`` part fills this record from
# its schedule, ``bench.faults``); every field's healthy value is 0 except the sensor's tau factor (1).
FAULTS = np.dtype([
    ("intake_leak_area_m2", "f8"),  # unmetered air enters the manifold after the throttle (throttle eq. 5.1)
    ("misfire_fraction", "f8"),  # share of cycles that misfire besides lambda's limits (unburnt mixture passes)
    ("injector_scale_error", "f8"),  # true fuel / commanded fuel - 1
    ("stuck_injector", np.int64),  # 1: one injector delivers stuck_injector_flow_kgps whatever its command
    ("stuck_injector_flow_kgps", "f8"),  # 0: stuck closed
    ("stuck_injector_share", "f8"),  # the share of the fuel one injector meters (1 / cylinders)
    ("air_meter_error", "f8"),  # hot-wire reading / true throttle flow - 1
    ("map_sensor_offset_Pa", "f8"),  # the ECU's manifold pressure reading - true (speed density)
    ("lambda_sensor_offset", "f8"),  # the switching sensor sees lambda + this
    ("lambda_sensor_tau_factor", "f8"),  # its time constant x this (1: healthy)
    ("lambda_sensor_stuck", np.int64),  # 1: its reading holds where it is
])


def healthy_faults():
    """A FAULTS record with no fault (a 1-element-array record, as parts keep them)."""
    return record(FAULTS, lambda_sensor_tau_factor=1.0)


class Tables(NamedTuple):
    """The engine's tables: the air map over (air flow [kg/s], speed [rad/s]) and eta_v at WOT."""

    air: np.ndarray  # kg/s axis (uniform from 0)
    omega: np.ndarray  # rad/s axis
    torque: np.ndarray  # map torque at lambda = 1 (eq. 5.11)
    loss: np.ndarray  # motoring loss
    sigma: np.ndarray  # lambda spread (chemistry)
    hc_frac: np.ndarray  # unburnt fuel share
    nox: np.ndarray  # NOx at lambda = 1, ppm dry
    eta_omega: np.ndarray  # rad/s axis of eta_v at WOT
    eta_wot: np.ndarray


@njit(cache=True)
def engine_coeffs(k, c, dt: float) -> None:
    """Fill the per-step coefficients ``c`` (COEFFS) for steps of ``dt``."""
    fuel_film.film_coeffs(k.film, c.film, dt)
    ecu.ecu_coeffs(k.ecu, c.ecu, dt)


@njit(cache=True, _nrt=False)
def engine_step(t_s: float, dt_s: float, s, k, c, tb, cycle_coords: np.ndarray, cycle_rows: np.ndarray, cycle_hdr,
                exhaust_coords: np.ndarray, exhaust_lambda: np.ndarray, exhaust_hdr, charge, port, y,
                throttle_deg: float, load_torque_Nm: float, held_speed_rpm: float, f) -> int:
    """One step from ``t_s`` (see the module docstring); ``held_speed_rpm`` NaN: the crank is free;
    ``f`` the faults (a FAULTS record)."""
    omega = s.omega_rad_s
    stalled = s.stalled != 0
    a = k.air
    e = k.ecu
    ex = k.exhaust
    st = s.ecu

    # air path: throttle + manifold + pumping (eq. 5.1-5.8); an intake leak is an orifice in
    # parallel with the throttle (same pressure ratio, so the flows divide as the areas)
    area = air_path.throttle_area_m2(throttle_deg, a)
    p_old = s.manifold_pressure_Pa
    wot = interp_w(tb.eta_omega, tb.eta_wot, omega)  # eta_v at WOT for this speed
    p, m_in, m_e = air_path.solve_manifold(p_old, area + f.intake_leak_area_m2, omega, dt_s, a, wot)
    m_th = m_in * area / (area + f.intake_leak_area_m2) if f.intake_leak_area_m2 > 0.0 else m_in

    # ECU: air estimate (from its faulty meters), fuel cut, enrichment, fuel command (eq. 5.14)
    m_port_seen = m_e
    if f.map_sensor_offset_Pa != 0.0:  # speed density computes the port flow from its MAP reading
        m_port_seen = air_path.pumping_flow_kgps(omega, max(p + f.map_sensor_offset_Pa, 0.0), wot, a)
    air_est = ecu.air_estimate_kgps(st, e, c.ecu, m_th * (1.0 + f.air_meter_error), m_port_seen)
    cut = ecu.fuel_cut(st, e, throttle_deg, omega)
    ecu.enrichment(st, e, c.ecu, p, p_old, dt_s)
    m_inj = ecu.injection_kgps(st, e, air_est, cut, stalled) * (1.0 + f.injector_scale_error)
    if f.stuck_injector != 0 and not stalled:  # one of n injectors ignores its command
        m_inj = m_inj * (1.0 - f.stuck_injector_share) + f.stuck_injector_flow_kgps

    # wall wetting (eq. 5.12-5.13); a stalled engine is off: no fuel reaches the cylinders (the
    # film stays on the cold wall), the cylinders pump air while the crank coasts down
    if stalled:
        film_new, m_cyl = s.film_mass_kg, 0.0
    else:
        film_new, m_cyl = fuel_film.film_step(s.film_mass_kg, m_inj, p, omega, dt_s, k.film, c.film)
    s.film_mass_kg = film_new

    # in-cylinder lambda (eq. 5.15) and the gas it makes; the map point serves emissions and torque.
    # Engine off: no combustion, lambda undefined (NaN in engine.lambda), the charge is air
    lam = exhaust.charge_lambda(m_e, m_cyl, e.afs, ex.lambda_max)
    ia, wa, iw, ww = grid_point(tb.air, tb.omega, m_e, omega)
    mis = 1.0 - (1.0 - misfire_share(lam, k.torque)) * (1.0 - f.misfire_fraction)  # Fig. 5.3, limits, fault
    exhaust.charge_gas(lam, mis, grid_value(tb.sigma, ia, wa, iw, ww), grid_value(tb.hc_frac, ia, wa, iw, ww),
                       grid_value(tb.nox, ia, wa, iw, ww), ex, charge)
    charge.made_s = t_s
    charge.mass_flow_kgps = m_e + m_cyl  # mass flow of this charge

    # engine-cycle delay on the crank angle (eq. 5.16): the gas leaving the port now
    s.crank_angle_rad = lambda_path.cycle_delay(cycle_coords, cycle_rows, cycle_hdr, s.crank_angle_rad, omega, dt_s,
                                                charge, port)
    m_port = port.mass_flow_kgps
    rho_exh = exhaust_gas.density_kgpm3(port.molar_mass_kgpmol, ex)
    port.made_s = t_s  # (when the gas now at the port left the cylinder)
    port.density_kgpm3 = rho_exh

    # plug flow port -> sensor on the exhaust volume (eq. 5.17-5.18). Eq. 5.18's rho is the inlet-
    # manifold density (the thesis's V is a fitted, effective volume): engine.lambda_path.
    # plug_flow_density = "inlet_manifold". By default V is the pipe's own volume and what fills it
    # is exhaust gas, so rho is the exhaust's, p M / (R T) at the pipe's pressure and a fixed
    # temperature (engine.lambda_path.exhaust_temperature_K, 900 K): the engine's step has no
    # pipe-gas temperature, so the delay follows the flow and the composition
    rho_plug = lambda_path.plug_flow_density_kgpm3(ex.plug_inlet_manifold, p, a.rt_man, rho_exh)
    s.exhaust_volume_m3, lam_s = lambda_path.plug_flow(exhaust_coords, exhaust_lambda, exhaust_hdr,
                                                       s.exhaust_volume_m3, m_port / rho_plug, dt_s, port.lambda_,
                                                       ex.volume_to_sensor_m3)

    # switching sensor (eq. 5.19) and controller (app. E); a faulty sensor sees an offset lambda,
    # responds slower (the input scaled so its exact first-order update has tau x factor) or holds
    seen = lam_s + f.lambda_sensor_offset
    if f.lambda_sensor_stuck != 0:
        seen = st.sensor_lambda
    elif f.lambda_sensor_tau_factor != 1.0 and c.ecu.sensor_lag > 0.0:
        slow_lag = 1.0 - math.exp(-dt_s / (e.sensor_tau_s * f.lambda_sensor_tau_factor))
        seen = st.sensor_lambda + (seen - st.sensor_lambda) * slow_lag / c.ecu.sensor_lag
    ecu.lambda_control(st, e, c.ecu, seen, dt_s, not cut and not stalled)

    # torque (eq. 5.11 + eq. 10): the indicated part corrected for lambda, the losses stay
    m_l1 = grid_value(tb.torque, ia, wa, iw, ww)
    loss = grid_value(tb.loss, ia, wa, iw, ww)
    torque = engine_torque_Nm(m_l1, loss, lam, mis, omega, stalled, k.torque)

    # crank: J dw/dt = M_engine - M_load; never backwards; stall
    omega_new, stalled = crank_step(omega, torque, load_torque_Nm, held_speed_rpm, dt_s, stalled, k.crank)
    s.stalled = 1 if stalled else 0
    s.omega_rad_s = omega_new
    s.manifold_pressure_Pa = p
    s.t_s = t_s + dt_s
    s.throttle_deg = throttle_deg

    # outputs
    y.speed_rpm = omega_new * 30.0 / math.pi
    y.torque_Nm = torque
    y.map_kPa = p / 1000.0
    y.air_flow_gps = m_e * 1000.0
    y.throttle_air_flow_gps = m_th * 1000.0
    y.fuel_injected_gps = m_inj * 1000.0
    y.fuel_cylinder_gps = m_cyl * 1000.0
    y.film_mass_mg = film_new * 1e6
    y.lambda_ = lam if not stalled else math.nan
    y.stalled = 1.0 if stalled else 0.0
    y.efficiency = brake_efficiency(torque, omega, m_cyl, k.torque)
    y.sensor_lambda = st.sensor_lambda
    y.fuel_correction = st.fuel_correction
    y.air_estimate_gps = air_est * 1000.0
    y.fuel_cut = 1.0 if cut else 0.0
    exhaust_gas.dry_readings(port.x, y)
    y.lambda_at_sensor = lam_s
    y.transport_delay_s = ex.volume_to_sensor_m3 * rho_plug / m_port if m_port > 0.0 else np.inf
    y.cycle_delay_s = 4.0 * math.pi / omega if omega > 0.0 else np.inf
    y.torque_lambda1_Nm = m_l1
    for v in (y.map_kPa, y.air_flow_gps, y.film_mass_mg, y.speed_rpm):
        if not math.isfinite(v) or v < 0.0:
            return FAULT
    if omega_new > k.crank.max_omega:
        return FAULT
    return 0


# engine_step inlined (numba IR inlining), so that a loop over it can keep the constants in
# registers: what benchmarks/engine_step.py times. The bench's generated loop calls engine_step.
_engine_step_inlined = njit(inline="always", _nrt=False)(getattr(engine_step, "py_func", engine_step))


@njit(cache=True, _nrt=False)
def run_steps(n: int, t_s: float, dt_s: float, s, k, c, tb, cycle_coords, cycle_rows, cycle_hdr, exhaust_coords,
              exhaust_lambda, exhaust_hdr, charge, port, y, throttle_deg: float, load_torque_Nm: float,
              held_speed_rpm: float, f) -> int:
    """n steps at constant input from ``t_s`` (benchmarks, settling); returns the steps done (it
    stops after a fault)."""
    for j in range(n):
        if _engine_step_inlined(t_s + j * dt_s, dt_s, s, k, c, tb, cycle_coords, cycle_rows, cycle_hdr, exhaust_coords,
                       exhaust_lambda, exhaust_hdr, charge, port, y, throttle_deg, load_torque_Nm,
                       held_speed_rpm, f) != 0:
            return j + 1
    return n
