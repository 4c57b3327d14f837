"""The lambda step responses under both densities of eq. 5.18 (engine.lambda_path.plug_flow_density).

    .venv/bin/python scripts/plug_flow_steps.py            # step_up and step_down, exhaust / inlet_manifold

For each run: the plug-flow delay before and after the load step, the cylinder lambda's and the
switching sensor's extremes, and the broadband meter's (lambda_meter.lambda) extremes, sampled at
every physics step.
"""

from __future__ import annotations

import sys

import numpy as np

from bench.params import load_params
from bench.run_config import RunConfig
from bench.runner import run_experiment
from bench.sinks import SampleCollector

SIGNALS = ("engine.transport_delay_s", "engine.lambda", "ecu.lambda_sensor", "lambda_meter.lambda")
DENSITIES = ("exhaust", "inlet_manifold")


def main() -> int:
    print(f"{'experiment':10s} {'density':15s} {'delay before':>12s} {'after':>8s} | {'cyl lambda min/max':>18s} | "
          f"{'meter lambda min/max':>20s} | {'t of meter extreme':>18s}")
    for experiment in ("step_up", "step_down"):
        for density in DENSITIES:
            p = load_params(experiment, [f"engine.lambda_path.plug_flow_density={density}"])
            col = SampleCollector(SIGNALS)
            res = run_experiment(p, RunConfig(write_files=False, rate_Hz=1000.0), sinks=(col,))
            t, c = col.arrays()
            step_s = float(p.experiment.step_time_s)
            d = c["engine.transport_delay_s"]
            before, after = float(np.median(d[t < step_s])), float(d[-1])
            lam, meter = c["engine.lambda"], c["lambda_meter.lambda"]
            i = int(np.argmax(np.abs(meter - 1.0)))
            print(f"{experiment:10s} {density:15s} {before * 1e3:9.1f} ms {after * 1e3:5.1f} ms | "
                  f"{lam.min():8.3f} {lam.max():8.3f}  | {meter.min():9.3f} {meter.max():9.3f}  | "
                  f"{t[i] - step_s:15.3f} s  ({res.outcome})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
