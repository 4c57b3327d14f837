"""The lambda path driven by a log's inputs (SPEC 12): the engine's own fuel film, ECU, delays and
the bench's broadband meter.

Given port air flow, injected fuel (or the ECU's own metering), crank speed and manifold
pressure on a time grid, :func:`simulate` returns the lambda a broadband meter at the log's
sensor would read. It runs the very step functions the bench runs, with the air path replaced
by the log's measured inputs:

* wall wetting, ``bench.engine.fuel_film.film_step`` (eq. 5.12-5.13, exact for inputs held over a
  step), X and tau depending on MAP and speed as the engine's;
* in-cylinder lambda = m_air / (AFs m_fc) (eq. 5.15, ``bench.engine.exhaust.charge_lambda``);
* the engine-cycle delay on the crank angle, ``bench.engine.shared.lambda_path.cycle_delay`` (eq. 5.16);
* the transport to the sensor, ``delay_model``: ``"plug_flow"`` (``lambda_path.plug_flow``,
  eq. 5.17-5.18; the exhaust density is held constant, an approximation: it moves with the molar
  mass, a few % rich, so the plug flow is parameterised by its delay ``transport_delay_s`` at a
  reference exhaust flow ``m_ref``: the line's coordinate is the exhaust mass that has flowed and
  the pipe holds ``transport_delay_s x m_ref`` of it), or ``"constant"``: the same delay line on
  time, a fixed ``transport_delay_s`` (a sample drawn to the meter at constant flow, a logger's
  latency);
* the meter: a dead time on a time delay line, then ``bench.instruments.lambda_meter.lambda_step``
  (its own dead time 0 here: the clip to the measuring range [meter_min, meter_max], a first-order
  lag, eq. 5.19) at full resolution; ``meter_clips = "output"`` clips the lagged reading instead of
  the input (a wideband controller's analogue output range). Beside it the same meter without a
  range, so a caller sees where the reading depends on the saturation.

**Unbiased in the step.** A value of step k stands for the time t[k] at its end (the film's
cylinder fuel over a step with the inputs of sample k held is the fuel at t[k] to second order).
Every delay line is therefore pushed at the coordinate of t[k] and read, interpolated, at that
coordinate less the delay; the crank angle and the exhaust mass advance by the trapezoidal rule;
the meter's lag, which holds its input over the step, is fed the delayed value at the point of the
step where a held input gives the exact response to one varying linearly over it (the middle for
tau >> dt, the end for tau << dt). So the step shifts no delay (main shifted all by -1.5 steps:
tests/test_validate_unbiased.py).

When the log has no injected fuel, fuel is the ECU's (``bench.engine.ecu``: ``air_estimate_kgps``,
``injection_kgps``): the air estimate (speed density: ``eta_v_error`` x the port air) / AFs x fuel
scale x (1 + closed-loop correction), with the switching sensor and controller of appendix E on the
lambda at the sensor position; sample 0 is the ECU's settled state (``ecu.settle``: with the loop
closed the correction that gives lambda 1).

Step k of the grid runs from t[k-1] to t[k] with the inputs of sample k held over it (a logged row
is the state after the step that ends at its time, with that step's inputs, as the bench logs);
sample 0 is the settled state of its inputs. Pure functions: no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from bench._jit import njit
from bench.component import record
from bench.engine import ecu as ecu_m
from bench.engine import fuel_film
from bench.engine.shared import lambda_path
from bench.engine.exhaust import charge_lambda
from bench.engine.shared.lambda_path import EXHAUST_ROWS_PER_VOLUME
from bench.engine.model import CYCLE_ROWS, EXHAUST_ROWS, LAMBDA_MAX
from bench.gas import GAS, gas_copy, new_gas
from bench.instruments.lambda_meter import Constants as MeterConstants
from bench.instruments.lambda_meter import Coeffs as MeterCoeffs
from bench.instruments.lambda_meter import State as MeterState
from bench.instruments.lambda_meter import Outputs as MeterOutputs
from bench.instruments.lambda_meter import lambda_step
from bench.numerics.delay import delay_fill, delay_lerp1, delay_locate, delay_push, new_header
from bench.numerics.ring import new_ring



DELAY_MODELS = ("plug_flow", "constant")
METER_CLIPS = ("input", "output")


@dataclass(frozen=True)
class PathParams:
    """Parameters of the lambda path. Defaults are the bench's (thesis app. E baseline; E = estimate)."""

    x: float = 0.3  # film fraction X at p_ref (thesis app. E)
    tau_s: float = 1.0  # film evaporation time constant at p_ref, n_ref (thesis app. E)
    sensor_tau_s: float = 0.1  # E: broadband meter first-order lag
    transport_delay_s: float = 0.05  # E: port -> sensor plug-flow delay at the reference exhaust flow
    dead_time_s: float = 0.02  # E: meter processing + logging
    fuel_scale: float = 1.0  # true fuel / logged (or metered) fuel
    fuel_scale_per_kPa: float = 0.0  # load dependence: scale x (1 + this x (p - p_ref)); an air-model (eta_v) error
    x_per_kPa: float = 0.0  # dX/dp
    tau_map_exponent: float = 0.0  # a
    tau_speed_exponent: float = 0.0  # b
    p_ref_kPa: float = 50.0
    speed_ref_rpm: float = 2000.0
    injector_dead_time_ms: float = 0.0  # pulse-width logs only: opening time inside the pulse width
    meter_min: float = 0.65  # the logging meter's measuring range (lambda_meter: LSU 4.9 0.65 .. air)
    meter_max: float = 10.0
    delay_model: str = "plug_flow"  # port -> sensor: "plug_flow" (delay ~ 1 / exhaust flow) or "constant" (s)
    meter_clips: str = "input"  # the range clips the meter's input (before its lag, as lambda_meter) or "output"

    def with_vector(self, names: tuple[str, ...], values: np.ndarray) -> "PathParams":
        return replace(self, **{n: float(v) for n, v in zip(names, values)})

    def as_dict(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class EcuModel:
    """The bench ECU's metering, used when a log has no injected fuel (SPEC 3 fuel path)."""

    afs: float
    eta_v_error: float = 1.0
    closed_loop: bool = False
    ramp_per_s: float = 0.1
    jump: float = 0.02
    limit: float = 0.25
    switch_tau_s: float = 0.1  # switching sensor lag (eq. 5.19)
    switch_lambda: float = 1.0


def _ecu_record(afs: float, ec: EcuModel):
    """The engine's ECU record for the model ECU (speed density, no enrichment, no cut-off)."""
    return record(ecu_m.ECU, afs=afs, hot_wire=0, hot_wire_tau_s=1.0, eta_v_error=ec.eta_v_error, fuel_scale=1.0,
                  closed_loop=1 if ec.closed_loop else 0, ramp_per_s=ec.ramp_per_s, jump=ec.jump, limit=ec.limit,
                  sensor_tau_s=ec.switch_tau_s, switch_lambda=ec.switch_lambda, enrichment=0, enrichment_tau_s=1.0,
                  fuel_cut=0)


@njit(cache=True, _nrt=False)
def _simulate(t, omega, p_kPa, m_air, m_inj, use_ecu, fuel_scale, fs_slope, p_ref_kPa, afs, film, film_c, e, e_c,
              est, pipe, constant_delay, dead_time_s, sensor_tau_s, clip_output, meter_min, meter_max, cyc_c,
              cyc_rows, cyc_hdr, exh_c, exh_v, exh_hdr, dl_c, dl_v, dl_hdr, charge, port, ms, mk, mc, mq, mq_hdr, my,
              mu, mku, mqu, mqu_hdr, myu, lam_cyl, lam_port, lam_at_sensor, lam_meter, m_fc, lam_free, unclipped):
    n = t.shape[0]
    theta = 0.0
    vex = 0.0  # the transport line's coordinate: exhaust mass that has left the port (kg), or time (s)
    dt = 0.0
    dt_c = -1.0
    film_kg = 0.0
    flow_prev = 0.0
    back = 0.0
    dl_step = max(dead_time_s, 1e-6) / EXHAUST_ROWS_PER_VOLUME  # row spacing of the dead-time line
    for k in range(n):
        p_Pa = p_kPa[k] * 1e3
        fs = fuel_scale * max(1.0 + fs_slope * (p_kPa[k] - p_ref_kPa), 0.05)
        if k == 0:  # the settled state of the first sample (the ECU's: bench.engine.ecu.settle)
            if use_ecu:
                e.fuel_scale = fs
                fi = ecu_m.settle(est, e, e_c, m_air[0], LAMBDA_MAX)
            else:
                fi = max(m_inj[0] * fs, 0.0)
            film_kg = fuel_film.film_steady_kg(fi, p_Pa, omega[0], film)
            fc = fi
        else:
            dt = t[k] - t[k - 1]
            if dt != dt_c:  # the per-step coefficients of the film, the ECU and the meter
                fuel_film.film_coeffs(film, film_c, dt)
                ecu_m.ecu_coeffs(e, e_c, dt)
                mc.lag = 1.0 - math.exp(-dt / sensor_tau_s)
                # the lag holds its input over the step: the held value that gives the exact response
                # to an input linear over the step lies w of the step in (1/2 for tau >> dt, 1 for << dt)
                back = (1.0 - (1.0 / mc.lag - sensor_tau_s / dt)) * dt
                dt_c = dt
            if use_ecu:
                e.fuel_scale = fs
                fi = ecu_m.injection_kgps(est, e, ecu_m.air_estimate_kgps(est, e, e_c, m_air[k], m_air[k]), False, False)
            else:
                fi = max(m_inj[k] * fs, 0.0)
            film_kg, fc = fuel_film.film_step(film_kg, fi, p_Pa, omega[k], dt, film, film_c)
        m_fc[k] = fc
        lam = charge_lambda(m_air[k], fc, afs, LAMBDA_MAX)
        lam_cyl[k] = lam
        charge.lambda_ = lam
        charge.mass_flow_kgps = m_air[k] + fc
        if k == 0:
            delay_fill(cyc_c, cyc_hdr, 0.0, 8.0 * math.pi)
            gas_copy(cyc_rows[0], charge)
            gas_copy(cyc_rows[1], charge)
            delay_fill(exh_c, exh_hdr, 0.0, 2.0 * pipe + 1e-9)
            exh_v[0] = lam
            exh_v[1] = lam
            delay_fill(dl_c, dl_hdr, 0.0, 2.0 * dead_time_s + 1.0)
            dl_v[0] = lam
            dl_v[1] = lam
            gas_copy(port, charge)
            flow_prev = port.mass_flow_kgps
            r0 = min(max(lam, meter_min), meter_max)
            ms.reading = lam if clip_output else r0
            ms.held = ms.reading
            mu.reading = lam
            mu.held = lam
            lam_free[0] = lam
            lam_port[0] = lam
            lam_at_sensor[0] = lam
            lam_meter[0] = r0
            continue
        # Every value of step k stands for the time t[k] at its end (the film's cylinder fuel over a
        # step with the inputs of sample k held is the fuel at t[k] to second order), so each delay
        # line is pushed at the coordinate of t[k] and read, interpolated, at that coordinate less
        # the delay: the step size does not shift the delays.
        # engine cycle on the crank angle (the crank advanced here, trapezoidal in the speed)
        theta += 0.5 * (omega[k - 1] + omega[k]) * dt
        lambda_path.cycle_delay(cyc_c, cyc_rows, cyc_hdr, theta, omega[k], 0.0, charge, port)
        lam_port[k] = port.lambda_
        # port -> sensor: plug flow on the exhaust mass (rho held constant), or a constant time
        if constant_delay:
            vex, ls = lambda_path.plug_flow(exh_c, exh_v, exh_hdr, vex, 1.0, dt, port.lambda_, pipe)
        else:
            flow = port.mass_flow_kgps
            vex, ls = lambda_path.plug_flow(exh_c, exh_v, exh_hdr, vex, 0.5 * (flow_prev + flow), dt, port.lambda_,
                                            pipe)
            flow_prev = flow
        lam_at_sensor[k] = ls
        if use_ecu:  # the ECU's switching sensor and controller (app. E)
            ecu_m.lambda_control(est, e, e_c, ls, dt, True)
        # the meter's dead time on a time line, read interpolated where the held input of the lag is
        # exact, then the meter itself (its own dead time 0 here: the clip, the first-order lag)
        tk = t[k] - t[0]
        i = delay_push(dl_c, dl_hdr, tk, dl_step)
        dl_v[i] = ls
        held = delay_lerp1(dl_v, delay_locate(dl_c, dl_hdr, tk - dead_time_s - back))
        lambda_step(t[k - 1], dt, ms, mk, mc, mq, mq_hdr, my, held)
        lam_meter[k] = min(max(ms.reading, meter_min), meter_max) if clip_output else ms.reading
        if unclipped:  # the same meter without its range: where the two differ, the reading depends on it
            lambda_step(t[k - 1], dt, mu, mku, mc, mqu, mqu_hdr, myu, held)
            lam_free[k] = mu.reading


@dataclass
class Trace:
    """Simulated signals on the simulation grid."""

    t_s: np.ndarray
    lambda_cylinder: np.ndarray
    lambda_port: np.ndarray
    lambda_at_sensor: np.ndarray
    lambda_meter: np.ndarray
    fuel_cylinder_kgps: np.ndarray
    lambda_meter_unclipped: np.ndarray  # the same meter without its measuring range


def simulate(t_s: np.ndarray, omega_radps: np.ndarray, map_kPa: np.ndarray, air_kgps: np.ndarray,
             fuel_kgps: np.ndarray | None, pp: PathParams, m_ref_kgps: float, afs: float,
             ecu: EcuModel | None = None, unclipped: bool = True) -> Trace:
    """Run the lambda path on an increasing grid; ``fuel_kgps=None`` uses ``ecu``. ``unclipped=False``
    leaves ``Trace.lambda_meter_unclipped`` unset (NaN) and saves its time."""
    t = np.ascontiguousarray(t_s, float)
    n = t.shape[0]
    if n < 2:
        raise ValueError("simulate needs at least two time stamps")
    use_ecu = fuel_kgps is None
    if use_ecu and ecu is None:
        raise ValueError("no injected fuel given and no ECU model to meter it")
    ec = ecu or EcuModel(afs=afs)
    fuel = np.zeros(n) if use_ecu else np.ascontiguousarray(fuel_kgps, float)
    film = record(fuel_film.FILM, x=pp.x, x_per_Pa=pp.x_per_kPa * 1e-3, p_ref_Pa=pp.p_ref_kPa * 1e3, tau_s=pp.tau_s,
                  speed_ref_rpm=pp.speed_ref_rpm, tau_map_exponent=pp.tau_map_exponent,
                  tau_speed_exponent=pp.tau_speed_exponent)
    e = _ecu_record(afs, ec)
    if pp.delay_model not in DELAY_MODELS:
        raise ValueError(f"delay_model {pp.delay_model!r}: allowed: {', '.join(DELAY_MODELS)}")
    if pp.meter_clips not in METER_CLIPS:
        raise ValueError(f"meter_clips {pp.meter_clips!r}: allowed: {', '.join(METER_CLIPS)}")
    constant = pp.delay_model == "constant"
    clip_output = pp.meter_clips == "output"
    mq, mq_hdr = new_ring(16)  # the meter's own dead time is 0 here: its queue never holds a row
    # the meter clips its input (the bench's meter) or, for an output range, nothing before its lag
    lo, hi = (0.0, 1e3) if clip_output else (pp.meter_min, pp.meter_max)
    mk = record(MeterConstants, lambda_min=lo, lambda_max=hi, dead_time_s=0.0, resolution=0.0)
    mc = record(MeterCoeffs)
    mku = record(MeterConstants, lambda_min=0.0, lambda_max=1e3, dead_time_s=0.0, resolution=0.0)
    mqu, mqu_hdr = new_ring(16)
    out = [np.empty(n) for _ in range(5)] + [np.full(n, np.nan)]
    pipe = pp.transport_delay_s if constant else pp.transport_delay_s * m_ref_kgps
    _simulate(t, np.ascontiguousarray(omega_radps, float), np.ascontiguousarray(map_kPa, float),
              np.ascontiguousarray(air_kgps, float), fuel, use_ecu, pp.fuel_scale, pp.fuel_scale_per_kPa,
              pp.p_ref_kPa, afs, film, record(fuel_film.FILM_COEFFS), e, record(ecu_m.ECU_COEFFS),
              record(ecu_m.ECU_STATE), max(pipe, 0.0), constant, max(pp.dead_time_s, 0.0), pp.sensor_tau_s,
              clip_output, pp.meter_min, pp.meter_max,
              np.zeros(CYCLE_ROWS), np.zeros(CYCLE_ROWS, GAS).view(np.recarray), new_header(), np.zeros(EXHAUST_ROWS),
              np.zeros(EXHAUST_ROWS), new_header(), np.zeros(EXHAUST_ROWS), np.zeros(EXHAUST_ROWS), new_header(),
              new_gas(), new_gas(), record(MeterState), mk, mc, mq, mq_hdr, record(MeterOutputs), record(MeterState),
              mku, mqu, mqu_hdr, record(MeterOutputs), *out, unclipped)
    return Trace(t, out[0], out[1], out[2], out[3], out[4], out[5])


@njit(cache=True)
def _quasi_stationary(air, fuel, use_ecu, fuel_scale, afs, e, c, st, out):
    for k in range(air.shape[0]):
        if use_ecu:  # the open-loop ECU's settled command (eq. 5.14)
            e.fuel_scale = fuel_scale[k]
            fi = ecu_m.settle(st, e, c, air[k], LAMBDA_MAX)
        else:
            fi = fuel[k] * fuel_scale[k]
        out[k] = charge_lambda(air[k], fi, afs, LAMBDA_MAX)  # eq. 5.15


def quasi_stationary(air_kgps: np.ndarray, fuel_kgps: np.ndarray | None, fuel_scale, afs: float,
                     eta_v_error: float = 1.0) -> np.ndarray:
    """The map-only baseline: lambda = m_air / (AFs m_fuel) (eq. 5.15, the engine's
    ``charge_lambda``) with no film, no delays, no sensor; without logged fuel the fuel is the
    open-loop ECU's (``bench.engine.ecu``). ``fuel_scale``: a number or an array per sample."""
    air = np.ascontiguousarray(air_kgps, float)
    fuel = np.zeros(air.shape) if fuel_kgps is None else np.ascontiguousarray(fuel_kgps, float)
    fs = np.ascontiguousarray(np.broadcast_to(np.asarray(fuel_scale, float), air.shape))
    e = _ecu_record(afs, EcuModel(afs=afs, eta_v_error=eta_v_error))
    out = np.empty(air.shape)
    _quasi_stationary(air, fuel, fuel_kgps is None, fs, afs, e, record(ecu_m.ECU_COEFFS), record(ecu_m.ECU_STATE),
                      out)
    return out
