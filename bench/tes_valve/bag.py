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

Numerics: the moles (``bench.gas.Species`` order), the water and the parcel table (records of
``PARCEL``) are advanced by :func:`bag_step`, the one step function, from the valve's mean
position and the gas at the valve; a full parcel table is an event (``full``): it grows before
the next step.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from bench._jit import njit, py
from bench.component import Component, Input, OperatingPoint, record, zero
from bench.gas import DRY, DRY_UNIT_FACTOR, H2O, N_SPECIES, NAMES, R_J_PER_MOLK, PortGas, Species, to_record
from bench.settings import action
from bench.tes_valve.params import TesParams

DRY_SPECIES: tuple[str, ...] = tuple(NAMES[s] for s in DRY)
_DRY_AT = np.array([int(s) for s in DRY], dtype=np.int64)
_READINGS = {"co_pct": Species.CO, "co2_pct": Species.CO2, "hc_ppm": Species.HC, "nox_ppm": Species.NOX,
             "o2_pct": Species.O2}


def dry_pct_ppm(dry_fractions: dict[str, float]) -> dict[str, float]:
    """Dry mole fractions -> the analyser's units (``bench.gas.DRY_UNIT_FACTOR``: HC as ppm C3,
    like the engine's exhaust.hc_ppm)."""
    return {name: DRY_UNIT_FACTOR[s] * dry_fractions[NAMES[s]] for name, s in _READINGS.items()}


State = np.dtype([
    ("water_mol", "f8"),  # condensed water
    ("open", np.int64),  # 1 while the newest parcel takes this opening's gas
    ("sample_kgps", "f8"),  # sample flow into the bag
    ("catalyst_kgps", "f8"),  # flow on to the catalyst/muffler
    ("n_parcels", np.int64),
    ("dry_mol", "f8"),  # dry moles in the bag
])
Constants = np.dtype([
    ("split_fraction", "f8"), ("provenance_bin_s", "f8"),
    ("std_temperature_K", "f8"), ("std_pressure_kPa", "f8"), ("capacity_l", "f8"), ("overfill_fraction", "f8"),
])
PARCEL = np.dtype([
    ("made_first_s", "f8"),  # made_s of the parcel's first gas (the merge window starts there)
    ("made_x_mol", "f8"),  # sum of made_s x dry moles
    ("entered_x_mol", "f8"),  # sum of entered_s x dry moles
    ("mol", "f8"),  # dry moles
    ("lambda_x_mol", "f8"),  # sum of lambda x dry moles
])
Outputs = np.dtype([("volume_l", "f8"), ("fill_fraction", "f8"), ("overfill", "f8"), ("sample_flow_gps", "f8"),
                    ("catalyst_flow_gps", "f8")])
FULL = 1  # event: the parcel table is full


@njit(cache=True, inline="always")
def _outputs(b, k, moles: np.ndarray, y) -> None:
    dry = 0.0
    for i in range(_DRY_AT.shape[0]):
        dry += moles[_DRY_AT[i]]
    b.dry_mol = dry
    volume = 1e3 * dry * R_J_PER_MOLK * k.std_temperature_K / (1e3 * k.std_pressure_kPa)  # ideal gas, standard state
    fill = volume / k.capacity_l
    y.volume_l = volume
    y.fill_fraction = fill
    y.overfill = 1.0 if fill > k.overfill_fraction else 0.0
    y.sample_flow_gps = 1e3 * b.sample_kgps
    y.catalyst_flow_gps = 1e3 * b.catalyst_kgps


@njit(cache=True, _nrt=False)
def bag_step(t_s: float, dt_s: float, b, k, moles: np.ndarray, parcels: np.ndarray, y, valve_position: float,
             gas) -> int:
    """Collect over one step (``valve_position`` = the valve's mean position over it) from the gas
    at the valve. The parcel table must have room for one row; returns FULL when it has none left."""
    share = min(max(valve_position, 0.0), 1.0) * k.split_fraction
    mass_flow = gas.mass_flow_kgps
    b.sample_kgps = share * mass_flow
    b.catalyst_kgps = mass_flow - b.sample_kgps  # to catalyst/muffler
    mm = gas.molar_mass_kgpmol
    molar_flow = mass_flow / mm if mm > 0 else 0.0
    n_mol = share * molar_flow * dt_s
    if n_mol <= 0.0:
        b.open = 0
        _outputs(b, k, moles, y)
        return 0
    x = gas.x
    for i in range(_DRY_AT.shape[0]):
        moles[_DRY_AT[i]] += n_mol * x[_DRY_AT[i]]
    x_h2o = x[H2O]
    b.water_mol += n_mol * x_h2o
    n_dry = n_mol * (1.0 - x_h2o)
    entered = t_s + dt_s
    made_s = gas.made_s
    n = b.n_parcels
    if n > 0 and b.open != 0 and abs(made_s - parcels[n - 1].made_first_s) <= k.provenance_bin_s:
        last = parcels[n - 1]
        last.made_x_mol += made_s * n_dry
        last.entered_x_mol += entered * n_dry
        last.mol += n_dry
        last.lambda_x_mol += gas.lambda_ * n_dry
    else:
        p = parcels[n]
        p.made_first_s = made_s
        p.made_x_mol = made_s * n_dry
        p.entered_x_mol = entered * n_dry
        p.mol = n_dry
        p.lambda_x_mol = gas.lambda_ * n_dry
        b.n_parcels = n + 1
    b.open = 1
    _outputs(b, k, moles, y)
    return FULL if b.n_parcels >= parcels.shape[0] else 0


class Bag(Component):
    """The sample bag: the diverted exhaust, dry, with the provenance of every parcel."""

    State, Outputs = State, Outputs
    signals = {"volume_l": "bag.volume_l", "fill_fraction": "bag.fill", "overfill": "bag.overfill",
               "sample_flow_gps": "valve.sample_flow_gps", "catalyst_flow_gps": "valve.catalyst_flow_gps"}
    inputs = (Input("valve_position", "valve.mean_position"), Input("gas", "valve.gas"))
    data = ("state", "constants", "mole_array", "parcel_table", "y")
    events = ("full",)
    step_function = staticmethod(bag_step)

    def __init__(self, params: TesParams, phase_of: Callable[[float], float] | None = None) -> None:
        self.p = params
        self.phase_of = phase_of
        self.constants = record(Constants, split_fraction=params.split_fraction,
                                provenance_bin_s=params.provenance_bin_s, std_temperature_K=params.std_temperature_K,
                                std_pressure_kPa=params.std_pressure_kPa, capacity_l=params.bag_capacity_l,
                                overfill_fraction=params.overfill_fraction)
        self.state = record(State)
        self.mole_array = np.zeros(N_SPECIES)  # dry moles per species (Species order; H2O stays 0)
        self.parcel_table = np.zeros(256, PARCEL).view(np.recarray)
        self.y = record(Outputs)
        self._gas = None
        self.reset()

    @classmethod
    def build(cls, params, ctx) -> "Bag":
        return cls(params.tes, phase_of=ctx.part("signal_generator").phase)

    @classmethod
    def extra_settings(cls) -> list:
        return [action("bag.reset", "a new bag: emptied, the trigger's opening count starts again")]

    def set_setting(self, key: str, value, by: str = "") -> bool:
        if key != "bag.reset":
            return False
        self.reset()
        return True

    def reset(self) -> None:
        zero(self.state)
        self.mole_array[:] = 0.0
        _py_outputs(self.state, self.constants, self.mole_array, self.y)

    def settle(self, point: OperatingPoint, inputs: dict) -> None:
        self.reset()

    @property
    def moles(self) -> dict[str, float]:
        """Dry moles of each gas in the bag."""
        return dict(zip(DRY_SPECIES, self.mole_array[_DRY_AT].tolist()))

    @property
    def water_mol(self) -> float:
        return float(self.state.water_mol)

    @property
    def sample_flow_kgps(self) -> float:
        return float(self.state.sample_kgps)

    @property
    def catalyst_flow_kgps(self) -> float:
        return float(self.state.catalyst_kgps)

    def on_event(self, mask: int, t_s: float, dt_s: float) -> None:
        if mask & FULL:  # double the parcel table
            n = int(self.state.n_parcels)
            new = np.zeros(2 * len(self.parcel_table), PARCEL).view(np.recarray)
            new[:n] = self.parcel_table[:n]
            self.parcel_table = new
            self.data_changed()

    # --- integration ---------------------------------------------------------------------
    def step(self, t_s: float, dt_s: float, valve_position: float, gas: PortGas) -> None:
        """Collect over one step: ``valve_position`` is the valve's mean position over the step."""
        self._gas = to_record(gas, self._gas)
        self.call_step(t_s, dt_s, valve_position, self._gas)

    # --- state ---------------------------------------------------------------------------
    @property
    def dry_mol(self) -> float:
        return float(self.state.dry_mol)

    @property
    def volume_l(self) -> float:
        """Dry volume at the standard state."""
        return float(self.y.volume_l)

    @property
    def fill(self) -> float:
        return float(self.y.fill_fraction)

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
        """The bag's parcels: made_s, entered_s (mole-weighted means), moles (dry), lambda, phase
        (of the load cycle when the gas was made)."""
        out = []
        for row in self.parcel_table[: int(self.state.n_parcels)].tolist():
            _, made_n, entered_n, n, lam_n = row
            made = made_n / n
            phase = float(self.phase_of(made)) % 1.0 if self.phase_of else math.nan
            out.append({"made_s": made, "entered_s": entered_n / n, "moles": n, "lambda": lam_n / n, "phase": phase})
        return out

    def outputs(self) -> dict[str, float]:
        return self.values()


_py_outputs = py(_outputs)
