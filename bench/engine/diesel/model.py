"""DieselEngine: the turbocharged Diesel of thesis chapter 4 as a bench part (SPEC 21).

Selected by ``engine.kind = "diesel"`` (the registry's ``engine`` entry for that kind,
bench/parts.py). It implements ``bench.engine.shared.protocol.Engine`` as the SI engine does: it reads the
load command ``throttle.angle_deg`` -- for the Diesel the accelerator pedal, on the same 7..90 deg
scale as the SI plate (7: released, 90: floored), a share of the full-load torque -- and the dyno's
``brake.absorbed_torque_Nm`` / ``brake.held_speed_rpm``, and publishes the engine signals the bench
reads (speed, torque, lambda, lambda at the sensor, the port gas) plus its own (boost, turbo,
EGR, exhaust temperatures, emission indices, particulates). The step is
``bench.engine.diesel.core.diesel_step``; steady states are found by running it at a held speed until
the turbo shaft settles (the gas path has no closed-form steady state: eqs. 4.9-4.12 couple it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bench import settings
from bench.component import Component, Input, NumericalFault, OperatingPoint, copy_into, record, zero
from bench.config import ConfigError
from bench.engine import air_path
from bench.engine.diesel import core
from bench.engine.diesel.core import PEDAL_MAX_DEG, PEDAL_MIN_DEG
from bench.engine.diesel.maps import load_compressor_map, load_turbine_map
from bench.engine.diesel.params import DieselParams
from bench.engine.params import EngineParams, KAPPA_AIR, R_AIR
from bench.engine.shared.protocol import CYCLE_ROWS, EXHAUST_ROWS, EngineReadings  # noqa: F401  (re-exported)
from bench.numerics.delay import delay_fill

SETTLE_DT_S = 1e-3
SETTLE_MAX_S = 40.0


def make_constants(ep, dp: DieselParams, inertia_kgm2: float, compressor_top_speed_rad_s: float):
    """The step's constants (a CONSTANTS record); ``compressor_top_speed_rad_s``: the compressor
    map's top corrected speed line (the overspeed wastegate opens at diesel.turbo.overspeed_fraction
    of it, real speed)."""
    a, tc, egr, q, x = dp.air_path, dp.turbo, dp.egr, dp.torque, dp.exhaust
    k = record(core.CONSTANTS)
    k.p_amb_Pa, k.t_amb_K = ep.ambient.pressure_kPa * 1e3, ep.ambient.temperature_K
    k.t_cool_K = a.coolant_temperature_K if a.coolant_temperature_K > 0.0 else ep.ambient.temperature_K
    k.v_d_m3 = dp.geometry.displacement_l * 1e-3
    k.v_ic_m3, k.v_im_m3, k.v_em_m3 = a.intercooler_volume_l * 1e-3, a.inlet_manifold_volume_l * 1e-3, \
        a.exhaust_manifold_volume_l * 1e-3
    k.eff_ic = a.intercooler_effectiveness
    k.a_comp_m2, k.a_ic_m2 = a.compressor_restriction_mm2 * 1e-6, a.intercooler_outlet_mm2 * 1e-6
    k.a_egr_m2 = egr.valve_area_mm2 * 1e-6
    for rec, kappa in ((k.orifice_air, KAPPA_AIR), (k.orifice_exh, tc.exhaust_kappa)):
        rec.kappa, rec.cd, rec.lin_ratio, rec.r_air_J_per_kgK = kappa, a.discharge_coefficient, a.linear_ratio, R_AIR
        rec.t_amb_K = rec.t_man_K = k.t_amb_K
        air_path.derive(rec)
    k.p_t2_Pa = (ep.ambient.pressure_kPa + a.turbine_outlet_backpressure_kPa) * 1e3
    k.substep_s = a.cycle_substep_s
    k.j_tc_kgm2, k.c_bearing_Nm_per_rad_s, k.w_tc_min_rad_s = tc.inertia_kgm2, tc.bearing_loss_Nm_per_rad_s, \
        tc.min_speed_rad_s
    k.cp_exh_J_per_kgK = tc.exhaust_cp_J_per_kgK
    k.a_wg_m2, k.p_wg_Pa, k.wg_band_Pa = tc.wastegate_area_mm2 * 1e-6, tc.wastegate_boost_kPa * 1e3, \
        tc.wastegate_band_kPa * 1e3
    k.t_norm_K, k.p_norm_Pa = tc.normalization_temperature_K, tc.normalization_pressure_kPa * 1e3
    k.egr_on, k.t_egr_K, k.egr_max = int(egr.enabled), egr.cooled_temperature_K, egr.max_rate
    k.egr_zero_load, k.egr_zero_omega_rad_s = egr.zero_load_fraction, egr.zero_speed_rpm * math.pi / 30.0
    k.egr_full_omega_rad_s = egr.max_rate_speed_rpm * math.pi / 30.0
    k.egr_kp, k.egr_ki_per_s, k.egr_rate_Nm_s, k.egr_hold_s = egr.kp, egr.ki_per_s, egr.transient_rate_Nm_per_s, \
        egr.transient_hold_s
    k.fmep_Pa = q.fmep_bar * 1e5
    k.fmep_Pa_per_rad_s = q.fmep_bar_per_1000rpm * 1e5 / (1000.0 * math.pi / 30.0)
    k.lambda_smoke, k.lambda_max = q.smoke_limit_lambda, q.lambda_max
    k.lhv_J_per_kg, k.afs, k.y_hc = q.lhv_MJ_per_kg * 1e6, q.stoich_afr, q.h_to_c
    k.t_rise_K = x.rise_K
    k.t_rise_K_per_rad_s = x.rise_K_per_1000rpm / (1000.0 * math.pi / 30.0)
    k.v_sensor_m3 = x.volume_to_sensor_l * 1e-3
    k.crank.stall_omega = ep.crank.stall_speed_rpm * math.pi / 30.0
    k.crank.inertia_kgm2 = inertia_kgm2
    k.crank.max_omega = ep.crank.max_speed_rpm * math.pi / 30.0
    k.w_tc_max_rad_s = tc.overspeed_fraction * compressor_top_speed_rad_s * math.sqrt(k.t_amb_K / k.t_norm_K)
    k.wg_overspeed_band_rad_s = tc.overspeed_band_rad_s
    return k


def torque_table(dp: DieselParams):
    """M(m_air, omega)_{lambda=1} of eq. 4.16 (E): eta_i(omega) LHV m_air / (AFs omega), the
    indicated torque of a stoichiometric charge; (air axis uniform from 0, omega axis, table)."""
    q = dp.torque
    air = np.linspace(0.0, 0.4, 81)
    w = np.linspace(300.0, 6000.0, 58) * math.pi / 30.0
    eta = np.interp(w * 30.0 / math.pi, q.eta_i_speed_rpm, q.eta_i)
    t = eta[None, :] * q.lhv_MJ_per_kg * 1e6 * air[:, None] / (q.stoich_afr * w[None, :])
    return air, w, np.ascontiguousarray(t)


@dataclass(frozen=True)
class DieselSteadyPoint:
    speed_rpm: float
    throttle_deg: float  # the pedal
    map_kPa: float  # boost (inlet manifold, absolute)
    air_flow_gps: float
    torque_Nm: float  # the steady torque
    lambda_: float
    turbo_speed_rad_s: float
    egr_rate: float
    power_kW: float


class DieselEngine(EngineReadings, Component):
    """The chapter 4 Diesel (module docstring); implements ``bench.engine.shared.protocol.Engine``."""
    roles = ("crank_torque",)  # the bench asks it the steady torque of the first operating point

    State, Outputs = core.STATE, core.OUTPUTS
    signals = {
        "speed_rpm": "engine.speed_rpm", "torque_Nm": "engine.torque_Nm", "map_kPa": "engine.map_kPa",
        "boost_kPa": "engine.boost_kPa", "air_flow_gps": "engine.air_flow_gps", "fuel_injected_gps": "engine.fuel_injected_gps",
        "lambda_": "engine.lambda", "stalled": "engine.stalled", "efficiency": "engine.efficiency",
        "co_pct": "exhaust.co_pct", "co2_pct": "exhaust.co2_pct", "hc_ppm": "exhaust.hc_ppm",
        "nox_ppm": "exhaust.nox_ppm", "o2_pct": "exhaust.o2_pct", "h2_pct": "exhaust.h2_pct",
        "lambda_at_sensor": "engine.lambda_at_sensor", "transport_delay_s": "engine.transport_delay_s",
        "cycle_delay_s": "engine.cycle_delay_s", "torque_lambda1_Nm": "engine.torque_lambda1_Nm",
        "torque_request_Nm": "ecu.torque_request_Nm", "smoke_limited": "ecu.smoke_limited",
        "full_load_torque_Nm": "ecu.full_load_torque_Nm",
        "intake_temperature_C": "engine.intake_temperature_C", "exhaust_manifold_kPa": "engine.exhaust_manifold_kPa",
        "intercooler_kPa": "intercooler.pressure_kPa", "intercooler_temperature_C": "intercooler.temperature_C",
        "turbo_speed_rad_s": "turbo.speed_rad_s", "compressor_flow_gps": "turbo.compressor_flow_gps",
        "turbine_flow_gps": "turbo.turbine_flow_gps", "compressor_ratio": "turbo.compressor_pressure_ratio",
        "turbine_ratio": "turbo.turbine_pressure_ratio", "compressor_outlet_C": "turbo.compressor_outlet_temperature_C",
        "compressor_power_kW": "turbo.compressor_power_kW", "turbine_power_kW": "turbo.turbine_power_kW",
        "bearing_power_kW": "turbo.bearing_power_kW",
        "egr_rate": "egr.rate", "egr_setpoint": "egr.setpoint", "egr_position": "egr.valve_position",
        "egr_flow_gps": "egr.flow_gps",
        "exhaust_temperature_C": "exhaust.port_temperature_C",
        "turbine_outlet_C": "exhaust.turbine_outlet_temperature_C",
        "ei_co": "exhaust.ei_co_g_per_kg", "ei_hc": "exhaust.ei_hc_g_per_kg", "ei_nox": "exhaust.ei_nox_g_per_kg",
        "ei_pm": "exhaust.ei_pm_g_per_kg", "pm_mg_m3": "exhaust.pm_mg_m3",
    }
    bundles = {"port": "engine.port_gas"}
    inputs = (Input("throttle_deg", "throttle.angle_deg"), Input("load_torque_Nm", "brake.absorbed_torque_Nm"),
              Input("held_speed_rpm", "brake.held_speed_rpm"))
    data = ("state", "constants", "comp_speed", "comp_flow", "comp_ratio", "comp_eff", "turb_ratio", "turb_phi",
            "turb_eff", "eta_v_omega", "eta_v_bmep", "eta_v", "full_load_omega", "full_load_Nm", "tq_air",
            "tq_omega", "tq", "cycle_coords", "cycle_rows", "cycle_hdr", "exhaust_coords", "exhaust_lambda",
            "exhaust_hdr", "charge", "port", "y")
    events = ("fault",)
    step_function = staticmethod(core.diesel_step)

    def __init__(self, params=None, diesel: DieselParams | None = None, inertia_kgm2: float | None = None) -> None:
        """``params``: the bench's EngineParams (the ambient and crank the Diesel shares with the SI
        engine); ``diesel``: its own table (``diesel.*``)."""
        self.params = params or EngineParams(kind="diesel")  # the engine table, as SIEngine.params
        self.diesel = dp = diesel or DieselParams()  # diesel.*
        j = dp.geometry.inertia_kgm2 if inertia_kgm2 is None else inertia_kgm2
        cm = load_compressor_map(dp.turbo.compressor_map_csv or None)
        self.constants = make_constants(self.params, dp, j, float(cm.speed[-1]))
        tm = load_turbine_map(dp.turbo.turbine_map_csv or None)
        self.comp_speed, self.comp_flow = cm.speed, cm.flow
        self.comp_ratio, self.comp_eff = np.ascontiguousarray(cm.ratio), np.ascontiguousarray(cm.efficiency)
        self.turb_ratio, self.turb_phi, self.turb_eff = tm.ratio, tm.flow_parameter, tm.efficiency
        a = dp.air_path
        self.eta_v_omega = np.asarray(a.eta_v_speed_rpm, dtype=float) * math.pi / 30.0
        self.eta_v_bmep = np.asarray(a.eta_v_bmep_bar, dtype=float) * 1e5
        self.eta_v = np.asarray(a.eta_v, dtype=float).reshape(len(a.eta_v_speed_rpm), len(a.eta_v_bmep_bar)).copy()
        self.full_load_omega = np.asarray(dp.torque.full_load_speed_rpm, dtype=float) * math.pi / 30.0
        self.full_load_Nm = np.asarray(dp.torque.full_load_torque_Nm, dtype=float)
        self.tq_air, self.tq_omega, self.tq = torque_table(dp)
        self.state, self.y = record(core.STATE), record(core.OUTPUTS)
        self._new_gas_lines()
        self._steady: dict[tuple[float, float], tuple] = {}
        self.reset(1500.0, throttle_deg=PEDAL_MIN_DEG)

    @classmethod
    def build(cls, params, ctx) -> "DieselEngine":
        if params.catalyst.enabled:
            raise ConfigError("catalyst.enabled: the three-way catalyst (SPEC 20) is a spark-ignition part; "
                              "engine.kind = 'diesel' runs lean (lambda 1.2-7) and has none; set "
                              "catalyst.enabled = false or engine.kind = 'si'")
        return cls(params.engine, params.diesel, inertia_kgm2=params.inertia_kgm2)

    @classmethod
    def crank_inertia_kgm2(cls, params) -> float:
        return params.diesel.geometry.inertia_kgm2

    # ------------------------------------------------------------ the stationary questions
    def _args(self):
        return (self.state, self.constants, self.comp_speed, self.comp_flow, self.comp_ratio, self.comp_eff,
                self.turb_ratio, self.turb_phi, self.turb_eff, self.eta_v_omega, self.eta_v_bmep, self.eta_v,
                self.full_load_omega, self.full_load_Nm, self.tq_air, self.tq_omega, self.tq, self.cycle_coords,
                self.cycle_rows, self.cycle_hdr, self.exhaust_coords, self.exhaust_lambda, self.exhaust_hdr,
                self.charge, self.port, self.y)

    @classmethod
    def extra_settings(cls) -> list:
        return [settings.action("engine.restart", "start a stalled engine again (a running one is left alone)")]

    def get_setting(self, key: str):
        if not key.startswith("diesel."):
            raise KeyError(key)
        return settings.get(self.diesel, key.removeprefix("diesel."))

    def set_setting(self, key: str, value, by: str = "") -> bool:
        """A new value of a live ``diesel.*`` setting (XCP calibration): the constants record rebuilt
        and copied into the one the compiled loop holds (the maps and tables stay)."""
        if key == "engine.restart":
            self.restart()
            return True
        if not key.startswith("diesel."):
            return False
        self.rebuild_constants(settings.replaced(self.diesel, key.removeprefix("diesel."), value))
        return True

    def rebuild_constants(self, diesel: DieselParams) -> None:
        """New Diesel parameters: the constants record rebuilt and copied into the one the compiled
        loop holds (the maps and tables stay)."""
        copy_into(self.constants, make_constants(self.params, diesel, float(self.constants.crank.inertia_kgm2),
                                                 float(self.comp_speed[-1])))
        self.diesel = diesel
        self._steady.clear()

    def full_load_torque_Nm(self, speed_rpm: float) -> float:
        """The ECU's full-load torque (diesel.torque.full_load_*)."""
        return float(np.interp(speed_rpm * math.pi / 30.0, self.full_load_omega, self.full_load_Nm))

    def throttle_for_torque(self, torque_Nm: float, speed_rpm: float, flush: bool = True) -> float:
        """The pedal (deg on the 7..90 scale) that requests ``torque_Nm`` at ``speed_rpm``: the ECU's
        request is linear in the pedal up to the full-load curve (clipped to released / floored)."""
        full = self.full_load_torque_Nm(speed_rpm)
        share = min(max(torque_Nm / full, 0.0), 1.0) if full > 0.0 else 0.0
        return PEDAL_MIN_DEG + (PEDAL_MAX_DEG - PEDAL_MIN_DEG) * share

    def flush_memo(self) -> None:
        """(The SI engine keeps solved inverses on disk; the Diesel's inverse is closed-form.)"""

    def steady_point(self, throttle_deg: float, speed_rpm: float) -> DieselSteadyPoint:
        saved = self._save()
        try:
            self.reset(speed_rpm, throttle_deg=throttle_deg)
            y = self.y
            return DieselSteadyPoint(speed_rpm, throttle_deg, float(y.map_kPa), float(y.air_flow_gps),
                                     float(y.torque_Nm), float(y.lambda_), float(y.turbo_speed_rad_s),
                                     float(y.egr_rate), float(y.torque_Nm) * speed_rpm * math.pi / 30.0 * 1e-3)
        finally:
            self._restore(saved)

    def max_torque_Nm(self, speed_rpm: float) -> float:
        return self.steady_point(PEDAL_MAX_DEG, speed_rpm).torque_Nm

    # ------------------------------------------------------------ state
    def _save(self):
        return (self.state.copy(), self.y.copy(), self.charge.copy(), self.port.copy(), self.cycle_coords.copy(),
                self.cycle_rows.copy(), self.cycle_hdr.copy(), self.exhaust_coords.copy(),
                self.exhaust_lambda.copy(), self.exhaust_hdr.copy())

    def _restore(self, saved) -> None:
        for dst, src in zip((self.state, self.y, self.charge, self.port, None, None, self.cycle_hdr, None, None,
                             self.exhaust_hdr), saved):
            if dst is not None:
                copy_into(dst, src)
        self.cycle_coords[:], self.cycle_rows[:] = saved[4], saved[5]
        self.exhaust_coords[:], self.exhaust_lambda[:] = saved[7], saved[8]

    def reset(self, speed_rpm: float, throttle_deg: float | None = None, torque_Nm: float | None = None) -> None:
        """The steady state at (pedal, speed): the step run at the held speed until the turbo
        shaft, the manifolds and the EGR loop settle (changes below 1e-7 per second of the shaft
        speed), at most 40 s of engine time."""
        if throttle_deg is None:
            if torque_Nm is None:
                raise ValueError("reset needs throttle_deg or torque_Nm")
            throttle_deg = self.throttle_for_torque(torque_Nm, speed_rpm)
        ep = self.params
        if not speed_rpm > ep.crank.stall_speed_rpm:
            raise ConfigError(f"engine speed {speed_rpm} rpm is at or below the stall speed "
                              f"{ep.crank.stall_speed_rpm} rpm (engine.crank.stall_speed_rpm)")
        key = (float(throttle_deg), float(speed_rpm))
        if key in self._steady:
            self._restore(self._steady[key])
            return
        k = self.constants
        s = self.state
        zero(s)
        s.omega_rad_s = speed_rpm * math.pi / 30.0
        # the settling's start: a plausible state near ambient (boost 5 %, exhaust 10 % above it at
        # 700 K, the shaft at 6000 rad/s, a lean charge); the steady state found does not depend on it
        s.t_ic_K = s.t_im_K = k.t_amb_K
        s.t_em_K = 700.0
        s.m_ic_kg = k.p_amb_Pa * 1.05 * k.v_ic_m3 / (R_AIR * k.t_amb_K)
        s.m_im_kg = s.m_im_air_kg = k.p_amb_Pa * k.v_im_m3 / (R_AIR * k.t_amb_K)
        s.m_em_kg = k.p_amb_Pa * 1.1 * k.v_em_m3 / (R_AIR * 700.0)
        s.omega_tc_rad_s = 6000.0
        s.torque_request_Nm = core.pedal_share(throttle_deg) * self.full_load_torque_Nm(speed_rpm)
        s.egr_hold_until_s = -1.0
        ch = self.charge
        core.emissions.charge_gas(3.0, 0.0, k.y_hc, ch)
        ch.mass_flow_kgps = 0.02
        delay_fill(self.cycle_coords, self.cycle_hdr, 0.0, 8.0 * math.pi)
        self.cycle_rows[0] = self.cycle_rows[1] = ch
        delay_fill(self.exhaust_coords, self.exhaust_hdr, 0.0, 2.0 * k.v_sensor_m3 + 1e-6)
        self.exhaust_lambda[0] = self.exhaust_lambda[1] = 3.0
        t, last = 0.0, math.nan
        args = self._args()
        n1 = int(round(1.0 / SETTLE_DT_S))
        while t < SETTLE_MAX_S:
            done = core.run_steps(n1, t, SETTLE_DT_S, *args, throttle_deg, 0.0, float(speed_rpm))
            t += n1 * SETTLE_DT_S
            if done != n1:
                raise ConfigError(f"diesel: no steady state at pedal {throttle_deg:g} deg and {speed_rpm:g} rpm "
                                  f"(a numerical fault while settling at t = {t:.1f} s); check diesel.*")
            w = float(s.omega_tc_rad_s)
            if t >= 3.0 and abs(w - last) <= 1e-7 * max(w, 1.0):
                break
            last = w
        s.t_s = 0.0
        s.egr_hold_until_s = -1.0
        self._steady[key] = self._save()

    def settle(self, point: OperatingPoint, inputs: dict) -> None:
        self.reset(point.speed_rpm, throttle_deg=float(inputs["throttle_deg"]))
        self.set_time(point.t_s)

    def set_time(self, t_s: float) -> None:
        self.state.t_s = t_s
        self.state.egr_hold_until_s = t_s - 1.0

    def on_event(self, mask: int, t_s: float, dt_s: float) -> None:
        if mask & core.FAULT:
            y = self.y
            vals = {"engine.map_kPa": y.map_kPa, "engine.exhaust_manifold_kPa": y.exhaust_manifold_kPa,
                    "intercooler.pressure_kPa": y.intercooler_kPa, "turbo.speed_rad_s": y.turbo_speed_rad_s,
                    "engine.speed_rpm": y.speed_rpm}
            bad = [f"{n} = {float(v)!r}" for n, v in vals.items() if not math.isfinite(v) or v < 0.0]
            raise NumericalFault(f"numerical fault at t = {t_s + dt_s:.4f} s: " + (", ".join(bad) or
                                 f"engine.speed_rpm = {float(y.speed_rpm):.0f} rpm exceeds engine.crank.max_speed_rpm")
                                 + f"; the step was {dt_s:g} s (diesel.air_path.cycle_substep_s sub-steps)")

    def step(self, t_s: float, dt_s: float, throttle_deg: float, load_torque_Nm: float = 0.0,
             speed_rpm: float | None = None) -> None:
        """One step; ``speed_rpm`` given: the speed is held there (ideal dyno)."""
        ev = self.call_step(t_s, dt_s, throttle_deg, load_torque_Nm, math.nan if speed_rpm is None else speed_rpm)
        if ev:
            self.on_event(ev, t_s, dt_s)

    # ------------------------------------------------------------ outputs: bench.engine.shared.protocol.EngineReadings
    @property
    def lambda_at_sensor(self) -> float:
        return float(self.y.lambda_at_sensor)
