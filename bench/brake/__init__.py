"""Eddy-current brake (SPEC 4)."""

from bench.brake.model import (
    MODE_CODE,
    BrakeMode,
    BrakeParams,
    EddyCurrentBrake,
    drag_Nm,
    envelope_Nm,
    excitation_for_Nm,
    torque_law_Nm,
)

__all__ = [
    "MODE_CODE",
    "BrakeMode",
    "BrakeParams",
    "EddyCurrentBrake",
    "torque_law_Nm",
    "drag_Nm",
    "envelope_Nm",
    "excitation_for_Nm",
]
