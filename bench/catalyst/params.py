"""Parameters of the three-way catalyst and its post-catalyst trim (SPEC 20).

``# E: estimate`` marks values that neither the thesis nor a cited source gives for this engine;
each block says where its equations come from (module docstring of ``bench.catalyst.twc``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from bench.config import rng

SamplePoint = Literal["pre_cat", "post_cat"]


@dataclass(frozen=True)
class PostCatTrimParams:
    """The ECU's outer lambda trim on the post-catalyst sensor (as production ECUs: the slow loop
    shifts what the fast pre-catalyst loop regulates to, so the catalyst's output stays at the
    sensor voltage of best conversion). Off by default: the thesis's ECU has no such loop."""

    enabled: bool = False
    target_V: float = field(default=0.5, metadata=rng(0.0, 1.2))  # E: just rich of the sensor's midpoint (0.465 V, lambda 1)
    gain_per_V_s: float = field(default=0.005, metadata=rng(0.0, 1.0))  # E: lambda offset per V error per s
    limit: float = field(default=0.02, metadata=rng(0.0, 0.2))  # E: the trim's authority, +- lambda
    deadband_V: float = field(default=0.05, metadata=rng(0.0, 0.5))  # E: no change inside target +- this


@dataclass(frozen=True)
class CatalystParams:
    """A lumped three-way catalyst with oxygen storage (bench.catalyst.twc)."""

    enabled: bool = False  # the thesis's bench samples before the catalyst; its tables are pre-cat
    # plug flow port -> catalyst face (manifold + pipe through the Y-coupling)
    volume_to_catalyst_l: float = field(default=2.0, metadata=rng(gt=0.0, hi=100.0))  # E
    # oxygen storage (ceria): capacity of the fresh brick, and ageing as a scale on it
    oxygen_storage_capacity_g: float = field(default=0.6, metadata=rng(gt=0.0, hi=100.0))  # E: g O2, ~1.3 l brick
    ageing_capacity_scale: float = field(default=1.0, metadata=rng(gt=0.0, hi=1.0))  # 1 fresh; aged < 1
    storage_damkoehler: float = field(default=200.0, metadata=rng(gt=0.0, hi=2000.0))  # E: sharpness of breakthrough
    nox_damkoehler: float = field(default=60.0, metadata=rng(gt=0.0, hi=2000.0))  # E: NO reduction on vacant sites
    max_conversion: float = field(default=0.998, metadata=rng(0.0, 1.0))  # E: mass-transfer limit when warm
    # light-off: conversion x 1 / (1 + exp(-(T - T50) / width)) of the brick temperature
    t50_co_C: float = field(default=250.0, metadata=rng(0.0, 1000.0))  # E
    t50_h2_C: float = field(default=230.0, metadata=rng(0.0, 1000.0))  # E
    t50_hc_C: float = field(default=280.0, metadata=rng(0.0, 1000.0))  # E
    t50_nox_C: float = field(default=270.0, metadata=rng(0.0, 1000.0))  # E
    t50_storage_C: float = field(default=250.0, metadata=rng(0.0, 1000.0))  # E
    lightoff_width_K: float = field(default=15.0, metadata=rng(gt=0.0, hi=500.0))  # E
    # brick heat balance
    brick_heat_capacity_J_per_K: float = field(default=1100.0, metadata=rng(gt=0.0, hi=1e6))  # E: ~1 kg cordierite + washcoat
    brick_ntu: float = field(default=5.0, metadata=rng(gt=0.0, hi=100.0))  # E: monolith channels: gas leaves near brick T
    brick_loss_W_per_K: float = field(default=1.5, metadata=rng(0.0, 1000.0))  # E: insulated can -> ambient
    # switching post-catalyst sensor (zirconia, Nernst): rich ~0.8 V, lean ~0.1 V
    sensor_rich_V: float = field(default=0.85, metadata=rng(0.0, 1.2))  # E
    sensor_lean_V: float = field(default=0.08, metadata=rng(0.0, 1.2))  # E
    sensor_width: float = field(default=0.002, metadata=rng(gt=0.0, hi=0.1))  # E: lambda width of the switch
    sensor_tau_s: float = field(default=0.1, metadata=rng(gt=0.0, hi=10.0))  # E: as the pre-cat sensor (SPEC 16)
    # the storage monitor's thresholds: the sensor reads lean below monitor_lean_V, rich above
    # monitor_rich_V (the OBD catalyst monitor's delay method; the sensor's midpoint is lambda = 1)
    monitor_lean_V: float = field(default=0.3, metadata=rng(0.0, 1.2))  # E
    monitor_rich_V: float = field(default=0.6, metadata=rng(0.0, 1.2))  # E
    ecu_trim: PostCatTrimParams = PostCatTrimParams()
