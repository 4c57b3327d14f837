"""The hybrid vehicle on the bench (SPEC 22): vehicle, driver, power distribution, machines, battery.

One part, ``hybrid``, its sub-models as functions of one compiled step (as the engine's are):

* **driver** -- PI speed follower with feed-forward (app. F "a simple PI-controller, with
  anti-windup"): F* = m_eff a_ref + F_road(v_ref) + Kp (v_ref - v) + I, the integrator held while
  the powertrain cannot give more in the error's direction;
* **vehicle** -- m_eff dv/dt = F_wheel - c_rr m g - rho/2 c_d A v^2, no reverse;
* **power distribution** -- appendix F eq. 2: dP*_ice/dt = (P_tractive + P_aux + k (SOC* - SOC)
  - P*_ice) / tau_ice (tau_ice = 0: P*_ice = the bracket, no filter), P*_ice within
  [0, ice_max_power]; the ICE's set point from the best-efficiency line of the engine's own map
  (``line.py``): series, speed and torque of the line; parallel (eq. 5-6), the gear whose ICE speed
  comes nearest the line's speed at P*_ice (clutch open below the idle speed), torque P*_ice / omega;
* **electric machines** -- torque and power limits, losses P_rated (c_fix + c_iron w/w_max +
  c_cu (T/T_max)^2); series: EM1 drives, EM2 is the generator on the crank; parallel: one machine on
  the final drive's input fills in T_wheel* - the ICE's actual share (app. F eq. 7, EM2 = 0);
  friction brakes take what the machine cannot regenerate;
* **battery** -- app. F eq. 15-16: fixed efficiency, SOC = integral of eta P when charging, of
  P / eta when discharging.

The bench runs the ICE in the loop: the part publishes the ICE speed set point (rate limited, the
dyno's brake holds it: ``CycleBrake``) and torque demand (the throttle from the inverse map at the
measured speed: ``CycleThrottleCommand``); it reads back the engine's true torque, speed and fuel
of the step before, and the exhaust gas (engine-out, or the tailpipe with the catalyst), so fuel,
emissions and the ICE's power are the engine model's own; ``hybrid.ice_scale`` makes the vehicle's ICE
the engine scaled by cylinders (app. F 4.1.2: torque, fuel and exhaust flow x ice_scale at the same
speed; the engine is asked for the torque / ice_scale). The ICE runs all through the cycle (the
bench's engine is not stopped and started): at zero demand it holds the line's lowest point at
``ice_min_torque_Nm``.

Energy book (J, all integrated over the same steps): ICE shaft + battery (chemical, from the SOC)
= vehicle kinetic + road load + friction brakes + machine, gear and battery losses + auxiliaries +
the bench's speed mismatch (parallel: the ICE torque times the difference between the dyno's speed
and the gearbox's speed). ``hybrid.energy_residual_J`` is what does not close (the kinetic energy
taken as 1/2 m_eff v^2 of the vehicle's state, not the integrated accelerating work: the residual
is the vehicle integration's and the books' error).
"""

from __future__ import annotations

import math

import numpy as np

from bench._jit import njit
from bench.component import Component, Input, OperatingPoint, record
from bench.config import ConfigError
from bench.gas import CO, HC, MOLAR_MASS_KGPMOL, NOX, hc_molar_mass_kgpmol
from bench.hybrid.cycle import load_cycle
from bench.hybrid.line import best_efficiency_line, efficiency_map, scaled_line
from bench.numerics.interp import bilinear, interp_w

RPM = math.pi / 30.0
SERIES, PARALLEL, STRIGEAR = 0, 1, 2
TOPOLOGIES = {"series": SERIES, "parallel": PARALLEL, "strigear": STRIGEAR}
M_CO = MOLAR_MASS_KGPMOL[CO]
M_NOX_AS_NO2 = 46.006e-3  # kg/mol: NOx mass is reported as NO2 (the emission-test convention)

State = np.dtype([
    ("v_mps", "f8"), ("distance_m", "f8"), ("driver_integral_N", "f8"), ("limited", "f8"),
    ("p_ice_star_W", "f8"), ("soc", "f8"), ("n_set_rpm", "f8"), ("gear", np.int64), ("last_shift_s", "f8"),
    ("fuel_g", "f8"), ("co_g", "f8"), ("hc_g", "f8"), ("nox_g", "f8"),
    ("e_fuel_J", "f8"), ("e_ice_J", "f8"), ("e_kinetic_J", "f8"), ("e_road_J", "f8"), ("e_friction_J", "f8"),
    ("e_machine_loss_J", "f8"), ("e_gear_loss_J", "f8"), ("e_battery_loss_J", "f8"), ("e_aux_J", "f8"),
    ("e_mismatch_J", "f8"), ("e_battery_J", "f8"), ("throughput_J", "f8"), ("e_wheel_J", "f8"),
    ("err_sq_s", "f8"), ("err_max_kmh", "f8"), ("out_of_band_s", "f8"), ("time_s", "f8"), ("soc0", "f8"),
    ("clutch", np.int64), ("loss_diff_W", "f8"),  # strigear: clutch closed (parallel); filtered eq. 10 - eq. 9
])
Constants = np.dtype([
    ("topology", np.int64), ("tau_ice_s", "f8"), ("soc_gain_W", "f8"), ("soc_target", "f8"),
    ("aux_W", "f8"), ("battery_J", "f8"), ("eta_batt", "f8"),
    ("m_eff_kg", "f8"), ("m_kg", "f8"), ("crr", "f8"), ("drag_k", "f8"), ("g", "f8"), ("r_m", "f8"),
    ("fd", "f8"), ("eta_fd", "f8"), ("eta_gb", "f8"),
    ("kp", "f8"), ("ki", "f8"), ("band_kmh", "f8"),
    ("n_min_rpm", "f8"), ("n_max_rpm", "f8"), ("n_idle_rpm", "f8"), ("t_min_Nm", "f8"), ("rate_rpm_s", "f8"),
    ("p_max_W", "f8"), ("dwell_s", "f8"),
    # the traction machine (EM1 / the parallel machine) and the generator (series EM2)
    ("m1_P", "f8"), ("m1_T", "f8"), ("m1_w", "f8"), ("m1_fix", "f8"), ("m1_iron", "f8"), ("m1_cu", "f8"), ("m1_gr", "f8"),
    ("m2_P", "f8"), ("m2_T", "f8"), ("m2_w", "f8"), ("m2_fix", "f8"), ("m2_iron", "f8"), ("m2_cu", "f8"),
    ("lhv_J_per_kg", "f8"), ("eta_charge_path", "f8"), ("end_s", "f8"),
    ("ice_scale", "f8"),  # the vehicle's ICE / the bench's engine (cylinders, app. F 4.1.2)
    ("clutch_tau_s", "f8"), ("clutch_hysteresis_W", "f8"),  # strigear: the loss comparison's filter
    ("m_hc_kgpmol", "f8"),  # HC per C1, the fuel's CH_y O_z
])
Outputs = np.dtype([
    ("speed_ref_kmh", "f8"), ("speed_kmh", "f8"), ("distance_km", "f8"), ("trace_error_kmh", "f8"),
    ("force_demand_N", "f8"), ("tractive_power_W", "f8"), ("p_demand_W", "f8"), ("p_ice_star_W", "f8"),
    ("ice_speed_setpoint_rpm", "f8"), ("ice_torque_demand_Nm", "f8"), ("ice_power_W", "f8"), ("gear", "f8"),
    ("em1_torque_Nm", "f8"), ("em2_torque_Nm", "f8"), ("battery_power_W", "f8"), ("soc", "f8"),
    ("fuel_g", "f8"), ("fuel_l_per_100km", "f8"), ("fuel_corrected_g", "f8"), ("fuel_corrected_l_per_100km", "f8"),
    ("co_g_per_km", "f8"), ("hc_g_per_km", "f8"), ("nox_g_per_km", "f8"),
    ("co_g", "f8"), ("hc_g", "f8"), ("nox_g", "f8"),
    ("battery_throughput_kWh", "f8"), ("trace_rms_kmh", "f8"), ("out_of_band_s", "f8"), ("energy_residual_J", "f8"),
    ("clutch", "f8"),
])
SIGNALS = {  # output field -> catalogue name
    "speed_ref_kmh": "cycle.speed_ref_kmh", "speed_kmh": "vehicle.speed_kmh", "distance_km": "vehicle.distance_km",
    "trace_error_kmh": "driver.trace_error_kmh", "force_demand_N": "driver.force_demand_N",
    "tractive_power_W": "hybrid.tractive_power_W", "p_demand_W": "hybrid.ice_power_request_W",
    "p_ice_star_W": "hybrid.ice_power_demand_W", "ice_speed_setpoint_rpm": "hybrid.ice_speed_setpoint_rpm",
    "ice_torque_demand_Nm": "hybrid.ice_torque_demand_Nm", "ice_power_W": "hybrid.ice_power_W",
    "gear": "hybrid.gear", "em1_torque_Nm": "hybrid.em1_torque_Nm", "em2_torque_Nm": "hybrid.em2_torque_Nm",
    "battery_power_W": "hybrid.battery_power_W", "soc": "hybrid.soc", "fuel_g": "hybrid.fuel_g",
    "fuel_l_per_100km": "hybrid.fuel_l_per_100km", "fuel_corrected_g": "hybrid.fuel_soc_corrected_g",
    "fuel_corrected_l_per_100km": "hybrid.fuel_soc_corrected_l_per_100km",
    "co_g_per_km": "hybrid.co_g_per_km", "hc_g_per_km": "hybrid.hc_g_per_km", "nox_g_per_km": "hybrid.nox_g_per_km",
    "co_g": "hybrid.co_g", "hc_g": "hybrid.hc_g", "nox_g": "hybrid.nox_g",
    "battery_throughput_kWh": "hybrid.battery_throughput_kWh", "trace_rms_kmh": "driver.trace_rms_kmh",
    "out_of_band_s": "driver.out_of_band_s", "energy_residual_J": "hybrid.energy_residual_J",
    "clutch": "hybrid.clutch",
}
FUEL_DENSITY_KG_PER_L = 0.745  # E: EN 228 petrol at 15 degC


@njit(cache=True, inline="always")
def road_force_N(k, v):
    """Rolling resistance (while moving) and aerodynamic drag."""
    return (k.crr * k.m_kg * k.g if v > 1e-3 else 0.0) + k.drag_k * v * v


@njit(cache=True, inline="always")
def machine_loss_W(P, T, w_max, fix, iron, cu, torque, omega):
    if torque == 0.0 and omega <= 0.0:
        return 0.0
    x = torque / T
    return P * (fix + iron * abs(omega) / w_max + cu * x * x)


@njit(cache=True, inline="always")
def machine_limit_Nm(P, T, w_max, omega):
    """The largest torque magnitude at ``omega``: T_max, then P_max / omega, 0 beyond w_max."""
    if omega >= w_max:
        return 0.0
    return min(T, P / max(abs(omega), 1e-6))


@njit(cache=True, inline="always")
def through(torque_to_wheel, eta):
    """Torque through a gear stage with efficiency ``eta`` (losses against the power flow)."""
    return torque_to_wheel * eta if torque_to_wheel >= 0.0 else torque_to_wheel / eta


@njit(cache=True, inline="always")
def _traction_loss_W(k, f_N, v):
    """EM1 giving the wheel force ``f_N`` at ``v``: its losses, the final drive's and the battery's
    share of its electric power (the estimate terms of app. F eq. 9-10); (loss, electric power)."""
    w_m1 = v / k.r_m * k.fd * k.m1_gr
    t_m1 = f_N * k.r_m / k.fd
    t_m1 = (t_m1 / k.eta_fd if t_m1 >= 0.0 else t_m1 * k.eta_fd) / k.m1_gr
    loss = machine_loss_W(k.m1_P, k.m1_T, k.m1_w, k.m1_fix, k.m1_iron, k.m1_cu, t_m1, w_m1)
    p_mech = t_m1 * w_m1
    return loss + abs(p_mech) * (1.0 - k.eta_fd), p_mech + loss


@njit(cache=True, inline="always")
def strigear_clutch(s, k, dt_s, f_dem, v, p_star, n_line, gears, line_p, line_eta, eta_n, eta_t, eta_map, tq_n,
                    tq_max):
    """The strigear's clutch (app. F 3.4.3): the loss estimates of the series (eq. 9) and the
    parallel (eq. 10) configuration at this step's demand, their difference low-pass filtered
    (``clutch_tau_s``) with a hysteresis (``clutch_hysteresis_W``); True: closed (parallel)."""
    # series (eq. 9): the ICE on its line, EM2 generating P*_ice, EM1 giving all the traction
    w_line = max(n_line, k.n_min_rpm) * RPM
    eta_s = max(interp_w(line_p, line_eta, p_star), 0.05)
    t_m2 = -p_star / w_line
    loss_m2 = machine_loss_W(k.m2_P, k.m2_T, k.m2_w, k.m2_fix, k.m2_iron, k.m2_cu, t_m2, w_line)
    loss_m1, p_m1 = _traction_loss_W(k, f_dem, v)
    p_el = p_m1 + (-p_star + loss_m2)
    l_ser = p_star * (1.0 / eta_s - 1.0) + loss_m2 + loss_m1 + abs(p_el) * (1.0 - k.eta_batt)
    # parallel (eq. 10): the ICE in the selected gear at P*_ice through the gearbox, EM1 filling in
    l_par = 1e300
    if s.gear > 0:
        gr = gears[s.gear - 1]
        w_g = v / k.r_m * k.fd * gr
        if w_g > 0.0:
            t_ice = min(p_star / w_g, interp_w(tq_n, tq_max, w_g / RPM))
            p_ice = t_ice * w_g
            eta_p = max(bilinear(w_g / RPM, t_ice / k.ice_scale, eta_n, eta_t, eta_map), 0.05)
            f_ice = p_ice * k.eta_gb * k.eta_fd / max(v, 1e-3)
            loss_m1, p_m1 = _traction_loss_W(k, f_dem - f_ice, v)
            l_par = (p_ice * (1.0 / eta_p - 1.0) + p_ice * (1.0 - k.eta_gb * k.eta_fd) + loss_m1
                     + abs(p_m1) * (1.0 - k.eta_batt))
    d = min(l_par - l_ser, 1e6)
    s.loss_diff_W += (d - s.loss_diff_W) * (1.0 - math.exp(-dt_s / k.clutch_tau_s))
    if s.clutch == 0 and s.gear > 0 and s.loss_diff_W < -k.clutch_hysteresis_W:
        s.clutch = 1
    elif s.clutch == 1 and (s.gear == 0 or s.loss_diff_W > k.clutch_hysteresis_W):
        s.clutch = 0
    return s.clutch == 1


@njit(cache=True, _nrt=False)
def hybrid_step(t_s, dt_s, s, k, cycle_t, cycle_v, line_p, line_n, tq_n, tq_max, gears, line_eta, eta_n, eta_t,
                eta_map, y, ice_speed_rpm, ice_torque_Nm, fuel_gps, gas):
    # the vehicle's ICE is the bench's engine scaled by cylinders (app. F 4.1.2): torque and fuel
    # (and below, the exhaust flow) times ice_scale at the same speed; line_p and tq_max are scaled
    ice_torque_Nm = ice_torque_Nm * k.ice_scale
    fuel_gps = fuel_gps * k.ice_scale
    # ---- the cycle
    if t_s < cycle_t[cycle_t.shape[0] - 1]:
        v_ref = interp_w(cycle_t, cycle_v, t_s)
        j = np.searchsorted(cycle_t, t_s, side="right") - 1
        a_ref = (cycle_v[j + 1] - cycle_v[j]) / (cycle_t[j + 1] - cycle_t[j])
    else:
        v_ref, a_ref = 0.0, 0.0
    v = s.v_mps
    # ---- driver: PI with feed-forward
    err = v_ref - v
    stopped = v_ref <= 0.0 and v < 0.05 and a_ref <= 0.0
    if stopped:
        s.driver_integral_N = 0.0
        f_dem = 0.0
    else:
        if not ((s.limited > 0.0 and err > 0.0) or (s.limited < 0.0 and err < 0.0)):
            s.driver_integral_N += k.ki * err * dt_s
        f_dem = k.m_eff_kg * a_ref + road_force_N(k, v_ref) + k.kp * err + s.driver_integral_N
    p_tr = f_dem * v
    # ---- eq. 2
    p_req = p_tr + k.aux_W + k.soc_gain_W * (k.soc_target - s.soc)
    if k.tau_ice_s > 0.0:
        s.p_ice_star_W += (p_req - s.p_ice_star_W) * (1.0 - math.exp(-dt_s / k.tau_ice_s))
    else:
        s.p_ice_star_W = p_req
    s.p_ice_star_W = min(max(s.p_ice_star_W, 0.0), k.p_max_W)
    p_star = s.p_ice_star_W
    # ---- the ICE's set point
    n_line = interp_w(line_p, line_n, p_star)
    w_wheel = v / k.r_m
    w_fd = w_wheel * k.fd  # final-drive input speed
    n_ice = max(ice_speed_rpm, 1.0)
    if k.topology != SERIES:
        best, best_d = 0, 1e300
        cur_ok = False
        for g in range(gears.shape[0]):
            n_g = w_fd * gears[g] / RPM
            if n_g < k.n_idle_rpm or n_g > k.n_max_rpm:
                continue
            if p_star / (n_g * RPM) > interp_w(tq_n, tq_max, n_g):
                continue
            if g + 1 == s.gear:
                cur_ok = True
            d = abs(n_g - n_line)
            if d < best_d:
                best, best_d = g + 1, d
        if best != s.gear and (not cur_ok or t_s - s.last_shift_s >= k.dwell_s):
            s.gear = best
            s.last_shift_s = t_s
    par = k.topology == PARALLEL
    if k.topology == STRIGEAR:
        par = strigear_clutch(s, k, dt_s, f_dem, v, p_star, n_line, gears, line_p, line_eta, eta_n, eta_t, eta_map,
                              tq_n, tq_max)
    if par:
        if s.gear > 0:
            n_target = w_fd * gears[s.gear - 1] / RPM
        else:
            n_target = k.n_idle_rpm
    else:
        n_target = n_line
    dn = n_target - s.n_set_rpm
    lim = k.rate_rpm_s * dt_s
    s.n_set_rpm += min(max(dn, -lim), lim)
    clutched = not par or s.gear > 0
    t_dem = p_star / (max(n_ice, k.n_idle_rpm if par else k.n_min_rpm) * RPM) if clutched else 0.0
    t_dem = min(max(t_dem, k.t_min_Nm * k.ice_scale), interp_w(tq_n, tq_max, n_ice))
    # ---- the ICE's actual share (the engine of the step before)
    w_ice = n_ice * RPM
    p_ice = ice_torque_Nm * w_ice
    v_lim = v  # speeds for the limits: the step's start; energies on the mid-step speed (below)
    if par and s.gear > 0:
        gr = gears[s.gear - 1]
        f_ice = through(through(ice_torque_Nm * gr, k.eta_gb) * k.fd, k.eta_fd) / k.r_m
    else:
        gr = 0.0
        f_ice = 0.0
    # ---- the traction machine fills in
    w_m1 = w_fd * k.m1_gr
    f_need = f_dem - f_ice
    t_m1 = f_need * k.r_m / k.fd
    t_m1 = (t_m1 / k.eta_fd if t_m1 >= 0.0 else t_m1 * k.eta_fd) / k.m1_gr
    tl = machine_limit_Nm(k.m1_P, k.m1_T, k.m1_w, w_m1)
    t_lo = -tl if s.soc < 0.95 else 0.0
    t_m1c = min(max(t_m1, t_lo), tl)
    if stopped:
        t_m1c = 0.0
    f_m1 = through(t_m1c * k.m1_gr * k.fd, k.eta_fd) / k.r_m
    f_sum = f_ice + f_m1
    f_fric = min(0.0, f_dem - f_sum) if not stopped else 0.0
    f_tot = f_sum + f_fric
    if stopped and v <= 0.0:
        f_tot = 0.0
        f_ice = 0.0
        f_fric = 0.0
        f_m1 = 0.0
    s.limited = 1.0 if f_tot < f_dem - 1.0 else (-1.0 if f_tot > f_dem + 1.0 else 0.0)
    # ---- vehicle
    f_road = road_force_N(k, v)
    v_new = v + (f_tot - f_road) / k.m_eff_kg * dt_s
    if v_new < 0.0:
        v_new = 0.0
    v_mid = 0.5 * (v + v_new)
    s.v_mps = v_new
    s.distance_m += v_mid * dt_s
    # ---- energies on the mid-step speeds
    w_fd_mid = v_mid / k.r_m * k.fd
    p_m1_mech = t_m1c * w_fd_mid * k.m1_gr
    loss_m1 = machine_loss_W(k.m1_P, k.m1_T, k.m1_w, k.m1_fix, k.m1_iron, k.m1_cu, t_m1c, w_fd_mid * k.m1_gr)
    p_m1_el = p_m1_mech + loss_m1
    if not par:
        t_m2 = -ice_torque_Nm  # the generator (on the bench: the dyno) takes the ICE's torque
        loss_m2 = machine_loss_W(k.m2_P, k.m2_T, k.m2_w, k.m2_fix, k.m2_iron, k.m2_cu, t_m2, w_ice)
        p_m2_el = -p_ice + loss_m2
        p_ice_kin = 0.0
    else:
        t_m2 = 0.0
        loss_m2 = 0.0
        p_m2_el = 0.0
        p_ice_kin = ice_torque_Nm * w_fd_mid * gr  # the gearbox's side of the clutch
    p_batt = p_m1_el + p_m2_el + k.aux_W
    if p_batt >= 0.0:
        p_chem = p_batt / k.eta_batt
    else:
        p_chem = p_batt * k.eta_batt
    s.soc -= p_chem * dt_s / k.battery_J
    p_wheel = f_tot * v_mid
    s.e_wheel_J += p_wheel * dt_s
    s.e_kinetic_J += (f_tot - f_road) * v_mid * dt_s
    s.e_road_J += f_road * v_mid * dt_s
    s.e_friction_J += -f_fric * v_mid * dt_s
    s.e_machine_loss_J += (loss_m1 + loss_m2) * dt_s
    s.e_gear_loss_J += (p_m1_mech + p_ice_kin - (f_m1 + f_ice) * v_mid) * dt_s
    s.e_battery_loss_J += (p_chem - p_batt) * dt_s
    s.e_aux_J += k.aux_W * dt_s
    s.e_ice_J += p_ice * dt_s
    if par:
        s.e_mismatch_J += (p_ice - p_ice_kin) * dt_s
    s.e_battery_J += p_chem * dt_s
    s.throughput_J += abs(p_batt) * dt_s
    # ---- fuel and emissions (the engine's, of the step before)
    s.fuel_g += fuel_gps * dt_s
    s.e_fuel_J += fuel_gps * 1e-3 * k.lhv_J_per_kg * dt_s
    if gas.molar_mass_kgpmol > 0.0:
        mol = gas.mass_flow_kgps * k.ice_scale / gas.molar_mass_kgpmol * dt_s * 1e3  # g per kg
        s.co_g += mol * gas.x[CO] * M_CO
        s.hc_g += mol * gas.x[HC] * k.m_hc_kgpmol
        s.nox_g += mol * gas.x[NOX] * M_NOX_AS_NO2
    # ---- trace
    e_kmh = (v_new - v_ref) * 3.6
    s.time_s += dt_s
    s.err_sq_s += e_kmh * e_kmh * dt_s
    if s.limited == 0.0:
        s.err_max_kmh = max(s.err_max_kmh, abs(e_kmh))
        if abs(e_kmh) > k.band_kmh:
            s.out_of_band_s += dt_s
    # ---- outputs
    y.speed_ref_kmh = v_ref * 3.6
    y.speed_kmh = v_new * 3.6
    y.distance_km = s.distance_m * 1e-3
    y.trace_error_kmh = e_kmh
    y.force_demand_N = f_dem
    y.tractive_power_W = p_tr
    y.p_demand_W = p_req
    y.p_ice_star_W = p_star
    y.ice_speed_setpoint_rpm = s.n_set_rpm
    y.ice_torque_demand_Nm = t_dem / k.ice_scale  # the bench engine's share
    y.ice_power_W = p_ice
    y.gear = s.gear
    y.em1_torque_Nm = t_m1c
    y.em2_torque_Nm = t_m2
    y.battery_power_W = p_batt
    y.soc = s.soc
    y.clutch = 1.0 if par else 0.0
    _totals(s, k, y)
    return 0


@njit(cache=True, inline="always")
def _totals(s, k, y):
    km = max(s.distance_m * 1e-3, 1e-3)
    y.fuel_g = s.fuel_g
    y.fuel_l_per_100km = s.fuel_g * 1e-3 / FUEL_DENSITY_KG_PER_L / km * 100.0
    # SOC correction: the fuel that would put the battery's chemical energy back (or that the
    # surplus saved), at the cycle's mean ICE efficiency and the ICE -> battery path's efficiency
    eta_ice = s.e_ice_J / s.e_fuel_J if s.e_fuel_J > 0.0 else 0.3
    eta_ice = min(max(eta_ice, 0.05), 0.5)
    d_e = k.battery_J * (s.soc0 - s.soc)  # chemical energy taken from the battery
    corr_g = d_e / (k.lhv_J_per_kg * eta_ice * k.eta_charge_path) * 1e3
    y.fuel_corrected_g = s.fuel_g + corr_g
    y.fuel_corrected_l_per_100km = y.fuel_corrected_g * 1e-3 / FUEL_DENSITY_KG_PER_L / km * 100.0
    y.co_g, y.hc_g, y.nox_g = s.co_g, s.hc_g, s.nox_g
    y.co_g_per_km, y.hc_g_per_km, y.nox_g_per_km = s.co_g / km, s.hc_g / km, s.nox_g / km
    y.battery_throughput_kWh = s.throughput_J / 3.6e6
    y.trace_rms_kmh = math.sqrt(s.err_sq_s / s.time_s) if s.time_s > 0.0 else 0.0
    y.out_of_band_s = s.out_of_band_s
    supply = s.e_ice_J + s.e_battery_J
    use = (0.5 * k.m_eff_kg * s.v_mps * s.v_mps + s.e_road_J + s.e_friction_J + s.e_machine_loss_J + s.e_gear_loss_J
           + s.e_battery_loss_J + s.e_aux_J + s.e_mismatch_J)
    y.energy_residual_J = supply - use


class HybridVehicle(Component):
    """Vehicle, driver, eq. 2 power distribution, machines and battery (module docstring)."""

    State, Outputs = State, Outputs
    signals = SIGNALS
    inputs = (Input("ice_speed_rpm", "engine.speed_rpm", feedthrough=False),
              Input("ice_torque_Nm", "engine.torque_Nm", feedthrough=False),
              Input("fuel_gps", "engine.fuel_injected_gps", feedthrough=False),
              Input("gas", "engine.port_gas", feedthrough=False))
    data = ("state", "constants", "cycle_time_s", "cycle_speed_mps", "line_power_W", "line_speed_rpm",
            "tmax_speed_rpm", "tmax_Nm", "gears", "line_efficiency", "eta_speed_rpm", "eta_torque_Nm", "eta_map", "y")
    step_function = staticmethod(hybrid_step)

    def __init__(self, hybrid, vehicle, cycle, line, lhv_MJ_per_kg: float, fuel_y: float, fuel_z: float,
                 tailpipe: bool = False, efficiency=None) -> None:
        if hybrid.ice_min_speed_rpm >= hybrid.ice_max_speed_rpm:
            raise ConfigError(f"hybrid.ice_min_speed_rpm ({hybrid.ice_min_speed_rpm:g}) must be below "
                              f"hybrid.ice_max_speed_rpm ({hybrid.ice_max_speed_rpm:g})")
        if not vehicle.gear_ratios or any(g <= 0 for g in vehicle.gear_ratios):
            raise ConfigError(f"vehicle.gear_ratios: {vehicle.gear_ratios!r}; give one or more positive ratios")
        self.hybrid, self.vehicle, self.cycle, self.line = hybrid, vehicle, cycle, line
        if tailpipe:  # the catalyst's gas: tailpipe emissions (this instance's input)
            self.inputs = tuple(Input(i.name, "tailpipe.gas", i.feedthrough) if i.name == "gas" else i
                                for i in type(self).inputs)
        h, veh, b = hybrid, vehicle, hybrid.battery
        m1 = h.em_parallel if h.topology == "parallel" else h.em1  # strigear: EM1 drives in both positions
        m2 = h.em2
        self.constants = record(
            Constants, topology=TOPOLOGIES[h.topology], tau_ice_s=h.tau_ice_s, soc_gain_W=h.soc_gain_W,
            soc_target=b.soc_target, aux_W=b.aux_power_W, battery_J=b.energy_kWh * 3.6e6, eta_batt=b.efficiency,
            m_eff_kg=veh.mass_kg * veh.rotating_mass_factor, m_kg=veh.mass_kg, crr=veh.rolling_resistance,
            drag_k=0.5 * veh.air_density_kgpm3 * veh.drag_area_m2, g=veh.gravity_mps2, r_m=veh.wheel_radius_m,
            fd=veh.final_drive_ratio, eta_fd=veh.final_drive_efficiency, eta_gb=veh.gearbox_efficiency,
            kp=h.driver.kp_N_per_mps, ki=h.driver.ki_N_per_m, band_kmh=h.driver.band_kmh,
            n_min_rpm=h.ice_min_speed_rpm, n_max_rpm=h.ice_max_speed_rpm, n_idle_rpm=h.ice_idle_speed_rpm,
            t_min_Nm=h.ice_min_torque_Nm, rate_rpm_s=h.ice_speed_rate_rpm_s, p_max_W=float(line.power_W[-1]),
            dwell_s=h.shift_dwell_s,
            m1_P=m1.max_power_W, m1_T=m1.max_torque_Nm, m1_w=m1.max_speed_rpm * RPM, m1_fix=m1.loss_fixed,
            m1_iron=m1.loss_iron, m1_cu=m1.loss_copper, m1_gr=m1.gear_ratio,
            m2_P=m2.max_power_W, m2_T=m2.max_torque_Nm, m2_w=m2.max_speed_rpm * RPM, m2_fix=m2.loss_fixed,
            m2_iron=m2.loss_iron, m2_cu=m2.loss_copper,
            lhv_J_per_kg=lhv_MJ_per_kg * 1e6, eta_charge_path=CHARGE_PATH_EFFICIENCY * b.efficiency,
            end_s=cycle.duration_s, m_hc_kgpmol=hc_molar_mass_kgpmol(fuel_y, fuel_z), ice_scale=h.ice_scale,
            clutch_tau_s=h.clutch_tau_s, clutch_hysteresis_W=h.clutch_hysteresis_W)
        self.cycle_time_s = np.ascontiguousarray(cycle.time_s, dtype=float)
        self.cycle_speed_mps = np.ascontiguousarray(cycle.speed_mps, dtype=float)
        self.line_power_W = np.ascontiguousarray(line.power_W, dtype=float)
        self.line_speed_rpm = np.ascontiguousarray(line.speed_rpm, dtype=float)
        self.tmax_speed_rpm = np.ascontiguousarray(line.speed_axis_rpm, dtype=float)
        self.tmax_Nm = np.ascontiguousarray(line.max_torque_Nm, dtype=float)
        self.gears = np.array(vehicle.gear_ratios, dtype=float)
        self.line_efficiency = np.ascontiguousarray(line.efficiency, dtype=float)
        # the engine's efficiency over (speed, torque): the strigear's parallel loss estimate (eq. 10)
        e_n, e_t, e_map = efficiency if efficiency is not None else (np.array([0.0, 1.0]), np.array([0.0, 1.0]),
                                                                      np.full((2, 2), 0.3))
        self.eta_speed_rpm, self.eta_torque_Nm = np.ascontiguousarray(e_n, float), np.ascontiguousarray(e_t, float)
        self.eta_map = np.ascontiguousarray(e_map, dtype=float)
        self.state, self.y = record(State), record(Outputs)
        self.restart()

    @classmethod
    def build(cls, params, ctx) -> "HybridVehicle":
        h = params.hybrid
        if params.engine.kind != "si":
            raise ConfigError(f"engine.kind = {params.engine.kind!r}: the drive cycle (experiment kind 'cycle') runs "
                              "the SI engine only (its best-efficiency line comes from the SI engine's stationary "
                              "map); set engine.kind = 'si'")
        engine = ctx.part("engine")
        line = best_efficiency_line(engine, h.ice_min_speed_rpm, h.ice_max_speed_rpm, h.ice_max_power_W / h.ice_scale)
        eta = efficiency_map(engine, h.ice_min_speed_rpm, h.ice_max_speed_rpm) if h.topology == "strigear" else None
        line = scaled_line(line, h.ice_scale)
        f = params.engine.fuel
        return cls(h, params.vehicle, load_cycle(params.cycle), line, f.lhv_MJ_per_kg, f.h_to_c, f.o_to_c,
                   tailpipe=params.catalyst.enabled, efficiency=eta)

    # ---- the first operating point
    def initial_setpoint(self) -> tuple[float, float]:
        """(speed, torque) of the ICE at the start: P*_ice of eq. 2 at standstill on the line
        (series), the idle speed with the clutch open (parallel)."""
        k, s = self.constants, self.state
        self._request_W = k.aux_W + k.soc_gain_W * (k.soc_target - s.soc)
        p = min(max(self._request_W, 0.0), k.p_max_W)
        s.p_ice_star_W = p
        if k.topology != PARALLEL:  # (the strigear starts with its clutch open: a series hybrid)
            n = float(np.interp(p, self.line_power_W, self.line_speed_rpm))
            t = p / (max(n, k.n_min_rpm) * RPM)
        else:
            n, t = k.n_idle_rpm, 0.0
        t = min(max(t, k.t_min_Nm * k.ice_scale), float(np.interp(n, self.tmax_speed_rpm, self.tmax_Nm)))
        return n, t / k.ice_scale  # the bench engine's share

    def restart(self) -> None:
        s = self.state
        for name in State.names:
            s[name] = 0
        s.soc = s.soc0 = self.hybrid.battery.soc_initial
        s.last_shift_s = -1e9
        n, t = self.initial_setpoint()
        s.n_set_rpm = n
        y = self.y
        for name in Outputs.names:
            y[name] = 0.0
        y.ice_speed_setpoint_rpm, y.ice_torque_demand_Nm = n, t
        y.p_ice_star_W, y.p_demand_W = s.p_ice_star_W, self._request_W
        y.soc = s.soc

    def settle(self, point: OperatingPoint, inputs: dict) -> None:
        """Standstill at the cycle's start; the bench's first operating point is the ICE's."""
        self.restart()
        point.speed_rpm = float(self.y.ice_speed_setpoint_rpm)

    # ---- the run's figures
    def report(self) -> dict:
        """The cycle's figures (run.json "cycle", the run summary's cycle_* metrics)."""
        s, y, k = self.state, self.y, self.constants
        soc_end = float(s.soc)
        d_km = float(s.distance_m) / 1e3
        supply = float(s.e_ice_J + s.e_battery_J)
        per_km = d_km >= MIN_REPORT_KM  # (figures per distance of a run cut short mean nothing)
        na = math.nan
        return {
            "cycle": self.cycle.name, "cycle_source": self.cycle.source, "topology": self.hybrid.topology,
            "tau_ice_s": self.hybrid.tau_ice_s, "soc_gain_W": self.hybrid.soc_gain_W,
            "distance_km": d_km, "cycle_distance_km": self.cycle.distance_m / 1e3,
            "fuel_g": float(y.fuel_g), "fuel_l_per_100km": float(y.fuel_l_per_100km) if per_km else na,
            "fuel_soc_corrected_g": float(y.fuel_corrected_g),
            "fuel_soc_corrected_l_per_100km": float(y.fuel_corrected_l_per_100km) if per_km else na,
            "co_g_per_km": float(y.co_g_per_km) if per_km else na, "hc_g_per_km": float(y.hc_g_per_km) if per_km else na,
            "nox_g_per_km": float(y.nox_g_per_km) if per_km else na, "co_g": float(s.co_g), "hc_g": float(s.hc_g),
            "nox_g": float(s.nox_g), "emissions_at": "tailpipe" if self._tailpipe() else "engine-out",
            "soc_start": float(s.soc0), "soc_end": soc_end,
            "battery_throughput_kWh": float(s.throughput_J) / 3.6e6,
            "trace_rms_kmh": float(y.trace_rms_kmh), "trace_max_abs_kmh_where_able": float(s.err_max_kmh),
            "trace_out_of_band_s": float(s.out_of_band_s),
            "ice_efficiency_mean": float(s.e_ice_J / s.e_fuel_J) if s.e_fuel_J > 0 else math.nan,
            "energy_J": {"fuel": float(s.e_fuel_J), "ice_shaft": float(s.e_ice_J),
                         "battery_chemical": float(s.e_battery_J),
                         "kinetic_end": float(0.5 * k.m_eff_kg * s.v_mps ** 2), "road_load": float(s.e_road_J),
                         "friction_brakes": float(s.e_friction_J), "machine_losses": float(s.e_machine_loss_J),
                         "gear_losses": float(s.e_gear_loss_J), "battery_losses": float(s.e_battery_loss_J),
                         "auxiliaries": float(s.e_aux_J), "bench_speed_mismatch": float(s.e_mismatch_J),
                         "wheel": float(s.e_wheel_J), "residual": float(y.energy_residual_J),
                         "residual_fraction": float(y.energy_residual_J) / supply if supply else math.nan},
        }

    def _tailpipe(self) -> bool:
        return any(i.signal == "tailpipe.gas" for i in self.inputs)


MIN_REPORT_KM = 0.1  # the report's per-distance figures need this much distance (else NaN)
CHARGE_PATH_EFFICIENCY = 0.90  # E: ICE shaft -> battery terminals (generator or machine, converter)
