"""Parameters of the TES sampling path (SPEC 6, 16; thesis 6.5) and of the analyser (SPEC 7, 16).

Defaults from SPEC section 16; ``# E: estimate`` marks values the thesis does not give.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, get_args

from bench.config import ConfigError, rng
from bench.settings import setting

Edge = Literal["rising", "falling", "both"]
EDGES: tuple[str, ...] = get_args(Edge)


def check_edge(edge: object, key: str = "tes.edge") -> None:
    """A misspelled edge is an error that names the key and the allowed words."""
    if edge not in EDGES:
        import difflib

        near = difflib.get_close_matches(str(edge), EDGES, n=1)
        hint = f" (did you mean {near[0]!r}?)" if near else ""
        raise ConfigError(f"{key}: {edge!r} is not allowed; use one of {', '.join(map(repr, EDGES))}{hint}")


@dataclass(frozen=True)
class TesParams:
    """Trigger, valve, exhaust transport to the valve and the bag."""

    # which crossing of the mean manifold pressure opens the valve
    edge: Edge = setting("rising", live=True, source='thesis 6.5',
                         doc='which crossing of the mean manifold pressure opens the valve')
    # thesis 6.5
    open_duration_s: float = setting(0.5, gt=0.0, hi=60.0, live=True, source='thesis 6.5',
                                     doc='TES sampling valve open duration')
    # E: re-arm band about the level
    hysteresis_kPa: float = setting(1.0, lo=0.0, hi=50.0, live=True, source='estimate',
                                    doc='TES trigger re-arm band about the learned level')
    # E: no new opening this long after one
    holdoff_s: float = setting(0.5, lo=0.0, hi=600.0, live=True, source='estimate',
                               doc='TES trigger hold-off after an opening')
    open_delay_s: float = field(default=0.03, metadata=rng(lo=0.0, hi=1.0))  # E: SPEC 16
    close_delay_s: float = field(default=0.03, metadata=rng(lo=0.0, hi=1.0))  # E: SPEC 16
    stroke_s: float = field(default=0.0, metadata=rng(lo=0.0, hi=1.0))  # E: travel time closed<->open (0 = instant)
    openings_per_bag: int = field(default=10, metadata=rng(lo=1, hi=1000))  # E
    learn_cycles: int = field(default=1, metadata=rng(lo=1, hi=100))  # load cycles to learn max/min over
    volume_to_valve_l: float = field(default=2.5, metadata=rng(gt=0.0, hi=100.0))  # E: SPEC 16, port -> valve
    # E: share of the exhaust that takes the sampling branch of the Y-coupling while the valve is
    # fully open; the rest goes on to the catalyst/muffler. Depends on the two branches' flow
    # resistances, which the thesis does not give.
    split_fraction: float = field(default=0.5, metadata=rng(lo=0.0, hi=1.0))
    bag_capacity_l: float = field(default=100.0, metadata=rng(gt=0.0, hi=1000.0))  # E: Tedlar bag, standard litres
    overfill_fraction: float = field(default=1.0, metadata=rng(gt=0.0, hi=2.0))  # alarm above this fill
    std_temperature_K: float = field(default=273.15, metadata=rng(gt=0.0, hi=400.0))  # DIN 1343 normal state
    std_pressure_kPa: float = field(default=101.325, metadata=rng(gt=0.0, hi=200.0))  # DIN 1343 normal state
    provenance_bin_s: float = field(default=0.01, metadata=rng(lo=0.0, hi=1.0))  # parcels merged over this made_s span
    # where the valve's branch takes its gas: at the Y-coupling before the catalyst (the thesis's
    # bench, chapter 6) or after the catalyst (needs catalyst.enabled); SPEC 20
    sample_point: Literal["pre_cat", "post_cat"] = "pre_cat"

    def __post_init__(self) -> None:
        check_edge(self.edge)


SAMPLE_POINT_TITLE = {"pre_cat": "before the catalyst", "post_cat": "after the catalyst"}


def sample_gas_signal(sample_point: str, catalyst_enabled: bool, key: str) -> str:
    """The bundle a sampling part reads for ``sample_point``; post_cat without a catalyst is an error."""
    if sample_point == "pre_cat":
        return "engine.port_gas"
    if not catalyst_enabled:
        raise ConfigError(f"{key} = 'post_cat' samples after the catalyst, but catalyst.enabled = false; set "
                          "catalyst.enabled = true or use 'pre_cat'")
    return "tailpipe.gas"


def validate_tes(params: TesParams, cycle_period_s: float | None) -> None:
    """Reject combinations that cannot work in a load cycle of ``cycle_period_s`` (None: unknown)."""
    check_edge(params.edge)
    if params.holdoff_s < params.open_duration_s:
        raise ConfigError(
            f"tes.holdoff_s: {params.holdoff_s} s is shorter than tes.open_duration_s "
            f"{params.open_duration_s} s; a crossing during an opening would open the valve again"
        )
    if cycle_period_s is None:
        return
    if not cycle_period_s > 0:
        raise ConfigError(f"load cycle period: {cycle_period_s!r} s must be > 0")
    busy_s = params.open_delay_s + params.open_duration_s + params.close_delay_s + params.stroke_s
    if busy_s >= cycle_period_s:
        raise ConfigError(
            f"tes.open_duration_s: {params.open_duration_s} s (+ delays/stroke = {busy_s:.3g} s) is not shorter "
            f"than the load cycle of {cycle_period_s:.3g} s; the valve would never close between crossings"
        )
    if params.edge == "both" and busy_s >= cycle_period_s / 2:
        raise ConfigError(
            f"tes.open_duration_s: {params.open_duration_s} s (+ delays/stroke = {busy_s:.3g} s) with "
            f"tes.edge = 'both' must be shorter than half the load cycle ({cycle_period_s / 2:.3g} s)"
        )
    limit = cycle_period_s / 2 if params.edge == "both" else cycle_period_s
    if params.holdoff_s >= limit:
        raise ConfigError(
            f"tes.holdoff_s: {params.holdoff_s} s must be shorter than {limit:.3g} s "
            f"(the time between {params.edge!r} crossings in a {cycle_period_s:.3g} s load cycle)"
        )
