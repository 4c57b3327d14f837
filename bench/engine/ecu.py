"""The engine control unit: air estimate, fuel metering and closed-loop lambda control (SPEC 3).

* air estimate (section 5.2): a hot-wire meter at the throttle (LH-Jetronic; first-order lag,
  exact discretisation) or speed density at the port (the port flow x ``eta_v_error``, the ECU's
  own eta_v table being off by that factor);
* deceleration fuel cut-off with hysteresis on speed: on when the throttle is closed (at or
  below ``fuel_cut_throttle_deg``) above ``fuel_cut_min_rad_s``, off again when it opens or the
  speed falls below ``fuel_cut_resume_rad_s``;
* acceleration enrichment on the MAP rise rate: ``gain x dp/dt`` (gain in 1 / (Pa/s) = s/Pa),
  limited to ``max``, decaying with ``tau`` (exact);
* fuel command (eq. 5.14): air / AFs x (1 + closed-loop correction) x (1 + enrichment) x
  ``fuel_scale``; none while cut or stalled;
* switching lambda sensor (eq. 5.19, first order, exact) and the switching controller of
  appendix E's pseudo code: ramp the correction toward the other side, jump at each switch,
  limit its amplitude. Two departures from the pseudo code, on purpose: it lowers the fuel while
  lambda > 1, which would drive a lean engine leaner (a sign slip: the loop must be negative
  feedback), so here a lean sensor *raises* the fuel; and it adds its correction to the fuel, while
  here the correction is a fraction that multiplies the command, x (1 + correction), so the same
  ramp, jump and limit act alike at every load;
* the settled state (:func:`settle`): the loop's correction where it gives lambda = 1 (clipped to
  its limit), the sensor at the lambda that results.

Constants: an :data:`ECU` record; per step size an :data:`ECU_COEFFS` record; state: an
:data:`ECU_STATE` record (part of the engine's state; ``bench validate`` keeps its own).
"""

from __future__ import annotations

import math

import numpy as np

from bench._jit import njit
from bench.engine.exhaust import charge_lambda

ECU = np.dtype([
    ("afs", "f8"),  # stoichiometric air/fuel ratio the ECU meters for
    ("hot_wire", np.int64),  # 1: hot-wire meter at the throttle; 0: speed density at the port
    ("hot_wire_tau_s", "f8"),
    ("eta_v_error", "f8"),  # speed density: the ECU's eta_v / the engine's
    ("fuel_scale", "f8"),  # injector calibration error (true / intended fuel)
    ("closed_loop", np.int64),
    ("ramp_per_s", "f8"), ("jump", "f8"), ("limit", "f8"),  # switching controller (app. E)
    ("sensor_tau_s", "f8"), ("switch_lambda", "f8"),  # switching sensor (eq. 5.19)
    ("enrichment", np.int64),  # acceleration enrichment on
    ("enrichment_gain_s_per_Pa", "f8"),  # enrichment fraction per (Pa/s) of MAP rise
    ("enrichment_tau_s", "f8"), ("enrichment_max", "f8"),
    ("fuel_cut", np.int64),  # deceleration fuel cut-off on
    ("fuel_cut_throttle_deg", "f8"), ("fuel_cut_min_rad_s", "f8"), ("fuel_cut_resume_rad_s", "f8"),
])
ECU_COEFFS = np.dtype([
    ("hot_wire_lag", "f8"),  # 1 - exp(-dt / tau_hot_wire)
    ("sensor_lag", "f8"),  # 1 - exp(-dt / tau_sensor)
    ("enrichment_decay", "f8"),  # exp(-dt / tau_enrichment) (0 when enrichment is off)
])
ECU_STATE = np.dtype([
    ("hot_wire_kgps", "f8"),  # hot-wire reading
    ("enrichment", "f8"),  # acceleration enrichment fraction
    ("fuel_cut", np.int64),
    ("sensor_lambda", "f8"),  # filtered switching-sensor lambda
    ("lean", np.int64),  # the sensor's last side: 1 lean, 0 rich
    ("fuel_correction", "f8"),  # closed-loop correction (fraction)
])


@njit(cache=True)
def ecu_coeffs(e, c, dt: float) -> None:
    """Fill the ECU_COEFFS record ``c`` for steps of ``dt``."""
    c.hot_wire_lag = 1.0 - math.exp(-dt / e.hot_wire_tau_s)
    c.sensor_lag = 1.0 - math.exp(-dt / e.sensor_tau_s)
    c.enrichment_decay = math.exp(-dt / e.enrichment_tau_s) if e.enrichment != 0 else 0.0


@njit(cache=True, inline="always")
def air_estimate_kgps(st, e, c, m_throttle: float, m_port: float) -> float:
    """The ECU's air estimate; the hot-wire reading advances (it lags the throttle flow)."""
    hw = st.hot_wire_kgps
    hw += (m_throttle - hw) * c.hot_wire_lag
    st.hot_wire_kgps = hw
    if e.hot_wire != 0:
        return max(hw, 0.0)
    return m_port * e.eta_v_error


@njit(cache=True, inline="always")
def fuel_cut(st, e, throttle_deg: float, omega: float) -> bool:
    """Deceleration fuel cut-off with hysteresis on speed (its state advances)."""
    cut = st.fuel_cut != 0
    if e.fuel_cut != 0:
        closed = throttle_deg <= e.fuel_cut_throttle_deg
        if not cut and closed and omega > e.fuel_cut_min_rad_s:
            cut = True
        elif cut and (not closed or omega < e.fuel_cut_resume_rad_s):
            cut = False
    else:
        cut = False
    st.fuel_cut = 1 if cut else 0
    return cut


@njit(cache=True, inline="always")
def enrichment(st, e, c, p: float, p_old: float, dt: float) -> None:
    """Acceleration enrichment on the MAP rise rate (its state advances)."""
    if e.enrichment != 0:
        dpdt = (p - p_old) / dt
        target = min(e.enrichment_gain_s_per_Pa * max(dpdt, 0.0), e.enrichment_max)
        v = st.enrichment
        v = max(target, v * c.enrichment_decay)
        st.enrichment = v
    else:
        st.enrichment = 0.0


@njit(cache=True, inline="always")
def injection_kgps(st, e, air_est: float, cut: bool, stalled: bool) -> float:
    """The fuel command (eq. 5.14): air / AFs with the closed-loop correction and the enrichment.
    The correction multiplies the command (appendix E's pseudo code adds it: see the module)."""
    if cut or stalled:
        return 0.0
    m_inj = air_est / e.afs * (1.0 + st.fuel_correction) * (1.0 + st.enrichment) * e.fuel_scale
    return max(m_inj, 0.0)


@njit(cache=True, inline="always")
def lambda_control(st, e, c, lambda_at_sensor: float, dt: float, active: bool) -> None:
    """The switching sensor (eq. 5.19, exact) and the switching controller (app. E): ramp toward
    the other side, jump at a switch, limit; the controller holds while not ``active`` (fuel cut,
    stalled)."""
    sens = st.sensor_lambda
    sens += (lambda_at_sensor - sens) * c.sensor_lag
    st.sensor_lambda = sens
    lean = sens > e.switch_lambda
    # lean raises the correction, i.e. the fuel (appendix E's pseudo code lowers the fuel when
    # lambda > 1: a sign slip, see the module)
    corr = st.fuel_correction
    if e.closed_loop != 0 and active:
        was_lean = st.lean != 0
        if lean != was_lean:
            corr += e.jump if lean else -e.jump
        corr += (e.ramp_per_s if lean else -e.ramp_per_s) * dt
        corr = min(max(corr, -e.limit), e.limit)
    st.fuel_correction = corr
    st.lean = 1 if lean else 0


@njit(cache=True)
def settle(st, e, c, air_kgps: float, lambda_max: float) -> float:
    """Put the ECU state ``st`` in the steady state at the true port air flow ``air_kgps`` (= the
    throttle flow): the air estimate that its meter gives there, no enrichment, no cut-off, the
    closed-loop correction where it gives lambda = 1 (clipped to its limit; open loop none) and
    the switching sensor at the lambda that results; returns the fuel command (eq. 5.14, kg/s)."""
    st.hot_wire_kgps = air_kgps
    st.enrichment = 0.0
    st.fuel_cut = 0
    st.fuel_correction = 0.0
    air_est = air_estimate_kgps(st, e, c, air_kgps, air_kgps)
    if e.closed_loop != 0:
        m0 = injection_kgps(st, e, air_est, False, False)  # the command without a correction
        # 1 + correction = the stoichiometric fuel / the command without it (= the lambda without it)
        corr = air_kgps / e.afs / m0 - 1.0 if m0 > 0.0 else e.limit
        st.fuel_correction = min(max(corr, -e.limit), e.limit)
    m_inj = injection_kgps(st, e, air_est, False, False)
    lam = charge_lambda(air_kgps, m_inj, e.afs, lambda_max)
    st.sensor_lambda = lam
    st.lean = 1 if lam > e.switch_lambda else 0
    return m_inj
