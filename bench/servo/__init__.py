"""Throttle servo and signal generator (SPEC 5)."""

from bench.numerics.zoh import second_order_zoh
from bench.servo.servo import ServoParams, ThrottleServo
from bench.servo.signal_generator import SignalGenerator, SignalGeneratorParams, load_waveform_csv

__all__ = ["ServoParams", "ThrottleServo", "SignalGenerator", "SignalGeneratorParams", "load_waveform_csv",
           "second_order_zoh"]
