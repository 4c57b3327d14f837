"""The numeric core of the SI mean-value engine: one physics step as a plain function.

``engine_step(x, u, c, t, buf1, meta1, buf2, meta2, dt, y)`` advances the state array
``x`` by ``dt`` with inputs ``u`` and writes the outputs ``y``. It does no I/O, reads no
clock and allocates nothing on the hot path, so numba compiles it (bench/_jit.py) and a
batch of engines is a loop over rows. Index constants below name the slots.

Equations (thesis chapter 5 / appendix E):
  throttle        eq. 5.1-5.3 (critical ratio, choked and subcritical branch), plate area law
  manifold        eq. 5.6-5.8, integrated by backward Euler (stiff near pressure ratio 1)
  pumping         eq. 5.4-5.5 with eta_v(speed, MAP)
  torque          eq. 5.9-5.11 air map and eq. 10 (app. E) lambda correction, Fig. 5.3
  fuel            eq. 5.14 (ECU, closed-loop term), eq. 5.12-5.13 wall wetting (exact discretisation)
  lambda delays   eq. 5.16 engine cycle (crank-angle coordinate), eq. 5.17-5.18 plug flow
                  (exhaust-volume coordinate), eq. 5.19 first-order sensor (exact discretisation)
  crank           J dw/dt = M_engine - M_brake (SPEC 3), stall below stall speed

Speed (benchmarks/engine_step.py): the step itself is ``_step``, inlined into ``engine_step``
and ``run_steps``, which run without numba's reference counting (they allocate nothing, and
with it every array handed to a helper costs an atomic increment and decrement). Constant
sub-expressions (critical ratio, sqrt(R T), exp(-dt / tau), ...) are derived once per call
(``_precompute``), the flows of the manifold solve's last residual are reused, the map
interpolation weights and the misfire share are computed once per step, and the delay lines
search from where the row spacing puts the coordinate. Every result is bit for bit the one of
the straightforward formulation: same expressions, same order of operations.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from bench._jit import njit
from bench.engine import chemistry as chem

# ---- state slots ----
X_P_PA = 0  # manifold pressure (eq. 5.8 state: m = pV/RT)
X_FILM_KG = 1
X_SENSOR = 2  # filtered switching-sensor lambda
X_CORR = 3  # closed-loop fuel correction (fraction)
X_LEAN = 4  # last sensor state: 1 lean, 0 rich
X_OMEGA = 5  # rad/s
X_THETA = 6  # cumulative crank angle, rad (engine-cycle delay coordinate)
X_VEXH = 7  # cumulative exhaust volume, m3 (plug-flow coordinate)
X_HOTWIRE = 8  # hot-wire meter reading, kg/s
X_ENRICH = 9  # acceleration enrichment fraction
X_FUELCUT = 10
X_STALLED = 11
X_T = 12  # simulated time, s
N_STATE = 13

# ---- inputs ----
U_THROTTLE_DEG = 0
U_LOAD_NM = 1
U_HELD_RPM = 2  # NaN: speed free (crank equation); else ideal dyno holds this speed
U_INERTIA = 3  # total rotating inertia, kg m2
N_INPUT = 4

# ---- outputs ----
Y_SPEED_RPM = 0
Y_TORQUE_NM = 1
Y_MAP_KPA = 2
Y_AIR_GPS = 3
Y_THROTTLE_AIR_GPS = 4
Y_FUEL_INJ_GPS = 5
Y_FUEL_CYL_GPS = 6
Y_FILM_MG = 7
Y_LAMBDA = 8
Y_SENSOR = 9
Y_CORR = 10
Y_AIR_EST_GPS = 11
Y_FUELCUT = 12
Y_STALLED = 13
Y_PORT_MADE_S = 14  # time the gas now at the port was made (left the cylinder): now
Y_PORT_LAMBDA = 15
Y_PORT_X0 = 16  # wet mole fractions CO, CO2, H2, H2O, O2, N2, HC (C1 basis), NOx (8 slots)
Y_PORT_MASS_FLOW = 24  # kg/s
Y_PORT_DENSITY = 25  # kg/m3
Y_PORT_MOLAR_MASS = 26  # kg/mol
Y_LAMBDA_AT_SENSOR = 27  # lambda arriving at the sensor position (before the sensor filter)
Y_CO_PCT = 28  # dry, at the port
Y_CO2_PCT = 29
Y_HC_PPM = 30
Y_NOX_PPM = 31
Y_O2_PCT = 32
Y_H2_PCT = 33
Y_TRANSPORT_S = 34  # current plug-flow delay port -> sensor, V rho / m_dot (eq. 5.18)
Y_CYCLE_S = 35  # 4 pi / omega (eq. 5.16)
Y_TORQUE_L1_NM = 36  # map torque at lambda = 1
N_OUTPUT = 37

# engine-cycle buffer row: lambda, 8 wet fractions, molar mass, mass flow
B1_WIDTH = 11
# exhaust buffer row: lambda
B2_WIDTH = 1

# SIEngine keeps x, u, y and the step's scratch rows (row, tmp, dry, b2) as views of one
# array, so that a step called from Python passes one array for them (see step_packed)
W_X = 0
W_U = W_X + N_STATE
W_Y = W_U + N_INPUT
W_ROW = W_Y + N_OUTPUT
W_TMP = W_ROW + B1_WIDTH
W_DRY = W_TMP + chem.N_SPECIES
W_B2 = W_DRY + chem.N_SPECIES
N_WORK = W_B2 + B2_WIDTH


class Consts(NamedTuple):
    p_amb: float
    t_amb: float
    r_air: float
    kappa: float
    v_man: float
    t_man: float
    v_d: float
    throttle_area_full: float
    cos_phi0: float
    phi0_rad: float
    leak_area: float
    cd: float
    lin_ratio: float
    pe_residual: float
    r_c: float
    afs: float
    lhv: float
    fuel_y: float
    fuel_z: float
    m_fuel_per_c: float  # kg fuel per mol C
    ww_x: float
    ww_tau: float
    ww_pref: float
    ww_nref: float
    ww_tau_a: float
    ww_tau_b: float
    ww_x_slope: float  # per Pa
    v_exh: float
    t_exh: float
    p_exh: float
    sensor_tau: float
    sensor_switch: float
    cl_enabled: float
    cl_ramp: float
    cl_jump: float
    cl_limit: float
    hot_wire: float  # 1: hot-wire at the throttle, 0: speed-density
    hw_tau: float
    eta_v_error: float
    fuel_scale: float
    ae_enabled: float
    ae_gain: float  # per Pa/s
    ae_tau: float
    ae_max: float
    dfco_enabled: float
    dfco_throttle: float
    dfco_min_omega: float
    dfco_resume_omega: float
    tq_rich_peak: float
    tq_rich_gain: float
    tq_lean_gain: float
    misfire_lambda: float
    misfire_width: float
    nox_peak: float
    nox_wr: float
    nox_wl: float
    hc_rich_slope: float
    hc_lean_dip: float
    stall_omega: float
    lambda_max: float


class Tables(NamedTuple):
    air: np.ndarray  # kg/s axis (uniform)
    omega: np.ndarray  # rad/s axis
    torque: np.ndarray
    loss: np.ndarray
    sigma: np.ndarray
    hc_frac: np.ndarray
    nox: np.ndarray
    eta_omega: np.ndarray  # rad/s axis of eta_v at WOT
    eta_wot: np.ndarray


# ---------------------------------------------------------------- derived constants
# The step evaluates its constant sub-expressions (critical ratio, sqrt(R T), ...) once per
# call of run_steps / engine_step instead of once per use. Each is computed with the very
# expression of the function it comes from, so results are bit-identical to evaluating it
# in place. (The public functions below derive them on each call: same values.)
class _Psi(NamedTuple):
    """Constants of Psi(Pi), eq. 5.1-5.3, for one kappa and linearisation ratio."""

    crit: float  # critical pressure ratio (eq. 5.1)
    choked: float  # Psi below it (eq. 5.2)
    inv_kappa: float  # 1 / kappa
    sub_exp: float  # (kappa - 1) / kappa
    sub_fac: float  # 2 kappa / (kappa - 1)
    lin_ratio: float
    psi_lin: float  # Psi(lin_ratio), start of the tangent through (1, 0)


class _Air(NamedTuple):
    """Constants of the air path (eq. 5.1-5.8), so that its functions need no Consts."""

    psi: _Psi
    p_amb: float
    cd: float
    pe_residual: float
    r_c: float
    r_c_m1: float  # r_c - 1
    v_d: float
    sqrt_rt_amb: float  # sqrt(R T) upstream, forward flow (eq. 5.2)
    sqrt_rt_man: float  # sqrt(R T) upstream, reverse flow
    rt_man: float  # R T_man: rho = p / (R T) (eq. 5.7)
    k_man: float  # V / (R T): manifold mass per Pa (eq. 5.8)


class _Pre(NamedTuple):
    """Everything the step needs that depends on the constants and dt only."""

    air: _Air
    nox_norm: float  # NOx shape at lambda = 1 (nox_factor denominator)
    a_hw: float  # 1 - exp(-dt / tau_hw): hot-wire lag, exact discretisation
    a_sensor: float  # 1 - exp(-dt / tau_sensor): eq. 5.19, exact discretisation
    e_ae: float  # exp(-dt / tau_ae): enrichment decay (0 when enrichment is off)
    film_const: bool  # film tau independent of MAP and speed (both exponents 0, the thesis baseline)
    film_tau: float  # that tau (eq. 5.12) ...
    film_a: float  # ... and exp(-dt / tau)


@njit(cache=True)
def _psi_consts(kappa: float, lin_ratio: float) -> _Psi:
    r = lin_ratio
    psi_l = r ** (1.0 / kappa) * math.sqrt(2.0 * kappa / (kappa - 1.0) * (1.0 - r ** ((kappa - 1.0) / kappa)))
    return _Psi((2.0 / (kappa + 1.0)) ** (kappa / (kappa - 1.0)),
                math.sqrt(kappa) * (2.0 / (kappa + 1.0)) ** ((kappa + 1.0) / (2.0 * (kappa - 1.0))),
                1.0 / kappa, (kappa - 1.0) / kappa, 2.0 * kappa / (kappa - 1.0), lin_ratio, psi_l)


@njit(cache=True)
def _air_consts(c: Consts) -> _Air:
    return _Air(_psi_consts(c.kappa, c.lin_ratio), c.p_amb, c.cd, c.pe_residual, c.r_c, c.r_c - 1.0, c.v_d,
                math.sqrt(c.r_air * c.t_amb), math.sqrt(c.r_air * c.t_man), c.r_air * c.t_man,
                c.v_man / (c.r_air * c.t_man))


@njit(cache=True)
def _nox_norm(c: Consts) -> float:
    w0 = c.nox_wr if 1.0 < c.nox_peak else c.nox_wl
    return math.exp(-((1.0 - c.nox_peak) / w0) ** 2)


# ---------------------------------------------------------------- elementary relations
@njit(cache=True)
def throttle_area_m2(phi_deg: float, c: Consts) -> float:
    """A(phi) = (pi D^2/4)(1 - cos(phi)/cos(phi0)) + leak (SPEC 3 plate-area law)."""
    phi = max(math.radians(phi_deg), c.phi0_rad)
    phi = min(phi, 0.5 * math.pi)
    return c.throttle_area_full * (1.0 - math.cos(phi) / c.cos_phi0) + c.leak_area


@njit(cache=True)
def _psi(ratio: float, q: _Psi) -> float:
    """Psi(Pi) of eq. 5.2/5.3 with the constants ``q`` (see flow_function)."""
    if ratio >= 1.0:
        return 0.0
    if ratio <= q.crit:
        return q.choked
    if ratio > q.lin_ratio:
        return q.psi_lin * (1.0 - ratio) / (1.0 - q.lin_ratio)
    return ratio ** q.inv_kappa * math.sqrt(q.sub_fac * (1.0 - ratio ** q.sub_exp))


@njit(cache=True)
def flow_function(ratio: float, kappa: float, lin_ratio: float) -> float:
    """Psi(Pi) of eq. 5.2/5.3 so that m_dot = C_D A p_up / sqrt(R T) * Psi.

    Choked below the critical ratio (eq. 5.1, 0.5283 for kappa 1.4), subcritical above;
    above ``lin_ratio`` the tangent through (1, 0) keeps the slope finite; zero at 1.
    """
    return _psi(ratio, _psi_consts(kappa, lin_ratio))


@njit(cache=True)
def _throttle_flow(area_m2: float, p_up: float, p_down: float, air: _Air) -> float:
    if p_down <= p_up:
        return air.cd * area_m2 * p_up / air.sqrt_rt_amb * _psi(p_down / p_up, air.psi)
    return -air.cd * area_m2 * p_down / air.sqrt_rt_man * _psi(p_up / p_down, air.psi)


@njit(cache=True)
def throttle_flow_kgps(area_m2: float, p_up: float, p_down: float, c: Consts) -> float:
    """Mass flow through the throttle (eq. 5.2/5.3); negative (reverse) when p_down > p_up."""
    return _throttle_flow(area_m2, p_up, p_down, _air_consts(c))


@njit(cache=True)
def interp1(xa: np.ndarray, ya: np.ndarray, x: float) -> float:
    n = xa.shape[0]
    if x <= xa[0]:
        return ya[0]
    if x >= xa[n - 1]:
        return ya[n - 1]
    i = np.searchsorted(xa, x) - 1
    w = (x - xa[i]) / (xa[i + 1] - xa[i])
    return ya[i] + w * (ya[i + 1] - ya[i])


@njit(cache=True)
def _eta_v(wot: float, p_man: float, air: _Air) -> float:
    """eta_v from its WOT value at this speed (see eta_v)."""
    pr = air.pe_residual / max(p_man, 1.0)
    f = (air.r_c - pr ** air.psi.inv_kappa) / air.r_c_m1
    return wot * max(f, 0.05)


@njit(cache=True)
def eta_v(omega: float, p_man: float, c: Consts, tb: Tables) -> float:
    """Volumetric efficiency: WOT table over speed x residual-gas factor over MAP
    (ideal-cycle eta_v ~ (r_c - (p_e/p_i)^(1/kappa)) / (r_c - 1), Heywood 6.2), = 1 at p_i = p_e."""
    return _eta_v(interp1(tb.eta_omega, tb.eta_wot, omega), p_man, _air_consts(c))


@njit(cache=True)
def _pumping_flow(omega: float, p_man: float, wot: float, air: _Air) -> float:
    """eq. 5.4-5.5, 5.7 with the WOT eta_v at this speed looked up by the caller."""
    rho = p_man / air.rt_man
    return rho * _eta_v(wot, p_man, air) * air.v_d * omega / (4.0 * math.pi)


@njit(cache=True)
def pumping_flow_kgps(omega: float, p_man: float, c: Consts, tb: Tables) -> float:
    """m_dot = rho eta_v V_d omega / (4 pi) (eq. 5.4-5.5, 5.7)."""
    return _pumping_flow(omega, p_man, interp1(tb.eta_omega, tb.eta_wot, omega), _air_consts(c))


@njit(cache=True)
def _interp2_idx(tb: Tables, air: float, omega: float):
    na = tb.air.shape[0]
    da = tb.air[1] - tb.air[0]
    fa = min(max(air / da, 0.0), na - 1.000001)
    ia = int(fa)
    wa = fa - ia
    nw = tb.omega.shape[0]
    if omega <= tb.omega[0]:
        iw, ww = 0, 0.0
    elif omega >= tb.omega[nw - 1]:
        iw, ww = nw - 2, 1.0
    else:
        iw = np.searchsorted(tb.omega, omega) - 1
        ww = (omega - tb.omega[iw]) / (tb.omega[iw + 1] - tb.omega[iw])
    return ia, wa, iw, ww


@njit(cache=True)
def _lookup(t: np.ndarray, ia: int, wa: float, iw: int, ww: float) -> float:
    a = t[ia, iw] + wa * (t[ia + 1, iw] - t[ia, iw])
    b = t[ia, iw + 1] + wa * (t[ia + 1, iw + 1] - t[ia, iw + 1])
    return a + ww * (b - a)


@njit(cache=True)
def map_torque_Nm(air: float, omega: float, tb: Tables) -> float:
    """M at lambda = 1 from the air map (eq. 5.11); the air axis spans 1.25x the map."""
    ia, wa, iw, ww = _interp2_idx(tb, air, omega)
    return _lookup(tb.torque, ia, wa, iw, ww)


@njit(cache=True)
def _lambda_torque(lam: float, mis: float, c: Consts) -> float:
    """lambda_torque_factor with the misfire share ``mis`` at ``lam`` given."""
    if lam <= 1.0:
        lp = c.tq_rich_peak
        s = (lam - lp) / (1.0 - lp)
        f = 1.0 + c.tq_rich_gain * (1.0 - s * s)
        f = max(f, 0.0)
    else:
        f = (1.0 / lam) * (1.0 + c.tq_lean_gain * (1.0 - 1.0 / lam))
    return f * (1.0 - mis)


@njit(cache=True)
def lambda_torque_factor(lam: float, c: Consts) -> float:
    """Fig. 5.3 / app. E eq. 10: slight gain just rich of 1, fuel-limited fall lean,
    fast drop from misfire near lambda 1.5. Multiplies the indicated torque."""
    return _lambda_torque(lam, chem.misfire_fraction(lam, c.misfire_lambda, c.misfire_width), c)


@njit(cache=True)
def _nox_factor(lam: float, mis: float, norm: float, c: Consts) -> float:
    """nox_factor with the misfire share ``mis`` and the lambda = 1 value ``norm`` given."""
    w = c.nox_wr if lam < c.nox_peak else c.nox_wl
    f = math.exp(-((lam - c.nox_peak) / w) ** 2) / norm
    return f * (1.0 - mis)


@njit(cache=True)
def nox_factor(lam: float, c: Consts) -> float:
    """NOx relative to lambda = 1: peak slightly lean (Heywood Fig. 11-?), falling both ways."""
    return _nox_factor(lam, chem.misfire_fraction(lam, c.misfire_lambda, c.misfire_width), _nox_norm(c), c)


@njit(cache=True)
def hc_factor(lam: float, c: Consts) -> float:
    """HC in firing cycles relative to lambda = 1: rises rich, shallow dip lean (Heywood Fig. 11-?)."""
    if lam < 1.0:
        return 1.0 + c.hc_rich_slope * (1.0 - lam)
    d = lam - 1.0
    if d >= 0.3:
        return 1.0
    return 1.0 - c.hc_lean_dip * (1.0 - ((d - 0.15) / 0.15) ** 2)


@njit(cache=True)
def _film_x(p_man: float, c: Consts) -> float:
    x = c.ww_x + c.ww_x_slope * (p_man - c.ww_pref)
    return min(max(x, 0.0), 0.95)


@njit(cache=True)
def _film_tau(p_man: float, omega: float, c: Consts) -> float:
    n_rpm = max(omega, 1.0) * 30.0 / math.pi
    tau = c.ww_tau * (max(p_man, 1.0) / c.ww_pref) ** c.ww_tau_a * (c.ww_nref / n_rpm) ** c.ww_tau_b
    return max(tau, 1e-3)


@njit(cache=True)
def film_params(p_man: float, omega: float, c: Consts):
    """X and tau of the film (eq. 5.12), scaled with MAP and speed."""
    return _film_x(p_man, c), _film_tau(p_man, omega, c)


@njit(cache=True, inline="always")
def _solve_manifold(p_old: float, area: float, omega: float, dt: float, air: _Air, wot: float):
    """solve_manifold, returning (p, throttle flow at p, pumping flow at p); ``wot`` is the
    WOT eta_v at ``omega``. The flows of the last residual are reused when it converged there."""
    k = air.k_man
    lo = 1.0
    hi = max(p_old, air.p_amb) * 1.5 + 1000.0
    p = p_old
    for _ in range(60):
        m_th = _throttle_flow(area, air.p_amb, p, air)
        m_e = _pumping_flow(omega, p, wot, air)
        g = (p - p_old) * k - dt * (m_th - m_e)
        if abs(g) < 1e-13:
            return p, m_th, m_e
        if g > 0.0:
            hi = p
        else:
            lo = p
        h = max(1e-3, 1e-6 * p)
        g2 = (p + h - p_old) * k - dt * (_throttle_flow(area, air.p_amb, p + h, air)
                                         - _pumping_flow(omega, p + h, wot, air))
        dg = (g2 - g) / h
        pn = p - g / dg if dg > 0.0 else 0.5 * (lo + hi)
        if pn <= lo or pn >= hi:
            pn = 0.5 * (lo + hi)
        if abs(pn - p) < 1e-9 * max(p, 1.0):
            p = pn
            break
        p = pn
    return p, _throttle_flow(area, air.p_amb, p, air), _pumping_flow(omega, p, wot, air)


@njit(cache=True)
def solve_manifold(p_old: float, area: float, omega: float, dt: float, c: Consts, tb: Tables) -> float:
    """Backward Euler of eq. 5.6/5.8: (p - p_old) V/(R T) = dt (m_th(p) - m_e(p)); g increasing in p."""
    wot = interp1(tb.eta_omega, tb.eta_wot, omega)
    return _solve_manifold(p_old, area, omega, dt, _air_consts(c), wot)[0]


@njit(cache=True)
def _engine_out(lam: float, mis: float, sigma: float, hc_map: float, c: Consts):
    """Moles per mole fuel C (chem.products order) of the gas made at ``lam`` with the misfire
    share ``mis`` and the map's spread ``sigma`` and unburnt share ``hc_map`` at this point."""
    hcf = hc_map * hc_factor(lam, c)
    return chem.burned_gas(min(lam, c.lambda_max), sigma, 0.0, min(hcf, 0.9), mis, c.fuel_y, c.fuel_z)


_MOLAR_KG = (28.010e-3, 44.009e-3, 2.016e-3, 18.015e-3, 31.998e-3, 28.014e-3, 13.9e-3)  # chem.products order


@njit(cache=True)
def _fractions(gas):
    """Wet and dry (chem.dry_fractions) mole fractions of ``gas`` (moles per mole C), the dry
    share of the wet gas and its molar mass."""
    tot = 0.0
    for i in range(chem.N_SPECIES):
        tot += gas[i]
    dry_tot = 0.0
    for i in range(chem.N_SPECIES):
        if i != chem.H2O:
            dry_tot += gas[i]
    wet = (gas[0] / tot, gas[1] / tot, gas[2] / tot, gas[3] / tot, gas[4] / tot, gas[5] / tot, gas[6] / tot)
    dry = (gas[0] / dry_tot, gas[1] / dry_tot, gas[2] / dry_tot, 0.0, gas[4] / dry_tot, gas[5] / dry_tot,
           gas[6] / dry_tot)
    mm = 0.0
    for i in range(chem.N_SPECIES):
        mm += wet[i] * _MOLAR_KG[i]
    return wet, dry, 1.0 - gas[chem.H2O] / tot, mm


@njit(cache=True, inline="always")
def _store_row(lam: float, gas, fractions, nox: float, row: np.ndarray, tmp: np.ndarray, dry: np.ndarray) -> None:
    """Fill a cycle-buffer row from the gas (moles per mole C), its ``_fractions`` and its NOx
    (ppm dry); ``tmp`` gets the moles, ``dry`` the dry fractions. Stores only (inlined, and
    nothing here can raise), so that the compiled step does no reference counting for it."""
    wet, dry_x, dry_frac, mm = fractions
    row[0] = lam
    for i in range(chem.N_SPECIES):
        tmp[i] = gas[i]
        dry[i] = dry_x[i]
        row[1 + i] = wet[i]
    row[8] = nox * 1e-6 * dry_frac  # wet NOx fraction (trace)
    row[9] = mm


@njit(cache=True)
def exhaust_state(lam: float, air: float, omega: float, misfire_on: float, c: Consts, tb: Tables, row: np.ndarray,
                  tmp: np.ndarray, dry: np.ndarray) -> None:
    """Fill a cycle-buffer row: lambda, wet fractions (CO, CO2, H2, H2O, O2, N2, HC, NOx), M, -."""
    ia, wa, iw, ww = _interp2_idx(tb, air, omega)
    mis = chem.misfire_fraction(lam, c.misfire_lambda, c.misfire_width)
    gas = _engine_out(lam, mis * misfire_on, _lookup(tb.sigma, ia, wa, iw, ww), _lookup(tb.hc_frac, ia, wa, iw, ww), c)
    nox = _lookup(tb.nox, ia, wa, iw, ww) * _nox_factor(lam, mis, _nox_norm(c), c)
    _store_row(lam, gas, _fractions(gas), nox, row, tmp, dry)


# ---------------------------------------------------------------- delay lines
# The step's own copies of bench.plugflow.delay_push / delay_read: same ring buffer
# [coordinate, values...] with the head / count header, same rows and same interpolated
# values, with the ring wrap done by comparison instead of an integer modulo.
@njit(cache=True, inline="always")
def _ring_push(buf: np.ndarray, meta: np.ndarray, coord: float, values: np.ndarray, min_step: float) -> None:
    """plugflow.delay_push: a new row once ``coord`` lies ``min_step`` beyond the row before
    the newest, else the newest (live) row is overwritten."""
    n = buf.shape[0]
    head = meta[0]
    count = meta[1]
    prev = head - 1 if head > 0 else n - 1
    if not (count >= 2 and coord - buf[prev, 0] < min_step):
        head = head + 1 if head + 1 < n else 0
        if count < n:
            count += 1
    meta[0] = head
    meta[1] = count
    buf[head, 0] = coord
    for j in range(values.shape[0]):
        buf[head, j + 1] = values[j]


@njit(cache=True, inline="always")
def _ring_locate(buf: np.ndarray, meta: np.ndarray, coord: float):
    """Where plugflow.delay_read finds ``coord``: rows a, b and weight w such that the values
    are buf[a] + w (buf[b] - buf[a]), or just buf[a] when ``inside`` is false (newest or oldest
    row, outside the stored stretch); a = -1 for an empty buffer.

    The row coordinates never decrease (crank angle and exhaust volume only grow), so the pair
    of rows around ``coord`` is unique and any search finds the pair that delay_read's bisection
    over the whole buffer finds. This one starts where the spacing of the newest rows puts
    ``coord`` (exact in steady flow), widens the bracket in doubling steps and bisects it.
    """
    n = buf.shape[0]
    head = meta[0]
    count = meta[1]
    if count == 0:
        return -1, -1, 0.0, False
    if coord >= buf[head, 0]:
        return head, head, 0.0, False
    oldest = head - count + 1
    if oldest < 0:
        oldest += n
    if coord <= buf[oldest, 0]:
        return oldest, oldest, 0.0, False
    # logical rows 0 (oldest) .. count-1 (newest), buffer row oldest + i (mod n);
    # bracket lo < hi with coord(lo) <= coord < coord(hi)
    lo = 0
    hi = count - 1
    k = min(count - 1, 8)  # newest rows that set the spacing
    ref = head - k if head >= k else head - k + n
    span = buf[head, 0] - buf[ref, 0]
    back = (buf[head, 0] - coord) / span * k if span > 0.0 else -1.0  # rows back from the newest
    if 0.0 <= back < count - 1:  # (false for NaN)
        g = count - 1 - int(back)  # coord(g - 1) <= coord < coord(g) if the spacing holds
        i = oldest + g
        if i >= n:
            i -= n
        if buf[i, 0] > coord:  # hi = g: step down for lo
            hi = g
            step = 1
            while g - step > lo:
                i = oldest + g - step
                if i >= n:
                    i -= n
                if buf[i, 0] <= coord:
                    lo = g - step
                    break
                hi = g - step
                step *= 2
        else:  # lo = g: step up for hi
            lo = g
            step = 1
            while g + step < hi:
                i = oldest + g + step
                if i >= n:
                    i -= n
                if buf[i, 0] > coord:
                    hi = g + step
                    break
                lo = g + step
                step *= 2
    while hi - lo > 1:
        mid = (lo + hi) // 2
        i = oldest + mid
        if i >= n:
            i -= n
        if buf[i, 0] <= coord:
            lo = mid
        else:
            hi = mid
    a = oldest + lo
    if a >= n:
        a -= n
    b = oldest + hi
    if b >= n:
        b -= n
    c0 = buf[a, 0]
    c1 = buf[b, 0]
    w = 0.0 if c1 <= c0 else (coord - c0) / (c1 - c0)
    return a, b, w, True


@njit(cache=True, inline="always")
def _ring_values(buf: np.ndarray, where, out: np.ndarray) -> None:
    """The values at a ``_ring_locate`` result (stores only: inlined, no reference counting)."""
    a, b, w, inside = where
    for j in range(out.shape[0]):
        if a < 0:
            out[j] = np.nan
        elif inside:
            out[j] = buf[a, j + 1] + w * (buf[b, j + 1] - buf[a, j + 1])
        else:
            out[j] = buf[a, j + 1]


# ---------------------------------------------------------------- the step
@njit(cache=True)
def _precompute(c: Consts, dt: float) -> _Pre:
    """The step's constants for ``c`` and ``dt`` (see _Pre)."""
    e_ae = math.exp(-dt / c.ae_tau) if c.ae_enabled > 0.5 else 0.0
    # x ** 0 is exactly 1 for every x, so with both exponents 0 tau is the same at every MAP and speed
    film_const = c.ww_tau_a == 0.0 and c.ww_tau_b == 0.0
    film_tau = _film_tau(c.ww_pref, c.ww_nref * math.pi / 30.0, c)
    film_a = math.exp(-dt / film_tau) if film_const else 0.0
    return _Pre(_air_consts(c), _nox_norm(c), 1.0 - math.exp(-dt / c.hw_tau), 1.0 - math.exp(-dt / c.sensor_tau),
                e_ae, film_const, film_tau, film_a)


@njit(cache=True, inline="always")
def _step(x: np.ndarray, u: np.ndarray, c: Consts, tb: Tables, pre: _Pre, buf1: np.ndarray, meta1: np.ndarray,
          buf2: np.ndarray, meta2: np.ndarray, dt: float, y: np.ndarray, row: np.ndarray, tmp: np.ndarray,
          dry: np.ndarray, b2: np.ndarray) -> None:
    """One step (engine_step) with the derived constants ``pre`` = _precompute(c, dt). Inlined
    where it is called, so that a compiled caller's loop has the whole step in it."""
    omega = x[X_OMEGA]
    stalled = x[X_STALLED] > 0.5
    t = x[X_T]

    # air path: throttle + manifold + pumping (eq. 5.1-5.8)
    area = throttle_area_m2(u[U_THROTTLE_DEG], c)
    p_old = x[X_P_PA]
    wot = interp1(tb.eta_omega, tb.eta_wot, omega)  # eta_v at WOT for this speed
    p, m_th, m_e = _solve_manifold(p_old, area, omega, dt, pre.air, wot)

    # ECU air estimate (section 5.2): hot-wire at the throttle or speed-density at the port
    hw = x[X_HOTWIRE]
    hw += (m_th - hw) * pre.a_hw
    x[X_HOTWIRE] = hw
    if c.hot_wire > 0.5:
        air_est = max(hw, 0.0)
    else:
        air_est = m_e * c.eta_v_error

    # deceleration fuel cut-off with hysteresis on speed
    cut = x[X_FUELCUT] > 0.5
    if c.dfco_enabled > 0.5:
        closed = u[U_THROTTLE_DEG] <= c.dfco_throttle
        if not cut and closed and omega > c.dfco_min_omega:
            cut = True
        elif cut and (not closed or omega < c.dfco_resume_omega):
            cut = False
    else:
        cut = False
    x[X_FUELCUT] = 1.0 if cut else 0.0

    # acceleration enrichment on the MAP rise rate
    if c.ae_enabled > 0.5:
        dpdt = (p - p_old) / dt
        target = min(c.ae_gain * max(dpdt, 0.0), c.ae_max)
        e = x[X_ENRICH]
        e = max(target, e * pre.e_ae)
        x[X_ENRICH] = e
    else:
        x[X_ENRICH] = 0.0

    # fuel command (eq. 5.14): air / AFs with the closed-loop correction
    if cut or stalled:
        m_inj = 0.0
    else:
        m_inj = air_est / c.afs * (1.0 + x[X_CORR]) * (1.0 + x[X_ENRICH]) * c.fuel_scale
        m_inj = max(m_inj, 0.0)

    # wall wetting (eq. 5.12-5.13), exact for constant inputs over the step
    xf = _film_x(p, c)
    if pre.film_const:
        tau, a = pre.film_tau, pre.film_a
    else:
        tau = _film_tau(p, omega, c)
        a = math.exp(-dt / tau)
    film = x[X_FILM_KG]
    film_new = film * a + xf * m_inj * tau * (1.0 - a)
    m_cyl = m_inj - (film_new - film) / dt  # mass balance: injected = cylinder + change of film
    if m_cyl < 0.0:
        m_cyl = 0.0
    x[X_FILM_KG] = film_new

    # in-cylinder lambda and the gas it makes; the map point serves emissions and torque
    if m_cyl * c.afs * c.lambda_max > m_e:
        lam = m_e / (c.afs * m_cyl)
    else:
        lam = c.lambda_max
    ia, wa, iw, ww = _interp2_idx(tb, m_e, omega)
    mis = chem.misfire_fraction(lam, c.misfire_lambda, c.misfire_width)  # Fig. 5.3
    gas = _engine_out(lam, mis, _lookup(tb.sigma, ia, wa, iw, ww), _lookup(tb.hc_frac, ia, wa, iw, ww), c)
    nox = _lookup(tb.nox, ia, wa, iw, ww) * _nox_factor(lam, mis, pre.nox_norm, c)
    fractions = _fractions(gas)
    _store_row(lam, gas, fractions, nox, row, tmp, dry)
    row[10] = m_e + m_cyl  # mass flow of this charge

    # engine-cycle delay on the crank-angle coordinate (eq. 5.16)
    theta = x[X_THETA]
    _ring_push(buf1, meta1, theta, row, 4.0 * math.pi / 4000.0)
    theta += omega * dt
    x[X_THETA] = theta
    _ring_values(buf1, _ring_locate(buf1, meta1, theta - 4.0 * math.pi), row)
    lam_port = row[0]
    m_port = row[10]
    mm = row[9]
    rho_exh = c.p_exh * mm / (8.314462618 * c.t_exh)

    # plug flow port -> sensor on the exhaust-volume coordinate (eq. 5.17-5.18)
    vex = x[X_VEXH] + m_port / rho_exh * dt
    x[X_VEXH] = vex
    b2[0] = lam_port
    _ring_push(buf2, meta2, vex, b2, c.v_exh / 2000.0)
    _ring_values(buf2, _ring_locate(buf2, meta2, vex - c.v_exh), b2)
    lam_s = b2[0]

    # first-order sensor (eq. 5.19), exact discretisation
    sens = x[X_SENSOR]
    sens += (lam_s - sens) * pre.a_sensor
    x[X_SENSOR] = sens

    # switching controller (app. E pseudo code): ramp toward the other side, jump at a switch
    lean = sens > c.sensor_switch
    corr = x[X_CORR]
    if c.cl_enabled > 0.5 and not cut and not stalled:
        was_lean = x[X_LEAN] > 0.5
        if lean != was_lean:
            corr += c.cl_jump if lean else -c.cl_jump
        corr += (c.cl_ramp if lean else -c.cl_ramp) * dt
        corr = min(max(corr, -c.cl_limit), c.cl_limit)
    x[X_CORR] = corr
    x[X_LEAN] = 1.0 if lean else 0.0

    # torque (eq. 5.11 + eq. 10): correct the indicated part for lambda, losses stay
    m_l1 = _lookup(tb.torque, ia, wa, iw, ww)
    loss = _lookup(tb.loss, ia, wa, iw, ww)
    if stalled or omega <= 0.0:
        torque = -loss if omega > 0.0 else 0.0
    else:
        torque = (m_l1 + loss) * _lambda_torque(lam, mis, c) - loss

    # crank: J dw/dt = M_engine - M_load; never backwards; stall
    held = u[U_HELD_RPM]
    if held == held:  # not NaN: ideal speed
        omega_new = held * math.pi / 30.0
    else:
        omega_new = omega + dt * (torque - u[U_LOAD_NM]) / u[U_INERTIA]
        if omega_new < 0.0:
            omega_new = 0.0
    if not stalled and omega_new < c.stall_omega and held != held:
        stalled = True
    x[X_STALLED] = 1.0 if stalled else 0.0
    x[X_OMEGA] = omega_new
    x[X_P_PA] = p
    x[X_T] = t + dt

    # outputs
    y[Y_SPEED_RPM] = omega * 30.0 / math.pi
    y[Y_TORQUE_NM] = torque
    y[Y_MAP_KPA] = p / 1000.0
    y[Y_AIR_GPS] = m_e * 1000.0
    y[Y_THROTTLE_AIR_GPS] = m_th * 1000.0
    y[Y_FUEL_INJ_GPS] = m_inj * 1000.0
    y[Y_FUEL_CYL_GPS] = m_cyl * 1000.0
    y[Y_FILM_MG] = film_new * 1e6
    y[Y_LAMBDA] = lam
    y[Y_SENSOR] = sens
    y[Y_CORR] = corr
    y[Y_AIR_EST_GPS] = air_est * 1000.0
    y[Y_FUELCUT] = 1.0 if cut else 0.0
    y[Y_STALLED] = 1.0 if stalled else 0.0
    y[Y_PORT_MADE_S] = t
    y[Y_PORT_LAMBDA] = lam_port
    for i in range(8):
        y[Y_PORT_X0 + i] = row[1 + i]
    y[Y_PORT_MASS_FLOW] = m_port
    y[Y_PORT_DENSITY] = rho_exh
    y[Y_PORT_MOLAR_MASS] = mm
    y[Y_LAMBDA_AT_SENSOR] = lam_s
    xh2o = row[1 + chem.H2O]
    dryf = 1.0 - xh2o
    y[Y_CO_PCT] = 100.0 * row[1 + chem.CO] / dryf
    y[Y_CO2_PCT] = 100.0 * row[1 + chem.CO2] / dryf
    y[Y_HC_PPM] = 1e6 / 3.0 * row[1 + chem.HC] / dryf  # ppm C3 (propane equivalent, FID)
    y[Y_NOX_PPM] = 1e6 * row[8] / dryf
    y[Y_O2_PCT] = 100.0 * row[1 + chem.O2] / dryf
    y[Y_H2_PCT] = 100.0 * row[1 + chem.H2] / dryf
    y[Y_TRANSPORT_S] = c.v_exh * rho_exh / m_port if m_port > 0.0 else np.inf
    y[Y_CYCLE_S] = 4.0 * math.pi / omega if omega > 0.0 else np.inf
    y[Y_TORQUE_L1_NM] = m_l1


# engine_step, run_steps, step_packed: compiled without reference counting (``_nrt=False``,
# as bench/dyno.py's step loop): they allocate nothing, and their arrays are borrowed
@njit(cache=True, _nrt=False)
def engine_step(x: np.ndarray, u: np.ndarray, c: Consts, tb: Tables, buf1: np.ndarray, meta1: np.ndarray,
                buf2: np.ndarray, meta2: np.ndarray, dt: float, y: np.ndarray, row: np.ndarray,
                tmp: np.ndarray, dry: np.ndarray, b2: np.ndarray) -> None:
    """Advance ``x`` by ``dt`` with the inputs ``u``, write the outputs ``y``; ``row``, ``tmp``,
    ``dry`` and ``b2`` are scratch rows (cycle-buffer row, moles, dry fractions, exhaust row)."""
    _step(x, u, c, tb, _precompute(c, dt), buf1, meta1, buf2, meta2, dt, y, row, tmp, dry, b2)


@njit(cache=True, _nrt=False)
def run_steps(n: int, x: np.ndarray, u: np.ndarray, c: Consts, tb: Tables, buf1: np.ndarray, meta1: np.ndarray,
              buf2: np.ndarray, meta2: np.ndarray, dt: float, y: np.ndarray, row: np.ndarray, tmp: np.ndarray,
              dry: np.ndarray, b2: np.ndarray) -> None:
    """n steps at constant input (benchmarks, steady-state settling)."""
    pre = _precompute(c, dt)
    for _ in range(n):
        _step(x, u, c, tb, pre, buf1, meta1, buf2, meta2, dt, y, row, tmp, dry, b2)


@njit(cache=True, _nrt=False)
def step_packed(work: np.ndarray, metas: np.ndarray, buf1: np.ndarray, buf2: np.ndarray, c: Consts, tb: Tables,
                t_s: float, dt: float, throttle_deg: float, load_Nm: float, held_rpm: float,
                inertia_kgm2: float) -> None:
    """engine_step for the Python wrapper: x, u, y and the scratch rows are slices of ``work``
    (offsets W_*), meta1 / meta2 the rows of ``metas``; sets the time and the inputs first.
    Fewer arguments to convert per call than engine_step (SIEngine.step)."""
    x = work[W_X:W_X + N_STATE]
    u = work[W_U:W_U + N_INPUT]
    x[X_T] = t_s
    u[U_THROTTLE_DEG] = throttle_deg
    u[U_LOAD_NM] = load_Nm
    u[U_HELD_RPM] = held_rpm
    u[U_INERTIA] = inertia_kgm2
    engine_step(x, u, c, tb, buf1, metas[0], buf2, metas[1], dt, work[W_Y:W_Y + N_OUTPUT],
                work[W_ROW:W_ROW + B1_WIDTH], work[W_TMP:W_TMP + chem.N_SPECIES], work[W_DRY:W_DRY + chem.N_SPECIES],
                work[W_B2:W_B2 + B2_WIDTH])
