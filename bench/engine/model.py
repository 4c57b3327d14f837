"""SIEngine: the SAAB B234 mean-value engine as a bench part (SPEC 3).

Builds the constants (a record per sub-model: ``constants.air``, ``.film``, ``.ecu``, ...) and the
air-map tables from :class:`EngineParams` and a stationary map, puts the engine in the steady
state of an operating point, steps it through ``bench.engine.core.engine_step`` and names its
outputs by signal name. No I/O after construction (the map is read once), no clock.
"""

from __future__ import annotations

import hashlib
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench import _jit
from bench.component import Component, Input, NumericalFault, OperatingPoint, copy_into, record, zero
from bench.config import ConfigError
from bench.engine import air_path, chemistry as chem, core, ecu, exhaust
from bench.engine.fuel_film import film_steady_kg
from bench.engine.params import KAPPA_AIR, R_AIR, EngineParams
from bench.engine.stationary_map import SHIPPED_MAP, AirMap, build_air_map, load_map
from bench.engine.torque import lambda_torque_factor, misfire_share  # noqa: F401  (lambda_torque_factor re-exported for callers)
from bench.memo import Memo
from bench.settings import action, fill_constants
from bench.engine.shared.protocol import CYCLE_ROWS, EXHAUST_ROWS, EngineReadings  # noqa: F401  (re-exported)
from bench.gas import new_gas
from bench.numerics.delay import delay_fill
from bench.numerics.interp import grid_point, grid_value, interp_w

LAMBDA_MAX = 10.0  # reported lambda when there is (almost) no fuel

_cache: dict[tuple, AirMap] = {}


def air_map_for(p: EngineParams) -> AirMap:
    """The air map of the engine's stationary table (``engine.map_csv``, else the shipped one).

    Building it fits the chemistry's spread to every map point (one small fit per map point, ~0.5 s),
    so it is kept in memory and in the compile cache's folder (``bench._jit``), keyed by the
    table's bytes, the fuel and the displacement; the folder's own key covers the code that
    builds it. The table is read (and checked) every time."""
    path = p.map_csv or str(SHIPPED_MAP)
    afs = chem.afr_stoich(p.fuel.h_to_c, p.fuel.o_to_c)
    m = load_map(path, afs, p.geometry.displacement_l * 1e-3)
    digest = _air_map_digest(p)
    if digest in _cache:
        return _cache[digest]
    stored = _jit.CACHE_DIR / "air_maps" / f"{digest}.npz" if _jit.CACHE_DIR is not None else None
    am = None
    if stored is not None and stored.exists():
        try:
            with np.load(stored) as z:
                am = AirMap(**{f: z[f] for f in AirMap._fields})
        except (OSError, ValueError, KeyError):
            am = None
    if am is None:
        am = build_air_map(m, p.geometry.displacement_l * 1e-3, p.fuel.h_to_c, p.fuel.o_to_c)
        if stored is not None:
            try:
                stored.parent.mkdir(exist_ok=True)
                tmp = stored.with_suffix(f".tmp{os.getpid()}.npz")
                np.savez(tmp, **am._asdict())
                os.replace(tmp, stored)
            except OSError:
                pass  # not cached: built again next time
    _cache[digest] = am
    return am


def _air_map_digest(p: EngineParams) -> str:
    path = p.map_csv or str(SHIPPED_MAP)
    return hashlib.sha256(Path(path).read_bytes() + repr((p.fuel.h_to_c, p.fuel.o_to_c,
                                                         p.geometry.displacement_l)).encode()).hexdigest()[:24]


def make_constants(p: EngineParams, afs: float, inertia_kgm2: float):
    """The step's constants (a CONSTANTS record) from the parameters: every setting that declares its
    constant (``bench.settings.fill_constants``: ``const``, its unit conversion), then the values
    derived from several settings."""
    k = fill_constants(record(core.CONSTANTS), p)
    a, th = k.air, p.throttle
    a.r_air_J_per_kgK, a.kappa = R_AIR, KAPPA_AIR
    a.area_full_m2 = math.pi * (th.bore_mm * 1e-3) ** 2 / 4.0
    a.cos_phi0, a.phi0_rad = math.cos(math.radians(th.closed_angle_deg)), math.radians(th.closed_angle_deg)
    air_path.derive(a)
    k.ecu.afs = afs
    x = k.exhaust
    x.lambda_max = LAMBDA_MAX
    x.pressure_Pa = (p.ambient.pressure_kPa + p.lambda_path.exhaust_backpressure_kPa) * 1e3
    exhaust.derive(x)
    k.crank.inertia_kgm2 = inertia_kgm2
    return k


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


class SIEngine(EngineReadings, Component):
    """The SAAB B234 mean-value engine (SPEC 3); implements ``bench.engine.shared.protocol.Engine``."""
    roles = ("crank_torque",)  # the bench asks it the steady torque of the first operating point

    State, Outputs = core.STATE, core.OUTPUTS
    signals = {
        "speed_rpm": "engine.speed_rpm", "torque_Nm": "engine.torque_Nm", "map_kPa": "engine.map_kPa",
        "air_flow_gps": "engine.air_flow_gps", "throttle_air_flow_gps": "engine.throttle_air_flow_gps",
        "fuel_injected_gps": "engine.fuel_injected_gps", "fuel_cylinder_gps": "engine.fuel_cylinder_gps",
        "film_mass_mg": "engine.film_mass_mg", "lambda_": "engine.lambda", "stalled": "engine.stalled",
        "efficiency": "engine.efficiency",
        "sensor_lambda": "ecu.lambda_sensor", "fuel_correction": "ecu.fuel_correction",
        "air_estimate_gps": "ecu.air_estimate_gps", "fuel_cut": "ecu.fuel_cut",
        "co_pct": "exhaust.co_pct", "co2_pct": "exhaust.co2_pct", "hc_ppm": "exhaust.hc_ppm",
        "nox_ppm": "exhaust.nox_ppm", "o2_pct": "exhaust.o2_pct", "h2_pct": "exhaust.h2_pct",
        "lambda_at_sensor": "engine.lambda_at_sensor", "transport_delay_s": "engine.transport_delay_s",
        "cycle_delay_s": "engine.cycle_delay_s", "torque_lambda1_Nm": "engine.torque_lambda1_Nm",
    }
    bundles = {"port": "engine.port_gas"}
    inputs = (Input("throttle_deg", "throttle.angle_deg"), Input("load_torque_Nm", "brake.absorbed_torque_Nm"),
              Input("held_speed_rpm", "brake.held_speed_rpm"), Input("faults", "fault.engine"))
    data = ("state", "constants", "coeffs", "tables", "cycle_coords", "cycle_rows", "cycle_hdr", "exhaust_coords",
            "exhaust_lambda", "exhaust_hdr", "charge", "port", "y")
    events = ("fault",)
    step_function = staticmethod(core.engine_step)

    def __init__(self, params: EngineParams | None = None, inertia_kgm2: float | None = None) -> None:
        """``inertia_kgm2``: the whole rotating inertia on the crank (default the engine's own)."""
        self.params = params or EngineParams()
        self.afs = chem.afr_stoich(self.params.fuel.h_to_c, self.params.fuel.o_to_c)
        self.air_map = air_map_for(self.params)
        # steady states are solved once per parameter set and code version (bench.memo)
        self._points: dict[tuple[float, float], SteadyPoint] = {}
        self._memo = Memo("engine-steady", hashlib.sha256(
            (repr(self.params) + _air_map_digest(self.params)).encode()).hexdigest()[:24])
        j = self.params.geometry.inertia_kgm2 if inertia_kgm2 is None else inertia_kgm2
        self.constants = make_constants(self.params, self.afs, j)
        self.tables = make_tables(self.params, self.air_map)
        self.coeffs = record(core.COEFFS)
        self._c_dt = math.nan
        self.state = record(core.STATE)
        self.y = record(core.OUTPUTS)
        self._new_gas_lines()
        self.healthy = core.healthy_faults()  # the faults record of Python steps without a fault part
        self.reset(2000.0, throttle_deg=20.0)

    @classmethod
    def crank_inertia_kgm2(cls, params) -> float:
        return params.engine.geometry.inertia_kgm2

    @classmethod
    def extra_settings(cls) -> list:
        return [action("engine.restart", "start a stalled engine again (a running one is left alone)")]

    def set_setting(self, key: str, value, by: str = "") -> bool:
        if key == "engine.restart":
            self.restart()
            return True
        return super().set_setting(key, value, by)

    def apply_settings(self, key: str) -> None:
        """New engine settings (XCP calibration): the constants record rebuilt and copied into the one
        the compiled loop holds; the per-step coefficients are prepared again at the next step."""
        copy_into(self.constants, make_constants(self.params, self.afs, float(self.constants.crank.inertia_kgm2)))
        self._c_dt = math.nan

    @classmethod
    def build(cls, params, ctx) -> "SIEngine":
        if params.catalyst.ecu_trim.enabled and cls is SIEngine:
            return TrimmedSIEngine(params.engine, inertia_kgm2=params.inertia_kgm2)
        return cls(params.engine, inertia_kgm2=params.inertia_kgm2)

    # ------------------------------------------------------------ steady state and inverses
    def _omega(self, speed_rpm: float) -> float:
        return speed_rpm * math.pi / 30.0

    def _wot(self, omega: float) -> float:
        return float(interp_w(self.tables.eta_omega, self.tables.eta_wot, omega))

    def steady_map_Pa(self, throttle_deg: float, speed_rpm: float) -> float:
        """Manifold pressure where throttle flow equals pumping flow (eq. 5.6 = 0)."""
        key = f"map_Pa {float(throttle_deg)!r} {float(speed_rpm)!r}"
        v = self._memo.get(key)
        if v is None:
            v = self._solve_map_Pa(float(throttle_deg), float(speed_rpm))
            self._memo.put(key, v)
            self._memo.flush()
        return v

    def _solve_map_Pa(self, throttle_deg: float, speed_rpm: float) -> float:
        from scipy.optimize import brentq  # (~0.3 s to import: only when a value is not in the memo)

        a = self.constants.air
        w = self._omega(speed_rpm)
        area = air_path.throttle_area_m2(throttle_deg, a)
        wot = self._wot(w)

        def g(p):
            return air_path.throttle_flow_kgps(area, a.p_amb_Pa, p, a) - air_path.pumping_flow_kgps(w, p, wot, a)

        if w <= 0.0:
            return float(a.p_amb_Pa)
        g_lo, g_hi = g(1.0), g(a.p_amb_Pa)
        if not (math.isfinite(g_lo) and math.isfinite(g_hi)) or g_lo * g_hi > 0.0:
            raise ConfigError(
                f"engine: no steady state at throttle {throttle_deg:g} deg and {speed_rpm:g} rpm: throttle flow and "
                f"pumping flow do not balance between 1 Pa and ambient (flow difference {g_lo:.3g} kg/s at 1 Pa, "
                f"{g_hi:.3g} kg/s at ambient); check engine.geometry.displacement_l, engine.pumping.eta_v_wot, "
                "engine.throttle.* and engine.manifold.*")
        return brentq(g, 1.0, a.p_amb_Pa, xtol=1e-6, rtol=1e-12)

    def steady_point(self, throttle_deg: float, speed_rpm: float) -> SteadyPoint:
        w = self._omega(speed_rpm)
        p = self.steady_map_Pa(throttle_deg, speed_rpm)
        air = air_path.pumping_flow_kgps(w, p, self._wot(w), self.constants.air)
        return SteadyPoint(speed_rpm, throttle_deg, p / 1e3, air * 1e3, self.map_torque_Nm(air, w))

    def map_torque_Nm(self, air_kgps: float, omega: float) -> float:
        """M at lambda = 1 from the air map (eq. 5.11)."""
        tb = self.tables
        ia, wa, iw, ww = grid_point(tb.air, tb.omega, air_kgps, omega)
        return float(grid_value(tb.torque, ia, wa, iw, ww))

    def max_torque_Nm(self, speed_rpm: float) -> float:
        return self.steady_point(90.0, speed_rpm).torque_Nm

    def throttle_for_torque(self, torque_Nm: float, speed_rpm: float, flush: bool = True) -> float:
        """Inverse stationary map: plate angle giving ``torque_Nm`` at lambda = 1 (SPEC 3
        torque-demand mode). Clipped to closed / wide open outside the reachable range."""
        key = f"throttle_deg {float(torque_Nm)!r} {float(speed_rpm)!r}"
        v = self._memo.get(key)
        if v is None:
            v = self._solve_throttle(float(torque_Nm), float(speed_rpm))
            self._memo.put(key, v)
            if flush:
                self._memo.flush()
        return v

    def flush_memo(self) -> None:
        self._memo.flush()

    def _steady_point_cached(self, throttle_deg: float, speed_rpm: float) -> SteadyPoint:
        key = (throttle_deg, speed_rpm)
        if key not in self._points:
            self._points[key] = self.steady_point(throttle_deg, speed_rpm)
        return self._points[key]

    def _solve_throttle(self, torque_Nm: float, speed_rpm: float) -> float:
        from scipy.optimize import brentq

        a, tb = self.constants.air, self.tables
        w = self._omega(speed_rpm)
        wot = self._wot(w)
        lo = self._steady_point_cached(a.phi0_rad * 180 / math.pi, speed_rpm)
        if torque_Nm <= lo.torque_Nm:
            return math.degrees(a.phi0_rad)
        if torque_Nm >= self._steady_point_cached(90.0, speed_rpm).torque_Nm:
            return 90.0
        air = brentq(lambda m: self.map_torque_Nm(m, w) - torque_Nm, lo.air_flow_gps / 1e3, tb.air[-1])
        p = brentq(lambda q: air_path.pumping_flow_kgps(w, q, wot, a) - air, 1.0, a.p_amb_Pa)
        # area from the throttle equation, angle from the area law
        per_area = air_path.throttle_flow_kgps(1.0, a.p_amb_Pa, p, a)
        area = air / per_area
        cosphi = a.cos_phi0 * (1.0 - (area - a.leak_area_m2) / a.area_full_m2)
        return math.degrees(math.acos(min(max(cosphi, 0.0), a.cos_phi0)))

    def exhaust_state(self, lam: float, air_kgps: float, omega: float, misfire_on: float, out=None):
        """The gas a charge at ``lam`` makes at the map point (air flow, speed) into a GAS record
        (the misfire share scaled by ``misfire_on``)."""
        out = new_gas() if out is None else out
        _exhaust_state(lam, air_kgps, omega, misfire_on, self.constants, self.tables, out)
        return out

    # ------------------------------------------------------------ state
    def reset(self, speed_rpm: float, throttle_deg: float | None = None, torque_Nm: float | None = None) -> None:
        """Put the engine in the steady state of an operating point: manifold balanced, film
        X m_inj tau of the ECU's settled command, the delay lines filled with the lambda it gives
        (1 with the loop closed unless its correction is at its limit; the errors' lambda open
        loop), the controller settled (``bench.engine.ecu.settle``)."""
        if throttle_deg is None:
            if torque_Nm is None:
                raise ValueError("reset needs throttle_deg or torque_Nm")
            throttle_deg = self.throttle_for_torque(torque_Nm, speed_rpm)
        if not speed_rpm > self.params.crank.stall_speed_rpm:
            raise ConfigError(f"engine speed {speed_rpm} rpm is at or below the stall speed "
                              f"{self.params.crank.stall_speed_rpm} rpm (engine.crank.stall_speed_rpm)")
        k = self.constants
        w = self._omega(speed_rpm)
        p = self.steady_map_Pa(throttle_deg, speed_rpm)
        air = air_path.pumping_flow_kgps(w, p, self._wot(w), k.air)
        s = self.state
        zero(s)
        # the ECU settled (its correction where it gives lambda 1, else the lambda its errors give)
        m_inj = ecu.settle(s.ecu, k.ecu, self.coeffs.ecu, air, k.exhaust.lambda_max)
        lam = float(s.ecu.sensor_lambda)
        s.manifold_pressure_Pa = p
        s.film_mass_kg = film_steady_kg(m_inj, p, w, k.film)
        s.omega_rad_s = w
        s.throttle_deg = throttle_deg
        ch = self.charge
        _exhaust_state(lam, air, w, 1.0, k, self.tables, ch)
        ch.mass_flow_kgps = air + m_inj
        delay_fill(self.cycle_coords, self.cycle_hdr, 0.0, 8.0 * math.pi)
        self.cycle_rows[0] = self.cycle_rows[1] = ch
        delay_fill(self.exhaust_coords, self.exhaust_hdr, 0.0, 2.0 * k.exhaust.volume_to_sensor_m3)
        self.exhaust_lambda[0] = self.exhaust_lambda[1] = lam
        # one zero-length evaluation (speed held) fills the outputs consistently; the state stays
        saved = (s.copy(), self.cycle_coords.copy(), self.cycle_rows.copy(), self.cycle_hdr.copy(),
                 self.exhaust_coords.copy(), self.exhaust_lambda.copy(), self.exhaust_hdr.copy())
        self.prepare(1e-6)
        core.engine_step(0.0, 1e-6, s, k, self.coeffs, self.tables, self.cycle_coords, self.cycle_rows,
                         self.cycle_hdr, self.exhaust_coords, self.exhaust_lambda, self.exhaust_hdr, ch, self.port,
                         self.y, throttle_deg, 0.0, speed_rpm, self.healthy)
        copy_into(s, saved[0])
        self.cycle_coords[:], self.cycle_rows[:] = saved[1], saved[2]
        copy_into(self.cycle_hdr, saved[3])
        self.exhaust_coords[:], self.exhaust_lambda[:] = saved[4], saved[5]
        copy_into(self.exhaust_hdr, saved[6])

    def settle(self, point: OperatingPoint, inputs: dict) -> None:
        self.reset(point.speed_rpm, throttle_deg=float(inputs["throttle_deg"]))
        self.set_time(point.t_s)

    def set_time(self, t_s: float) -> None:
        self.state.t_s = t_s

    def prepare(self, dt_s: float) -> None:
        if dt_s != self._c_dt:
            core.engine_coeffs(self.constants, self.coeffs, dt_s)
            self._c_dt = dt_s

    def on_event(self, mask: int, t_s: float, dt_s: float) -> None:
        if mask & core.FAULT:
            t = t_s + dt_s
            for k in ("engine.map_kPa", "engine.air_flow_gps", "engine.film_mass_mg", "engine.speed_rpm"):
                v = float(self.y[_FIELD[k]])
                if not math.isfinite(v) or v < 0.0:
                    raise NumericalFault(f"numerical fault at t = {t:.4f} s: {k} = {v!r} (must be finite and >= 0); "
                                         f"the step was {dt_s:g} s: a step too large for the model's fastest time "
                                         "constant, or parameters outside what the model was made for")
            n = float(self.y.speed_rpm)
            limit = self.params.crank.max_speed_rpm
            raise NumericalFault(
                f"numerical fault at t = {t:.4f} s: engine.speed_rpm = {n:.0f} rpm exceeds engine.crank.max_speed_rpm "
                f"= {limit:g} rpm: a runaway (the brake absorbs too little: brake mode, set point, torque limit) or "
                f"a step of {dt_s:g} s too large for the inertia of {self.constants.crank.inertia_kgm2:g} kg m2")

    def step(self, t_s: float, dt_s: float, throttle_deg: float, load_torque_Nm: float = 0.0,
             speed_rpm: float | None = None, inertia_kgm2: float | None = None, faults=None) -> None:
        """Advance one step. ``speed_rpm`` given: the speed is held there (ideal dyno);
        otherwise J dw/dt = M_engine - load_torque_Nm with J = ``inertia_kgm2`` (the one set
        before when None); ``faults`` a ``core.FAULTS`` record (None: healthy)."""
        if inertia_kgm2 is not None:
            self.constants.crank.inertia_kgm2 = inertia_kgm2
        self.call_step(t_s, dt_s, throttle_deg, load_torque_Nm, math.nan if speed_rpm is None else speed_rpm,
                       self.healthy if faults is None else faults)

    # ------------------------------------------------------------ outputs: bench.engine.shared.protocol.EngineReadings

    @property
    def lambda_at_sensor(self) -> float:
        """Lambda arriving at the sensor position (where the broadband meter is mounted too)."""
        return float(self.y.lambda_at_sensor)

    @property
    def transport_delay_s(self) -> float:
        return float(self.y.transport_delay_s)

    @property
    def cycle_delay_s(self) -> float:
        return float(self.y.cycle_delay_s)


_FIELD = {sig: f for f, sig in SIEngine.signals.items()}


def _exhaust_state_impl(lam, air, omega, misfire_on, k, tb, out):
    ia, wa, iw, ww = grid_point(tb.air, tb.omega, air, omega)
    mis = misfire_share(lam, k.torque)
    exhaust.charge_gas(lam, mis * misfire_on, grid_value(tb.sigma, ia, wa, iw, ww),
                       grid_value(tb.hc_frac, ia, wa, iw, ww), grid_value(tb.nox, ia, wa, iw, ww), k.exhaust, out)


from bench._jit import njit  # noqa: E402

_exhaust_state = njit(cache=True)(_exhaust_state_impl)


@njit(cache=True, _nrt=False)
def engine_step_trimmed(t_s, dt_s, s, k, c, tb, cycle_coords, cycle_rows, cycle_hdr, exhaust_coords, exhaust_lambda,
                        exhaust_hdr, charge, port, y, throttle_deg, load_torque_Nm, held_speed_rpm, f,
                        lambda_trim):
    """``core.engine_step`` with the ECU's post-catalyst trim (bench.catalyst.trim) added to what its
    switching loop sees, as the lambda-sensor offset is (the faults record is restored after)."""
    old = f.lambda_sensor_offset
    f.lambda_sensor_offset = old + lambda_trim
    ev = core.engine_step(t_s, dt_s, s, k, c, tb, cycle_coords, cycle_rows, cycle_hdr, exhaust_coords, exhaust_lambda,
                          exhaust_hdr, charge, port, y, throttle_deg, load_torque_Nm, held_speed_rpm, f)
    f.lambda_sensor_offset = old
    return ev


class TrimmedSIEngine(SIEngine):
    """The engine whose ECU has the outer trim loop on the post-catalyst sensor:
    it reads ``ecu.post_cat_trim`` of the step before."""

    inputs = SIEngine.inputs + (Input("lambda_trim", "ecu.post_cat_trim", feedthrough=False),)
    step_function = staticmethod(engine_step_trimmed)

    def step(self, t_s: float, dt_s: float, throttle_deg: float, load_torque_Nm: float = 0.0,
             speed_rpm: float | None = None, inertia_kgm2: float | None = None, faults=None,
             lambda_trim: float = 0.0) -> None:
        if inertia_kgm2 is not None:
            self.constants.crank.inertia_kgm2 = inertia_kgm2
        self.call_step(t_s, dt_s, throttle_deg, load_torque_Nm, math.nan if speed_rpm is None else speed_rpm,
                       self.healthy if faults is None else faults, lambda_trim)
