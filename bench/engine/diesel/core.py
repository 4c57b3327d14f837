"""The Diesel mean-value engine's step (thesis chapter 4), compiled.

``diesel_step(t_s, dt_s, s, k, tb..., charge, port, y, throttle_deg, load_torque_Nm,
held_speed_rpm) -> events``. One step:

  ECU        pedal -> torque request (share of the full-load curve); fuel from eq. 4.16 solved for
             1/lambda at the measured air; full-load and smoke limits (Fig. 4.12)
  torque     eq. 4.16  M = M(m_air, omega)_{lambda=1} / lambda (table), minus friction (fmep)
  emissions  section 4.4: EIs at the instantaneous lambda and EGR_1 (bench.engine.diesel.emissions)
  cycle      engine-cycle delay to the exhaust manifold (thesis 4.3 item 5; the SI engine's
             crank-angle delay line, bench.engine.shared.lambda_path.cycle_delay)
  gas path   sub-steps of ``k.substep_s`` (explicit Euler) of the emptying-and-filling volumes:
             compressor (eqs. 4.6/4.7 corrected speed and flow; the flow from the map's speed line
             and the virtual restriction after it, eq. 4.8's analogy), intercooler volume at the
             effectiveness temperature, its outlet restriction (a throttle body: SI eq. 5.1-5.3),
             inlet manifold mass balance eqs. 4.1/4.2 (fresh air and EGR tracked), pumping
             eqs. 4.3-4.5 with eta_v(speed, BMEP) (Fig. 4.1), EGR valve (a throttle) from the
             exhaust to the inlet manifold, exhaust manifold mass balance at T_exh (eq. 4.15),
             turbine flow eq. 4.10 from the map, turbine torque eq. 4.11, compressor torque
             eq. 4.9, shaft eq. 4.12; a wastegate (E, not in the thesis) bypasses the turbine
             above a boost limit
             and above diesel.turbo.overspeed_fraction (97 %) of the compressor map's top speed
             line (overspeed protection)
  EGR        PI control of EGR_1 (eq. 4.13) to the set-point landscape (Fig. 4.4), shut during
             load steps and while the smoke limiter acts (thesis 4.2)
  crank      J dw/dt = M_engine - M_brake (bench.engine.shared.crank)

Eq. 4.9 as printed has the exponent ((kappa-1)/kappa - 1); the compressor's isentropic work is
cp T (Pi^((kappa-1)/kappa) - 1) (Watson & Janota 1982 eq. 4.6), used here. Eq. 4.9's T_bc is the
temperature before the compressor. Eq. 4.7's corrected flow is taken in its standard form
m sqrt(T/T_norm) / (P_1c/P_norm) (with P_1c = P_norm, as on a test stand, the two agree).
"""

from __future__ import annotations

import math

import numpy as np

from bench._jit import njit
from bench.engine import air_path
from bench.engine.diesel import emissions
from bench.engine.params import R_AIR
from bench.engine.shared import lambda_path
from bench.engine.shared.crank import CRANK, crank_step
from bench.engine.shared.exhaust_gas import density_kgpm3, dry_readings
from bench.gas import N_SPECIES
from bench.numerics.interp import grid_point, grid_value, interp_w

# R_AIR (J/(kg K)) also for the exhaust gas: a lean Diesel's is within 1 %
CP_AIR_J_PER_KGK = 1005.0  # dry air near 300 K (physical constant)
FAULT = 1
# the load command's scale (model.py docstring): the accelerator pedal on the SI plate's 7..90 deg
# (7: released, the servo's closed stop servo.travel_min_deg; 90: floored), a share of full load
PEDAL_MIN_DEG, PEDAL_MAX_DEG = 7.0, 90.0
# the gas after the turbine, for bench.engine.shared.exhaust_gas.density_kgpm3 (the plug flow to the sensor)
PIPE = np.dtype([("pressure_Pa", "f8"), ("temperature_K", "f8")])

STATE = np.dtype([
    ("t_s", "f8"), ("omega_rad_s", "f8"), ("stalled", np.int64),
    ("m_ic_kg", "f8"),  # intercooler volume mass
    ("t_ic_K", "f8"),  # its temperature (effectiveness, eq. none: thesis "constant level")
    ("m_im_kg", "f8"), ("m_im_air_kg", "f8"),  # inlet manifold: all gas, fresh air (eq. 4.1)
    ("t_im_K", "f8"),  # inlet manifold gas temperature (adiabatic mixing of cooler air and EGR)
    ("m_em_kg", "f8"),  # exhaust manifold mass
    ("t_em_K", "f8"),  # exhaust manifold temperature (eq. 4.15 of the gas arriving)
    ("omega_tc_rad_s", "f8"),  # turbo shaft (eq. 4.12)
    ("egr_integral", "f8"), ("egr_position", "f8"), ("egr_hold_until_s", "f8"),
    ("torque_request_Nm", "f8"), ("torque_Nm", "f8"),
    ("crank_angle_rad", "f8"), ("exhaust_volume_m3", "f8"),
    ("throttle_deg", "f8"),
    ("turbine_outlet", PIPE),
])

CONSTANTS = np.dtype([
    ("p_amb_Pa", "f8"), ("t_amb_K", "f8"), ("t_cool_K", "f8"), ("v_d_m3", "f8"),
    ("v_ic_m3", "f8"), ("v_im_m3", "f8"), ("v_em_m3", "f8"), ("eff_ic", "f8"),
    ("a_comp_m2", "f8"), ("a_ic_m2", "f8"), ("a_egr_m2", "f8"), ("p_t2_Pa", "f8"),
    ("substep_s", "f8"),
    # the throttle equation's constants (eq. 5.1-5.3, bench.engine.air_path.AIR, its derive()) for
    # the restrictions passing air (compressor, intercooler outlet) and exhaust gas (EGR valve,
    # wastegate; its kappa is the turbine's too)
    ("orifice_air", air_path.AIR), ("orifice_exh", air_path.AIR),
    ("j_tc_kgm2", "f8"), ("c_bearing_Nm_per_rad_s", "f8"), ("w_tc_min_rad_s", "f8"), ("cp_exh_J_per_kgK", "f8"),
    ("t_norm_K", "f8"), ("p_norm_Pa", "f8"), ("a_wg_m2", "f8"), ("p_wg_Pa", "f8"), ("wg_band_Pa", "f8"),
    ("w_tc_max_rad_s", "f8"), ("wg_overspeed_band_rad_s", "f8"),
    ("egr_on", np.int64), ("t_egr_K", "f8"), ("egr_max", "f8"), ("egr_zero_load", "f8"),
    ("egr_full_omega_rad_s", "f8"), ("egr_zero_omega_rad_s", "f8"),
    ("egr_kp", "f8"), ("egr_ki_per_s", "f8"), ("egr_rate_Nm_s", "f8"), ("egr_hold_s", "f8"),
    ("fmep_Pa", "f8"), ("fmep_Pa_per_rad_s", "f8"), ("lambda_smoke", "f8"), ("lambda_max", "f8"),
    ("lhv_J_per_kg", "f8"), ("afs", "f8"), ("y_hc", "f8"),
    ("t_rise_K", "f8"), ("t_rise_K_per_rad_s", "f8"), ("v_sensor_m3", "f8"),
    ("crank", CRANK),
])

OUTPUTS = np.dtype([
    ("speed_rpm", "f8"), ("torque_Nm", "f8"), ("map_kPa", "f8"), ("boost_kPa", "f8"), ("air_flow_gps", "f8"),
    ("fuel_injected_gps", "f8"), ("lambda_", "f8"), ("stalled", "f8"), ("efficiency", "f8"),
    ("co_pct", "f8"), ("co2_pct", "f8"), ("hc_ppm", "f8"), ("nox_ppm", "f8"), ("o2_pct", "f8"), ("h2_pct", "f8"),
    ("lambda_at_sensor", "f8"), ("transport_delay_s", "f8"), ("cycle_delay_s", "f8"), ("torque_lambda1_Nm", "f8"),
    ("torque_request_Nm", "f8"), ("smoke_limited", "f8"), ("full_load_torque_Nm", "f8"),
    ("intake_temperature_C", "f8"), ("exhaust_manifold_kPa", "f8"),
    ("intercooler_kPa", "f8"), ("intercooler_temperature_C", "f8"),
    ("turbo_speed_rad_s", "f8"), ("compressor_flow_gps", "f8"), ("turbine_flow_gps", "f8"),
    ("compressor_ratio", "f8"), ("turbine_ratio", "f8"), ("compressor_outlet_C", "f8"),
    ("compressor_power_kW", "f8"), ("turbine_power_kW", "f8"), ("bearing_power_kW", "f8"),
    ("egr_rate", "f8"), ("egr_setpoint", "f8"), ("egr_position", "f8"), ("egr_flow_gps", "f8"),
    ("exhaust_temperature_C", "f8"), ("turbine_outlet_C", "f8"),
    ("ei_co", "f8"), ("ei_hc", "f8"), ("ei_nox", "f8"), ("ei_pm", "f8"), ("pm_mg_m3", "f8"),
])


@njit(cache=True, inline="always")
def _lin(xa, ya, x):
    return interp_w(xa, ya, x)


@njit(cache=True)
def bilinear(xa: np.ndarray, ya: np.ndarray, t: np.ndarray, x: float, y: float) -> float:
    """Bilinear interpolation on a (possibly uneven) grid, held at the edges."""
    nx, ny = xa.shape[0], ya.shape[0]
    if x <= xa[0]:
        i, wx = 0, 0.0
    elif x >= xa[nx - 1]:
        i, wx = nx - 2, 1.0
    else:
        i = 0
        while xa[i + 1] < x:
            i += 1
        wx = (x - xa[i]) / (xa[i + 1] - xa[i])
    if y <= ya[0]:
        j, wy = 0, 0.0
    elif y >= ya[ny - 1]:
        j, wy = ny - 2, 1.0
    else:
        j = 0
        while ya[j + 1] < y:
            j += 1
        wy = (y - ya[j]) / (ya[j + 1] - ya[j])
    a = t[i, j] + wy * (t[i, j + 1] - t[i, j])
    b = t[i + 1, j] + wy * (t[i + 1, j + 1] - t[i + 1, j])
    return a + wx * (b - a)


@njit(cache=True, inline="always")
def orifice_kgps(area_m2: float, p_up: float, t_up: float, p_down: float, a) -> float:
    """Compressible flow through a restriction at the upstream temperature ``t_up``: the throttle
    equation (thesis eq. 5.1-5.3, bench.engine.air_path.psi with its regularisation above
    ``a.lin_ratio``) of the AIR record ``a`` (kappa, C_D, R); zero for p_down >= p_up."""
    if p_up <= p_down or area_m2 <= 0.0:
        return 0.0
    return a.cd * area_m2 * p_up / math.sqrt(a.r_air_J_per_kgK * t_up) * air_path.psi(p_down / p_up, a)


@njit(cache=True, inline="always")
def gas_pressure_Pa(m_kg: float, t_K: float, v_m3: float) -> float:
    """A volume's pressure from its gas mass and temperature, p = m R T / V (eq. 4.2)."""
    return m_kg * R_AIR * t_K / v_m3


@njit(cache=True, inline="always")
def pumping_kgps(m_im_kg: float, eta_v: float, omega: float, k) -> float:
    """Gas into the cylinders, eqs. 4.3-4.5: rho_im eta_v V_d omega / (4 pi), rho_im = m_im / V_im
    (eq. 4.4)."""
    return m_im_kg / k.v_im_m3 * eta_v * k.v_d_m3 * omega / (4.0 * math.pi)


@njit(cache=True, inline="always")
def air_share(s) -> float:
    """Fresh air's share of the inlet manifold's gas (eq. 4.1; 1 - EGR_1, eq. 4.13)."""
    return s.m_im_air_kg / s.m_im_kg if s.m_im_kg > 0.0 else 1.0


@njit(cache=True, inline="always")
def pedal_share(throttle_deg: float) -> float:
    """The ECU's torque request as a share of full load: linear in the pedal (PEDAL_MIN_DEG..MAX)."""
    return min(max((throttle_deg - PEDAL_MIN_DEG) / (PEDAL_MAX_DEG - PEDAL_MIN_DEG), 0.0), 1.0)


@njit(cache=True)
def compressor(omega_tc: float, p_ic: float, k, cs, cf, cr, ce):
    """Compressor flow, pressure ratio, efficiency and outlet temperature at shaft speed
    ``omega_tc`` against the intercooler pressure ``p_ic``: the flow is where the map's speed line
    (corrected speed eq. 4.6, corrected flow eq. 4.7) and the virtual restriction after the
    compressor pass the same mass (thesis after eq. 4.8); bisection (the ratio falls with flow)."""
    p1, t1 = k.p_amb_Pa, k.t_amb_K
    th = math.sqrt(t1 / k.t_norm_K)
    n_corr = omega_tc / th
    corr = th / (p1 / k.p_norm_Pa)  # corrected flow per real flow
    e1 = k.orifice_air.sub_exp  # (kappa - 1) / kappa
    lo, hi = 0.0, cf[cf.shape[0] - 1] / corr
    pr = bilinear(cs, cf, cr, n_corr, 0.0)
    eta = bilinear(cs, cf, ce, n_corr, 0.0)
    t2 = t1 * (1.0 + (pr ** e1 - 1.0) / eta)
    if orifice_kgps(k.a_comp_m2, pr * p1, t2, p_ic, k.orifice_air) <= 0.0:
        return 0.0, max(pr, 1e-3), eta, t2
    m = 0.0
    for _ in range(36):
        m = 0.5 * (lo + hi)
        pr = bilinear(cs, cf, cr, n_corr, m * corr)
        eta = bilinear(cs, cf, ce, n_corr, m * corr)
        t2 = t1 * (1.0 + (max(pr, 1e-3) ** e1 - 1.0) / eta)
        if orifice_kgps(k.a_comp_m2, pr * p1, t2, p_ic, k.orifice_air) > m:
            lo = m
        else:
            hi = m
    return m, max(pr, 1e-3), eta, t2


@njit(cache=True, inline="always")
def exhaust_temperature_K(lam: float, omega: float, t_intake_K: float, k) -> float:
    """Eq. 4.15, T_exhaust = f(lambda, omega): linear in the fuel-air ratio 1/lambda, the rise
    growing with speed (less heat loss per cycle at high speed; thesis 4.1)."""
    return t_intake_K + (k.t_rise_K + k.t_rise_K_per_rad_s * omega) / max(lam, 1.0)


@njit(cache=True, inline="always")
def friction_Nm(omega: float, k) -> float:
    return (k.fmep_Pa + k.fmep_Pa_per_rad_s * omega) * k.v_d_m3 / (4.0 * math.pi)


@njit(cache=True, inline="always")
def egr_setpoint(load: float, omega: float, k) -> float:
    """The EGR_1 landscape (Fig. 4.4's shape, E): highest at low speed and load; falling linearly
    from egr_max at no load to 0 at egr_zero_load, and from 1 at egr_full_omega to 0 at egr_zero_omega."""
    if k.egr_on == 0:
        return 0.0
    fl = max(0.0, 1.0 - load / k.egr_zero_load)
    fw = min(1.0, max(0.0, (k.egr_zero_omega_rad_s - omega) / (k.egr_zero_omega_rad_s - k.egr_full_omega_rad_s)))
    return k.egr_max * fl * fw


@njit(cache=True, _nrt=False)
def diesel_step(t_s: float, dt_s: float, s, k, cs, cf, cr, ce, tr, tphi, te, ev_w, ev_b, ev, fl_w, fl_m,
                tq_air, tq_w, tq, cycle_coords, cycle_rows, cycle_hdr, exhaust_coords, exhaust_lambda, exhaust_hdr,
                charge, port, y, throttle_deg: float, load_torque_Nm: float, held_speed_rpm: float) -> int:
    omega = s.omega_rad_s
    stalled = s.stalled != 0

    # inlet manifold state -> pumping (eqs. 4.2-4.5), eta_v over speed and BMEP (Fig. 4.1)
    bmep = max(4.0 * math.pi * s.torque_Nm / k.v_d_m3, 0.0)
    eta_v = bilinear(ev_w, ev_b, ev, omega, bmep)
    m_e = pumping_kgps(s.m_im_kg, eta_v, omega, k)  # eqs. 4.3-4.5
    x_air = air_share(s)
    m_air = m_e * x_air  # fresh air into the cylinders (EGR replaces air, thesis 4.2)
    egr1 = 1.0 - x_air  # eq. 4.13 in the charge

    # ECU: torque request, fuel from eq. 4.16 at the measured air, limits
    pedal = pedal_share(throttle_deg)
    m_full = _lin(fl_w, fl_m, omega)
    m_req = pedal * m_full
    m_f_loss = friction_Nm(omega, k)
    ia, wa, iw, ww = grid_point(tq_air, tq_w, m_air, omega)
    m_l1 = grid_value(tq, ia, wa, iw, ww)  # M(m_air, omega) at lambda = 1
    fuel_req = m_air * (m_req + m_f_loss) / (k.afs * m_l1) if m_l1 > 0.0 else 0.0
    fuel_full = m_air * (m_full + m_f_loss) / (k.afs * m_l1) if m_l1 > 0.0 else 0.0
    fuel_smoke = m_air / (k.afs * k.lambda_smoke)
    fuel = min(fuel_req, fuel_full)
    smoke = fuel > fuel_smoke
    if smoke:
        fuel = fuel_smoke
    if stalled:
        fuel = 0.0
    lam = m_air / (k.afs * fuel) if fuel > 0.0 else k.lambda_max
    if lam > k.lambda_max:
        lam = k.lambda_max
    torque = (m_l1 * (k.afs * fuel / m_air if m_air > 0.0 else 0.0) - m_f_loss) if not stalled else 0.0  # eq. 4.16

    # EGR control (PI on EGR_1, shut in load steps and while smoke-limited)
    rate = (m_req - s.torque_request_Nm) / dt_s
    if rate > k.egr_rate_Nm_s:
        s.egr_hold_until_s = t_s + k.egr_hold_s
    sp = egr_setpoint(m_req / m_full if m_full > 0.0 else 1.0, omega, k)
    if t_s < s.egr_hold_until_s or smoke:
        sp = 0.0
    if sp <= 0.0:
        s.egr_integral = 0.0
        pos = 0.0
    else:
        err = sp - egr1
        pos = k.egr_kp * err + s.egr_integral
        if 0.0 < pos < 1.0 or (pos >= 1.0 and err < 0.0) or (pos <= 0.0 and err > 0.0):
            s.egr_integral += k.egr_ki_per_s * err * dt_s
        pos = min(max(pos, 0.0), 1.0)
    s.egr_position = pos
    s.torque_request_Nm = m_req

    # the charge, its emissions (section 4.4) and the engine-cycle delay to the exhaust manifold
    ex_moles = emissions.charge_gas(lam, egr1, k.y_hc, charge)
    charge.made_s = t_s
    charge.mass_flow_kgps = m_e + fuel  # all cylinder gas (air + EGR + fuel) leaves the exhaust valves
    s.crank_angle_rad = lambda_path.cycle_delay(cycle_coords, cycle_rows, cycle_hdr, s.crank_angle_rad, omega, dt_s,
                                                charge, port)
    m_port = port.mass_flow_kgps
    lam_port = port.lambda_
    t_exh = exhaust_temperature_K(lam_port, omega, s.t_im_K, k)  # eq. 4.15

    # the gas path in sub-steps
    n_sub = int(math.ceil(dt_s / k.substep_s - 1e-9))
    if n_sub < 1:
        n_sub = 1
    h = dt_s / n_sub
    e1 = k.orifice_air.sub_exp  # (kappa - 1) / kappa of air (compressor) ...
    et = k.orifice_exh.sub_exp  # ... and of the exhaust gas (turbine)
    sum_me = sum_mair = sum_mc = sum_mt = sum_mturb = sum_egr = 0.0
    p_c = p_t = p_b = 0.0
    pr_c = pr_t = 1.0
    t2c = k.t_amb_K
    s.t_em_K = t_exh
    t_t2 = t_exh
    for _ in range(n_sub):
        w_tc = max(s.omega_tc_rad_s, k.w_tc_min_rad_s)
        p_ic = gas_pressure_Pa(s.m_ic_kg, s.t_ic_K, k.v_ic_m3)
        m_c, pr_c, eta_c, t2c = compressor(s.omega_tc_rad_s, p_ic, k, cs, cf, cr, ce)
        t_ic_new = t2c - k.eff_ic * (t2c - k.t_cool_K)
        p_im = gas_pressure_Pa(s.m_im_kg, s.t_im_K, k.v_im_m3)
        m_ico = orifice_kgps(k.a_ic_m2, p_ic, s.t_ic_K, p_im, k.orifice_air)
        p_em = gas_pressure_Pa(s.m_em_kg, s.t_em_K, k.v_em_m3)
        m_egr = orifice_kgps(k.a_egr_m2 * pos, p_em, s.t_em_K, p_im, k.orifice_exh)
        me_sub = pumping_kgps(s.m_im_kg, eta_v, omega, k)
        xa = air_share(s)
        # turbine: mass-flow parameter from the map (eq. 4.10), torque eq. 4.11
        pr_t = max(p_em / k.p_t2_Pa, 1.0)
        phi = _lin(tr, tphi, pr_t)
        eta_t = _lin(tr, te, pr_t)
        m_t = phi * (p_em * 1e-3) / math.sqrt(s.t_em_K)
        wg = min(max((p_im - k.p_wg_Pa) / k.wg_band_Pa,
                     (s.omega_tc_rad_s - k.w_tc_max_rad_s) / k.wg_overspeed_band_rad_s, 0.0), 1.0)
        m_wg = orifice_kgps(k.a_wg_m2 * wg, p_em, s.t_em_K, k.p_t2_Pa, k.orifice_exh)
        dh_t = k.cp_exh_J_per_kgK * s.t_em_K * (1.0 - pr_t ** (-et)) * eta_t
        m_turb = m_t * dh_t / w_tc
        dh_c = CP_AIR_J_PER_KGK * k.t_amb_K * (pr_c ** e1 - 1.0) / eta_c
        m_comp = m_c * dh_c / w_tc  # eq. 4.9 (exponent corrected, module docstring)
        m_bear = k.c_bearing_Nm_per_rad_s * s.omega_tc_rad_s
        p_t, p_c, p_b = m_t * dh_t, m_c * dh_c, m_bear * s.omega_tc_rad_s
        t_t2 = s.t_em_K - dh_t / k.cp_exh_J_per_kgK
        # mass balances (eq. 4.1 and "in the same way": intercooler, exhaust manifold); shaft eq. 4.12
        m_in_im = m_ico + m_egr
        if s.m_im_kg > 0.0 and m_in_im > 0.0:
            s.t_im_K += h * (m_ico * (s.t_ic_K - s.t_im_K) + m_egr * (k.t_egr_K - s.t_im_K)) / s.m_im_kg
        s.t_ic_K = t_ic_new
        s.m_ic_kg += h * (m_c - m_ico)
        s.m_im_kg += h * (m_in_im - me_sub)
        s.m_im_air_kg += h * (m_ico - me_sub * xa)
        s.m_em_kg += h * (m_port - m_t - m_wg - m_egr)
        s.omega_tc_rad_s += h * (m_turb - m_comp - m_bear) / k.j_tc_kgm2
        if s.omega_tc_rad_s < 0.0:
            s.omega_tc_rad_s = 0.0
        if s.m_im_air_kg > s.m_im_kg:
            s.m_im_air_kg = s.m_im_kg
        sum_me += me_sub
        sum_mair += me_sub * xa
        sum_mc += m_c
        sum_mt += m_t + m_wg
        sum_mturb += m_t
        sum_egr += m_egr

    # plug flow turbine -> lambda sensor (the SI engine's eq. 5.17-5.18 line)
    pipe = s.turbine_outlet
    pipe.pressure_Pa, pipe.temperature_K = k.p_t2_Pa, t_t2
    rho_exh = density_kgpm3(port.molar_mass_kgpmol, pipe) if t_t2 > 0.0 else 1.0
    m_tail = sum_mt / n_sub
    port.made_s = t_s
    port.mass_flow_kgps = m_tail
    port.density_kgpm3 = rho_exh
    s.exhaust_volume_m3, lam_s = lambda_path.plug_flow(exhaust_coords, exhaust_lambda, exhaust_hdr,
                                                       s.exhaust_volume_m3, m_tail / rho_exh, dt_s, port.lambda_,
                                                       k.v_sensor_m3)

    omega_new, stalled = crank_step(omega, torque, load_torque_Nm, held_speed_rpm, dt_s, stalled, k.crank)
    s.stalled = 1 if stalled else 0
    s.omega_rad_s = omega_new
    s.torque_Nm = torque
    s.t_s = t_s + dt_s
    s.throttle_deg = throttle_deg

    y.speed_rpm = omega_new * 30.0 / math.pi
    y.torque_Nm = torque
    y.map_kPa = gas_pressure_Pa(s.m_im_kg, s.t_im_K, k.v_im_m3) * 1e-3
    y.boost_kPa = y.map_kPa  # (the same pressure on a CAN range that carries a boosted engine's)
    y.air_flow_gps = m_air * 1e3
    y.fuel_injected_gps = fuel * 1e3
    y.lambda_ = lam if not stalled else math.nan
    y.stalled = 1.0 if stalled else 0.0
    y.efficiency = torque * omega / (fuel * k.lhv_J_per_kg) if fuel > 0.0 else 0.0
    dry_readings(port.x, y)
    y.lambda_at_sensor = lam_s
    y.transport_delay_s = k.v_sensor_m3 * rho_exh / m_tail if m_tail > 0.0 else np.inf
    y.cycle_delay_s = 4.0 * math.pi / omega if omega > 0.0 else np.inf
    y.torque_lambda1_Nm = m_l1
    y.torque_request_Nm = m_req
    y.smoke_limited = 1.0 if smoke else 0.0
    y.full_load_torque_Nm = m_full
    y.intake_temperature_C = s.t_im_K - 273.15
    y.exhaust_manifold_kPa = gas_pressure_Pa(s.m_em_kg, s.t_em_K, k.v_em_m3) * 1e-3
    y.intercooler_kPa = gas_pressure_Pa(s.m_ic_kg, s.t_ic_K, k.v_ic_m3) * 1e-3
    y.intercooler_temperature_C = s.t_ic_K - 273.15
    y.turbo_speed_rad_s = s.omega_tc_rad_s
    y.compressor_flow_gps = sum_mc / n_sub * 1e3
    y.turbine_flow_gps = sum_mturb / n_sub * 1e3
    y.compressor_ratio = pr_c
    y.turbine_ratio = pr_t
    y.compressor_outlet_C = t2c - 273.15
    y.compressor_power_kW = p_c * 1e-3
    y.turbine_power_kW = p_t * 1e-3
    y.bearing_power_kW = p_b * 1e-3
    y.egr_rate = egr1
    y.egr_setpoint = sp
    y.egr_position = pos
    y.egr_flow_gps = sum_egr / n_sub * 1e3
    y.exhaust_temperature_C = t_exh - 273.15
    y.turbine_outlet_C = t_t2 - 273.15
    y.ei_co = emissions.ei_co(lam, egr1)
    y.ei_hc = emissions.ei_hc(lam, egr1)
    y.ei_nox = emissions.ei_nox(lam, egr1)
    y.ei_pm = emissions.ei_pm(lam, egr1)
    # particulates per normal m3 of exhaust (273.15 K, 101.325 kPa): EI x fuel / (moles x 22.414 l)
    y.pm_mg_m3 = (y.ei_pm * 1e3 / (ex_moles * 0.022414)) if fuel > 0.0 else 0.0
    for v in (y.map_kPa, y.exhaust_manifold_kPa, y.intercooler_kPa, y.turbo_speed_rad_s, y.speed_rpm):
        if not math.isfinite(v) or v < 0.0:
            return FAULT
    if omega_new > k.crank.max_omega:
        return FAULT
    return 0


@njit(cache=True, _nrt=False)
def run_steps(n, t_s, dt_s, s, k, cs, cf, cr, ce, tr, tphi, te, ev_w, ev_b, ev, fl_w, fl_m, tq_air, tq_w, tq,
              cycle_coords, cycle_rows, cycle_hdr, exhaust_coords, exhaust_lambda, exhaust_hdr, charge, port, y,
              throttle_deg, load_torque_Nm, held_speed_rpm):
    """n steps at constant input (settling); returns the steps done (stops after a fault)."""
    for j in range(n):
        if diesel_step(t_s + j * dt_s, dt_s, s, k, cs, cf, cr, ce, tr, tphi, te, ev_w, ev_b, ev, fl_w, fl_m, tq_air,
                       tq_w, tq, cycle_coords, cycle_rows, cycle_hdr, exhaust_coords, exhaust_lambda, exhaust_hdr,
                       charge, port, y, throttle_deg, load_torque_Nm, held_speed_rpm) != 0:
            return j + 1
    return n


N_SPECIES_CHECK = N_SPECIES
