"""The TES bag's analysis as a run extension (bench.run_extension), asked for when the bench
samples into a bag (a TES experiment). It lives with the tools: it prints the bag table.

A run that completes has its bag analysed (the transient column) beside the stationary
reference (the mean operating point held still, read by the continuous analyser once settled:
thesis Tables 6.1/6.2), written as ``bag.json`` in the run folder and printed by ``bench run``.
A bag that stayed empty is a warning that says why (the valve never opened).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import numpy as np

from bench.run_extension import Report, RunContext, RunExtension
from bench.daq.bag_json import bag_report, write_bag_json
from bench.review.tes_report import format_report


def stationary_reference(params, dt_s: float, new_bench: Callable[[Any], Any]) -> dict[str, float]:
    """The TES stationary column: the mean operating point (signal generator offset) held still,
    read by the continuous analyser once settled (thesis Tables 6.1/6.2); ``new_bench(params)``
    builds the bench that runs it."""
    exp = dataclasses.replace(params.experiment, kind="stationary", throttle_deg=params.signal_generator.offset,
                              duration_s=params.experiment.stationary_reference_s)
    b = new_bench(dataclasses.replace(params, experiment=exp))
    n = int(round(exp.duration_s / dt_s))
    b.advance(0, n, dt_s)  # step k from t = k * dt_s
    analyzer = b.parts["analyzer"]
    readings = [r for _, r in analyzer.readings()]
    tail = readings[-5:] if readings else [analyzer.outputs()]
    keys = ("co_pct", "co2_pct", "hc_ppm", "nox_ppm", "o2_pct")
    return {k: float(np.mean([r[f"analyzer.{k}"] for r in tail])) for k in keys}


def empty_bag_warning(bench, params) -> str | None:
    """Why a TES run's bag stayed empty (the valve never opened), so an empty table is not read as a result."""
    trig = bench.parts.get("trigger")
    if bench.tes_sampler is None or trig is None or trig.fire_times_s:
        return None
    h = params.tes.hysteresis_kPa
    swing = trig.max_kPa - trig.min_kPa
    seen = f"{trig.min_kPa:.2f}-{trig.max_kPa:.2f} kPa, a swing of {swing:.2f} kPa"
    if not trig.enabled:
        why = "the trigger was switched off (CAN valve command) and no manual opening came"
    elif trig.period_s is None:
        why = f"the trigger never learned the load cycle's period (manifold pressure {seen})"
    elif not trig.armed and swing <= 2 * h:
        why = (f"the trigger never armed: the manifold pressure ({seen}) did not swing more than twice "
               f"tes.hysteresis_kPa ({2 * h:g} kPa)")
    elif not trig.armed:  # the swing is enough: the level was still being learned over whole load cycles
        cycles = int(trig.constants.learn_cycles)
        why = (f"the trigger was still learning the trigger level over its first {cycles} load cycles "
               f"({cycles * trig.period_s:.1f} s at the learned period {trig.period_s:.2f} s) when the run ended "
               f"(manifold pressure {seen}); a longer run arms it")
    else:
        why = (f"the manifold pressure never crossed the trigger level {trig.level_kPa:.2f} kPa on the {trig.edge} "
               f"edge while armed (pressure {seen}; a longer run may)")
    return f"the TES bag is empty: the valve never opened: {why}; the bag table holds no sample"


class BagReport(RunExtension):
    name = "tes"

    def close(self, run: RunContext, outcome: str) -> Report:
        report = Report()
        if outcome != "completed":
            return report
        bench, params, exp = run.bench, run.params, run.params.experiment
        try:
            transient = bench.parts["analyzer"].analyze_bag(bench.tes_sampler.bag)
            reference = stationary_reference(params, run.dt_s, run.new_bench)
            extra = {"experiment": exp.name, "stationary_throttle_deg": params.signal_generator.offset,
                     "speed_rpm": exp.speed_rpm}
            if run.run_dir is not None:
                bag = write_bag_json(run.run_dir / "bag.json", bench.tes_sampler, transient=transient, stationary=reference,
                                     extra=extra)
            else:
                bag = bag_report(bench.tes_sampler, transient=transient, stationary=reference, extra=extra)
        except Exception as exc:  # the bag analysis failing must still leave the run described
            report.failed = f"bag analysis: {type(exc).__name__}: {exc}"
            return report
        report.results["bag"] = bag
        where = "after the catalyst" if params.tes.sample_point == "post_cat" else "before the catalyst"
        report.lines.append(format_report(bag, title=f"TES bag, {exp.name}, sampled {where}"))
        warning = empty_bag_warning(bench, params)
        if warning:
            report.warnings.append(warning)
        return report
