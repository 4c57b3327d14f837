"""The sample bag: the diverted exhaust in moles of each gas, dry, with the provenance of every parcel.

Diverted flow (SPEC 6): n_dot_bag = valve position x split fraction x molar exhaust flow at the
valve (``split_fraction`` is an estimate, see TesParams). Dry basis: the water is condensed out
in the bag and the sample conditioning before the analyser (bag and cooler at room temperature,
far below the exhaust dew point of ~50 °C); the analyser reports dry, so the bag counts dry moles
and keeps the condensed water apart (``water_mol``, the vapour left at saturation is neglected).
Volume at the standard state of ``std_temperature_K``/``std_pressure_kPa`` (default DIN 1343:
273.15 K, 101.325 kPa) by the ideal gas law V = n R T / p.

Provenance: each step's inflow is a parcel {made_s, entered_s, moles, lambda, phase}; parcels
whose made_s lie within ``provenance_bin_s`` of each other in one opening are merged
(mole-weighted), and phase = ``phase_of(made_s)``, the phase of the load cycle when the gas left
the cylinder (from the signal generator).
"""

from __future__ import annotations

import math
from typing import Callable

from bench.tes_valve.params import TesParams
from bench.tes_valve.transport import SPECIES, PortGas

R_JpmolK = 8.314462618  # molar gas constant
DRY_SPECIES: tuple[str, ...] = tuple(s for s in SPECIES if s != "h2o")


def dry_pct_ppm(dry_fractions: dict[str, float]) -> dict[str, float]:
    """Dry mole fractions -> the analyser's units (HC as ppm C3, propane equivalent, like the
    engine's exhaust.hc_ppm: the carbon count x_hc (C1 basis) divided by 3)."""
    x = dry_fractions
    return {
        "co_pct": 100.0 * x["co"],
        "co2_pct": 100.0 * x["co2"],
        "hc_ppm": 1e6 * x["hc"] / 3.0,
        "nox_ppm": 1e6 * x["nox"],
        "o2_pct": 100.0 * x["o2"],
    }


class Bag:
    def __init__(self, params: TesParams, phase_of: Callable[[float], float] | None = None) -> None:
        self.p = params
        self.phase_of = phase_of
        self.reset()

    def reset(self) -> None:
        self.moles = dict.fromkeys(DRY_SPECIES, 0.0)
        self.water_mol = 0.0
        self._parcels: list[list[float]] = []  # [made_first, made_sum*n, entered*n, n, lambda*n]
        self._open_parcel = False
        self.sample_flow_kgps = 0.0
        self.catalyst_flow_kgps = 0.0

    # --- integration ---------------------------------------------------------------------
    def step(self, t_s: float, dt_s: float, valve_position: float, gas: PortGas) -> None:
        """Collect over one step: ``valve_position`` is the valve's mean position over the step."""
        share = min(max(valve_position, 0.0), 1.0) * self.p.split_fraction
        self.sample_flow_kgps = share * gas.mass_flow_kgps
        self.catalyst_flow_kgps = gas.mass_flow_kgps - self.sample_flow_kgps  # to catalyst/muffler
        n_mol = share * gas.molar_flow_molps * dt_s
        if n_mol <= 0.0:
            self._open_parcel = False
            return
        for s in DRY_SPECIES:
            self.moles[s] += n_mol * getattr(gas, f"x_{s}")
        self.water_mol += n_mol * gas.x_h2o
        n_dry = n_mol * (1.0 - gas.x_h2o)
        entered = t_s + dt_s
        last = self._parcels[-1] if self._parcels and self._open_parcel else None
        if last is not None and abs(gas.made_s - last[0]) <= self.p.provenance_bin_s:
            last[1] += gas.made_s * n_dry
            last[2] += entered * n_dry
            last[3] += n_dry
            last[4] += gas.lambda_ * n_dry
        else:
            self._parcels.append([gas.made_s, gas.made_s * n_dry, entered * n_dry, n_dry, gas.lambda_ * n_dry])
        self._open_parcel = True

    # --- state ---------------------------------------------------------------------------
    @property
    def dry_mol(self) -> float:
        return sum(self.moles.values())

    @property
    def volume_l(self) -> float:
        """Dry volume at the standard state."""
        return 1e3 * self.dry_mol * R_JpmolK * self.p.std_temperature_K / (1e3 * self.p.std_pressure_kPa)

    @property
    def fill(self) -> float:
        return self.volume_l / self.p.bag_capacity_l

    @property
    def overfilled(self) -> bool:
        return self.fill > self.p.overfill_fraction

    def dry_fractions(self) -> dict[str, float]:
        n = self.dry_mol
        return {s: (v / n if n > 0 else 0.0) for s, v in self.moles.items()}

    def composition(self) -> dict[str, float]:
        """Dry composition as co_pct, co2_pct, hc_ppm (C3), nox_ppm, o2_pct (NaN when empty)."""
        if self.dry_mol <= 0:
            return dict.fromkeys(("co_pct", "co2_pct", "hc_ppm", "nox_ppm", "o2_pct"), math.nan)
        return dry_pct_ppm(self.dry_fractions())

    def parcels(self) -> list[dict[str, float]]:
        out = []
        for _, made_n, entered_n, n, lam_n in self._parcels:
            made = made_n / n
            phase = float(self.phase_of(made)) % 1.0 if self.phase_of else math.nan
            out.append({"made_s": made, "entered_s": entered_n / n, "moles": n, "lambda": lam_n / n, "phase": phase})
        return out

    def outputs(self) -> dict[str, float]:
        return {
            "bag.volume_l": self.volume_l,
            "bag.fill": self.fill,
            "bag.overfill": 1.0 if self.overfilled else 0.0,
            "valve.sample_flow_gps": 1e3 * self.sample_flow_kgps,
            "valve.catalyst_flow_gps": 1e3 * self.catalyst_flow_kgps,
        }
