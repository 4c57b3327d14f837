"""Validation of the engine model against logged lambda, and identification of the
wall-wetting and sensor parameters (SPEC 12; ``bench validate``).

* :mod:`bench.validate.inputs` — a log's inputs (air, fuel, speed, MAP) and usable samples;
* :mod:`bench.validate.model` — the lambda path (film, delays, sensor) and the map-only baseline;
* :mod:`bench.validate.fit` — least-squares identification with uncertainties;
* :mod:`bench.validate.metrics` — RMSE, bias, correlation, best lag, per-transient peaks;
* :mod:`bench.validate.validation` — one validation end to end (no files);
* :mod:`bench.validate.report` — metrics.md/.json, lambda_overlay.png, validate.rrd, fitted.toml.
"""

from bench.validate.fit import DEFAULT_FIT, FITTABLE, MAP_FIT, FitResult, fit, parse_fit_params
from bench.validate.inputs import Inputs, InjectorParams, ValidateOptions, parse_options, prepare
from bench.validate.model import EcuModel, PathParams, quasi_stationary, simulate
from bench.validate.validation import Validation, run_validation

__all__ = [
    "DEFAULT_FIT", "FITTABLE", "MAP_FIT", "FitResult", "fit", "parse_fit_params", "Inputs", "InjectorParams",
    "ValidateOptions", "parse_options", "prepare", "EcuModel", "PathParams", "quasi_stationary", "simulate",
    "Validation", "run_validation",
]
