"""Drive every part of a bench on its own, through its compiled step (``Component.call_step``).

Used by tests/test_components.py, in-process and in a ``BENCH_NO_JIT=1`` subprocess
(``python tests/component_harness.py DT T`` prints the outputs as JSON).

The bench is the TES loop (so every registered part is in it), noise-free (load cell, speed
counter, analyser), in open loop (the switching controller's limit cycle is not a steady state)
and with a constant signal generator (a source is a function of time, not a state).
Each part is settled with the bench, then stepped alone: its inputs held at their settled values
(``excite=False``) or moved by 5 % sines around them (``excite=True``; records and 0/1 flags held;
a held gas record keeps being made now: its ``made_s`` advances with time).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

QUIET = [
    "catalyst.enabled=true", "catalyst.ecu_trim.enabled=true", "signal_generator.amplitude=0.0", "brake.noise_Nm=0.0", "torque_calc.speed_noise_rpm=0.0", "engine.ecu.lambda_control.enabled=false",
    *(f"analyzer.noise_{g}=0.0" for g in ("co_pct", "co2_pct", "hc_ppm", "nox_ppm", "o2_pct")),
    *(f"analyzer.resolution_{g}=0.0" for g in ("co_pct", "co2_pct", "hc_ppm", "nox_ppm", "o2_pct")),
]
SAMPLE_S = 0.1  # outputs are recorded every SAMPLE_S


from bench.component import copy_into, record  # noqa: E402


def bench():
    from bench.assembly import Bench
    from bench.params import load_params

    return Bench(load_params("tes_rising", QUIET))


def part_names() -> list[str]:
    return [p.name for p in bench().order]


def is_flag(signal: str) -> bool:
    from bench.signals import BY_NAME

    s = BY_NAME[signal]
    return s.unit == "-" and s.minimum == 0.0 and s.maximum <= 3.0 and not signal.endswith(("lambda", "fill",
                                                                                             "position"))


def drive(name: str, dt_s: float, t_end_s: float, excite: bool) -> dict[str, list[float]]:
    """The part's outputs every SAMPLE_S (key ``t`` the times; ``settled`` the values at t = 0)."""
    b = bench()
    part = b.parts[name]
    settled = b.inputs_of(name)
    if name == "engine":  # the engine alone: its crank held at the settled speed
        settled["held_speed_rpm"] = b.p.experiment.speed_rpm
    out: dict[str, list[float]] = {"t": []}
    held: dict = {}
    first = {k: v for k, v in part.values().items()}
    n = int(round(t_end_s / dt_s))
    every = int(round(SAMPLE_S / dt_s))
    for k in range(n):
        t = k * dt_s
        args = []
        for i in part.inputs:
            v = settled[i.name]
            if excite and isinstance(v, float) and not is_flag(i.signal) and i.name != "held_speed_rpm":
                v = v * (1.0 + 0.05 * math.sin(2.0 * math.pi * 0.5 * t + len(i.name)))
            elif isinstance(v, np.void) and "made_s" in v.dtype.names:
                gas = held.setdefault(i.name, record(v.dtype))
                copy_into(gas, v)
                gas.made_s = v.made_s + t
                v = gas
            args.append(v)
        part.call_step(t, dt_s, *args)
        if (k + 1) % every == 0:
            out["t"].append(round((k + 1) * dt_s, 9))
            for sig, v in part.values().items():
                out.setdefault(sig, []).append(v)
    out["settled"] = first  # type: ignore[assignment]
    return out


if __name__ == "__main__":
    dt, T = float(sys.argv[1]), float(sys.argv[2])
    excite = len(sys.argv) > 3 and sys.argv[3] == "excite"
    print(json.dumps({name: drive(name, dt, T, excite) for name in part_names()}))
