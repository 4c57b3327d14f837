"""Exhaust gas temperature at the port and at the catalyst face (SPEC 20).

Port temperature, a stationary map term (as the thesis's eq. 4.15, T_exhaust = f(lambda, omega),
does for the Diesel, here also over load)::

    T_port = T_map(m_air, omega) - k_rich (1 - lambda)    lambda < 1
    T_port = T_map(m_air, omega) - k_lean (lambda - 1)    lambda >= 1     (not below the intake air)

T_map is the stationary table's ``exhaust_temperature_C`` column at lambda = 1 (the shipped
synthesized map has one, an estimate: :func:`port_temperature_estimate_C`); a user map without
the column gets that estimate over its own (air flow, speed) grid. The piecewise-linear lambda
term is the thesis's "simple empirical linear function based on lambda" (section 4.1, eq. 4.15)
on both sides of stoichiometric: the exhaust is hottest near lambda = 1 and cooled by enrichment
and by excess air (Heywood, Internal Combustion Engine Fundamentals, 1988, ch. 14); its slopes
are estimates.

Manifold (port -> Y-coupling) and pipe (Y-coupling -> catalyst), each a lumped wall of heat
capacity C with the gas passing it as through a heat exchanger of effectiveness
1 - exp(-NTU) (Incropera & DeWitt, Fundamentals of Heat and Mass Transfer, ch. 8: a tube at
uniform wall temperature, T_out = T_w + (T_in - T_w) exp(-NTU)) and a loss to ambient::

    C dT_w/dt = m cp (T_in - T_w) (1 - exp(-NTU)) - H (T_w - T_amb)
    NTU = hA / (m cp) = NTU_ref (m / m_ref)^-0.2      (hA ~ m^0.8, Dittus-Boelter)

the lumped-wall exhaust-pipe model of Eriksson, "Mean value models for exhaust system
temperatures", SAE 2002-01-0374 (first-order wall heat capacity, gas quasi-stationary). The
wall equation is linear in T_w for the inputs held over a step and is solved exactly
(exponential update): stable at any step.

The engine's own exhaust density (its plug-flow delays, thesis eq. 5.17-5.18) keeps its constant
``engine.lambda_path.exhaust_temperature_K``: the thesis's delays and every pre-catalyst result
are unchanged by this part (it only reads the engine).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from bench._jit import njit
from bench.component import Component, Input, OperatingPoint, record
from bench.config import rng
from bench.engine import chemistry as chem
from bench.engine.params import R_AIR
from bench.engine.stationary_map import SHIPPED_MAP, load_map
from bench.gas import to_record
from bench.numerics.interp import grid_point, grid_value


@dataclass(frozen=True)
class ExhaustTemperatureParams:
    """Port gas temperature (stationary map term) and the walls of manifold and pipe."""

    # the lambda term of the port temperature: peak at lambda = 1, falling both ways (Heywood 1988,
    # ch. 14: enrichment and leaning both cool the exhaust); slopes are estimates
    rich_slope_K: float = field(default=500.0, metadata=rng(0.0, 5000.0))  # E: K per unit lambda below 1
    lean_slope_K: float = field(default=600.0, metadata=rng(0.0, 5000.0))  # E: K per unit lambda above 1
    gas_cp_J_per_kgK: float = field(default=1150.0, metadata=rng(gt=0.0, hi=3000.0))  # exhaust cp at 600-900 K
    # manifold port -> Y-coupling: thin-wall cast/sheet manifold (E)
    manifold_heat_capacity_J_per_K: float = field(default=2500.0, metadata=rng(gt=0.0, hi=1e6))  # E: ~5 kg steel
    manifold_ntu_ref: float = field(default=0.35, metadata=rng(gt=0.0, hi=20.0))  # E: hA / (m cp) at the reference flow
    manifold_loss_W_per_K: float = field(default=3.0, metadata=rng(0.0, 1000.0))  # E: wall -> ambient
    # pipe Y-coupling -> catalyst
    pipe_heat_capacity_J_per_K: float = field(default=1500.0, metadata=rng(gt=0.0, hi=1e6))  # E: ~3 kg steel
    pipe_ntu_ref: float = field(default=0.25, metadata=rng(gt=0.0, hi=20.0))  # E
    pipe_loss_W_per_K: float = field(default=2.0, metadata=rng(0.0, 1000.0))  # E
    reference_flow_gps: float = field(default=20.0, metadata=rng(gt=0.0, hi=1000.0))  # where the NTUs hold
    # start: "steady" settles the walls (and the brick) at the first operating point; "cold" starts
    # them at cold_temperature_C (a cold start)
    start: Literal["steady", "cold"] = "steady"
    cold_temperature_C: float = field(default=20.0, metadata=rng(-40.0, 60.0))

KELVIN = 273.15

State = np.dtype([
    ("manifold_wall_K", "f8"), ("pipe_wall_K", "f8"),
    ("port_K", "f8"), ("cat_inlet_K", "f8"),
])
Constants = np.dtype([
    ("rich_slope_K", "f8"), ("lean_slope_K", "f8"), ("cp_J_per_kgK", "f8"), ("t_amb_K", "f8"),
    ("c_man_J_per_K", "f8"), ("ntu_man", "f8"), ("h_man_W_per_K", "f8"),
    ("c_pipe_J_per_K", "f8"), ("ntu_pipe", "f8"), ("h_pipe_W_per_K", "f8"),
    ("m_ref_kgps", "f8"),
])
Outputs = np.dtype([("port_temperature_C", "f8"), ("cat_inlet_temperature_C", "f8")])


def port_temperature_estimate_C(air_kgps, omega_radps, displacement_m3: float, rho_amb_kgpm3: float):
    """The estimated stationary port gas temperature at lambda = 1 (E): 420 degC + 280 K x the
    charge (air per cycle over a cylinder full of ambient air) + 45 K per 1000 rpm, at most 1000 degC.
    Typical SI port temperatures: ~500 degC at idle, ~650 degC at 2000 rpm half load, ~950 degC at
    rated power (Heywood 1988, ch. 14; Eriksson SAE 2002-01-0374 measured 600-900 degC)."""
    air = np.asarray(air_kgps, dtype=float)
    w = np.maximum(np.asarray(omega_radps, dtype=float), 1e-3)
    charge = air / (rho_amb_kgpm3 * displacement_m3 * w / (4.0 * math.pi))
    n = w * 30.0 / math.pi
    return np.minimum(420.0 + 280.0 * np.clip(charge, 0.0, 1.2) + 45.0 * n / 1000.0, 1000.0)


@njit(cache=True, inline="always")
def port_temperature_K(t_map_K: float, lam: float, k) -> float:
    """The lambda term on the map's lambda = 1 value (not below the ambient air)."""
    if lam < 1.0:
        t = t_map_K - k.rich_slope_K * (1.0 - lam)
    else:
        t = t_map_K - k.lean_slope_K * (lam - 1.0)
    return max(t, k.t_amb_K)


@njit(cache=True, inline="always")
def exp_neg(x: float) -> float:
    """exp(-x); for 0 <= x < 1e-4 (a heat capacity's share of one step) its Taylor series to the
    x^3 term, whose error x^4 / 24 < 5e-18 lies below the last bit."""
    if 0.0 <= x < 1e-4:
        return 1.0 - x * (1.0 - x * (0.5 - x / 6.0))
    return math.exp(-x)


@njit(cache=True, inline="always")
def wall_step(t_wall_K: float, t_in_K: float, m_kgps: float, dt_s: float, c_J_per_K: float, ntu_ref: float,
              h_W_per_K: float, flow_factor: float, cp_J_per_kgK: float, t_amb_K: float):
    """One exact step of a lumped wall passed by the gas (module docstring); ``flow_factor`` is
    (m / m_ref)^-0.2; returns the wall and the gas leaving it, both at the end of the step."""
    if m_kgps > 1e-9:
        ntu = ntu_ref * flow_factor
        keep = math.exp(-ntu)
        g = m_kgps * cp_J_per_kgK * (1.0 - keep)
    else:
        keep = 0.0
        g = 0.0
    gh = g + h_W_per_K
    if gh > 0.0:
        t_eq = (g * t_in_K + h_W_per_K * t_amb_K) / gh
        t_wall_K = t_eq + (t_wall_K - t_eq) * exp_neg(gh * dt_s / c_J_per_K)
    return t_wall_K, t_wall_K + (t_in_K - t_wall_K) * keep


@njit(cache=True, inline="always")
def wall_steady(t_in_K: float, m_kgps: float, ntu_ref: float, h_W_per_K: float, m_ref_kgps: float, cp_J_per_kgK: float,
                t_amb_K: float):
    """The steady wall and outlet of :func:`wall_step`."""
    if m_kgps > 1e-9:
        ntu = ntu_ref * (m_kgps / m_ref_kgps) ** -0.2
        keep = math.exp(-ntu)
        g = m_kgps * cp_J_per_kgK * (1.0 - keep)
    else:
        keep, g = 0.0, 0.0
    if g + h_W_per_K <= 0.0:
        return t_in_K, t_in_K
    t_w = (g * t_in_K + h_W_per_K * t_amb_K) / (g + h_W_per_K)
    return t_w, t_w + (t_in_K - t_w) * keep


@njit(cache=True, _nrt=False)
def exhaust_temperature_step(t_s: float, dt_s: float, s, k, air_axis: np.ndarray, omega_axis: np.ndarray,
                             t_map_K: np.ndarray, y, gas, air_flow_gps: float, speed_rpm: float) -> int:
    ia, wa, iw, ww = grid_point(air_axis, omega_axis, air_flow_gps * 1e-3, speed_rpm * math.pi / 30.0)
    m = gas.mass_flow_kgps
    t_port = port_temperature_K(grid_value(t_map_K, ia, wa, iw, ww), gas.lambda_, k) if m > 1e-9 else k.t_amb_K
    s.port_K = t_port
    ff = (m / k.m_ref_kgps) ** -0.2 if m > 1e-9 else 0.0
    s.manifold_wall_K, t1 = wall_step(s.manifold_wall_K, t_port, m, dt_s, k.c_man_J_per_K, k.ntu_man, k.h_man_W_per_K,
                                      ff, k.cp_J_per_kgK, k.t_amb_K)
    s.pipe_wall_K, t2 = wall_step(s.pipe_wall_K, t1, m, dt_s, k.c_pipe_J_per_K, k.ntu_pipe, k.h_pipe_W_per_K, ff,
                                  k.cp_J_per_kgK, k.t_amb_K)
    s.cat_inlet_K = t2
    y.port_temperature_C = t_port - 273.15
    y.cat_inlet_temperature_C = t2 - 273.15
    return 0


def temperature_table_K(smap, air_axis_kgps: np.ndarray, omega_axis_radps: np.ndarray, displacement_m3: float,
                        rho_amb_kgpm3: float) -> tuple[np.ndarray, bool]:
    """The lambda = 1 port temperature over the engine's (air flow, speed) grid, in K, and whether
    it came from the map's ``exhaust_temperature_C`` column (else the estimate)."""
    col = getattr(smap, "exhaust_temperature_C", None)
    speeds = omega_axis_radps * 30.0 / math.pi
    out = np.empty((air_axis_kgps.size, omega_axis_radps.size))
    if col is None:
        aa, ww = np.meshgrid(air_axis_kgps, omega_axis_radps, indexing="ij")
        return port_temperature_estimate_C(aa, ww, displacement_m3, rho_amb_kgpm3) + KELVIN, False
    for j, n in enumerate(speeds):
        idx = np.nonzero(np.isclose(smap.speed_rpm, n))[0]
        idx = idx[np.argsort(smap.air_flow_gps[idx])]
        out[:, j] = np.interp(air_axis_kgps, smap.air_flow_gps[idx] / 1000.0, col[idx]) + KELVIN
    return out, True


class ExhaustTemperature(Component):
    """Port and catalyst-face gas temperatures (module docstring)."""

    State, Outputs = State, Outputs
    signals = {"port_temperature_C": "exhaust.port_temperature_C",
               "cat_inlet_temperature_C": "exhaust.cat_inlet_temperature_C"}
    inputs = (Input("gas", "engine.port_gas"), Input("air_flow_gps", "engine.air_flow_gps"),
              Input("speed_rpm", "engine.speed_rpm"))
    data = ("state", "constants", "air_axis", "omega_axis", "t_map_K", "y")
    step_function = staticmethod(exhaust_temperature_step)

    def __init__(self, params=None, air_axis=None, omega_axis=None, t_map_K=None, ambient_K: float = 298.15,
                 from_map: bool = False) -> None:
        self.params = p = params or ExhaustTemperatureParams()
        self.constants = record(
            Constants, rich_slope_K=p.rich_slope_K, lean_slope_K=p.lean_slope_K, cp_J_per_kgK=p.gas_cp_J_per_kgK,
            t_amb_K=ambient_K, c_man_J_per_K=p.manifold_heat_capacity_J_per_K, ntu_man=p.manifold_ntu_ref,
            h_man_W_per_K=p.manifold_loss_W_per_K, c_pipe_J_per_K=p.pipe_heat_capacity_J_per_K, ntu_pipe=p.pipe_ntu_ref,
            h_pipe_W_per_K=p.pipe_loss_W_per_K, m_ref_kgps=p.reference_flow_gps * 1e-3)
        self.air_axis = np.ascontiguousarray(air_axis, dtype=float)
        self.omega_axis = np.ascontiguousarray(omega_axis, dtype=float)
        self.t_map_K = np.ascontiguousarray(t_map_K, dtype=float)
        self.from_map = from_map  # the map had an exhaust_temperature_C column
        self.state, self.y = record(State), record(Outputs)

    @classmethod
    def build(cls, params, ctx) -> "ExhaustTemperature":
        engine = ctx.part("engine")
        e = params.engine
        vd = e.geometry.displacement_l * 1e-3
        smap = load_map(e.map_csv or str(SHIPPED_MAP), chem.afr_stoich(e.fuel.h_to_c, e.fuel.o_to_c), vd)
        rho = e.ambient.pressure_kPa * 1e3 / (R_AIR * e.ambient.temperature_K)
        tb = engine.tables
        table, from_map = temperature_table_K(smap, tb.air, tb.omega, vd, rho)
        return cls(params.exhaust_temperature, tb.air, tb.omega, table, e.ambient.temperature_K, from_map)

    def settle(self, point: OperatingPoint, inputs: dict) -> None:
        k, s, p = self.constants, self.state, self.params
        gas = inputs["gas"]
        ia, wa, iw, ww = grid_point(self.air_axis, self.omega_axis, float(inputs["air_flow_gps"]) * 1e-3,
                                    float(inputs["speed_rpm"]) * math.pi / 30.0)
        m = float(gas.mass_flow_kgps)
        t_port = float(port_temperature_K(grid_value(self.t_map_K, ia, wa, iw, ww), float(gas.lambda_), k)) \
            if m > 1e-9 else float(k.t_amb_K)
        w1, t1 = wall_steady(t_port, m, k.ntu_man, k.h_man_W_per_K, k.m_ref_kgps, k.cp_J_per_kgK, k.t_amb_K)
        w2, t2 = wall_steady(t1, m, k.ntu_pipe, k.h_pipe_W_per_K, k.m_ref_kgps, k.cp_J_per_kgK, k.t_amb_K)
        if p.start == "cold":
            w1 = w2 = p.cold_temperature_C + KELVIN
            t1 = w1 + (t_port - w1) * math.exp(-k.ntu_man * (max(m, 1e-9) / k.m_ref_kgps) ** -0.2)
            t2 = w2 + (t1 - w2) * math.exp(-k.ntu_pipe * (max(m, 1e-9) / k.m_ref_kgps) ** -0.2)
        s.manifold_wall_K, s.pipe_wall_K, s.port_K, s.cat_inlet_K = w1, w2, t_port, t2
        self.y.port_temperature_C = t_port - KELVIN
        self.y.cat_inlet_temperature_C = t2 - KELVIN

    def step(self, t_s: float, dt_s: float, gas, air_flow_gps: float, speed_rpm: float) -> None:
        """One step with the port gas ``gas`` (a GAS record or PortGas)."""
        rec = gas if isinstance(gas, np.void) else to_record(gas)
        self.call_step(t_s, dt_s, rec, air_flow_gps, speed_rpm)


__all__ = ["ExhaustTemperature", "ExhaustTemperatureParams", "exp_neg", "port_temperature_estimate_C", "temperature_table_K", "wall_step"]
