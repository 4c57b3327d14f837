"""The bench's control program: who sets the throttle (experiment, signal generator, CAN, safe
state), and the running summary of a run."""

from bench.control.summary import RunSummary
from bench.control.throttle_command import SOURCES, Source, ThrottleCommand

__all__ = ["RunSummary", "SOURCES", "Source", "ThrottleCommand"]
