"""Lambda logs with KNOWN parameters, made without the code ``bench validate`` fits with.

An independent implementation of the lambda path (thesis eq. 5.12-5.19) in plain numpy on a fine
time grid (0.2 ms by default), written from the equations and not from ``bench.validate.model``
or the engine's step functions, so a fit that recovers these parameters cannot do so by
construction:

* wall wetting: dm/dt = X u - m / tau, fuel into the cylinder m_fc = (1 - X) u + m / tau
  (second-order recursion, inputs averaged over each fine step);
* lambda in the cylinder = m_air / (AFs m_fc);
* engine-cycle delay on the crank angle: the gas leaving the cylinder at t was inducted when the
  crank stood 4 pi earlier (theta = integral of omega, inverted by interpolation);
* transport to the sensor, ``delay = "plug_flow"``: the gas at the sensor entered the pipe when the
  exhaust mass that has flowed since equals the pipe's content ``pipe_kg``; ``"constant"``: a fixed
  time ``transport_delay_s``;
* the meter: a dead time, a first-order lag tau_s and a measuring range [meter_min, meter_max] that
  clips its input (``saturation = "input"``, as the bench's meter) or its output (``"output"``, as
  the analogue output of a wideband controller); white noise and a display resolution on top.

The inputs are an air flow stepped between load levels through a manifold-like second-order
filter (tip-ins and tip-outs), the injected fuel metered to it (``fuel = air / AFs`` times a
slow calibration wobble and, optionally, trim steps), and a speed a dyno holds within about 1 %. The log is sampled at
``rate_Hz`` with bench signal names: ``engine.speed_rpm``, ``engine.air_flow_gps``,
``engine.fuel_injected_gps`` and ``lambda_meter.lambda``.

``truth["transport_delay_s"]`` of a plug-flow log is the pipe's delay at the log's median exhaust
flow (logged air + logged fuel while running), the reference ``bench validate`` reports it at.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

AFS = 14.6  # a gasoline stoichiometric air/fuel ratio; SynthSpec.afs sets the one used


@dataclass(frozen=True)
class SynthSpec:
    x: float = 0.3
    tau_s: float = 0.5
    sensor_tau_s: float = 0.12
    transport_delay_s: float = 0.08  # plug flow: at the median exhaust flow; constant: the delay itself
    dead_time_s: float = 0.02
    delay: str = "plug_flow"  # "plug_flow" | "constant"
    meter_min: float = 0.65
    meter_max: float = 10.0
    saturation: str = "input"  # "input" | "output"
    noise: float = 0.004  # white, lambda
    resolution: float = 0.001
    duration_s: float = 24.0
    rate_Hz: float = 100.0
    fine_dt_s: float = 2e-4
    speed_rpm: float = 2000.0
    levels_gps: tuple = (5.0, 15.0, 5.0, 19.0, 6.0, 13.0, 4.5, 17.0, 5.5, 14.0)
    hold_s: float = 2.4
    manifold_tau_s: float = 0.05
    wobble: float = 0.03  # slow fuel calibration wobble (fraction)
    fuel_steps: float = 0.0  # +- fraction of fuel trim steps (an injector-pulse test), every fuel_step_s
    fuel_step_s: float = 1.1
    seed: int = 0
    noise_seed: int | None = None  # the noise's own seed (default: from ``seed``, like the rest)
    afs: float = AFS  # stoichiometric air/fuel ratio of the fuel burnt
    extra: dict = field(default_factory=dict)


def _lag(u: np.ndarray, dt: float, tau: float, y0: float) -> np.ndarray:
    """First order y' = (u - y) / tau, input linear between samples (exact for that)."""
    a = math.exp(-dt / tau)
    # exact response to a ramp between samples: y1 = a y0 + (1 - a) u0 + (u1 - u0) (1 - (1 - a) tau / dt)
    c = 1.0 - (1.0 - a) * tau / dt
    y = np.empty_like(u)
    y[0] = y0
    yy = y0
    for i in range(1, u.size):  # plain loop: clear and independent (~0.1 s for 1e5 samples)
        yy = a * yy + (1.0 - a) * u[i - 1] + (u[i] - u[i - 1]) * c
        y[i] = yy
    return y


def _delay_by_coordinate(t: np.ndarray, coord: np.ndarray, back: float, values: np.ndarray) -> np.ndarray:
    """values at the time when the (increasing) coordinate stood ``back`` lower than now."""
    t_src = np.interp(coord - back, coord, t)
    return np.interp(t_src, t, values)


def generate(spec: SynthSpec) -> tuple[dict, dict]:
    """(log, truth): ``log`` maps ``time_s`` and the bench signal names to arrays at ``rate_Hz``;
    ``truth`` holds X, tau, sensor tau, the transport delay (see the module text) and the rest."""
    rng = np.random.default_rng(spec.seed)
    pre = 3.0  # settled history before the log starts
    h = spec.fine_dt_s
    t = np.arange(-pre, spec.duration_s + 0.5, h)
    # ---- inputs: load steps through a second-order "manifold", a dyno-held speed, metered fuel
    n_lv = len(spec.levels_gps)
    # hold times jittered per seed so the transients fall at different phases of the log sampling
    holds = spec.hold_s * (1.0 + 0.15 * rng.uniform(-1.0, 1.0, n_lv))
    edges = np.concatenate(([-pre - 1.0], np.cumsum(holds)))
    k = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, n_lv - 1)
    target = np.asarray(spec.levels_gps, float)[k] * 1e-3
    air = _lag(_lag(target, h, spec.manifold_tau_s, target[0]), h, spec.manifold_tau_s, target[0])
    rpm = spec.speed_rpm * (1.0 - 0.01 * (air - air.mean()) / max(air.std(), 1e-12) * 0.5)
    omega = rpm * math.pi / 30.0
    trim = spec.wobble * np.sin(2.0 * math.pi * t / 5.3 + rng.uniform(0, 2 * math.pi))
    if spec.fuel_steps:
        phase = rng.uniform(0.0, spec.fuel_step_s)
        steps = spec.fuel_steps * np.where(np.floor((t + phase) / spec.fuel_step_s) % 2 == 0, 1.0, -1.0)
        # an ECU's trim moves over a few engine cycles: smooth enough for the log's sampling to carry it
        trim = trim + _lag(_lag(steps, h, 0.02, steps[0]), h, 0.02, steps[0])
    fuel = air / spec.afs * (1.0 + trim)
    # ---- wall wetting
    a = math.exp(-h / spec.tau_s)
    b = spec.x * spec.tau_s * (1.0 - a)
    um = 0.5 * (fuel[1:] + fuel[:-1])
    m = np.empty_like(fuel)
    m[0] = spec.x * spec.tau_s * fuel[0]
    mm = m[0]
    for i in range(1, t.size):
        mm = a * mm + b * um[i - 1]
        m[i] = mm
    fc = (1.0 - spec.x) * fuel + m / spec.tau_s
    lam_cyl = air / (spec.afs * fc)
    exh_cyl = air + fc
    # ---- engine cycle on the crank angle
    theta = np.concatenate(([0.0], np.cumsum(0.5 * (omega[1:] + omega[:-1]) * h)))
    lam_port = _delay_by_coordinate(t, theta, 4.0 * math.pi, lam_cyl)
    exh_port = _delay_by_coordinate(t, theta, 4.0 * math.pi, exh_cyl)
    # ---- transport to the sensor
    t_log = np.arange(0.0, spec.duration_s, 1.0 / spec.rate_Hz)
    i_log = np.round((t_log + pre) / h).astype(int)
    air_log, fuel_log = air[i_log], fuel[i_log]
    m_ref = float(np.median(air_log + fuel_log))
    if spec.delay == "plug_flow":
        vol = np.concatenate(([0.0], np.cumsum(0.5 * (exh_port[1:] + exh_port[:-1]) * h)))
        pipe_kg = spec.transport_delay_s * m_ref
        lam_sens = _delay_by_coordinate(t, vol, pipe_kg, lam_port)
    elif spec.delay == "constant":
        lam_sens = np.interp(t - spec.transport_delay_s, t, lam_port)
    else:
        raise ValueError(f"delay {spec.delay!r}")
    # ---- the meter
    lam_d = np.interp(t - spec.dead_time_s, t, lam_sens)
    if spec.saturation == "input":
        lam_d = np.clip(lam_d, spec.meter_min, spec.meter_max)
    y = _lag(lam_d, h, spec.sensor_tau_s, lam_d[0])
    if spec.saturation == "output":
        y = np.clip(y, spec.meter_min, spec.meter_max)
    nrng = rng if spec.noise_seed is None else np.random.default_rng([spec.seed, spec.noise_seed])
    lam_log = y[i_log] + spec.noise * nrng.standard_normal(t_log.size)
    if spec.resolution > 0:
        lam_log = np.round(lam_log / spec.resolution) * spec.resolution
    lam_log = np.clip(lam_log, spec.meter_min, spec.meter_max)  # a reading never leaves the range
    log = {"time_s": t_log, "engine.speed_rpm": rpm[i_log], "engine.air_flow_gps": air_log * 1e3,
           "engine.fuel_injected_gps": fuel_log * 1e3, "lambda_meter.lambda": lam_log}
    truth = {"x": spec.x, "tau_s": spec.tau_s, "sensor_tau_s": spec.sensor_tau_s,
             "transport_delay_s": spec.transport_delay_s, "fuel_scale": 1.0, "dead_time_s": spec.dead_time_s,
             "m_ref_kgps": m_ref, "lambda_probe_min": float(lam_d[i_log].min()),
             "lambda_true_min": float(y[i_log].min())}
    return log, truth


def as_log(log: dict, name: str = "synth"):
    """The generated log as a ``bench.review.logs.Log`` (what ``load_log`` returns)."""
    from bench.review.logs import Log

    t = log["time_s"]
    return Log(name, t, {k: np.asarray(v, float) for k, v in log.items() if k != "time_s"}, source=name)


def write_csv(log: dict, path) -> None:
    """A bench CSV (first column ``time_s``, bench signal names): ``bench validate PATH`` reads it."""
    names = list(log)
    rows = np.column_stack([log[n] for n in names])
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(",".join(names) + "\n")
        for r in rows:
            fh.write(",".join(f"{v:.9g}" for v in r) + "\n")


# ---------------------------------------------------------------- the recovery scenarios
RICH_LEVELS_GPS = (4.0, 18.0, 4.0, 20.0, 4.5, 19.0, 4.0, 20.0, 4.5, 18.0)  # tip-outs rich to lambda ~0.6
SHORT = dict(duration_s=16.0, hold_s=1.4)  # 16 s logs for the tests (about 10 transients)

#: name -> (generator spec, ValidateOptions fields, bench --set items, what it shows). Used by
#: tests/test_validate_unbiased.py and scripts/validate_recovery.py. ``air = "logged"`` everywhere:
#: the logs carry the port air flow and no MAP.
SCENARIOS: dict[str, tuple[dict, dict, list[str], str]] = {
    "plug_flow": ({}, {}, [], "plug-flow transport, LSU-range meter, lean tip-ins and rich tip-outs"),
    "rich_tip_outs": (dict(meter_min=0.5, levels_gps=RICH_LEVELS_GPS), {}, [],
                      "(a) the log's meter reads down to 0.5, the model's (undeclared) to 0.65"),
    "rich_tip_outs_declared": (dict(meter_min=0.5, levels_gps=RICH_LEVELS_GPS), {}, ["lambda_meter.lambda_min=0.5"],
                               "(a) the same, the log's meter range declared"),
    **{f"log_50Hz_step_{ms}ms": (dict(rate_Hz=50.0), {"sim_dt_s": ms * 1e-3}, [], f"(b) a 50 Hz log fitted at a {ms} ms step")
       for ms in (1, 2, 5, 10)},
    "constant_delay": (dict(delay="constant"), {"delay_model": "constant"}, [],
                       "(c) a constant transport delay, fitted with delay_model = constant"),
    "constant_delay_as_plug_flow": (dict(delay="constant"), {"delay_model": "plug_flow"}, [],
                                    "(c) the same log through the wrong (plug-flow) model"),
    "no_wall_wetting": (dict(x=0.0, fuel_steps=0.08), {}, [],
                        "(d) X = 0 (on its bound; tau then means nothing), fuel trim steps"),
    "sensor_faster_than_bound": (dict(sensor_tau_s=0.002, fuel_steps=0.08), {}, [],
                                 "(d) sensor tau 2 ms, below the fit's 5 ms bound (the others' sigma are "
                                 "conditional on it, so the delay takes up the difference)"),
}


def scenario(name: str, seed: int = 0, short: bool = True, afs: float | None = None):
    """(log, truth, ValidateOptions fields, --set items) of a named scenario and seed."""
    spec_kw, opt_kw, sets, _ = SCENARIOS[name]
    kw = dict(SHORT) if short else {}
    kw.update(spec_kw)
    if afs is not None:
        kw["afs"] = afs
    log, truth = generate(SynthSpec(seed=seed, **kw))
    return log, truth, dict(air="logged", **opt_kw), list(sets)
