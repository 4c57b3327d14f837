"""Throttle servo and signal generator (SPEC 5)."""

from bench.servo.servo import ServoParams, ThrottleServo, second_order_zoh
from bench.servo.signal_generator import SignalGenerator, SignalGeneratorParams, load_waveform_csv

__all__ = ["ServoParams", "ThrottleServo", "second_order_zoh", "SignalGenerator", "SignalGeneratorParams", "load_waveform_csv"]
