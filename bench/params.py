"""The whole parameter tree of the bench (PyBaMM-style: parameters apart from models and experiments).

``load_params(experiment, overrides)`` merges, in this order: the defaults of the frozen
dataclasses, the experiment file's tables, then ``--set KEY=VALUE`` overrides, and parses
the result once into a frozen :class:`BenchParams`. Unknown keys are errors that list the
nearest valid keys. A key set explicitly (``--set`` or a parameter file) that the configuration
never reads -- the experiment's kind or its speed control makes it moot -- is an error naming
both the key and what makes it moot (:func:`unused_settings`): nothing set is silently dropped.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from bench import config
from bench.brake import BrakeParams
from bench.catalyst import CatalystParams
from bench.config import ConfigError, rng
from bench.daq import LoggerParams
from bench.engine.exhaust_temperature import ExhaustTemperatureParams
from bench.engine.params import EngineParams
from bench.experiments import ExperimentParams, resolve, shipped
from bench.faults import FaultParams
from bench.instruments.analyzer import AnalyzerParams
from bench.instruments.lambda_meter import LambdaMeterParams
from bench.instruments.torque_calc import TorqueCalcParams
from bench.servo import ServoParams, SignalGeneratorParams
from bench.tes_valve import TesParams
from bench.hybrid.params import CycleParams, HybridParams, VehicleParams
@dataclass(frozen=True)
class BenchParams:
    experiment: ExperimentParams = ExperimentParams()
    engine: EngineParams = EngineParams()
    brake: BrakeParams = BrakeParams()
    # the servo's closed stop is the plate's closed angle of the engine's area law (7 deg)
    servo: ServoParams = ServoParams(travel_min_deg=7.0)
    signal_generator: SignalGeneratorParams = SignalGeneratorParams()
    lambda_meter: LambdaMeterParams = LambdaMeterParams()
    torque_calc: TorqueCalcParams = TorqueCalcParams()
    tes: TesParams = TesParams()
    analyzer: AnalyzerParams = AnalyzerParams()
    daq: LoggerParams = LoggerParams()
    faults: FaultParams = FaultParams()
    exhaust_temperature: ExhaustTemperatureParams = ExhaustTemperatureParams()
    catalyst: CatalystParams = CatalystParams()
    # ---- hybrid drive cycles (experiment kind 'cycle', SPEC 22)
    hybrid: HybridParams = HybridParams()
    vehicle: VehicleParams = VehicleParams()
    cycle: CycleParams = CycleParams()
    seed: int = field(default=1, metadata=rng(0, 2**31 - 1))

    @property
    def inertia_kgm2(self) -> float:
        """Total rotating inertia on the crank: the configured engine's + the brake's (SPEC 16: 0.30 kg m2
        with the SI engine)."""
        engine = self.engine.diesel.geometry if self.engine.kind == "diesel" else self.engine.geometry
        return engine.inertia_kgm2 + self.brake.inertia_kgm2


# the experiment fields each kind reads (the rest of the kind-specific fields are moot)
_KIND_FIELDS = {
    "torque_step": {"torque_Nm", "torque_to_Nm", "step_time_s", "ramp_s", "torque_pi", "torque_pi_kp_deg_per_Nm",
                    "torque_pi_ki_deg_per_Nm_s"},
    "sine_load": {"torque_Nm", "amplitude_Nm", "frequency_Hz", "torque_pi", "torque_pi_kp_deg_per_Nm",
                  "torque_pi_ki_deg_per_Nm_s"},
    "stationary": {"torque_Nm", "throttle_deg", "torque_pi", "torque_pi_kp_deg_per_Nm", "torque_pi_ki_deg_per_Nm_s"},
    "tes": {"stationary_reference_s"},
}
_KIND_FIELDS["cycle"] = set()  # the cycle reads [hybrid], [vehicle], [cycle] instead
_KIND_SPECIFIC = set().union(*_KIND_FIELDS.values())
# what the brake's speed controller reads (moot when an ideal dyno holds the speed)
_BRAKE_CONTROL = ("mode", "speed_setpoint_rpm", "torque_setpoint_Nm", "excitation_setpoint", "kp_per_rpm",
                  "ki_per_rpm_s", "kd_s_per_rpm", "derivative_tau_s", "feedforward", "forcing_tau_s",
                  "reverse_forcing")


def unused_settings(p: BenchParams) -> dict[str, str]:
    """Dotted keys (a table's name covers its keys) this configuration never reads, each with the
    reason: the experiment's kind, its speed control, the engine type, an option switched off
    (``enabled``, ``daq.noise``, ...) or a choice (the ECU's air estimate, the hybrid's topology)
    makes them moot."""
    exp = p.experiment
    out: dict[str, str] = {}
    for f in sorted(_KIND_SPECIFIC - _KIND_FIELDS[exp.kind]):
        users = [k for k, v in _KIND_FIELDS.items() if f in v]
        out[f"experiment.{f}"] = (f"experiment.kind = {exp.kind!r} does not use it (it is read by "
                                  f"kind {' | '.join(repr(u) for u in users)})"
                                  + ("; the signal generator drives the throttle (signal_generator.*)"
                                     if exp.kind == "tes" else ""))
    if exp.kind == "stationary" and exp.throttle_deg >= 0.0:
        for f in ("torque_Nm", "torque_pi", "torque_pi_kp_deg_per_Nm", "torque_pi_ki_deg_per_Nm_s"):
            out[f"experiment.{f}"] = (f"experiment.throttle_deg = {exp.throttle_deg:g} fixes the throttle "
                                      "(throttle_deg = -1 sets it from torque_Nm)")
    if exp.kind != "tes":
        out["tes"] = f"experiment.kind = {exp.kind!r} has no sampling valve or bag (tes.* is read by kind 'tes')"
    if exp.kind != "tes":
        out["faults.valve_sticking"] = (f"experiment.kind = {exp.kind!r} has no sampling valve (the fault is read "
                                        "by kind 'tes')")
        if p.faults.sample_line_leak.where == "bag":
            out["faults.sample_line_leak"] = (f"experiment.kind = {exp.kind!r} has no bag; faults.sample_line_leak."
                                              "where = 'analyzer' leaks into the analyser's line")
    if not p.catalyst.enabled:  # SPEC 20: the catalyst's parameters without the catalyst
        _switched_off(out, "catalyst", p.catalyst, "the bench has no catalyst")
    elif not p.catalyst.ecu_trim.enabled:
        _switched_off(out, "catalyst.ecu_trim", p.catalyst.ecu_trim, "the ECU has no post-catalyst trim")
    # the signal generator drives the throttle of a TES run only (a CAN signal-generator command
    # sets all its settings but the waveform file, which shape 'arbitrary' alone reads)
    sg = p.signal_generator
    if exp.kind != "tes":
        out["signal_generator"] = (f"experiment.kind = {exp.kind!r} does not drive the throttle from the signal "
                                   "generator (signal_generator.* is read by kind 'tes')")
    elif sg.shape != "arbitrary":
        out["signal_generator.csv_path"] = (f"signal_generator.shape = {sg.shape!r} reads no waveform file (shape = "
                                            "'arbitrary' does)")
    if exp.kind == "tes" and sg.shape == "constant":
        out["signal_generator.amplitude"] = ("signal_generator.shape = 'constant' holds the offset (the other shapes "
                                             "read the amplitude)")
    # the logger's optional parts (SPEC 8)
    d = p.daq
    if d.select != "list":
        out["daq.channels"] = (f"daq.select = {d.select!r} logs every signal the run has (set daq.select = 'list' to "
                               "log only daq.channels)")
    if not d.noise:
        for f in ("noise_fraction", "noise_std_channels", "noise_std_values", "seed"):
            out[f"daq.{f}"] = "daq.noise = false: the logger adds no noise (set daq.noise = true)"
    if not d.quantisation:
        out["daq.quantisation_bits"] = "daq.quantisation = false: the logger does not quantise (set it true)"
    # ---- the topology's own parts; a CSV trace instead of a named cycle
    if exp.kind == "cycle":
        if p.hybrid.topology == "series":
            for k in ("hybrid.shift_dwell_s", "hybrid.ice_idle_speed_rpm", "hybrid.em_parallel", "vehicle.gear_ratios",
                      "vehicle.gearbox_efficiency"):
                out[k] = ("hybrid.topology = 'series' has no gearbox, clutch or parallel machine (the key is read by "
                          "topology 'parallel')")
        else:
            for k in ("hybrid.em1", "hybrid.em2"):
                out[k] = ("hybrid.topology = 'parallel' drives through the gearbox with hybrid.em_parallel (em1 and em2 "
                          "are the series hybrid's machines)")
        if p.cycle.csv:
            for k in ("cycle.name", "cycle.data_dir"):
                out[k] = (f"cycle.csv = {p.cycle.csv!r} gives the speed trace (cycle.name and cycle.data_dir pick a "
                          "named cycle when cycle.csv is empty)")
    if exp.kind != "cycle":
        for t in ("hybrid", "vehicle", "cycle"):
            out[t] = f"experiment.kind = {exp.kind!r} drives no vehicle ({t}.* is read by kind 'cycle')"
    for mode, key in (("torque", "torque_setpoint_Nm"), ("excitation", "excitation_setpoint")):
        if p.brake.mode != mode:  # (a CAN brake command brings its own set point with its mode)
            out[f"brake.{key}"] = (f"brake.mode = {p.brake.mode!r} does not hold a {mode} set point (brake.mode = "
                                   f"{mode!r} reads it)")
    if exp.speed_control == "ideal":
        for f in _BRAKE_CONTROL:
            out[f"brake.{f}"] = ("experiment.speed_control = 'ideal' holds the speed at experiment.speed_rpm: the "
                                 "brake's controller is not used (speed_control = 'brake' uses it)")
    # ---- the engine type (SPEC 21) makes the other engine's parameters moot
    if p.engine.kind == "diesel":
        for f in dataclasses.fields(p.engine):
            if f.name not in ("kind", "diesel", "ambient", "crank"):
                out[f"engine.{f.name}"] = ("engine.kind = 'diesel' does not use the SI engine's parameters (the "
                                           "Diesel's are engine.diesel.*)")
        out["exhaust_temperature"] = ("engine.kind = 'diesel' has its own exhaust temperature (eq. 4.15, "
                                      "engine.diesel.exhaust.*)")
        for name in ("intake_leak", "misfire", "injector_scale", "stuck_injector", "air_meter_drift",
                     "lambda_sensor_offset", "lambda_sensor_slow", "lambda_sensor_stuck", "map_sensor_offset"):
            out[f"faults.{name}"] = "engine.kind = 'diesel': the engine faults of SPEC 18 act on the SI engine only"
        for f in dataclasses.fields(p.engine.diesel):  # a switched-off part of the Diesel (EGR, ...)
            table = getattr(p.engine.diesel, f.name)
            if dataclasses.is_dataclass(table) and getattr(table, "enabled", True) is False:
                _switched_off(out, f"engine.diesel.{f.name}", table, f"the Diesel's {f.name} is switched off")
    else:
        out["engine.diesel"] = "engine.kind = 'si' does not use the Diesel's parameters (engine.kind = 'diesel' does)"
        ecu = p.engine.ecu
        if ecu.air_estimate == "hot_wire":
            out["faults.map_sensor_offset"] = ("engine.ecu.air_estimate = 'hot_wire': the ECU meters the air with the "
                                               "hot wire and never reads the MAP sensor (speed_density does)")
        else:
            why = ("engine.ecu.air_estimate = 'speed_density': the ECU has no air meter (air_estimate = 'hot_wire' "
                   "reads it)")
            out["faults.air_meter_drift"] = why
            out["engine.ecu.hot_wire_tau_s"] = why
        for name, what in (("lambda_control", "the ECU's lambda loop is open"),
                           ("accel_enrichment", "the ECU has no acceleration enrichment"),
                           ("decel_fuel_cut", "the ECU has no deceleration fuel cut-off")):
            if not getattr(ecu, name).enabled:
                _switched_off(out, f"engine.ecu.{name}", getattr(ecu, name), what)
    return out


def _switched_off(out: dict[str, str], prefix: str, table: Any, what: str) -> None:
    """The keys of a table whose ``enabled`` is false: moot."""
    for f in dataclasses.fields(table):
        if f.name != "enabled":
            out[f"{prefix}.{f.name}"] = f"{prefix}.enabled = false: {what} (set it true)"


def _dotted(data: dict[str, Any], prefix: str = "") -> list[str]:
    keys = []
    for k, v in data.items():
        key = f"{prefix}{k}"
        keys.extend(_dotted(v, key + ".") if isinstance(v, dict) else [key])
    return keys


def check_explicit(p: BenchParams, explicit: dict[str, str]) -> None:
    """ConfigError when a key set explicitly (``explicit``: key -> where it was set) is moot."""
    moot = unused_settings(p)
    for key, origin in explicit.items():
        hit = next((m for m in moot if key == m or key.startswith(m + ".")), None)
        if hit is not None:
            raise ConfigError(f"{key} ({origin}): this run never reads it: {moot[hit]}; remove it or change "
                              "the experiment")


def check_consistent(p: BenchParams) -> None:
    """ConfigError for settings each in range that together ask for what the bench cannot do: a
    fixed throttle or a signal generator's swing outside the servo's travel (the servo would clip
    it: the set value silently replaced), a periodic throttle signal without a frequency."""
    exp, servo, sg = p.experiment, p.servo, p.signal_generator
    travel = (f"the throttle servo's travel [{servo.travel_min_deg:g}, {servo.travel_max_deg:g}] deg "
              "(servo.travel_min_deg, servo.travel_max_deg; the default closed stop 7 deg is the closed plate)")
    if exp.kind == "stationary" and exp.throttle_deg >= 0.0 and not (
            servo.travel_min_deg <= exp.throttle_deg <= servo.travel_max_deg):
        raise ConfigError(f"experiment.throttle_deg = {exp.throttle_deg:g} deg is outside {travel}; give an angle in "
                          "that range, or throttle_deg = -1 to set the throttle from experiment.torque_Nm")
    if exp.kind != "tes":
        return
    if sg.frequency_Hz == 0.0 and sg.shape not in ("constant", "arbitrary"):
        raise ConfigError(f"signal_generator.frequency_Hz = 0 with shape {sg.shape!r}: the throttle would never move; "
                          "a periodic shape needs a frequency > 0 (0 is for shape 'constant', or 'arbitrary' to play "
                          "the CSV at its own period)")
    if sg.shape != "arbitrary":  # (an arbitrary waveform's swing is the CSV's: the servo clips what leaves it)
        swing = 0.0 if sg.shape == "constant" else sg.amplitude
        lo, hi = sg.offset - swing, sg.offset + swing
        if lo < servo.travel_min_deg or hi > servo.travel_max_deg:
            what = (f"signal_generator.offset = {sg.offset:g} deg" if sg.shape == "constant" else
                    f"the throttle signal offset +/- amplitude = {sg.offset:g} +/- {sg.amplitude:g} deg spans "
                    f"[{lo:g}, {hi:g}] deg, which")
            raise ConfigError(f"{what} leaves {travel}: the servo would clip it; change signal_generator.offset or "
                              ".amplitude")


def all_keys() -> list[str]:
    return config.all_keys(BenchParams)


def parse_overrides(items: Iterable[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    keys = all_keys()
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. engine.wall_wetting.tau_s=0.5")
        key, text = item.split("=", 1)
        key = key.strip()
        if key not in keys:
            near = config.nearest(key, keys)
            raise ConfigError(f"--set {key}: unknown key; nearest valid keys: {', '.join(near) or '(none)'}")
        config.set_dotted(out, key, config.parse_value(text.strip()))
    return out


def _check_kind_kept(kind: Any, data: dict[str, Any], explicit: dict[str, str], name: str) -> None:
    """An experiment's kind is chosen by choosing the experiment: a parameter file or ``--set`` that
    changes it would run another experiment under this one's name (its fields read by no one)."""
    new = data.get("experiment", {}).get("kind")
    if "experiment.kind" in explicit and new != kind:
        others = sorted(n for n, k in _shipped_kinds().items() if k == new)
        raise ConfigError(f"experiment.kind ({explicit['experiment.kind']}): {name!r} is a {kind!r} experiment; "
                          f"kind = {new!r} would be another experiment: choose one of that kind instead "
                          f"({', '.join(others) or 'a TOML file with [experiment] kind = ' + repr(new)})")


def _shipped_kinds() -> dict[str, str]:
    return {n: config.load_toml(path).get("experiment", {}).get("kind", "") for n, path in shipped().items()}


def load_params(experiment: str | None = None, overrides: Iterable[str] = (),
                extra_files: Iterable[Path] = (), base: dict[str, Any] | None = None,
                base_source: str = "") -> BenchParams:
    """Parameters for an experiment (shipped name or TOML path) with ``--set`` overrides.

    Layers, later wins: defaults, ``base`` (e.g. a column map's [validate.parameters]),
    the experiment, parameter files, ``--set``."""
    data: dict[str, Any] = config.deep_merge({}, base) if base else {}
    source = f"<defaults> + {base_source}" if base else "<defaults>"
    if experiment is not None:
        name, path = resolve(experiment)
        exp_data = config.load_toml(path)
        if "experiment" not in exp_data:
            what = (f"it holds only the tables {', '.join(sorted(exp_data))}: a parameter file (such as the "
                    "fitted.toml of bench validate) goes to --params" if exp_data else "the file is empty")
            raise ConfigError(f"{path}: not an experiment: no [experiment] table ({what}); an experiment file "
                              "has an [experiment] table with at least kind = 'torque_step' | 'sine_load' | "
                              "'stationary' | 'tes' (see bench/experiments/*.toml)")
        if not isinstance(exp_data["experiment"], dict):
            raise ConfigError(f"{path}: [experiment] must be a table")
        if "kind" not in exp_data["experiment"]:
            raise ConfigError(f"{path}: [experiment] has no kind; use kind = 'torque_step' | 'sine_load' | "
                              "'stationary' | 'tes'")
        exp_data["experiment"].setdefault("name", name)
        data = config.deep_merge(data, exp_data)
        source = str(path)
    explicit: dict[str, str] = {}
    for f in extra_files:  # parameter files (e.g. the TOML written by bench validate --fit)
        table = config.load_toml(Path(f))
        data = config.deep_merge(data, table)
        source += f" + {f}"
        explicit.update({k: f"parameter file {f}" for k in _dotted(table)})
    over = parse_overrides(overrides)
    if over:
        data = config.deep_merge(data, over)
        source += " + --set"
        explicit.update({k: "--set" for k in _dotted(over)})
    if experiment is not None:
        _check_kind_kept(exp_data["experiment"]["kind"], data, explicit, name)
    p = config.build(BenchParams, data, source)
    check_explicit(p, explicit)
    check_consistent(p)
    # ---- a drive cycle lasts as long as its trace (unless duration_s is given)
    if p.experiment.kind == "cycle" and "duration_s" not in data.get("experiment", {}):
        from bench.hybrid.cycle import load_cycle

        p = dataclasses.replace(p, experiment=dataclasses.replace(
            p.experiment, duration_s=load_cycle(p.cycle).duration_s + p.cycle.end_hold_s))
    return p
