"""The whole parameter tree of the bench (PyBaMM-style: parameters apart from models and experiments).

``load_params(experiment, overrides)`` merges, in this order: the defaults of the frozen
dataclasses, the experiment file's tables, then ``--set KEY=VALUE`` overrides, and parses
the result once into a frozen :class:`BenchParams`. Unknown keys are errors that list the
nearest valid keys.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from bench import config
from bench.brake import BrakeParams
from bench.config import ConfigError, rng
from bench.daq import LoggerParams
from bench.engine.params import EngineParams
from bench.experiments import ExperimentParams, resolve
from bench.instruments.lambda_meter import LambdaMeterParams
from bench.instruments.torque_calc import TorqueCalcParams
from bench.servo import ServoParams, SignalGeneratorParams
from bench.tes_valve import AnalyzerParams, TesParams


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
    seed: int = field(default=1, metadata=rng(0, 2**31 - 1))

    @property
    def inertia_kgm2(self) -> float:
        """Total rotating inertia on the crank: engine + brake (SPEC 16: 0.30 kg m2)."""
        return self.engine.geometry.inertia_kgm2 + self.brake.inertia_kgm2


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
    for f in extra_files:  # parameter files (e.g. the TOML written by bench validate --fit)
        data = config.deep_merge(data, config.load_toml(Path(f)))
        source += f" + {f}"
    over = parse_overrides(overrides)
    if over:
        data = config.deep_merge(data, over)
        source += " + --set"
    return config.build(BenchParams, data, source)
