"""The bag's record of a TES run, ``bag.json`` (SPEC 6, 15): the bag's composition, the analyser's
transient reading beside the stationary reference, the trigger, the openings and where the bag's
gas came from. The run writes it at its end (:func:`write_bag_json`); ``bench.review.tes_report``
reads it back for the report."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from bench.tes_valve.valve import TesSampler

PHASE_BINS = 20  # bins of the load-cycle phase histogram of the bag's gas


def _clean(v: Any) -> Any:
    """JSON-able: NaN/inf -> None, numpy scalars -> float, recursively."""
    if isinstance(v, Mapping):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, (bool, str)) or v is None:
        return v
    if isinstance(v, (int, np.integer)):
        return int(v)
    f = float(v)
    return f if math.isfinite(f) else None


def _opening_of(entered_s: float, openings: list[Mapping[str, float]]) -> Mapping[str, float] | None:
    best = None
    for o in openings:
        if o["open_s"] <= entered_s:
            best = o
    return best


def provenance_summary(parcels: list[Mapping[str, Any]], openings: list[Mapping[str, float]]) -> dict[str, Any]:
    """Phase histogram of the bag's moles and lag statistics (mole-weighted).

    ``lag_trigger_to_made_s`` = trigger time of the parcel's opening - made_s: how long before the
    trigger the gas left the cylinder (> 0: made before the trigger, < 0: made after it, while the
    valve was open); ``residence_s`` = entered_s - made_s (port -> bag). ``phase`` is the load
    cycle's phase at made_s (0 = the start of the signal generator's period).
    """
    n = np.array([p["moles"] for p in parcels], dtype=float)
    out: dict[str, Any] = {"phase_bins": PHASE_BINS, "phase_histogram": [0.0] * PHASE_BINS}
    if n.size == 0 or n.sum() <= 0:
        return out
    w = n / n.sum()
    phase = np.array([np.nan if p.get("phase") is None else p["phase"] for p in parcels], dtype=float)
    ok = np.isfinite(phase)
    if ok.any():
        hist, _ = np.histogram(phase[ok], bins=PHASE_BINS, range=(0.0, 1.0), weights=w[ok])
        out["phase_histogram"] = (hist / hist.sum()).tolist()
        ang = 2 * np.pi * phase[ok]
        out["phase_mean"] = float(np.angle(np.sum(w[ok] * np.exp(1j * ang))) / (2 * np.pi)) % 1.0
    made = np.array([p["made_s"] for p in parcels], dtype=float)
    entered = np.array([p["entered_s"] for p in parcels], dtype=float)
    lam = np.array([p["lambda"] for p in parcels], dtype=float)
    trig = np.array([(o["open_s"] if (o := _opening_of(e, openings)) else np.nan) for e in entered])

    def stats(x: np.ndarray) -> dict[str, float]:
        good = np.isfinite(x)
        if not good.any():
            return {}
        return {"mean": float(np.sum(w[good] * x[good]) / np.sum(w[good])), "min": float(x[good].min()),
                "max": float(x[good].max())}

    out["lag_trigger_to_made_s"] = stats(trig - made)
    out["residence_s"] = stats(entered - made)
    out["lambda"] = stats(lam)
    out["rich_mole_fraction"] = float(np.sum(w[lam < 1.0]))
    return out


def bag_report(sampler: TesSampler, *, transient: Mapping[str, float], stationary: Mapping[str, float] | None,
               extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The bag.json content for a finished TES run."""
    bag, trig, p = sampler.bag, sampler.trigger, sampler.p
    parcels = bag.parcels()
    openings = [dict(o) for o in sampler.valve.openings]
    data: dict[str, Any] = {
        "edge": p.edge,
        "openings": openings,
        "transient": dict(transient),
        "stationary": dict(stationary) if stationary is not None else None,
        "bag_composition": bag.composition(),  # noise-free dry composition (transient is the analyser's reading)
        "bag": {"volume_l": bag.volume_l, "capacity_l": p.bag_capacity_l, "fill": bag.fill,
                "overfill": bag.overfilled, "dry_mol": bag.dry_mol, "water_removed_mol": bag.water_mol,
                "moles": dict(bag.moles), "basis": "dry",
                "std_temperature_K": p.std_temperature_K, "std_pressure_kPa": p.std_pressure_kPa},
        "trigger": {"level_kPa": trig.level_kPa, "max_kPa": trig.max_kPa, "min_kPa": trig.min_kPa,
                    "period_s": trig.period_s, "hysteresis_kPa": p.hysteresis_kPa,
                    "open_duration_s": p.open_duration_s, "open_delay_s": p.open_delay_s,
                    "close_delay_s": p.close_delay_s, "openings_per_bag": p.openings_per_bag},
        "transport": {"volume_to_valve_l": p.volume_to_valve_l, "split_fraction": p.split_fraction},
        "provenance": {"bin_s": p.provenance_bin_s, "parcels": parcels, **provenance_summary(parcels, openings)},
        "units": {"hc_ppm": "ppm C3 (propane equivalent), dry", "others": "dry mole fraction"},
    }
    if p.sample_point != "pre_cat":  # (pre_cat, the thesis's bench, is the default and keeps the key out)
        data["sample_point"] = p.sample_point
    if extra:
        data.update(extra)
    return _clean(data)


def write_bag_json(path: str | Path, sampler: TesSampler, *, transient: Mapping[str, float],
                   stationary: Mapping[str, float] | None = None, extra: Mapping[str, Any] | None = None) -> dict:
    data = bag_report(sampler, transient=transient, stationary=stationary, extra=extra)
    Path(path).write_text(json.dumps(data, indent=1))
    return data
