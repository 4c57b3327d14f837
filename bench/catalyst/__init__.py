"""Exhaust temperatures and the three-way catalyst (SPEC 20)."""

from bench.catalyst.params import CatalystParams, SamplePoint

__all__ = ["CatalystParams", "SamplePoint"]
