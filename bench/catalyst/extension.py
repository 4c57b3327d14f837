"""The catalyst's report as a run extension (bench.run_extension), asked for when the bench has
the part ``catalyst``: its report in run.json (``catalyst``) and its lines in ``bench run``'s
summary (SPEC 20: light-off and the storage the post-cat sensor's delay shows)."""

from __future__ import annotations

from typing import Any, Mapping

from bench.run_extension import Report, RunContext, RunExtension
from bench.run_extension import fmt as _f


def format_catalyst(r: Mapping[str, Any]) -> list[str]:
    """The catalyst's lines of ``bench run``'s summary."""

    def measured(key: str, fmt: str, unit: str) -> str:  # a value, or why there is none
        return f"not measured: {r['not_measured'][key]}" if r[key] is None else f"{r[key]:{fmt}} {unit}"

    return [f"  catalyst: brick {_f(r['brick_temperature_C'], '.0f')} degC, oxygen storage fill "
            f"{_f(r['oxygen_storage_fill'], '.2f')}; light-off (CO conversion 50 %) "
            + ("at " if r["lightoff_s"] is not None else "") + measured("lightoff_s", ".1f", "s"),
            f"  catalyst: oxygen storage capacity {r['oxygen_storage_capacity_g']:.3f} g O2 (parameter); measured "
            f"from the post-cat sensor's delay: lean step {measured('measured_storage_lean_g', '.3f', 'g')}, "
            f"rich step {measured('measured_storage_rich_g', '.3f', 'g')}",
            "  catalyst over the run: conversion CO {}, HC {}, NOx {}; tailpipe CO {} mg/s, HC {} mg/s (C1), NOx {} mg/s "
            "(as NO)".format(*(_f(r[f"{g}_run_conversion"], ".4f") for g in ("co", "hc", "nox")),
                             *(_f(r[f"tailpipe_{g}_mgps"], ".2f") for g in ("co", "hc", "nox")))]


class CatalystReport(RunExtension):
    name = "catalyst"

    def close(self, run: RunContext, outcome: str) -> Report:
        r = run.bench.parts["catalyst"].report()
        return Report(run_json={"catalyst": r}, lines=format_catalyst(r))
