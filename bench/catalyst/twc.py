"""A fast three-way catalyst with oxygen storage (SPEC 20; thesis 7.3).

One lumped brick (Brandt, Wang and Grizzle, "Dynamic modeling of a three-way catalyst for SI
engine exhaust emission control", IEEE TCST 8(5), 2000; Auckenthaler, "Modelling and control of
three-way catalytic converters", ETH Zurich diss. 15326, 2005; Peyton Jones, Roberts and
Muske's lumped oxygen-storage models): the gas is quasi-stationary (its residence time is
milliseconds), the states are the oxygen storage fill theta and the brick temperature T.

Per step, with the inlet molar flows held (``twc_react``):

* light-off: each path converts at most ``eta_i(T) = eta_max / (1 + exp(-(T - T50_i) / dT))``
  of its species (the sigmoid light-off curve of control-oriented TWC models, Auckenthaler 2005;
  T50 values in Koltsakis and Stamatelos, Prog. Energy Combust. Sci. 23, 1997, give 200-300 degC);
* NO reduction on vacant storage sites (Brandt et al. 2000: NO is reduced while the oxygen sites
  are not full): ``r_NO = eta_NO(T) (1 - exp(-Da_NO (1 - theta))) n_NO``; its O joins the pool;
* the lit-off CO, H2 and HC (CH_y O_z: 2 + y/2 - z O atoms per C) are oxidised by the gas-phase
  O2 and the NO's O; an oxygen SURPLUS E > 0 (lean) fills the storage, a DEFICIT (rich) is drawn
  from it, at the rate of Brandt et al.'s storage equation with the lumped plug-flow form of its
  first-order site dependence::

      C d(theta)/dt = E (1 - exp(-Da (1 - theta)))     lean, E > 0   (O atoms, mol/s)
      C d(theta)/dt = E (1 - exp(-Da theta))           rich, E < 0

  This ODE is separable and solved EXACTLY for a step (no stiffness, any dt):
  u1 = ln(1 + (exp(Da u0) - 1) exp(-|E| Da dt / C)) / Da, u the empty (lean) or full (rich)
  share. What the storage does not take leaves as O2 (lean); what it cannot give leaves as
  unburnt CO, H2 and HC in proportion (rich). Every reaction moves whole atoms, so C, H, O, N
  close exactly (``elements``; tests/test_catalyst.py to 1e-9);
* brick heat balance: ``C_b dT/dt = m cp (1 - exp(-NTU)) (T_in - T) + Q_reaction - H (T - T_amb)``
  (the lumped thermal model of the same papers; Q from the heats of combustion of what burned,
  the storage's own enthalpy neglected), linear in T for the step: exact exponential update.

Ageing is the capacity scale (``catalyst.ageing_capacity_scale``: the OBD catalyst monitor's
measure, the oxygen storage capacity, falls as the ceria ages; Auckenthaler 2005).

The switching post-catalyst sensor: V = V_lean + (V_rich - V_lean) / (1 + exp((lambda - 1) / w))
(a zirconia Nernst cell's switch at lambda = 1), first order tau. lambda of a gas from its
elements: (O - z C) / (2 C + H / 2 - z C).

An OBD-style monitor in the step measures the storage from the delay (what ``cat_storage``
prints): from the step in which the inlet's oxygen balance turns lean (rich) until the
post-catalyst sensor switches lean (rich) it integrates the inlet's oxygen excess (deficit),
in g O2. A value counts only when it is a measurement: a clean step after a settled phase --
the inlet held the other side until it had delivered the fresh storage capacity
(``oxygen_storage_capacity_g``) and the sensor showed the breakthrough, the inlet then kept
its new side until the sensor switched, and the storage was lit (brick at least
``t50_storage_C + 3 lightoff_width_K``) throughout; otherwise the report says why not
(``MONITOR_WHY``). Likewise the light-off time is measured only from a cold start.
"""

from __future__ import annotations

import math

import numpy as np

from bench._jit import njit
from bench.component import Component, Input, OperatingPoint, record
from bench.engine.exhaust_temperature import exp_neg
from bench.gas import (CO, CO2, GAS, H2, H2O, HC, M_O2_KGPMOL as M_O2, N2, NOX, O2, N_SPECIES, dry_reading,
                       from_record, gas_copy, gas_lerp, molar_masses_kgpmol, new_gas, to_record)
from bench.catalyst.params import CatalystParams
from bench.numerics.delay import delay_fill, delay_locate, delay_push, new_header

KELVIN = 273.15
Q_CO_J_PER_MOL = 283.0e3  # CO + 1/2 O2 -> CO2 (lower heating values, Heywood 1988 app. D)
Q_H2_J_PER_MOL = 241.8e3  # H2 + 1/2 O2 -> H2O (gas)

Constants = np.dtype([
    ("cap_molO", "f8"), ("da_store", "f8"), ("da_nox", "f8"), ("eta_max", "f8"),
    ("t50_co_K", "f8"), ("t50_h2_K", "f8"), ("t50_hc_K", "f8"), ("t50_nox_K", "f8"), ("t50_st_K", "f8"),
    ("width_K", "f8"), ("per_width_K", "f8"),
    ("t50_K", "f8", (5,)), ("lightoff_ratio", "f8", (5, 5)),  # LIGHTOFF_PATHS' T50; exp((T50_j - T50_i) / dT) at [i, j]
    ("y", "f8"), ("z", "f8"), ("q_hc_J_per_molC", "f8"),
    ("c_brick_J_per_K", "f8"), ("ntu", "f8"), ("effectiveness", "f8"), ("h_loss_W_per_K", "f8"), ("cp_J_per_kgK", "f8"),
    ("t_amb_K", "f8"), ("v_rich_V", "f8"), ("v_lean_V", "f8"), ("s_width", "f8"), ("s_tau_s", "f8"),
    ("mon_lean_V", "f8"), ("mon_rich_V", "f8"),
    ("pipe_volume_m3", "f8"), ("min_step_m3", "f8"),
    ("mon_settle_g", "f8"), ("mon_lit_K", "f8"),  # the monitor: a settled phase's delivery; a lit storage
])
State = np.dtype([
    ("theta", "f8"), ("brick_K", "f8"), ("sensor_V", "f8"),
    ("volume_m3", "f8"), ("t_s", "f8"),
    ("mon_phase", np.int64), ("measured_lean_g", "f8"), ("measured_rich_g", "f8"),
    ("measured_n", np.int64),
    ("lightoff_s", "f8"), ("start_s", "f8"),
    ("lag_dt_s", "f8"), ("lag", "f8"),
    # moles into / out of the brick since the reset (HC on the C1 basis)
    ("co_in_mol", "f8"), ("hc_in_mol", "f8"), ("nox_in_mol", "f8"),
    ("co_out_mol", "f8"), ("hc_out_mol", "f8"), ("nox_out_mol", "f8"),
    ("run_s", "f8"),  # the sensor's lag coefficient for steps of lag_dt_s
    ("stored_molO", "f8"),  # oxygen atoms in storage (= fill x capacity; for the balance tests)
    ("mon_side", np.int64), ("side_g", "f8"),  # the inlet's side (1 lean, -1 rich) and its delivery since it turned
    ("why_lean", np.int64), ("why_rich", np.int64),  # MONITOR_WHY of the last step that was no measurement
    ("lightoff_armed", np.int64),  # 1 after a cold start until the light-off is found
])
#: why a storage step is no measurement (State.why_lean / why_rich)
MONITOR_WHY = {
    0: "the inlet never turned {side} after a settled phase",
    1: "the inlet never held {other} long enough to {verb} the storage (a settled phase) before it turned {side}",
    2: "the inlet turned back before the post-catalyst sensor switched {side} (not a clean step)",
    3: "the storage was not lit during the step (brick below t50_storage_C + 3 x lightoff_width_K)",
    4: "the run ended before the post-catalyst sensor switched {side}",
}
Outputs = np.dtype([
    ("storage_fill", "f8"), ("brick_temperature_C", "f8"), ("co_conversion", "f8"), ("hc_conversion", "f8"),
    ("nox_conversion", "f8"), ("co_pct", "f8"), ("co2_pct", "f8"), ("hc_ppm", "f8"), ("nox_ppm", "f8"),
    ("o2_pct", "f8"), ("h2_pct", "f8"), ("lambda_", "f8"), ("sensor_V", "f8"),
    ("inlet_o2_excess_gps", "f8"),
])
#: what one twc_react step did (its ``rx`` record)
REACTION = np.dtype([
    ("stored_molO_ps", "f8"),  # O atoms into (+) / out of (-) the storage
    ("heat_W", "f8"),  # reaction heat
    ("co_conversion", "f8"), ("hc_conversion", "f8"), ("nox_conversion", "f8"),
    ("o_surplus_molO_ps", "f8"),  # the O surplus E before storage (its sign: d(theta)/dt)
])


#: the light-off paths (Constants.t50_K, lightoff_ratio): CO, H2, HC, NO reduction, storage
LIGHTOFF_PATHS = ("co", "h2", "hc", "nox", "st")
#: the logistic's exponent range worth an exp: eta_max to the last bit below, 0 above
_A_LIT, _A_COLD = -40.0, 50.0


@njit(cache=True, inline="always")
def _sig(a: float, exp_a: float, eta_max: float) -> float:
    """The light-off curve at exponent ``a = (T50 - T) / dT``, ``exp_a = exp(a)`` used only inside
    the exponent range."""
    if a > _A_COLD:
        return 0.0
    if a < _A_LIT:  # exp(a) < 5e-18: eta_max to the last bit (a warm brick needs no exp)
        return eta_max
    return eta_max / (1.0 + exp_a)


@njit(cache=True, inline="always")
def lightoff(t_K: float, k):
    """eta of the paths CO, H2, HC, NO and the storage's share at brick temperature ``t_K``. The
    curves share dT, so exp((T50_j - T) / dT) = exp((T50_i - T) / dT) exp((T50_j - T50_i) / dT):
    one exp (of a path inside its exponent range) and the ratios of the Constants serve all five."""
    t50 = k.t50_K
    r = k.per_width_K
    a = ((t50[0] - t_K) * r, (t50[1] - t_K) * r, (t50[2] - t_K) * r, (t50[3] - t_K) * r, (t50[4] - t_K) * r)
    ref = 0
    while ref < 4 and not _A_LIT <= a[ref] <= _A_COLD:
        ref += 1
    e_ref = math.exp(min(max(a[ref], _A_LIT), _A_COLD))  # (clipped: unused when no path is in the range)
    ratio = k.lightoff_ratio[ref]
    eta = k.eta_max
    return (_sig(a[0], e_ref * ratio[0], eta), _sig(a[1], e_ref * ratio[1], eta), _sig(a[2], e_ref * ratio[2], eta),
            _sig(a[3], e_ref * ratio[3], eta), _sig(a[4], e_ref * ratio[4], 1.0))


@njit(cache=True, inline="always")
def storage_exact(u0: float, rate_per_s: float, da: float, dt_s: float) -> float:
    """u after dt of du/dt = -rate (1 - exp(-da u)) (module docstring), exact."""
    if u0 <= 0.0 or rate_per_s <= 0.0 or da <= 0.0:
        return u0
    x = da * u0
    if x > 40.0 and rate_per_s * dt_s < 0.5 * u0:
        # far from breakthrough (exp(-x) < 5e-18): ln(1 + (e^x - 1) d) = x + ln d to the last bit
        return u0 - rate_per_s * dt_s
    decay = math.exp(-rate_per_s * da * dt_s)
    if x > 700.0:  # exp(x) would overflow: ln(1 + (e^x - 1) d) = x + ln(d) + ln(1 - e^-x + e^-x / d)
        return max(u0 - rate_per_s * dt_s, 0.0) if decay > 0.0 else 0.0
    return math.log1p(math.expm1(x) * decay) / da


@njit(cache=True, inline="always")  # (inlined into the step: no call with its arrays per step)
def twc_react(n_in: np.ndarray, fill0: float, t_K: float, dt_s: float, k, n_out: np.ndarray, rx: np.ndarray) -> float:
    """One step of the lumped catalyst for inlet molar flows ``n_in`` (mol/s, Species order) held
    over ``dt_s`` at brick temperature ``t_K``: the outlet flows (averages over the step) into
    ``n_out``; what the step did into the REACTION record ``rx``; returns the fill at the end of
    the step."""
    e_co, e_h2, e_hc, e_no, share_st = lightoff(t_K, k)
    da = k.da_store * share_st
    a_hc = 2.0 + 0.5 * k.y - k.z
    u0 = 1.0 - fill0
    x_no = k.da_nox * u0
    r_no = e_no * (1.0 - math.exp(-x_no)) * n_in[NOX] if x_no < 40.0 else e_no * n_in[NOX]
    d_co = e_co * n_in[CO]
    d_h2 = e_h2 * n_in[H2]
    d_hc = e_hc * n_in[HC]
    demand = d_co + d_h2 + a_hc * d_hc
    supply = 2.0 * n_in[O2] + r_no
    e = supply - demand
    cap = k.cap_molO
    if e >= 0.0:  # lean: everything lit burns, the surplus fills the storage
        u1 = storage_exact(u0, e / cap, da, dt_s)
        stored = min(cap * (u0 - u1) / dt_s, e)  # (min: rounding never leaves negative O2)
        fill1 = 1.0 - u1
        f = 1.0
        o2_out = 0.5 * (e - stored)
    else:  # rich: the O2 is used up, the storage gives what it can
        th1 = storage_exact(fill0, -e / cap, da, dt_s)
        stored = max(-cap * (fill0 - th1) / dt_s, -(demand - supply))
        fill1 = th1
        f = (supply - stored) / demand
        o2_out = 0.0
    for i in range(N_SPECIES):
        n_out[i] = n_in[i]
    n_out[CO] = n_in[CO] - f * d_co
    n_out[H2] = n_in[H2] - f * d_h2
    n_out[HC] = n_in[HC] - f * d_hc
    n_out[CO2] = n_in[CO2] + f * (d_co + d_hc)
    n_out[H2O] = n_in[H2O] + f * (d_h2 + 0.5 * k.y * d_hc)
    n_out[NOX] = n_in[NOX] - r_no
    n_out[N2] = n_in[N2] + 0.5 * r_no
    n_out[O2] = o2_out
    rx.stored_molO_ps = stored
    rx.o_surplus_molO_ps = e
    rx.heat_W = f * (d_co * Q_CO_J_PER_MOL + d_h2 * Q_H2_J_PER_MOL + d_hc * k.q_hc_J_per_molC)
    rx.co_conversion = f * d_co / n_in[CO] if n_in[CO] > 0.0 else math.nan
    rx.hc_conversion = f * d_hc / n_in[HC] if n_in[HC] > 0.0 else math.nan
    rx.nox_conversion = r_no / n_in[NOX] if n_in[NOX] > 0.0 else math.nan
    return fill1


@njit(cache=True, inline="always")
def book_nox(n: np.ndarray) -> None:
    """Book the engine's NOx trace against the gas's O2 and N2 (N2 + O2 -> 2 NO, as it formed in
    the cylinder). The engine adds NOx from its map as a trace outside its element balance
    (bench.engine.exhaust), so its gas at lambda = 1 holds the NO's O and N on top of the air's;
    a catalyst fed that would see every lambda = 1 gas lean by ~NO / (2 C + H / 2) (0.007 at
    3000 ppm) and a window shifted off lambda = 1. The catalyst's inlet is this booked gas; its
    element balance (``elements``) is closed against it."""
    d = min(0.5 * n[NOX], n[O2], n[N2])
    n[O2] -= d
    n[N2] -= d


@njit(cache=True, inline="always")
def elements(n: np.ndarray, y: float, z: float):
    """Atoms C, H, O, N in molar flows ``n`` (Species order; HC as CH_y O_z per C, NOx as NO)."""
    c = n[CO] + n[CO2] + n[HC]
    h = 2.0 * n[H2] + 2.0 * n[H2O] + y * n[HC]
    o = n[CO] + 2.0 * n[CO2] + n[H2O] + 2.0 * n[O2] + z * n[HC] + n[NOX]
    nn = 2.0 * n[N2] + n[NOX]
    return c, h, o, nn


@njit(cache=True, inline="always")
def lambda_of(n: np.ndarray, y: float, z: float) -> float:
    """lambda from the elements: (O - z C) / (2 C + H / 2 - z C)."""
    c, h, o, nn = elements(n, y, z)
    need = 2.0 * c + 0.5 * h - z * c
    if need <= 0.0:
        return 10.0
    return min((o - z * c) / need, 10.0)


@njit(cache=True, inline="always")
def o_excess(n: np.ndarray, y: float, z: float) -> float:
    """The oxygen excess of a gas in O atoms per s: O2 and NO against CO, H2 and HC."""
    return 2.0 * n[O2] + n[NOX] - n[CO] - n[H2] - (2.0 + 0.5 * y - z) * n[HC]


@njit(cache=True, _nrt=False)
def catalyst_step(t_s: float, dt_s: float, s, k, line_v: np.ndarray, line_gas: np.ndarray, line_hdr, inlet, out,
                  m: np.ndarray, n_in: np.ndarray, n_out: np.ndarray, rx: np.ndarray, y, gas,
                  inlet_temperature_C: float) -> int:
    # plug flow port -> catalyst face (eq. 5.17 on the cumulative volume, as the TES transport)
    rho = gas.density_kgpm3
    q = gas.mass_flow_kgps / rho if rho > 0 else 0.0
    s.volume_m3 += q * dt_s
    i = delay_push(line_v, line_hdr, s.volume_m3, k.min_step_m3)
    gas_copy(line_gas[i], gas)
    gas_lerp(inlet, line_gas, delay_locate(line_v, line_hdr, s.volume_m3 - k.pipe_volume_m3))
    inlet.mass_flow_kgps = q * inlet.density_kgpm3
    mm_in = inlet.molar_mass_kgpmol
    n_tot = inlet.mass_flow_kgps / mm_in if mm_in > 0.0 else 0.0
    for j in range(N_SPECIES):
        n_in[j] = n_tot * inlet.x[j]
    book_nox(n_in)
    t0 = s.brick_K
    fill1 = twc_react(n_in, s.theta, t0, dt_s, k, n_out, rx)
    s.theta = fill1
    s.stored_molO = fill1 * k.cap_molO
    # brick: exact first order with the inlet temperature and the reaction heat held
    t_in = inlet_temperature_C + KELVIN
    mdot = inlet.mass_flow_kgps
    g = mdot * k.cp_J_per_kgK * k.effectiveness if mdot > 0.0 else 0.0
    gh = g + k.h_loss_W_per_K
    if gh > 0.0:
        t_eq = (g * t_in + rx.heat_W + k.h_loss_W_per_K * k.t_amb_K) / gh
        s.brick_K = t_eq + (t0 - t_eq) * exp_neg(gh * dt_s / k.c_brick_J_per_K)
    else:
        s.brick_K = t0 + rx.heat_W * dt_s / k.c_brick_J_per_K
    # the outlet gas (the tailpipe), its dry readings and lambda
    tot = 0.0
    mass = 0.0
    for j in range(N_SPECIES):
        tot += n_out[j]
        mass += n_out[j] * m[j]
    gas_copy(out, inlet)
    if tot > 0.0:
        for j in range(N_SPECIES):
            out.x[j] = n_out[j] / tot
        out.molar_mass_kgpmol = mass / tot
        out.density_kgpm3 = inlet.density_kgpm3 * out.molar_mass_kgpmol / mm_in
    out.mass_flow_kgps = mass
    lam = lambda_of(n_out, k.y, k.z) if tot > 0.0 else 10.0
    out.lambda_ = lam
    y.co_pct = dry_reading(out.x, CO)
    y.co2_pct = dry_reading(out.x, CO2)
    y.hc_ppm = dry_reading(out.x, HC)
    y.nox_ppm = dry_reading(out.x, NOX)
    y.o2_pct = dry_reading(out.x, O2)
    y.h2_pct = dry_reading(out.x, H2)
    y.lambda_ = lam
    # post-catalyst switching sensor
    a = (lam - 1.0) / k.s_width
    if a > 40.0:
        v_target = k.v_lean_V
    elif a < -40.0:
        v_target = k.v_rich_V
    else:
        v_target = k.v_lean_V + (k.v_rich_V - k.v_lean_V) / (1.0 + math.exp(a))
    if dt_s != s.lag_dt_s:  # first order, exact for the input held; coefficient kept per step size
        s.lag_dt_s = dt_s
        s.lag = -math.expm1(-dt_s / k.s_tau_s)
    s.sensor_V += (v_target - s.sensor_V) * s.lag
    # OBD-style monitor: storage from the delay between the inlet's turn and the sensor's switch
    ex = o_excess(n_in, k.y, k.z)
    ex_g = 0.5 * ex * M_O2  # kg O2 / s (mol O atoms / s -> O2)
    side = 1 if ex > 0.0 else (-1 if ex < 0.0 else 0)
    if side != 0 and side != s.mon_side:  # the inlet turns: a step starts when the phase before it settled
        if s.mon_phase != 0:  # the step before ends without the switch: not a clean step
            if s.mon_phase == 1:
                s.why_lean = 2
            else:
                s.why_rich = 2
        breakthrough = s.sensor_V > k.mon_rich_V if side == 1 else s.sensor_V < k.mon_lean_V
        if s.side_g >= k.mon_settle_g and breakthrough:
            s.mon_phase = 1 if side == 1 else 2
        else:
            s.mon_phase = 0
            if side == 1:
                s.why_lean = 1
            else:
                s.why_rich = 1
        s.mon_side = side
        s.side_g = 0.0
    s.side_g += abs(ex_g) * 1e3 * dt_s
    if s.mon_phase != 0 and s.brick_K < k.mon_lit_K:
        if s.mon_phase == 1:
            s.why_lean = 3
        else:
            s.why_rich = 3
        s.mon_phase = 0
    if s.mon_phase == 1 and s.sensor_V < k.mon_lean_V:
        s.measured_lean_g = s.side_g
        s.measured_n += 1
        s.mon_phase = 0
    elif s.mon_phase == 2 and s.sensor_V > k.mon_rich_V:
        s.measured_rich_g = s.side_g
        s.measured_n += 1
        s.mon_phase = 0
    s.co_in_mol += n_in[CO] * dt_s
    s.hc_in_mol += n_in[HC] * dt_s
    s.nox_in_mol += n_in[NOX] * dt_s
    s.co_out_mol += n_out[CO] * dt_s
    s.hc_out_mol += n_out[HC] * dt_s
    s.nox_out_mol += n_out[NOX] * dt_s
    s.run_s += dt_s
    s.t_s = t_s + dt_s
    if s.lightoff_armed == 1 and rx.co_conversion >= 0.5:  # (a cold start's: a warm brick is lit from the start)
        s.lightoff_s = s.t_s - s.start_s
        s.lightoff_armed = 0
    y.storage_fill = fill1
    y.brick_temperature_C = s.brick_K - KELVIN
    y.co_conversion = rx.co_conversion
    y.hc_conversion = rx.hc_conversion
    y.nox_conversion = rx.nox_conversion
    y.sensor_V = s.sensor_V
    y.inlet_o2_excess_gps = ex_g * 1e3
    return 0


class Catalyst(Component):
    """The three-way catalyst on the catalyst branch of the Y-coupling (module docstring)."""

    State, Outputs = State, Outputs
    signals = {
        "storage_fill": "catalyst.oxygen_storage_fill", "brick_temperature_C": "catalyst.brick_temperature_C",
        "co_conversion": "catalyst.co_conversion", "hc_conversion": "catalyst.hc_conversion",
        "nox_conversion": "catalyst.nox_conversion", "co_pct": "tailpipe.co_pct", "co2_pct": "tailpipe.co2_pct",
        "hc_ppm": "tailpipe.hc_ppm", "nox_ppm": "tailpipe.nox_ppm", "o2_pct": "tailpipe.o2_pct",
        "h2_pct": "tailpipe.h2_pct", "lambda_": "tailpipe.lambda", "sensor_V": "ecu.post_cat_sensor_V",
        "inlet_o2_excess_gps": "catalyst.inlet_o2_excess_gps",
    }
    bundles = {"out": "tailpipe.gas"}
    inputs = (Input("gas", "engine.port_gas"), Input("inlet_temperature_C", "exhaust.cat_inlet_temperature_C"))
    data = ("state", "constants", "line_v", "line_gas", "line_hdr", "inlet", "out", "m", "n_in", "n_out", "rx", "y")
    step_function = staticmethod(catalyst_step)

    def __init__(self, params=None, fuel_y: float = 1.87, fuel_z: float = 0.0, lhv_J_per_kg: float = 43.0e6,
                 ambient_K: float = 298.15, cold_start_C: float | None = None, resolution: int = 500,
                 gas_cp_J_per_kgK: float = 1150.0) -> None:
        self.params = p = params or CatalystParams()
        self.m = molar_masses_kgpmol(fuel_y, fuel_z)
        vol = p.volume_to_catalyst_l * 1e-3
        self.constants = record(
            Constants, cap_molO=2.0 * p.oxygen_storage_capacity_g * p.ageing_capacity_scale * 1e-3 / M_O2,
            da_store=p.storage_damkoehler, da_nox=p.nox_damkoehler, eta_max=p.max_conversion,
            t50_co_K=p.t50_co_C + KELVIN, t50_h2_K=p.t50_h2_C + KELVIN, t50_hc_K=p.t50_hc_C + KELVIN,
            t50_nox_K=p.t50_nox_C + KELVIN, t50_st_K=p.t50_storage_C + KELVIN, width_K=p.lightoff_width_K,
            y=fuel_y, z=fuel_z, q_hc_J_per_molC=lhv_J_per_kg * self.m[HC],
            c_brick_J_per_K=p.brick_heat_capacity_J_per_K, ntu=p.brick_ntu, effectiveness=-math.expm1(-p.brick_ntu),
            h_loss_W_per_K=p.brick_loss_W_per_K, cp_J_per_kgK=gas_cp_J_per_kgK,
            t_amb_K=ambient_K, v_rich_V=p.sensor_rich_V, v_lean_V=p.sensor_lean_V, s_width=p.sensor_width,
            s_tau_s=p.sensor_tau_s, mon_lean_V=p.monitor_lean_V, mon_rich_V=p.monitor_rich_V, pipe_volume_m3=vol,
            min_step_m3=vol / resolution, mon_settle_g=p.oxygen_storage_capacity_g,
            mon_lit_K=p.t50_storage_C + KELVIN + 3.0 * p.lightoff_width_K)
        k = self.constants  # the light-off curves' shared exp (lightoff)
        k.per_width_K = 1.0 / k.width_K
        k.t50_K[:] = [k[f"t50_{path}_K"] for path in LIGHTOFF_PATHS]
        d = (k.t50_K[None, :] - k.t50_K[:, None]) * k.per_width_K  # (clipped: used only for |d| <= 90)
        k.lightoff_ratio[:] = np.exp(np.clip(d, -700.0, 700.0))
        self.cold_start_C = cold_start_C
        n = 2 * resolution + 16
        self.line_v = np.zeros(n)
        self.line_gas = np.zeros(n, GAS).view(np.recarray)
        self.line_hdr = new_header()
        self.inlet, self.out = new_gas(), new_gas()
        self.n_in, self.n_out, self.rx = np.zeros(N_SPECIES), np.zeros(N_SPECIES), record(REACTION)
        self.state, self.y = record(State), record(Outputs)
        self.state.lightoff_s = math.nan

    @property
    def capacity_g(self) -> float:
        """The oxygen storage capacity in g O2 (fresh capacity x ageing scale)."""
        return float(self.constants.cap_molO * 0.5 * M_O2 * 1e3)

    @classmethod
    def build(cls, params, ctx) -> "Catalyst":
        e = params.engine
        x = params.exhaust_temperature
        return cls(params.catalyst, e.fuel.h_to_c, e.fuel.o_to_c, e.fuel.lhv_MJ_per_kg * 1e6, e.ambient.temperature_K,
                   x.cold_temperature_C if x.start == "cold" else None, gas_cp_J_per_kgK=x.gas_cp_J_per_kgK)

    # ------------------------------------------------------------ steady state
    def steady_fill(self, gas, brick_K: float) -> float:
        """The storage a long hold of ``gas`` (a GAS record) at ``brick_K`` leaves: where the oxygen
        balance of the storage is zero (full when the gas is lean at any fill, empty when rich at
        any, else the fill where NO reduction on the vacant sites balances the unburnt share)."""
        k = self.constants
        n = np.array(gas.x, dtype=float) * (float(gas.mass_flow_kgps) / float(gas.molar_mass_kgpmol))
        book_nox(n)
        out, rx = np.zeros(N_SPECIES), record(REACTION)

        def rate(th: float) -> float:
            twc_react(n, th, brick_K, 1e-3, k, out, rx)
            return float(rx.o_surplus_molO_ps)  # the sign of d(theta)/dt

        if rate(1.0 - 1e-15) >= 0.0 and rate(1.0) >= 0.0 and o_excess(n, k.y, k.z) > 0.0:
            return 1.0
        lo, hi = 0.0, 1.0
        if rate(0.0) <= 0.0:
            return 0.0
        if rate(1.0 - 1e-12) >= 0.0:
            return 1.0
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if rate(mid) > 0.0:
                lo = mid
            else:
                hi = mid
            if hi - lo < 1e-15:
                break
        return 0.5 * (lo + hi)

    def reset(self, gas, inlet_temperature_C: float, t_s: float = 0.0) -> None:
        """The steady state for a steady inlet ``gas`` (GAS record) at ``inlet_temperature_C`` (a cold
        start: brick at ``cold_start_C``, storage full of the soak's air)."""
        s, k = self.state, self.constants
        delay_fill(self.line_v, self.line_hdr, 0.0, k.pipe_volume_m3 * 1.5)
        self.line_gas[0] = gas
        self.line_gas[1] = gas
        s.volume_m3 = 0.0
        s.t_s = s.start_s = t_s
        s.mon_phase, s.measured_lean_g, s.measured_rich_g, s.measured_n = 0, math.nan, math.nan, 0
        s.why_lean = s.why_rich = 0
        s.mon_side, s.side_g = 0, 0.0  # (set below: the side the start's storage settled on)
        s.lightoff_s = math.nan
        for gas_name in ("co", "hc", "nox"):
            s[f"{gas_name}_in_mol"] = s[f"{gas_name}_out_mol"] = 0.0
        s.run_s = 0.0
        if self.cold_start_C is not None:
            s.theta = 1.0
            s.brick_K = self.cold_start_C + KELVIN
        else:
            s.brick_K = inlet_temperature_C + KELVIN
            for _ in range(60):  # the brick's steady temperature with its reaction heat
                s.theta = self.steady_fill(gas, s.brick_K)
                self._probe(gas, inlet_temperature_C, 1e-3)
                mdot = float(gas.mass_flow_kgps)
                g = mdot * k.cp_J_per_kgK * k.effectiveness
                t_new = ((g * (inlet_temperature_C + KELVIN) + self.rx.heat_W + k.h_loss_W_per_K * k.t_amb_K)
                         / (g + k.h_loss_W_per_K))
                if abs(t_new - s.brick_K) < 1e-9:
                    break
                s.brick_K = t_new
        s.stored_molO = s.theta * k.cap_molO
        s.sensor_V = math.nan
        self._probe(gas, inlet_temperature_C, 1e-6)  # outputs consistent with the state; sensor settled
        a = (self.y.lambda_ - 1.0) / k.s_width
        s.sensor_V = k.v_lean_V + (k.v_rich_V - k.v_lean_V) / (1.0 + math.exp(min(max(a, -50.0), 50.0)))
        self.y.sensor_V = s.sensor_V
        # the light-off time is measured from a cold start only (a warm brick is lit from the start)
        self.state.lightoff_s = math.nan
        s.lightoff_armed = 1 if self.cold_start_C is not None else 0
        # the start is a settled phase: a long hold of the gas (warm), the soak's air in a full storage (cold)
        ex = o_excess(self.n_in, k.y, k.z)
        s.mon_side = 1 if self.cold_start_C is not None or ex > 0.0 else (-1 if ex < 0.0 else 0)
        s.side_g = math.inf if s.mon_side != 0 else 0.0

    def _probe(self, gas, inlet_temperature_C: float, dt_s: float) -> None:
        """A zero-length step that leaves the state as it is and fills the outputs."""
        saved = self.state.copy(), self.line_v.copy(), self.line_gas.copy(), self.line_hdr.copy()
        sv = saved[0].sensor_V
        catalyst_step(0.0, dt_s, self.state, self.constants, self.line_v, self.line_gas, self.line_hdr, self.inlet,
                      self.out, self.m, self.n_in, self.n_out, self.rx, self.y, gas, inlet_temperature_C)
        for f in self.state.dtype.names:
            self.state[f] = saved[0][f]
        self.state.sensor_V = sv
        self.line_v[:], self.line_gas[:] = saved[1], saved[2]
        self.line_hdr.head, self.line_hdr.count = saved[3].head, saved[3].count

    def settle(self, point: OperatingPoint, inputs: dict) -> None:
        self.reset(inputs["gas"], float(inputs["inlet_temperature_C"]), point.t_s)

    def step(self, t_s: float, dt_s: float, gas, inlet_temperature_C: float) -> None:
        rec = gas if isinstance(gas, np.void) else to_record(gas)
        self.call_step(t_s, dt_s, rec, inlet_temperature_C)

    # ------------------------------------------------------------ reports
    def report(self) -> dict:
        """What the run's summary prints: light-off time, the storage measured from the delay."""
        s = self.state
        why: dict[str, str] = {}  # value -> why it was not measured (the value is None then)
        if not math.isfinite(s.lightoff_s):
            why["lightoff_s"] = ("a hot start: light-off is measured from a cold start (exhaust_temperature.start = "
                                 "'cold')" if self.cold_start_C is None else
                                 "the brick did not reach CO light-off (50 % conversion) in the run")
        for key, value, code, side, other, verb in (
                ("measured_storage_lean_g", s.measured_lean_g, s.why_lean, "lean", "rich", "empty"),
                ("measured_storage_rich_g", s.measured_rich_g, s.why_rich, "rich", "lean", "fill")):
            if not math.isfinite(value):
                code = 4 if s.mon_phase == (1 if side == "lean" else 2) else int(code)
                why[key] = MONITOR_WHY[code].format(side=side, other=other, verb=verb)

        def value(key: str, v: float) -> float | None:
            return None if key in why else float(v)

        return {"oxygen_storage_capacity_g": self.capacity_g, "lightoff_s": value("lightoff_s", s.lightoff_s),
                "measured_storage_lean_g": value("measured_storage_lean_g", s.measured_lean_g),
                "measured_storage_rich_g": value("measured_storage_rich_g", s.measured_rich_g),
                "not_measured": why, "measurements": int(s.measured_n), "brick_temperature_C": float(s.brick_K - KELVIN),
                "oxygen_storage_fill": float(s.theta), **self.run_emissions()}

    def run_emissions(self) -> dict:
        """Since the reset: each gas's conversion over the run (1 - moles out / moles in) and the
        mean engine-out and tailpipe mass flows in mg/s (the cleaning effect a sweep compares)."""
        s, out = self.state, {}
        t = float(s.run_s)
        for gas, m in (("co", self.m[CO]), ("hc", self.m[HC]), ("nox", self.m[NOX])):
            a, b = float(s[f"{gas}_in_mol"]), float(s[f"{gas}_out_mol"])
            out[f"{gas}_run_conversion"] = 1.0 - b / a if a > 0.0 else math.nan
            out[f"engine_out_{gas}_mgps"] = a * m * 1e6 / t if t > 0.0 else math.nan
            out[f"tailpipe_{gas}_mgps"] = b * m * 1e6 / t if t > 0.0 else math.nan
        return out

    def tailpipe_gas(self):
        return from_record(self.out)


__all__ = ["Catalyst", "book_nox", "catalyst_step", "elements", "lambda_of", "o_excess", "storage_exact", "twc_react"]
