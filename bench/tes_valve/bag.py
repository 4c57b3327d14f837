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

Numerics: the moles, the water and the parcels are arrays advanced by :func:`bag_step` (numba via
``bench._jit``; the bench's compiled step loop calls it too); the parcel table grows when full
(:meth:`Bag.make_room`).
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from bench._jit import njit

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


# ---- state slots (Bag._s) ----
S_WATER = 0  # condensed water, mol
S_OPEN = 1  # 1 while the newest parcel takes this opening's gas
S_SAMPLE = 2  # sample flow, kg/s
S_CATALYST = 3  # flow on to the catalyst, kg/s
S_NPARCELS = 4
N_STATE = 5
# parcel rows: made_first, made_sum*n, entered*n, n, lambda*n
# wet fractions in the gas array given to bag_step: SPECIES order
_DRY_AT = np.array([SPECIES.index(s) for s in DRY_SPECIES], dtype=np.int64)
_H2O_AT = SPECIES.index("h2o")


@njit(cache=True, _nrt=False)
def bag_step(b: np.ndarray, moles: np.ndarray, parcels: np.ndarray, split_fraction: float, bin_s: float,
             t_s: float, dt_s: float, valve_position: float, made_s: float, lambda_: float, mass_flow_kgps: float,
             molar_mass_kgpmol: float, x: np.ndarray) -> None:
    """Collect over one step (``valve_position`` = the valve's mean position over it) from the gas
    at the valve (``x``: wet fractions in SPECIES order). The parcel table must have room for one
    row (``b[S_NPARCELS] < len(parcels)``)."""
    share = min(max(valve_position, 0.0), 1.0) * split_fraction
    b[S_SAMPLE] = share * mass_flow_kgps
    b[S_CATALYST] = mass_flow_kgps - b[S_SAMPLE]  # to catalyst/muffler
    molar_flow = mass_flow_kgps / molar_mass_kgpmol if molar_mass_kgpmol > 0 else 0.0
    n_mol = share * molar_flow * dt_s
    if n_mol <= 0.0:
        b[S_OPEN] = 0.0
        return
    for i in range(_DRY_AT.shape[0]):
        moles[i] += n_mol * x[_DRY_AT[i]]
    x_h2o = x[_H2O_AT]
    b[S_WATER] += n_mol * x_h2o
    n_dry = n_mol * (1.0 - x_h2o)
    entered = t_s + dt_s
    n = int(b[S_NPARCELS])
    if n > 0 and b[S_OPEN] != 0.0 and abs(made_s - parcels[n - 1, 0]) <= bin_s:
        last = n - 1
        parcels[last, 1] += made_s * n_dry
        parcels[last, 2] += entered * n_dry
        parcels[last, 3] += n_dry
        parcels[last, 4] += lambda_ * n_dry
    else:
        parcels[n, 0] = made_s
        parcels[n, 1] = made_s * n_dry
        parcels[n, 2] = entered * n_dry
        parcels[n, 3] = n_dry
        parcels[n, 4] = lambda_ * n_dry
        b[S_NPARCELS] = n + 1
    b[S_OPEN] = 1.0


class Bag:
    def __init__(self, params: TesParams, phase_of: Callable[[float], float] | None = None) -> None:
        self.p = params
        self.phase_of = phase_of
        self._s = np.zeros(N_STATE)
        self._moles = np.zeros(len(DRY_SPECIES))
        self._parcels = np.zeros((256, 5))
        self._x = np.zeros(len(SPECIES))
        self.reset()

    def reset(self) -> None:
        self._s[:] = 0.0
        self._moles[:] = 0.0

    @property
    def moles(self) -> dict[str, float]:
        """Dry moles of each gas in the bag."""
        return dict(zip(DRY_SPECIES, self._moles.tolist()))

    @property
    def water_mol(self) -> float:
        return float(self._s[S_WATER])

    @property
    def sample_flow_kgps(self) -> float:
        return float(self._s[S_SAMPLE])

    @property
    def catalyst_flow_kgps(self) -> float:
        return float(self._s[S_CATALYST])

    def make_room(self) -> None:
        """Ensure the parcel table has room for one more row (doubles it when full)."""
        n = int(self._s[S_NPARCELS])
        if n >= len(self._parcels):
            new = np.zeros((2 * len(self._parcels), 5))
            new[:n] = self._parcels[:n]
            self._parcels = new

    def has_room(self) -> bool:
        return int(self._s[S_NPARCELS]) < len(self._parcels)

    # --- integration ---------------------------------------------------------------------
    def step(self, t_s: float, dt_s: float, valve_position: float, gas: PortGas) -> None:
        """Collect over one step: ``valve_position`` is the valve's mean position over the step."""
        self.make_room()
        x = self._x
        for i, sp in enumerate(SPECIES):
            x[i] = getattr(gas, f"x_{sp}")
        bag_step(self._s, self._moles, self._parcels, float(self.p.split_fraction), float(self.p.provenance_bin_s),
                 float(t_s), float(dt_s), float(valve_position), float(gas.made_s), float(gas.lambda_),
                 float(gas.mass_flow_kgps), float(gas.molar_mass_kgpmol), x)

    # --- state ---------------------------------------------------------------------------
    @property
    def dry_mol(self) -> float:
        return sum(self._moles.tolist())  # DRY_SPECIES order, as sum(self.moles.values())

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
        for _, made_n, entered_n, n, lam_n in self._parcels[: int(self._s[S_NPARCELS])].tolist():
            made = made_n / n
            phase = float(self.phase_of(made)) % 1.0 if self.phase_of else math.nan
            out.append({"made_s": made, "entered_s": entered_n / n, "moles": n, "lambda": lam_n / n, "phase": phase})
        return out

    def outputs(self) -> dict[str, float]:
        p, s = self.p, self._s.tolist()
        volume = 1e3 * self.dry_mol * R_JpmolK * p.std_temperature_K / (1e3 * p.std_pressure_kPa)  # == volume_l
        fill = volume / p.bag_capacity_l  # == fill
        return {
            "bag.volume_l": volume,
            "bag.fill": fill,
            "bag.overfill": 1.0 if fill > p.overfill_fraction else 0.0,
            "valve.sample_flow_gps": 1e3 * s[S_SAMPLE],
            "valve.catalyst_flow_gps": 1e3 * s[S_CATALYST],
        }
