"""TES sampling path (SPEC 6): exhaust transport to the valve, trigger at the mean MAP, valve, bag."""

from bench.gas import PortGas
from bench.tes_valve.bag import Bag, dry_pct_ppm
from bench.tes_valve.params import EDGES, TesParams, validate_tes
from bench.tes_valve.transport import ExhaustTransport
from bench.tes_valve.trigger import ValveTrigger
from bench.tes_valve.valve import TesSampler, ValveActuator

__all__ = [
    "EDGES", "Bag", "ExhaustTransport", "PortGas", "TesParams", "TesSampler",
    "ValveActuator", "ValveTrigger", "dry_pct_ppm", "validate_tes",
]
