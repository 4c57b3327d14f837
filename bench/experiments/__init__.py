"""Experiments: what the bench is asked to do (PyBaMM-style, apart from model and parameters).

An experiment file is TOML with an ``[experiment]`` table (fields of
:class:`ExperimentParams`) and, optionally, any parameter tables (``[engine.wall_wetting]``,
``[tes]``, ``[signal_generator]`` ...) that override the defaults for this experiment.
Shipped experiments live beside this file; ``bench experiments`` lists them.

Kinds:
* ``torque_step`` -- torque demand ``torque_Nm`` -> ``torque_to_Nm`` at ``step_time_s``, as a step
  (``ramp_s`` = 0) or a ramp of ``ramp_s`` seconds (thesis 5.6, app. E Figs. 8-11).
* ``sine_load`` -- torque demand ``torque_Nm`` + ``amplitude_Nm`` sin(2 pi ``frequency_Hz`` t).
* ``stationary`` -- hold ``speed_rpm`` and ``torque_Nm`` (or a fixed ``throttle_deg`` >= 0).
* ``cycle`` -- a hybrid vehicle on a drive cycle (SPEC 22, ``bench.hybrid``): the dyno holds the
  ICE speed and the throttle follows the ICE torque that the hybrid's power distribution asks for
  (``[hybrid]``, ``[vehicle]``, ``[cycle]``); ``duration_s`` defaults to the cycle's length.
* ``tes`` -- the TES loop (thesis 6.5): brake at constant speed, throttle from the signal generator
  (``[signal_generator]``), sampling valve on the ``[tes] edge``.

Torque demands set the throttle from the inverse stationary map (optionally with a PI trim
on the lab's eq. 6.1 torque), at the brake's speed set point ``speed_rpm``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from bench.config import ConfigError, load_toml, rng
from bench.control.demand import demand_record, torque_demand_Nm

SHIPPED_DIR = Path(__file__).parent

# the experiment fields each kind reads (the rest of the kind-specific fields are moot; the cycle
# reads [hybrid], [vehicle], [cycle] instead)
_KIND_FIELDS = {
    "torque_step": {"torque_Nm", "torque_to_Nm", "step_time_s", "ramp_s", "torque_pi", "torque_pi_kp_deg_per_Nm",
                    "torque_pi_ki_deg_per_Nm_s"},
    "sine_load": {"torque_Nm", "amplitude_Nm", "frequency_Hz", "torque_pi", "torque_pi_kp_deg_per_Nm",
                  "torque_pi_ki_deg_per_Nm_s"},
    "stationary": {"torque_Nm", "throttle_deg", "torque_pi", "torque_pi_kp_deg_per_Nm", "torque_pi_ki_deg_per_Nm_s"},
    "tes": {"stationary_reference_s"},
    "cycle": set(),
}
_KIND_SPECIFIC = set().union(*_KIND_FIELDS.values())


@dataclass(frozen=True)
class ExperimentParams:
    name: str = "custom"
    description: str = ""
    kind: Literal["torque_step", "sine_load", "stationary", "tes", "cycle"] = "stationary"
    speed_rpm: float = field(default=2000.0, metadata=rng(400.0, 7000.0))
    duration_s: float = field(default=10.0, metadata=rng(gt=0.0, hi=86400.0))
    torque_Nm: float = field(default=75.0, metadata=rng(-50.0, 400.0))
    throttle_deg: float = field(default=-1.0, metadata=rng(-1.0, 90.0))  # >= 0: fixed throttle (stationary)
    torque_to_Nm: float = field(default=180.0, metadata=rng(-50.0, 400.0))
    step_time_s: float = field(default=2.0, metadata=rng(0.0, 86400.0))
    ramp_s: float = field(default=0.0, metadata=rng(0.0, 3600.0))
    amplitude_Nm: float = field(default=50.0, metadata=rng(0.0, 400.0))
    frequency_Hz: float = field(default=0.1, metadata=rng(gt=0.0, hi=50.0))
    speed_control: Literal["brake", "ideal"] = "brake"
    torque_pi: bool = False  # PI trim of the throttle on the eq. 6.1 torque
    torque_pi_kp_deg_per_Nm: float = field(default=0.02, metadata=rng(0.0, 10.0))  # E
    torque_pi_ki_deg_per_Nm_s: float = field(default=0.2, metadata=rng(0.0, 100.0))  # E
    stationary_reference_s: float = field(default=20.0, metadata=rng(gt=0.0, hi=3600.0))  # TES reference hold

    def __post_init__(self) -> None:
        if self.kind != "torque_step":
            return
        if self.step_time_s >= self.duration_s:
            raise ConfigError(f"experiment.step_time_s = {self.step_time_s:g} s is not before the end of the run "
                              f"(experiment.duration_s = {self.duration_s:g} s): the torque step never happens; give "
                              "a step time below the duration")
        if self.step_time_s + self.ramp_s > self.duration_s:
            raise ConfigError(f"experiment.step_time_s + ramp_s = {self.step_time_s:g} + {self.ramp_s:g} s ends after "
                              f"the run (experiment.duration_s = {self.duration_s:g} s): the ramp never reaches "
                              "torque_to_Nm; shorten the ramp or lengthen the run")

    def unread(self, p) -> dict[str, str]:
        """The experiment's keys this configuration never reads (``bench.params.unused_settings``):
        the other kinds' fields; the torque demand's when the throttle is fixed."""
        out: dict[str, str] = {}
        for f in sorted(_KIND_SPECIFIC - _KIND_FIELDS[self.kind]):
            users = [k for k, v in _KIND_FIELDS.items() if f in v]
            out[f"experiment.{f}"] = (f"experiment.kind = {self.kind!r} does not use it (it is read by "
                                      f"kind {' | '.join(repr(u) for u in users)})"
                                      + ("; the signal generator drives the throttle (signal_generator.*)"
                                         if self.kind == "tes" else ""))
        if self.kind == "stationary" and self.throttle_deg >= 0.0:
            for f in ("torque_Nm", "torque_pi", "torque_pi_kp_deg_per_Nm", "torque_pi_ki_deg_per_Nm_s"):
                out[f"experiment.{f}"] = (f"experiment.throttle_deg = {self.throttle_deg:g} fixes the throttle "
                                          "(throttle_deg = -1 sets it from torque_Nm)")
        return out

    def torque_demand_Nm(self, t_s: float) -> float:
        """The torque demand at ``t_s`` (bench.control.demand: the function the bench's
        compiled loop calls too)."""
        return float(torque_demand_Nm(demand_record(self), float(t_s)))

    def torque_range_Nm(self) -> tuple[float, float]:
        if self.kind == "torque_step":
            return min(self.torque_Nm, self.torque_to_Nm), max(self.torque_Nm, self.torque_to_Nm)
        if self.kind == "sine_load":
            return self.torque_Nm - self.amplitude_Nm, self.torque_Nm + self.amplitude_Nm
        return self.torque_Nm, self.torque_Nm


def shipped() -> dict[str, Path]:
    return {p.stem: p for p in sorted(SHIPPED_DIR.glob("*.toml"))}


def resolve(name_or_path: str) -> tuple[str, Path]:
    """A shipped experiment's name or a path to a TOML file -> (name, path)."""
    ships = shipped()
    if name_or_path in ships:
        return name_or_path, ships[name_or_path]
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if p.is_dir():
            raise ConfigError(f"{p}: is a directory; an experiment is a shipped name ({', '.join(ships)}) or a "
                              ".toml file")
        if not p.is_file():
            raise ConfigError(f"{p}: experiment file not found")
        return p.stem, p
    import difflib

    near = difflib.get_close_matches(name_or_path, list(ships), n=3)
    raise ConfigError(
        f"unknown experiment {name_or_path!r}; shipped experiments: {', '.join(ships)}"
        + (f" (did you mean {near[0]!r}?)" if near else "") + "; or give a path to a .toml file"
    )


def describe(path: Path) -> str:
    data = load_toml(path)
    return str(data.get("experiment", {}).get("description", ""))
