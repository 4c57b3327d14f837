"""Eddy-current brake (SPEC 4)."""

from bench.brake.model import (
    MODE_CODE,
    BrakeParams,
    EddyCurrentBrake,
    torque_law_Nm,
    drag_Nm,
    envelope_Nm,
    excitation_for_Nm,
)

__all__ = [
    "MODE_CODE",
    "BrakeParams",
    "EddyCurrentBrake",
    "torque_law_Nm",
    "drag_Nm",
    "envelope_Nm",
    "excitation_for_Nm",
]
