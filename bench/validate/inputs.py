"""From a log to the lambda path's inputs: air, fuel, speed, MAP on a simulation grid (SPEC 12).

* **Air into the cylinders**, by the first source that applies (``air = "auto"``):
  speed density from manifold pressure and speed (eq. 5.4-5.5, 5.7, the engine's own
  eta_v; corrected by the logged manifold temperature when the log has it), else the
  throttle model (eq. 5.1-5.8: throttle flow, manifold filling, pumping) from the throttle
  angle, else a logged port air flow. ``"logged"`` takes ``engine.air_flow_gps``.
* **Injected fuel** (``fuel = "auto"``): a logged fuel mass flow (``engine.fuel_injected_gps``),
  else the pulse width (``ecu.pulse_width_ms``) times the injector constant
  (m_f = n_cyl x injections per cycle x flow x (PW - dead time) x n / 120), else the model's
  own ECU metering.
* **Which samples count**: logged lambda finite and inside the valid range (the sensor's rails
  are cut off), engine running, no fuel cut-off within the hold-off before, not within the
  hold-off after a hole in the log, not in the warm-up at the start. Each rule's option is
  named in ``Inputs.exclusion_hints``; when no sample is left, the error says how many each
  rule removed and which option (``--set validate.KEY=...`` or the column map's ``[validate]``)
  changes it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from bench._jit import njit
from bench.config import ConfigError, build, rng
from bench.engine import air_path
from bench.engine.model import SIEngine
from bench.numerics.interp import interp_w
from bench.params import BenchParams
from bench.review.column_map import InjectorParams, ValidateOptions, parse_options
from bench.review.logs import Log

LAMBDA_CHANNELS = ("lambda_meter.lambda", "ecu.lambda_sensor", "engine.lambda")
AIR_SOURCES = ("auto", "speed_density", "throttle", "logged")
FUEL_SOURCES = ("auto", "logged", "pulse_width", "ecu")


@dataclass
class Inputs:
    """Everything the lambda path and the metrics need, on the log's and the simulation's times."""

    log_name: str
    t_s: np.ndarray  # log time stamps
    lambda_log: np.ndarray
    lambda_signal: str
    valid: np.ndarray  # bool per log sample
    excluded: dict[str, int]
    air_log_kgps: np.ndarray  # on log times (baseline)
    fuel_log_kgps: np.ndarray | None
    grid_t_s: np.ndarray
    omega_radps: np.ndarray
    map_kPa: np.ndarray
    air_kgps: np.ndarray
    fuel_kgps: np.ndarray | None  # None: the ECU meters
    m_ref_kgps: float  # reference exhaust flow of the transport delay (median while running)
    afs: float
    sources: dict[str, str]
    gaps: list[tuple[float, float]]  # (t, length) of holes in the log
    # pulse-width fuel: m_f = coeff x max(PW - dead time, 0), so the dead time can be fitted
    pw_log_ms: np.ndarray | None = None
    pw_coeff_log: np.ndarray | None = None  # kg/s per ms of effective pulse width
    pw_grid_ms: np.ndarray | None = None
    pw_coeff_grid: np.ndarray | None = None
    dead_time_ms: float = 0.0
    #: per reason in ``excluded``: the option that changes the rule
    exclusion_hints: dict[str, str] = field(default_factory=dict)
    delay_model: str = "plug_flow"  # ValidateOptions.delay_model
    meter_clips: str = "input"  # ValidateOptions.meter_clips
    omega_log_radps: np.ndarray | None = None  # speed and MAP on the log's times (the grid's source)
    map_log_kPa: np.ndarray | None = None

    @property
    def step_s(self) -> float:
        """The simulation grid's step (the last one may be shorter)."""
        return float(self.grid_t_s[1] - self.grid_t_s[0]) if self.grid_t_s.size > 1 else math.nan

    def on_grid(self, step: float) -> "Inputs":
        """The same inputs on a simulation grid of ``step`` (the log's inputs interpolated onto it)."""
        t = self.t_s
        m = int(math.floor((t[-1] - t[0]) / step)) + 1
        grid = t[0] + np.arange(m) * step
        if grid[-1] < t[-1]:
            grid = np.append(grid, t[-1])
        pw = {}
        if self.pw_log_ms is not None:
            pw = dict(pw_grid_ms=np.interp(grid, t, self.pw_log_ms), pw_coeff_grid=np.interp(grid, t, self.pw_coeff_log))
        return replace(self, grid_t_s=grid, omega_radps=np.interp(grid, t, self.omega_log_radps),
                       map_kPa=np.interp(grid, t, self.map_log_kPa), air_kgps=np.interp(grid, t, self.air_log_kgps),
                       fuel_kgps=None if self.fuel_log_kgps is None else np.interp(grid, t, self.fuel_log_kgps), **pw)

    def fuel_at(self, dead_time_ms: float) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(fuel on the grid, fuel at the log's times) for an injector dead time."""
        if self.pw_log_ms is None or dead_time_ms == self.dead_time_ms:
            return self.fuel_kgps, self.fuel_log_kgps
        return (self.pw_coeff_grid * np.maximum(self.pw_grid_ms - dead_time_ms, 0.0),
                self.pw_coeff_log * np.maximum(self.pw_log_ms - dead_time_ms, 0.0))


@njit(cache=True)
def _speed_density(omega, p_Pa, a, tb, ve, out):
    """The engine's pumping flow (eq. 5.4-5.5, 5.7) at the logged speed and MAP; with a logged VE
    (``ve`` as long as ``omega``; else empty) the same law at eta_v = VE."""
    for k in range(omega.shape[0]):
        if ve.shape[0] > 0:
            out[k] = air_path.charge_flow_kgps(omega[k], p_Pa[k], ve[k], a)
        else:
            out[k] = air_path.pumping_flow_kgps(omega[k], p_Pa[k], interp_w(tb.eta_omega, tb.eta_wot, omega[k]), a)


@njit(cache=True)
def _throttle_model(t, omega, phi_deg, a, tb, p_out, air_out):
    """The engine's throttle and manifold (eq. 5.1-5.8) driven by the logged plate angle and speed."""
    # settle the manifold on the first sample (large backward-Euler steps), then follow it
    area0 = air_path.throttle_area_m2(phi_deg[0], a)
    wot0 = interp_w(tb.eta_omega, tb.eta_wot, omega[0])
    p = a.p_amb_Pa * 0.5
    for _ in range(50):
        p = air_path.solve_manifold(p, area0, omega[0], 10.0, a, wot0)[0]
    for k in range(t.shape[0]):
        wot = interp_w(tb.eta_omega, tb.eta_wot, omega[k])
        if k > 0:
            p = air_path.solve_manifold(p, air_path.throttle_area_m2(phi_deg[k], a), omega[k], t[k] - t[k - 1], a,
                                        wot)[0]
        p_out[k] = p
        air_out[k] = air_path.pumping_flow_kgps(omega[k], p, wot, a)


def _fill(t: np.ndarray, v: np.ndarray, name: str, log: Log) -> np.ndarray:
    ok = np.isfinite(v)
    if ok.sum() < 2:
        left = log.rejected.get(name, {})
        why = (" (" + ", ".join(f"{n} values {w}" for w, n in left.items()) + " were left out by the log check; "
               "a column map's valid_min / valid_max, or its scale and unit, change that)") if left else ""
        raise ConfigError(f"{log.source or log.name}: channel {name} holds fewer than two usable numbers{why}")
    return np.interp(t, t[ok], v[ok])


def lambda_signal(log: Log) -> str:
    name = next((s for s in LAMBDA_CHANNELS if s in log.channels), None)
    if name is None:
        raise ConfigError(
            f"{log.source or log.name}: the log has no lambda channel; validation compares against one of "
            f"{', '.join(LAMBDA_CHANNELS)} (a foreign log maps its column to it, e.g. "
            f"[channels.\"lambda_meter.lambda\"] column = \"afr1\", unit = \"AFR\", afr_stoich = 14.7); "
            f"channels in the log: {', '.join(sorted(log.channels)) or '(none)'}")
    return name


RAIL_PILE_UP = 3.0  # a rail's value holds at least this many times the samples of the next value inward


def _rails(lam: np.ndarray, frac: float) -> tuple[float, float]:
    """(floor, ceiling) of the values the sensor sits on, else (-inf, inf): the lowest (highest)
    logged value is a rail when the reading is held there -- that very value repeated in at least
    ``frac`` of the samples -- and piles up there: a meter at the end of its range collects every
    sample beyond it, so its value holds at least ``RAIL_PILE_UP`` times the samples of the next
    value inward, where a clean extremum thins out (a smooth peak's top level in a log of
    resolution q holds at most 2.4 times its neighbour's). Only the samples at the rail are
    cut; the neighbourhood of a clean log's extremes is not a rail."""
    fin = lam[np.isfinite(lam)]
    if fin.size == 0 or frac <= 0:
        return -math.inf, math.inf
    values, counts = np.unique(fin, return_counts=True)

    def rail(i: int, inward: int) -> bool:
        n = counts[i]
        return n >= 2 and n >= frac * fin.size and (values.size == 1 or n >= RAIL_PILE_UP * counts[inward])

    floor = float(values[0]) if rail(0, min(1, values.size - 1)) else -math.inf
    ceil = float(values[-1]) if rail(-1, max(-2, -values.size)) else math.inf
    return floor, ceil


def _holdoff_after(t: np.ndarray, events: np.ndarray, holdoff: float) -> np.ndarray:
    """True for samples within ``holdoff`` after (and at) any event sample."""
    out = np.zeros(t.shape, bool)
    if holdoff <= 0 or not events.any():
        return events.copy()
    te = t[events]
    # last event time at or before each sample
    idx = np.searchsorted(te, t, side="right") - 1
    has = idx >= 0
    out[has] = t[has] - te[idx[has]] <= holdoff
    return out


def meter_hint(lo: float, hi: float) -> str:
    """How a user declares the range of the meter that made the log (the model's is ``lo .. hi``)."""
    return ("declare the range of the meter that made the log: --set lambda_meter.lambda_min=... / "
            "lambda_meter.lambda_max=..., or lambda_min / lambda_max in the column map's "
            f"[validate.parameters.lambda_meter] table (now {lo:g} .. {hi:g}), and where its range acts with "
            "meter_clips = \"input\" | \"output\" in the column map's [validate] table")


def prepare(log: Log, params: BenchParams, opt: ValidateOptions) -> Inputs:
    """The inputs of the lambda path for ``log`` under the engine ``params``."""
    src = log.source or log.name
    if len(log) < 3:
        raise ConfigError(f"{src}: {len(log)} samples; too short to validate against (need a few seconds of data)")
    t = log.time_s
    lam_name = lambda_signal(log)
    lam = log.channels[lam_name].copy()
    ch = log.channels
    if "engine.speed_rpm" not in ch:
        raise ConfigError(f"{src}: no engine.speed_rpm channel; validation drives the model with the logged speed; "
                          f"channels: {', '.join(sorted(ch))}")
    eng = SIEngine(params.engine)
    a, tb, afs = eng.constants.air, eng.tables, eng.afs
    rpm = _fill(t, ch["engine.speed_rpm"], "engine.speed_rpm", log)
    omega_log = np.maximum(rpm, 0.0) * math.pi / 30.0

    # ---- air
    air = opt.air
    if air == "auto":
        air = ("speed_density" if "engine.map_kPa" in ch else "throttle" if "throttle.angle_deg" in ch
               else "logged" if "engine.air_flow_gps" in ch else "")
        if not air:
            raise ConfigError(f"{src}: no input for the air path: need engine.map_kPa (speed density), "
                              f"throttle.angle_deg (throttle model) or engine.air_flow_gps; channels: {', '.join(sorted(ch))}")
    need = {"speed_density": "engine.map_kPa", "throttle": "throttle.angle_deg", "logged": "engine.air_flow_gps"}[air]
    if need not in ch:
        raise ConfigError(f"{src}: air = {air!r} needs channel {need}, which the log does not have; "
                          f"allowed air sources: {', '.join(AIR_SOURCES)}")
    if air == "speed_density":
        map_log = _fill(t, ch["engine.map_kPa"], "engine.map_kPa", log)
        air_log = np.empty(len(t))
        ve, eta_desc = np.zeros(0), ""
        if opt.eta_v == "logged":
            if "ecu.ve_pct" not in ch:
                raise ConfigError(f"{src}: eta_v = 'logged' needs channel ecu.ve_pct (the ECU's VE in use); "
                                  "map the log's VE column to it, or use eta_v = 'model'")
            ve = _fill(t, ch["ecu.ve_pct"], "ecu.ve_pct", log) * 1e-2
            eta_desc = ", eta_v = ecu.ve_pct"
        _speed_density(omega_log, map_log * 1e3, a, tb, np.ascontiguousarray(ve, float), air_log)
        if "engine.manifold_temperature_K" in ch:  # rho = p / (R T) with the logged charge temperature
            tman = _fill(t, ch["engine.manifold_temperature_K"], "engine.manifold_temperature_K", log)
            air_log *= a.t_man_K / np.clip(tman, 200.0, 500.0)
        air_desc = "speed density (engine.map_kPa, engine.speed_rpm" + (
            ", engine.manifold_temperature_K" if "engine.manifold_temperature_K" in ch else "") + eta_desc + ")"
    elif air == "throttle":
        phi = _fill(t, ch["throttle.angle_deg"], "throttle.angle_deg", log)
        map_log, air_log = np.empty(len(t)), np.empty(len(t))
        _throttle_model(t, omega_log, phi, a, tb, map_log, air_log)
        map_log = map_log * 1e-3
        air_desc = "throttle model (throttle.angle_deg, engine.speed_rpm)"
    else:
        air_log = _fill(t, ch["engine.air_flow_gps"], "engine.air_flow_gps", log) * 1e-3
        map_log = (_fill(t, ch["engine.map_kPa"], "engine.map_kPa", log) if "engine.map_kPa" in ch
                   else np.full(len(t), params.engine.wall_wetting.p_ref_kPa))
        air_desc = "logged (engine.air_flow_gps)"

    # ---- fuel
    fuel = opt.fuel
    inj = opt.injector
    if fuel == "auto":
        fuel = ("logged" if "engine.fuel_injected_gps" in ch else
                "pulse_width" if "ecu.pulse_width_ms" in ch and inj.flow_gps > 0 else "ecu")
    fuel_log: np.ndarray | None
    if fuel == "logged":
        if "engine.fuel_injected_gps" not in ch:
            raise ConfigError(f"{src}: fuel = 'logged' needs channel engine.fuel_injected_gps; allowed: {', '.join(FUEL_SOURCES)}")
        fuel_log = _fill(t, ch["engine.fuel_injected_gps"], "engine.fuel_injected_gps", log) * 1e-3
        fuel_desc = "logged (engine.fuel_injected_gps)"
    elif fuel == "pulse_width":
        if "ecu.pulse_width_ms" not in ch:
            raise ConfigError(f"{src}: fuel = 'pulse_width' needs channel ecu.pulse_width_ms; allowed: {', '.join(FUEL_SOURCES)}")
        if inj.flow_gps <= 0:
            raise ConfigError(f"{src}: fuel = 'pulse_width' needs validate.injector.flow_gps > 0 (static flow per injector, g/s) "
                              "in the column map's [validate.injector] table")
        pw = _fill(t, ch["ecu.pulse_width_ms"], "ecu.pulse_width_ms", log)
        ncyl = inj.cylinders or params.engine.geometry.cylinders
        cycles_per_s = rpm / 120.0
        pw_coeff = ncyl * inj.injections_per_cycle * inj.flow_gps * 1e-3 * 1e-3 * cycles_per_s
        fuel_log = pw_coeff * np.maximum(pw - inj.dead_time_ms, 0.0)
        fuel_desc = (f"pulse width (ecu.pulse_width_ms) x {ncyl} cyl x {inj.injections_per_cycle:g}/cycle x "
                     f"{inj.flow_gps:g} g/s, dead time {inj.dead_time_ms:g} ms")
    else:
        fuel_log = None
        ecu = params.engine.ecu
        fuel_desc = (f"model ECU (speed density x eta_v_error {ecu.eta_v_error:g}, fuel_scale, closed loop "
                     f"{'on' if ecu.lambda_control.enabled else 'off'})")

    # ---- which samples count (each left-out sample is counted under the first rule that takes it)
    excluded: dict[str, int] = {}
    hints: dict[str, str] = {}
    valid = np.ones(len(t), bool)

    def drop(reason: str, mask: np.ndarray, hint: str) -> None:
        nonlocal valid
        new = mask & valid
        excluded[reason] = int(new.sum())
        hints[reason] = hint
        valid &= ~mask

    where = "the column map's [validate] table"
    floor, ceil = _rails(lam, opt.rail_fraction)
    left = sum(log.rejected.get(lam_name, {}).values())
    out_of_range = any("valid range" in w for w in log.rejected.get(lam_name, {}))
    drop("lambda missing" + (" (empty, or left out by the log check)" if left else ""), ~np.isfinite(lam),
         f"the log's {lam_name} column" + (f"; {left} of its values were left out as not plausible (see the log check)"
                                           if left else "")
         + ("; an AFR logged as lambda? map it with unit = \"AFR\" and afr_stoich" if out_of_range else ""))
    lam_f = np.where(np.isfinite(lam), lam, np.nan)
    fin = lam_f[np.isfinite(lam_f)]
    span = f"; the logged lambda spans {fin.min():.3g} .. {fin.max():.3g}" if fin.size else ""
    afr = ("; an AFR logged as lambda? map it with unit = \"AFR\" and afr_stoich"
           if fin.size and np.median(fin) >= 8.0 else "")
    with np.errstate(invalid="ignore"):
        drop(f"lambda outside [{opt.lambda_min:g}, {opt.lambda_max:g}]", (lam_f < opt.lambda_min) | (lam_f > opt.lambda_max),
             f"--set validate.lambda_min=... / validate.lambda_max=..., or lambda_min / lambda_max in {where}{span}{afr}")
        drop("lambda on a sensor rail", (lam_f <= floor) | (lam_f >= ceil),
             f"--set validate.rail_fraction=0 to turn the rail check off, or rail_fraction in {where}; the lowest or "
             f"highest logged value, held in {opt.rail_fraction:g} of the samples or more and {RAIL_PILE_UP:g} times as "
             "often as the next value inward, is a sensor rail")
    # the model's meter saturates where the logging meter does (lambda_meter.lambda_min/max: the
    # instrument that made the log); a logged value beyond that range is one the model cannot read.
    # (The samples whose model reading depends on the saturation at all are left out by the fit:
    # bench.validate.fit.saturated.)
    m_lo, m_hi = params.lambda_meter.lambda_min, params.lambda_meter.lambda_max
    with np.errstate(invalid="ignore"):
        beyond = (lam_f < m_lo - 1e-9) | (lam_f > m_hi + 1e-9)
    drop(f"lambda beyond the meter's range [{m_lo:g}, {m_hi:g}]", beyond, meter_hint(m_lo, m_hi)
         + (f"; the log reads down to {np.nanmin(lam_f):.3g} / up to {np.nanmax(lam_f):.3g}: its meter reads "
            "further than the model's" if beyond.any() else ""))
    drop(f"engine not running (below {opt.min_speed_rpm:g} rpm)", rpm < opt.min_speed_rpm,
         f"--set validate.min_speed_rpm=..., or min_speed_rpm in {where}; the logged speed spans "
         f"{float(np.min(rpm)):.0f} .. {float(np.max(rpm)):.0f} rpm")
    drop(f"warm-up (first {opt.warmup_s:g} s)", t < t[0] + opt.warmup_s,
         f"--set validate.warmup_s=..., or warmup_s in {where}; the log is {t[-1] - t[0]:.3g} s long")
    dt = np.diff(t)
    med = float(np.median(dt)) if dt.size else 0.0
    hole = np.zeros(len(t), bool)
    gaps: list[tuple[float, float]] = []
    if med > 0:
        ig = np.flatnonzero(dt > opt.gap_factor * med)
        hole[ig + 1] = True
        gaps = [(float(t[i]), float(dt[i])) for i in ig]
    drop(f"within {opt.holdoff_s:g} s after a hole in the log", _holdoff_after(t, hole, opt.holdoff_s),
         f"--set validate.holdoff_s=... / validate.gap_factor=..., or holdoff_s / gap_factor in {where}; a hole "
         f"is a step longer than {opt.gap_factor:g} x the median step")
    if fuel_log is not None:
        cut = fuel_log * afs * 5.0 <= air_log  # lambda above 5: fuel cut-off (or next to it)
        if fuel == "pulse_width":  # the ECU's minimum pulse (overrun): fuel there hangs on the dead time
            running = rpm >= opt.min_speed_rpm
            pw_min = float(np.min(pw[running])) if running.any() else float(np.min(pw))
            cut |= pw <= pw_min + 0.1
        drop(f"within {opt.holdoff_s:g} s after fuel cut-off", _holdoff_after(t, cut, opt.holdoff_s),
             f"--set validate.holdoff_s=..., or holdoff_s in {where}; fuel cut-off is fuel below 1/5 of "
             f"stoichiometric{' or the smallest pulse width' if fuel == 'pulse_width' else ''}; --fuel chooses the fuel source")
    if not valid.any():
        raise ConfigError(f"{src}: no sample is left to compare: " + exclusion_text(len(t), excluded, hints))

    # ---- simulation grid
    step = min(opt.sim_dt_s, 0.5 * med) if med > 0 else opt.sim_dt_s  # at least two steps per log sample
    pw_extra = {}
    if fuel == "pulse_width":
        pw_extra = dict(pw_log_ms=pw, pw_coeff_log=pw_coeff, dead_time_ms=inj.dead_time_ms)
    run = rpm >= opt.min_speed_rpm
    exh = air_log + (fuel_log if fuel_log is not None else air_log / afs)
    m_ref = float(np.median(exh[run])) if run.any() else float(np.median(exh))
    if not m_ref > 0:
        raise ConfigError(f"{src}: the air path gives no flow while the engine runs; check the air and speed channels")
    e = np.empty(0)
    return Inputs(
        log_name=log.name, t_s=t, lambda_log=lam, lambda_signal=lam_name, valid=valid, excluded=excluded,
        air_log_kgps=air_log, fuel_log_kgps=fuel_log, grid_t_s=e, omega_radps=e, map_kPa=e,
        air_kgps=e, fuel_kgps=None, m_ref_kgps=m_ref, afs=afs, omega_log_radps=omega_log, map_log_kPa=map_log,
        sources={"lambda": lam_name, "air": air_desc, "fuel": fuel_desc}, gaps=gaps, exclusion_hints=hints,
        delay_model=opt.delay_model, meter_clips=opt.meter_clips, **pw_extra).on_grid(step)


def exclusion_text(n: int, excluded: dict[str, int], hints: dict[str, str]) -> str:
    """"of N samples, K were left out by ... (change with ...)", largest first."""
    parts = [f"{k}: {c} (change with {hints[k]})" if k in hints else f"{k}: {c}"
             for k, c in sorted(excluded.items(), key=lambda x: -x[1]) if c]
    return (f"of {n} samples, {sum(excluded.values())} were left out (each counted under the first rule that "
            "removes it) by " + "; ".join(parts) if parts else f"none of {n} samples was left out")
