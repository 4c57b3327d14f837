"""The bench's control program: who sets the throttle (experiment, signal generator, CAN, safe
state), and the experiment's torque demand it follows."""

from bench.control.throttle_command import SOURCES, Source, ThrottleCommand

__all__ = ["SOURCES", "Source", "ThrottleCommand"]
