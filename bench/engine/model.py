"""SIEngine: the Python face of the engine core (bench/engine/core.py).

Builds the constants and air-map tables from :class:`EngineParams` and a stationary
map, puts the engine in the steady state of an operating point, steps it and names
its outputs by signal name. No I/O after construction (the map is read once), no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from bench._jit import JIT
from bench.config import ConfigError
from bench.engine import chemistry as chem
from bench.engine import core
from bench.engine.params import KAPPA_AIR, R_AIR, EngineParams
from bench.engine.stationary_map import SHIPPED_MAP, AirMap, build_air_map, load_map
from bench.plugflow import delay_fill

LAMBDA_MAX = 10.0  # reported lambda when there is (almost) no fuel

# signal name -> output slot
SIGNAL_SLOTS = {
    "engine.speed_rpm": core.Y_SPEED_RPM,
    "engine.torque_Nm": core.Y_TORQUE_NM,
    "engine.map_kPa": core.Y_MAP_KPA,
    "engine.air_flow_gps": core.Y_AIR_GPS,
    "engine.throttle_air_flow_gps": core.Y_THROTTLE_AIR_GPS,
    "engine.fuel_injected_gps": core.Y_FUEL_INJ_GPS,
    "engine.fuel_cylinder_gps": core.Y_FUEL_CYL_GPS,
    "engine.film_mass_mg": core.Y_FILM_MG,
    "engine.lambda": core.Y_LAMBDA,
    "engine.stalled": core.Y_STALLED,
    "ecu.lambda_sensor": core.Y_SENSOR,
    "ecu.fuel_correction": core.Y_CORR,
    "ecu.air_estimate_gps": core.Y_AIR_EST_GPS,
    "ecu.fuel_cut": core.Y_FUELCUT,
    "exhaust.co_pct": core.Y_CO_PCT,
    "exhaust.co2_pct": core.Y_CO2_PCT,
    "exhaust.hc_ppm": core.Y_HC_PPM,
    "exhaust.nox_ppm": core.Y_NOX_PPM,
    "exhaust.o2_pct": core.Y_O2_PCT,
    "exhaust.h2_pct": core.Y_H2_PCT,
}

_cache: dict[tuple, AirMap] = {}


def _compiled_entry(dispatcher, args: tuple):
    """The compiled function of ``dispatcher`` for the types of ``args`` (compiled or loaded from
    numba's cache on first use), to be called without numba's per-call dispatch on the argument
    types, which for Consts and Tables costs several times the step itself. Without numba: the
    function."""
    if not JIT:
        return dispatcher
    return dispatcher.compile(tuple(dispatcher.typeof_pyval(a) for a in args))


def make_consts(p: EngineParams, afs: float) -> core.Consts:
    th, ww, lp, ecu = p.throttle, p.wall_wetting, p.lambda_path, p.ecu
    cl, ae, dfco, tq, em = ecu.lambda_control, ecu.accel_enrichment, ecu.decel_fuel_cut, p.torque, p.emissions
    y, z = p.fuel.h_to_c, p.fuel.o_to_c
    return core.Consts(
        p_amb=p.ambient.pressure_kPa * 1e3, t_amb=p.ambient.temperature_K, r_air=R_AIR, kappa=KAPPA_AIR,
        v_man=p.manifold.volume_l * 1e-3, t_man=p.manifold.temperature_K, v_d=p.geometry.displacement_l * 1e-3,
        throttle_area_full=math.pi * (th.bore_mm * 1e-3) ** 2 / 4.0, cos_phi0=math.cos(math.radians(th.closed_angle_deg)),
        phi0_rad=math.radians(th.closed_angle_deg), leak_area=th.leak_area_mm2 * 1e-6, cd=th.discharge_coefficient,
        lin_ratio=th.linear_ratio, pe_residual=p.pumping.exhaust_pressure_kPa * 1e3, r_c=p.geometry.compression_ratio,
        afs=afs, lhv=p.fuel.lhv_MJ_per_kg * 1e6, fuel_y=y, fuel_z=z,
        m_fuel_per_c=chem.M_C + y * chem.M_H + z * chem.M_O,
        ww_x=ww.x, ww_tau=ww.tau_s, ww_pref=ww.p_ref_kPa * 1e3, ww_nref=ww.speed_ref_rpm, ww_tau_a=ww.tau_map_exponent,
        ww_tau_b=ww.tau_speed_exponent, ww_x_slope=ww.x_per_kPa * 1e-3,
        v_exh=lp.exhaust_volume_l * 1e-3, t_exh=lp.exhaust_temperature_K,
        p_exh=(p.ambient.pressure_kPa + lp.exhaust_backpressure_kPa) * 1e3,
        sensor_tau=lp.sensor_tau_s, sensor_switch=lp.sensor_switch_lambda,
        cl_enabled=float(cl.enabled), cl_ramp=cl.ramp_per_s, cl_jump=cl.jump, cl_limit=cl.limit,
        hot_wire=1.0 if ecu.air_estimate == "hot_wire" else 0.0, hw_tau=ecu.hot_wire_tau_s,
        eta_v_error=ecu.eta_v_error, fuel_scale=ecu.fuel_scale,
        ae_enabled=float(ae.enabled), ae_gain=ae.gain_per_kPa_per_s * 1e-3, ae_tau=ae.tau_s, ae_max=ae.max_fraction,
        dfco_enabled=float(dfco.enabled), dfco_throttle=dfco.throttle_max_deg,
        dfco_min_omega=dfco.min_speed_rpm * math.pi / 30.0, dfco_resume_omega=dfco.resume_speed_rpm * math.pi / 30.0,
        tq_rich_peak=tq.rich_peak_lambda, tq_rich_gain=tq.rich_peak_gain, tq_lean_gain=tq.lean_efficiency_gain,
        misfire_lambda=tq.misfire_lambda, misfire_width=tq.misfire_width,
        nox_peak=em.nox_peak_lambda, nox_wr=em.nox_rich_width, nox_wl=em.nox_lean_width,
        hc_rich_slope=em.hc_rich_slope, hc_lean_dip=em.hc_lean_dip,
        stall_omega=p.crank.stall_speed_rpm * math.pi / 30.0, lambda_max=LAMBDA_MAX,
    )


def air_map_for(p: EngineParams) -> AirMap:
    path = p.map_csv or str(SHIPPED_MAP)
    key = (path, p.fuel.h_to_c, p.fuel.o_to_c, p.geometry.displacement_l)
    if key not in _cache:
        afs = chem.afr_stoich(p.fuel.h_to_c, p.fuel.o_to_c)
        m = load_map(path, afs, p.geometry.displacement_l * 1e-3)
        _cache[key] = build_air_map(m, p.geometry.displacement_l * 1e-3, p.fuel.h_to_c, p.fuel.o_to_c)
    return _cache[key]


def make_tables(p: EngineParams, am: AirMap) -> core.Tables:
    return core.Tables(
        air=am.air_kgps, omega=am.omega_radps, torque=am.torque_Nm, loss=am.loss_Nm, sigma=am.sigma,
        hc_frac=am.hc_frac, nox=am.nox_ppm,
        eta_omega=np.asarray(p.pumping.eta_v_speed_rpm) * math.pi / 30.0, eta_wot=np.asarray(p.pumping.eta_v_wot),
    )


@dataclass(frozen=True)
class SteadyPoint:
    speed_rpm: float
    throttle_deg: float
    map_kPa: float
    air_flow_gps: float
    torque_Nm: float  # at lambda = 1


class SIEngine:
    """The SAAB B234 mean-value engine (SPEC 3)."""

    def __init__(self, params: EngineParams | None = None) -> None:
        self.params = params or EngineParams()
        self.afs = chem.afr_stoich(self.params.fuel.h_to_c, self.params.fuel.o_to_c)
        self.air_map = air_map_for(self.params)
        self.c = make_consts(self.params, self.afs)
        self.tb = make_tables(self.params, self.air_map)
        # x, u, y and the step's scratch rows are views of one array, the two delay-line headers
        # rows of another: a step called from Python passes two arrays for them (core.step_packed)
        w = self._work = np.zeros(core.N_WORK)
        self._x = w[core.W_X:core.W_X + core.N_STATE]
        self._u = w[core.W_U:core.W_U + core.N_INPUT]
        self._y = w[core.W_Y:core.W_Y + core.N_OUTPUT]
        self._row = w[core.W_ROW:core.W_ROW + core.B1_WIDTH]
        self._tmp = w[core.W_TMP:core.W_TMP + chem.N_SPECIES]
        self._dry = w[core.W_DRY:core.W_DRY + chem.N_SPECIES]
        self._b2 = w[core.W_B2:core.W_B2 + core.B2_WIDTH]
        self._metas = np.zeros((2, 2), dtype=np.int64)
        self.u[core.U_HELD_RPM] = np.nan
        self.u[core.U_INERTIA] = self.params.geometry.inertia_kgm2
        self.buf1 = np.zeros((8192, core.B1_WIDTH + 1))
        self.buf2 = np.zeros((8192, core.B2_WIDTH + 1))
        self._step_fn = None  # core.step_packed for the types of c and tb (see step)
        self._step_for = (None, None)
        self.reset(2000.0, throttle_deg=20.0)

    # state, inputs, outputs and delay-line headers: arrays to change in place, not to rebind
    @property
    def x(self) -> np.ndarray:
        return self._x

    @property
    def u(self) -> np.ndarray:
        return self._u

    @property
    def y(self) -> np.ndarray:
        return self._y

    @property
    def meta1(self) -> np.ndarray:
        return self._metas[0]

    @property
    def meta2(self) -> np.ndarray:
        return self._metas[1]

    # ------------------------------------------------------------ steady state and inverses
    def _omega(self, speed_rpm: float) -> float:
        return speed_rpm * math.pi / 30.0

    def steady_map_Pa(self, throttle_deg: float, speed_rpm: float) -> float:
        """Manifold pressure where throttle flow equals pumping flow (eq. 5.6 = 0)."""
        c, tb = self.c, self.tb
        w = self._omega(speed_rpm)
        area = core.throttle_area_m2(throttle_deg, c)

        def g(p):
            return core.throttle_flow_kgps(area, c.p_amb, p, c) - core.pumping_flow_kgps(w, p, c, tb)

        if w <= 0.0:
            return c.p_amb
        return brentq(g, 1.0, c.p_amb, xtol=1e-6, rtol=1e-12)

    def steady_point(self, throttle_deg: float, speed_rpm: float) -> SteadyPoint:
        p = self.steady_map_Pa(throttle_deg, speed_rpm)
        air = core.pumping_flow_kgps(self._omega(speed_rpm), p, self.c, self.tb)
        return SteadyPoint(speed_rpm, throttle_deg, p / 1e3, air * 1e3,
                           core.map_torque_Nm(air, self._omega(speed_rpm), self.tb))

    def max_torque_Nm(self, speed_rpm: float) -> float:
        return self.steady_point(90.0, speed_rpm).torque_Nm

    def throttle_for_torque(self, torque_Nm: float, speed_rpm: float) -> float:
        """Inverse stationary map: plate angle giving ``torque_Nm`` at lambda = 1 (SPEC 3
        torque-demand mode). Clipped to closed / wide open outside the reachable range."""
        c, tb = self.c, self.tb
        w = self._omega(speed_rpm)
        lo = self.steady_point(c.phi0_rad * 180 / math.pi, speed_rpm)
        if torque_Nm <= lo.torque_Nm:
            return math.degrees(c.phi0_rad)
        if torque_Nm >= self.max_torque_Nm(speed_rpm):
            return 90.0
        air = brentq(lambda a: core.map_torque_Nm(a, w, tb) - torque_Nm, lo.air_flow_gps / 1e3, tb.air[-1])
        p = brentq(lambda q: core.pumping_flow_kgps(w, q, c, tb) - air, 1.0, c.p_amb)
        # area from the throttle equation, angle from the area law
        per_area = core.throttle_flow_kgps(1.0, c.p_amb, p, c)
        area = air / per_area
        cosphi = c.cos_phi0 * (1.0 - (area - c.leak_area) / c.throttle_area_full)
        return math.degrees(math.acos(min(max(cosphi, 0.0), c.cos_phi0)))

    # ------------------------------------------------------------ state
    def reset(self, speed_rpm: float, throttle_deg: float | None = None, torque_Nm: float | None = None) -> None:
        """Put the engine in the steady state of an operating point: manifold balanced, film
        X m_inj tau, lambda = 1 everywhere in the delay lines, controller centred."""
        if throttle_deg is None:
            if torque_Nm is None:
                raise ValueError("reset needs throttle_deg or torque_Nm")
            throttle_deg = self.throttle_for_torque(torque_Nm, speed_rpm)
        if not speed_rpm > self.params.crank.stall_speed_rpm:
            raise ConfigError(f"engine speed {speed_rpm} rpm is at or below the stall speed "
                              f"{self.params.crank.stall_speed_rpm} rpm (engine.crank.stall_speed_rpm)")
        c, tb = self.c, self.tb
        w = self._omega(speed_rpm)
        p = self.steady_map_Pa(throttle_deg, speed_rpm)
        air = core.pumping_flow_kgps(w, p, c, tb)
        m_inj = air / c.afs * c.fuel_scale
        xf, tau = core.film_params(p, w, c)
        x = self.x
        x[:] = 0.0
        x[core.X_P_PA] = p
        x[core.X_FILM_KG] = xf * m_inj * tau
        x[core.X_SENSOR] = 1.0 / c.fuel_scale
        x[core.X_CORR] = 0.0
        x[core.X_LEAN] = 0.0
        x[core.X_OMEGA] = w
        x[core.X_HOTWIRE] = air
        self.throttle_deg = throttle_deg
        lam = air / (c.afs * m_inj)
        row = self._row
        core.exhaust_state(lam, air, w, 1.0, c, tb, row, self._tmp, self._dry)
        row[10] = air + m_inj
        delay_fill(self.buf1, self.meta1, 0.0, 8.0 * math.pi, row)
        self._b2[0] = lam
        delay_fill(self.buf2, self.meta2, 0.0, 2.0 * c.v_exh, self._b2)
        self.u[core.U_THROTTLE_DEG] = throttle_deg
        self.u[core.U_LOAD_NM] = 0.0
        # one zero-length evaluation fills the outputs consistently
        x_save = x.copy()
        b1, m1, b2, m2 = self.buf1.copy(), self.meta1.copy(), self.buf2.copy(), self.meta2.copy()
        self.u[core.U_HELD_RPM] = speed_rpm
        core.engine_step(x, self.u, c, tb, self.buf1, self.meta1, self.buf2, self.meta2, 1e-6, self.y, row,
                         self._tmp, self._dry, self._b2)
        x[:] = x_save
        self.buf1[:], self.meta1[:], self.buf2[:], self.meta2[:] = b1, m1, b2, m2
        self.u[core.U_HELD_RPM] = np.nan

    def set_time(self, t_s: float) -> None:
        self.x[core.X_T] = t_s

    def step(self, t_s: float, dt_s: float, throttle_deg: float, load_torque_Nm: float = 0.0,
             speed_rpm: float | None = None, inertia_kgm2: float | None = None) -> None:
        """Advance one step. ``speed_rpm`` given: the speed is held there (ideal dyno);
        otherwise J dw/dt = M_engine - load_torque_Nm with J = ``inertia_kgm2``."""
        held = math.nan if speed_rpm is None else speed_rpm
        inertia = inertia_kgm2 if inertia_kgm2 is not None else self.params.geometry.inertia_kgm2
        self.throttle_deg = throttle_deg
        # the scalars as floats: the compiled function is chosen once, for these types
        args = (self._work, self._metas, self.buf1, self.buf2, self.c, self.tb, float(t_s), float(dt_s),
                float(throttle_deg), float(load_torque_Nm), float(held), float(inertia))
        if self._step_for[0] is not self.c or self._step_for[1] is not self.tb:  # first step, new c or tb
            self._step_fn = _compiled_entry(core.step_packed, args)
            self._step_for = (self.c, self.tb)
        # x[X_T] = t_s, u[U_*] = the inputs, then core.engine_step(x, u, c, tb, ..., dt_s, y, ...)
        self._step_fn(*args)

    # ------------------------------------------------------------ outputs
    @property
    def speed_rpm(self) -> float:
        return self.x[core.X_OMEGA] * 30.0 / math.pi

    @property
    def torque_Nm(self) -> float:
        return float(self.y[core.Y_TORQUE_NM])

    @property
    def map_kPa(self) -> float:
        return float(self.y[core.Y_MAP_KPA])

    @property
    def stalled(self) -> bool:
        return self.x[core.X_STALLED] > 0.5

    def outputs(self) -> dict[str, float]:
        y = self.y
        out = {name: float(y[i]) for name, i in SIGNAL_SLOTS.items()}
        out["engine.speed_rpm"] = self.speed_rpm  # speed at the end of the step
        return out

    def port(self) -> dict[str, float]:
        """The gas leaving the exhaust port now (input of the TES exhaust transport)."""
        y = self.y
        names = ("co", "co2", "h2", "h2o", "o2", "n2", "hc", "nox")
        d = {f"x_{n}": float(y[core.Y_PORT_X0 + i]) for i, n in enumerate(names)}
        d.update(made_s=float(y[core.Y_PORT_MADE_S]), lambda_=float(y[core.Y_PORT_LAMBDA]),
                 mass_flow_kgps=float(y[core.Y_PORT_MASS_FLOW]), density_kgpm3=float(y[core.Y_PORT_DENSITY]),
                 molar_mass_kgpmol=float(y[core.Y_PORT_MOLAR_MASS]))
        return d

    @property
    def lambda_at_sensor(self) -> float:
        """Lambda arriving at the sensor position (where the broadband meter is mounted too)."""
        return float(self.y[core.Y_LAMBDA_AT_SENSOR])

    @property
    def transport_delay_s(self) -> float:
        return float(self.y[core.Y_TRANSPORT_S])

    @property
    def cycle_delay_s(self) -> float:
        return float(self.y[core.Y_CYCLE_S])
