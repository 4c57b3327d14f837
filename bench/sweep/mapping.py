"""The engine-mapping experiment (``bench map``): stationary points over a speed x
load grid, as the engine-dynamometer mapping of MathWorks' SI engine dynamometer reference
application does, producing a stationary map in the schema ``engine.map_csv`` loads
(:mod:`bench.engine.stationary_map`).

At each point the bench's brake holds the speed (``experiment.speed_control``, default the brake's
speed loop) and the throttle is held fixed: either given (``throttles-deg``), or found by a
throttle search (Brent's method on the settled value) that reaches a brake torque
(``torques-Nm``) or a manifold pressure (``maps-kPa``, the load axis of the shipped map). Each
point starts from the bench's own steady start at that speed and throttle (``Bench`` reset: the
manifold, the fuel film and the brake at their steady values, the lambda loop's correction at 0),
so a point does not depend on which point ran before it (or on which worker ran it).

Settle criterion (stated, :class:`Settle`): every ``check_s`` of simulated time, over the last
``window_s`` seconds, the means of the window's first and second halves are compared; the point has
settled when for each of the measured brake torque, the air flow and the lambda the change is
within its tolerance (torque: ``torque_rel`` of the mean or ``torque_abs_Nm``, whichever is larger;
air: ``air_rel``; lambda: ``lambda_abs``). Halves' means, not the peak-to-peak: the switching lambda
controller keeps a limit cycle (0.1-1.2 s period) that never dies out. The settle time is the end
of the first window that passes; a point that has not settled within ``max_s`` is a failed row
(the reason gives the changes), as is a point where the engine stalls or the brake does not hold
the speed.

Averaging: over ``average_s`` seconds after the settle time, trimmed to whole cycles of the lambda
controller (from the first to the last lean-to-rich switch of the ECU's switching sensor) when at
least two cycles lie in it, so that the limit cycle does not bias the mean.

Measured (means over the averaging window; the signals of ``bench.signals``):
``torque_Nm`` the dyno's eq. 6.1 torque (load cell + inertia, ``dyno.engine_torque_calc_Nm``; on
an ideal dyno, ``speed_control = "ideal"``, which has no brake or load cell: the shaft torque),
``air_flow_gps`` (``engine.air_flow_gps``, into the cylinders), ``fuel_flow_gps`` (the injected
fuel, ``engine.fuel_injected_gps``), ``lambda`` (the bench's lambda meter) and ``engine_lambda``
(the charge's), ``map_kPa``, the engine-out dry emissions ``co_pct hc_ppm nox_ppm co2_pct o2_pct
h2_pct``, the exhaust temperatures ``exhaust_temperature_C`` (at the port: the model's map term
with its lambda correction, ``exhaust.port_temperature_C``; the map CSV's column) and
``cat_inlet_temperature_C`` (after the manifold's and pipe's walls; results only: the walls' heat
capacity makes it the slowest signal, so it is not part of the settle criterion).
Optional ``friction_Nm`` (``friction = "motoring"``): the motoring torque at the same speed and
throttle, measured with every cycle misfiring (``faults.misfire`` fraction 1: ignition off) on a
dyno that can motor (``speed_control = "ideal"``) -- Heywood's motoring method; without it the map
has no friction column and the loader uses its Barnes-Moss estimate.
"""

from __future__ import annotations

import csv
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from bench.assembly import Bench, Recorder
from bench.config import ConfigError
from bench.engine import chemistry as chem
from bench.engine.stationary_map import MapError, SHIPPED_MAP, load_map
from bench.params import load_params
from bench.sweep.points import Point
from bench.sweep import run_points
from bench.sweep.store import RowStore, open_folder

LOADS = {"throttle": "throttle_deg", "torque": "torque_Nm", "map": "map_kPa"}

# measured columns: name -> bus signal
SIGNALS = {
    "torque_Nm": "dyno.engine_torque_calc_Nm",
    "engine_torque_Nm": "engine.torque_Nm",
    "air_flow_gps": "engine.air_flow_gps",
    "fuel_flow_gps": "engine.fuel_injected_gps",
    "lambda": "lambda_meter.lambda",
    "engine_lambda": "engine.lambda",
    "map_kPa": "engine.map_kPa",
    "co_pct": "exhaust.co_pct",
    "hc_ppm": "exhaust.hc_ppm",
    "nox_ppm": "exhaust.nox_ppm",
    "co2_pct": "exhaust.co2_pct",
    "o2_pct": "exhaust.o2_pct",
    "h2_pct": "exhaust.h2_pct",
    "exhaust_temperature_C": "exhaust.port_temperature_C",
    "cat_inlet_temperature_C": "exhaust.cat_inlet_temperature_C",
    "speed_rpm_measured": "engine.speed_rpm",
    "throttle_angle_deg": "throttle.angle_deg",
}
# the map CSV's columns (bench.engine.stationary_map), in the shipped map's order
MAP_COLUMNS = ("speed_rpm", "torque_Nm", "map_kPa", "air_flow_gps", "fuel_flow_gps", "co_pct", "hc_ppm", "nox_ppm",
               "o2_pct", "co2_pct", "exhaust_temperature_C")


# the keys the mapping sets itself, per point, and the option that gives their values
OWN_KEYS = {"experiment.speed_rpm": "--speeds-rpm",
            "experiment.throttle_deg": "--throttles-deg, or the throttle search of --torques-Nm / --maps-kPa"}


class NotSettled(RuntimeError):
    """A point that did not meet the settle criterion within its time."""


class Stalled(RuntimeError):
    """The engine stalled at a point."""


# Settle's fields -> the ``bench map`` option that sets each and its unit (for the error messages)
SETTLE_OPTIONS = {"window_s": ("--settle-window-s", " s"), "max_s": ("--settle-max-s", " s"),
                  "check_s": ("settle check_s", " s"), "average_s": ("--average-s", " s"),
                  "torque_rel": ("--torque-tol", " (a fraction)"), "torque_abs_Nm": ("--torque-tol-Nm", " Nm"),
                  "air_rel": ("--air-tol", " (a fraction)"), "lambda_abs": ("--lambda-tol", "")}


# the longest windows of a point (simulated seconds): an hour to settle, ten minutes to average over
MAX_SETTLE = {"window_s": 600.0, "max_s": 3600.0, "check_s": 600.0, "average_s": 600.0}


@dataclass(frozen=True)
class Settle:
    """The settle criterion (module docstring) and the averaging window."""

    window_s: float = 2.0
    torque_rel: float = 0.005
    torque_abs_Nm: float = 0.3
    air_rel: float = 0.005
    lambda_abs: float = 0.005
    max_s: float = 30.0
    check_s: float = 0.5
    average_s: float = 4.0

    def __post_init__(self) -> None:
        for name, (option, unit) in SETTLE_OPTIONS.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"{option} {v!r}: must be a number > 0{unit} (the settle criterion's {name})")
        for name, top in MAX_SETTLE.items():
            if getattr(self, name) > top:
                raise ConfigError(f"{SETTLE_OPTIONS[name][0]} {getattr(self, name):g}: at most {top:g} s (each point "
                                  "keeps its samples over these windows in memory and runs that long)")
        if self.max_s < self.window_s:
            raise ConfigError(f"--settle-max-s {self.max_s:g}: must be at least --settle-window-s ({self.window_s:g} s): "
                              "a point needs one whole window to settle")

    def describe(self) -> str:
        return (f"settled when, over the last {self.window_s:g} s (checked every {self.check_s:g} s), the means of "
                f"the two halves differ by at most max({100 * self.torque_rel:g} %, {self.torque_abs_Nm:g} Nm) in "
                f"torque, {100 * self.air_rel:g} % in air flow and {self.lambda_abs:g} in lambda; at most "
                f"{self.max_s:g} s; then averaged over {self.average_s:g} s (whole lambda-controller cycles)")


@dataclass
class MapTask:
    """The mapping experiment's :class:`bench.sweep.PointTask`: a point's coordinates are
    ``speed_rpm`` and the load (``throttle_deg`` | ``torque_Nm`` | ``map_kPa``)."""

    load: str = "throttle"
    overrides: tuple[str, ...] = ()
    settle: Settle = field(default_factory=Settle)
    dt_s: float = 1e-3
    friction: str = "estimate"  # | "motoring"
    search_xtol_deg: float = 0.002
    record_every: int = 10

    def __post_init__(self) -> None:
        if self.load not in LOADS:
            raise ConfigError(f"map load {self.load!r}: one of {', '.join(LOADS)}")
        if self.friction not in ("estimate", "motoring"):
            raise ConfigError(f"map friction {self.friction!r}: 'estimate' (the loader's Barnes-Moss) or 'motoring'")
        self.overrides = tuple(self.overrides)
        for o in self.overrides:  # (each point sets these itself: a --set of them would be replaced)
            key = str(o).split("=", 1)[0].strip()
            if key in OWN_KEYS:
                raise ConfigError(f"--set {o}: the mapping sets {key} at every point ({OWN_KEYS[key]}), so this "
                                  "value would be replaced; leave it out")
        self._travel: tuple[float, float] | None = None

    # ---------------------------------------------------------------- the bench at one throttle
    def params(self, speed_rpm: float, throttle_deg: float, extra: Sequence[str] = ()):
        return load_params("stationary", [*self.overrides, f"experiment.speed_rpm={float(speed_rpm)!r}",
                                          f"experiment.throttle_deg={float(throttle_deg)!r}", *extra])

    def setup(self) -> None:
        """Build one bench (loads the compiled loop and the air map) and note the throttle travel."""
        p = self.params(2000.0, 30.0)
        self._travel = (p.servo.travel_min_deg, p.servo.travel_max_deg)
        Bench(p)

    def travel(self) -> tuple[float, float]:
        if getattr(self, "_travel", None) is None:
            p = self.params(2000.0, 30.0)
            self._travel = (p.servo.travel_min_deg, p.servo.travel_max_deg)
        return self._travel

    def hold(self, speed_rpm: float, throttle_deg: float, average: bool = True,
             extra: Sequence[str] = ()) -> dict[str, Any]:
        """Run the bench at a fixed speed set point and throttle until settled (then average):
        the means of :data:`SIGNALS`, their standard deviations (``*_std``), the settle time."""
        st, dt = self.settle, self.dt_s
        p = self.params(speed_rpm, throttle_deg, extra)
        b = Bench(p)
        every = self.record_every
        total_s = st.max_s + st.average_s
        cap = int(total_s / (dt * every)) + 8
        rec = Recorder(b, every, cap)
        names = rec.names
        col = {k: names.index(s) for k, s in SIGNALS.items()}
        if p.experiment.speed_control == "ideal":  # no brake, no load cell: the ideal dyno's shaft torque
            col["torque_Nm"] = col["engine_torque_Nm"]
        i_sensor, i_stall = names.index("ecu.lambda_sensor"), names.index("engine.stalled")
        switch = p.engine.lambda_path.sensor_switch_lambda
        per_check = max(1, int(round(st.check_s / dt)))
        rows: list[np.ndarray] = []
        times: list[np.ndarray] = []
        k = 0
        win = int(round(st.window_s / (dt * every)))
        settled_at = None
        last = None

        def run(n_steps: int) -> np.ndarray:
            nonlocal k
            b.advance(k, k + n_steps, dt, record=rec)
            k += n_steps
            t, r = rec.take()
            times.append(t)
            rows.append(r)
            a = np.concatenate(rows)
            if len(r) and np.nanmax(r[:, i_stall]) > 0.5:
                raise Stalled(f"the engine stalled at {t[np.argmax(r[:, i_stall] > 0.5)]:.2f} s "
                              f"({speed_rpm:g} rpm, throttle {throttle_deg:.3f} deg)")
            return a

        while True:
            a = run(per_check)
            n = len(a)
            if n >= win:
                w = a[n - win:]
                h = win // 2
                d = {}
                for name, tol in (("torque_Nm", None), ("air_flow_gps", None), ("engine_lambda", st.lambda_abs)):
                    x1, x2 = w[:h, col[name]].mean(), w[h:, col[name]].mean()
                    m = 0.5 * (x1 + x2)
                    if name == "torque_Nm":
                        tol = max(st.torque_rel * abs(m), st.torque_abs_Nm)
                    elif name == "air_flow_gps":
                        tol = st.air_rel * abs(m)
                    d[name] = (abs(x2 - x1), tol)
                last = d
                if all(v <= t for v, t in d.values()):
                    settled_at = k * dt
                    break
            if k * dt >= st.max_s - 1e-9:
                what = ", ".join(f"{nm} changed {v:.4g} (tolerance {t:.4g})" for nm, (v, t) in (last or {}).items()
                                 if v > t)
                raise NotSettled(f"not settled within {st.max_s:g} s at {speed_rpm:g} rpm, throttle "
                                 f"{throttle_deg:.3f} deg: over the last {st.window_s:g} s {what}")
        out: dict[str, Any] = {"settle_time_s": settled_at}
        if not average:
            w = a[len(a) - win:]
            out.update({name: float(w[:, c].mean()) for name, c in col.items()})
            return out
        n0 = sum(len(r) for r in rows)
        run(int(round(st.average_s / dt)))
        a = np.concatenate(rows)[n0:]
        t = np.concatenate(times)[n0:]
        lean = a[:, i_sensor] > switch
        to_rich = np.nonzero(lean[:-1] & ~lean[1:])[0] + 1  # lean -> rich switches
        if len(to_rich) >= 3:
            a, t = a[to_rich[0]:to_rich[-1]], t[to_rich[0]:to_rich[-1]]
            out["lambda_cycles"] = int(len(to_rich) - 1)
        else:
            out["lambda_cycles"] = 0
        out["average_s"] = float(len(a) * every * dt)
        for name, c in col.items():
            out[name] = float(a[:, c].mean())
            if name in ("torque_Nm", "air_flow_gps", "lambda", "map_kPa", "speed_rpm_measured"):
                out[name + "_std"] = float(a[:, c].std())
        dev = out["speed_rpm_measured"] - speed_rpm
        if abs(dev) > max(10.0, 0.005 * speed_rpm):
            raise NotSettled(f"the dyno did not hold {speed_rpm:g} rpm: mean speed {out['speed_rpm_measured']:.1f} rpm "
                             f"at throttle {throttle_deg:.3f} deg (beyond the brake's torque or speed range)")
        return out

    # ---------------------------------------------------------------- a point
    def run(self, point: Point) -> Mapping[str, Any]:
        v = point.values
        speed = float(v["speed_rpm"])
        out: dict[str, Any] = {}
        if self.load == "throttle":
            th = float(v["throttle_deg"])
        else:
            target = float(v[LOADS[self.load]])
            th, evals = self.search(speed, target)
            out["search_evaluations"] = evals
        m = self.hold(speed, th)
        out["throttle_deg" if self.load != "throttle" else "throttle_set_deg"] = th
        if self.load != "throttle":
            name = LOADS[self.load]
            out[f"{name}_error"] = m[name] - float(v[name])
        out.update({("measured_" + k if k in v else k): val for k, val in m.items()})
        if self.friction == "motoring":
            out["friction_Nm"] = self.motoring_Nm(speed, th)
        return out

    def search(self, speed_rpm: float, target: float) -> tuple[float, int]:
        """The throttle at which the settled value of the load signal (torque or MAP) is
        ``target`` (Brent's method on the throttle travel); a target outside what the travel gives
        at this speed is a failed point naming the range."""
        from scipy.optimize import brentq

        lo, hi = self.travel()
        name = LOADS[self.load]
        unit = "Nm" if self.load == "torque" else "kPa"
        evals = 0

        def f(th: float) -> float:
            nonlocal evals
            evals += 1
            try:
                return self.hold(speed_rpm, th, average=False)[name] - target
            except ConfigError as e:
                # the point would need motoring (a brake cannot): a low load, the torque below
                # -0.5 Nm (and the manifold pressure low): below the target unless the target
                # itself needs motoring, which the final hold then reports
                if "motored" in str(e):
                    return -0.5 - target if self.load == "torque" and target > -0.5 else -1.0
                raise

        f_lo = f(lo)
        if f_lo > 0:
            raise ValueError(f"{name} {target:g} {unit} is below what the closed throttle ({lo:g} deg) gives at "
                             f"{speed_rpm:g} rpm ({target + f_lo:.4g} {unit})")
        if f_lo == 0:
            return lo, evals
        f_hi = f(hi)
        if f_hi < 0:
            raise ValueError(f"{name} {target:g} {unit} is above what the open throttle ({hi:g} deg) gives at "
                             f"{speed_rpm:g} rpm ({target + f_hi:.4g} {unit})")
        th = brentq(f, lo, hi, xtol=self.search_xtol_deg, rtol=1e-10, maxiter=60)
        return float(th), evals

    def motoring_Nm(self, speed_rpm: float, throttle_deg: float) -> float:
        """The motoring torque (friction + pumping) at the point: ignition off (every cycle
        misfires), the speed held by a dyno that can motor."""
        extra = ["experiment.speed_control=ideal", "faults.misfire.enabled=true", "faults.misfire.fraction=1.0",
                 "faults.misfire.start_s=0.0", "faults.misfire.duration_s=1000000.0"]
        m = self.hold(speed_rpm, throttle_deg, extra=extra, average=False)
        return max(-m["engine_torque_Nm"], 0.0)


# -------------------------------------------------------------------- the grid
def engine_map(overrides: Sequence[str] = ()):
    """The engine's stationary map (``engine.map_csv`` of the overrides, else the shipped one) and its path."""
    p = load_params("stationary", list(overrides)).engine
    path = p.map_csv or str(SHIPPED_MAP)
    return load_map(path, chem.afr_stoich(p.fuel.h_to_c, p.fuel.o_to_c), p.geometry.displacement_l * 1e-3), path


def engine_speed_range(overrides: Sequence[str] = ()) -> tuple[float, float, str, np.ndarray]:
    """(lowest, highest speed, the map's path, its speeds) of the engine's stationary map."""
    m, path = engine_map(overrides)
    speeds = np.unique(m.speed_rpm)
    return float(speeds.min()), float(speeds.max()), path, speeds


def engine_map_levels(overrides: Sequence[str] = ()) -> list[float]:
    """The manifold-pressure levels of the engine's stationary map (its map_kPa column), [] without."""
    m, _ = engine_map(overrides)
    return [] if m.map_kPa is None else sorted(float(x) for x in np.unique(m.map_kPa))


def check_list(name: str, values: Sequence[float] | None, allowed: str) -> list[float]:
    if values is None or len(values) == 0:
        raise ConfigError(f"{name}: empty list; give one or more values ({allowed})")
    vals = [float(v) for v in values]
    bad = [v for v in vals if not math.isfinite(v)]
    if bad:
        raise ConfigError(f"{name}: {bad[0]!r} is not a finite number ({allowed})")
    dup = sorted({v for v in vals if vals.count(v) > 1})
    if dup:
        raise ConfigError(f"{name}: {dup[0]:g} is listed twice; each value once ({allowed})")
    return sorted(vals)


def plan_points(task: MapTask, speeds_rpm: Sequence[float] | None, loads: Sequence[float] | None) -> list[Point]:
    """The grid's points (speed-major), its inputs checked: every speed inside the engine map's
    speed range, throttles inside the servo's travel, MAP in (0, ambient], torques finite."""
    s_lo, s_hi, path, _ = engine_speed_range(task.overrides)
    speeds = check_list("--speeds-rpm", speeds_rpm, f"speeds in rpm inside the engine map's range {s_lo:g}-{s_hi:g}")
    out = [s for s in speeds if not (s_lo <= s <= s_hi)]
    if out:
        raise ConfigError(f"--speeds-rpm {out[0]:g}: outside the engine map's speed range {s_lo:g}-{s_hi:g} rpm "
                          f"({path}); the model has no data beyond it")
    key = LOADS[task.load]
    opt = {"throttle": "--throttles-deg", "torque": "--torques-Nm", "map": "--maps-kPa"}[task.load]
    if task.load == "throttle":
        lo, hi = task.travel()
        vals = check_list(opt, loads, f"throttle angles in deg within the servo's travel {lo:g}-{hi:g}")
        bad = [v for v in vals if not (lo <= v <= hi)]
        if bad:
            raise ConfigError(f"{opt} {bad[0]:g}: outside the throttle's travel {lo:g}-{hi:g} deg "
                              "(servo.travel_min_deg .. servo.travel_max_deg)")
    elif task.load == "map":
        amb = load_params("stationary", list(task.overrides)).engine.ambient.pressure_kPa
        vals = check_list(opt, loads, f"manifold pressures in kPa, > 0 and at most the ambient {amb:g}")
        bad = [v for v in vals if not (0.0 < v <= amb)]
        if bad:
            raise ConfigError(f"{opt} {bad[0]:g}: a manifold pressure must be > 0 and at most the ambient "
                              f"{amb:g} kPa (engine.ambient.pressure_kPa)")
    else:
        vals = check_list(opt, loads, "brake torques in Nm, -50 to 400")
        bad = [v for v in vals if not (-50.0 <= v <= 400.0)]
        if bad:
            raise ConfigError(f"{opt} {bad[0]:g}: outside -50 to 400 Nm (what the bench's experiments allow)")
    pts = []
    for s in speeds:
        for v in vals:
            pts.append(Point(len(pts), {"speed_rpm": s, key: v}))
    return pts


# -------------------------------------------------------------------- outputs
def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.9g}"
    return str(v)


def write_results(path: Path, rows: Sequence[Mapping[str, Any]], header_lines: Iterable[str] = ()) -> None:
    """Every row (completed and failed) with every measured column and the settle info."""
    cols: list[str] = []
    for r in rows:
        for k in r:
            if k != "traceback" and k not in cols:
                cols.append(k)
    tail = [c for c in ("outcome", "reason") if c in cols]
    _write_csv(path, [c for c in cols if c not in tail] + tail, rows, header_lines)


def _write_csv(path: Path, cols: Sequence[str], rows: Sequence[Mapping[str, Any]], header_lines: Iterable[str]) -> None:
    """A CSV with ``# `` comment lines above the header (the stationary map's convention)."""
    with open(path, "w", newline="", encoding="utf-8") as fh:
        for line in header_lines:
            fh.write(f"# {line}\n")
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            w.writerow([_fmt(r.get(c)) for c in cols])


def map_rows(rows: Sequence[Mapping[str, Any]], friction: bool) -> tuple[list[dict[str, float]], list[str]]:
    """The map CSV's rows from the completed points (speed-major, torque ascending) and notes on
    what was left out: a speed with fewer than 3 completed loads, a load whose torque or air flow
    does not rise above the one below it (the loader needs both strictly increasing)."""
    notes: list[str] = []
    by_speed: dict[float, list[dict[str, float]]] = {}
    for r in rows:
        if r.get("outcome") != "completed":
            continue
        m = {"speed_rpm": float(r["speed_rpm"])}
        for c in MAP_COLUMNS[1:]:
            m[c] = float(r["measured_" + c] if "measured_" + c in r else r[c])
        if friction:
            m["friction_Nm"] = float(r["friction_Nm"])
        by_speed.setdefault(m["speed_rpm"], []).append(m)
    out: list[dict[str, float]] = []
    for s in sorted(by_speed):
        pts = sorted(by_speed[s], key=lambda m: m["torque_Nm"])
        keep = [pts[0]] if pts else []
        for m in pts[1:]:
            if m["torque_Nm"] > keep[-1]["torque_Nm"] and m["air_flow_gps"] > keep[-1]["air_flow_gps"]:
                keep.append(m)
            else:
                notes.append(f"{s:g} rpm: the point at {m['torque_Nm']:.4g} Nm / {m['air_flow_gps']:.4g} g/s is left "
                             "out: its torque or air flow is not above the load below it")
        if len(keep) < 3:
            notes.append(f"{s:g} rpm left out of the map: {len(keep)} completed load(s), the map needs at least 3")
            continue
        out.extend(keep)
    return out, notes


def write_map(path: Path, rows: Sequence[Mapping[str, float]], header_lines: Iterable[str] = ()) -> None:
    cols = list(MAP_COLUMNS) + (["friction_Nm"] if rows and "friction_Nm" in rows[0] else [])
    _write_csv(path, cols, [{c: float(r[c]) for c in cols} for r in rows], header_lines)


def plot_maps(path: Path, rows: Sequence[Mapping[str, Any]], load: str, title: str = "") -> None:
    """A PNG of the maps: torque, air flow, fuel flow, MAP, lambda and the emissions over speed, one
    line per load level; failed points as crosses on the speed axis of the torque panel."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    key = LOADS[load]
    unit = {"throttle": "deg", "torque": "Nm", "map": "kPa"}[load]
    done = [r for r in rows if r.get("outcome") == "completed"]
    failed = [r for r in rows if r.get("outcome") != "completed"]
    levels = sorted({float(r[key]) for r in rows})
    panels = [("torque_Nm", "brake torque [Nm]"), ("air_flow_gps", "air flow [g/s]"),
              ("fuel_flow_gps", "fuel flow [g/s]"), ("map_kPa", "MAP [kPa]"), ("lambda", "lambda (meter)"),
              ("co_pct", "CO [%]"), ("hc_ppm", "HC [ppm C3]"), ("nox_ppm", "NOx [ppm]"), ("o2_pct", "O2 [%]")]
    fig, axes = plt.subplots(3, 3, figsize=(15, 11), sharex=True)
    cmap = plt.get_cmap("viridis")
    for ax, (col, label) in zip(axes.flat, panels):
        for i, lv in enumerate(levels):
            pts = sorted((r for r in done if float(r[key]) == lv), key=lambda r: float(r["speed_rpm"]))
            if not pts:
                continue
            c = "measured_" + col if "measured_" + col in pts[0] else col
            ax.plot([float(r["speed_rpm"]) for r in pts], [float(r[c]) for r in pts], ".-", lw=1, ms=3,
                    color=cmap(i / max(len(levels) - 1, 1)), label=f"{lv:g} {unit}")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    if failed:
        axes[0, 0].plot([float(r["speed_rpm"]) for r in failed], [0.0] * len(failed), "rx", ms=5,
                        label=f"failed ({len(failed)})")
    for ax in axes[-1]:
        ax.set_xlabel("speed [rpm]")
    axes[0, 0].legend(fontsize=6, ncol=2, loc="best")
    fig.suptitle(title or f"bench map: {len(done)} of {len(rows)} points over speed x {key}")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def task_json(task: MapTask) -> dict[str, Any]:
    return {"load": task.load, "overrides": list(task.overrides), "settle": asdict(task.settle), "dt_s": task.dt_s,
            "friction": task.friction, "search_xtol_deg": task.search_xtol_deg}


# -------------------------------------------------------------------- round trip
TORQUE_FLOOR_NM = 10.0  # torque errors are relative to max(|reference|, this): near 0 Nm a ratio means nothing


def rel_err(value: float, ref: float, floor: float = 0.0) -> float:
    return (value - ref) / max(abs(ref), floor)


def roundtrip(task: MapTask, rows: Sequence[Mapping[str, Any]], produced_csv: str | Path,
              reference_csv: str | Path | None = None, midpoints: bool = True) -> dict[str, Any]:
    """How well a produced map reproduces the engine it was measured on.

    ``table``: at each completed grid point of a ``map_kPa`` grid, the produced map's torque and
    air flow against the reference map's row at the same speed and MAP (the reference: the
    engine's map, ``engine.map_csv`` of ``task.overrides``, else the shipped one). A diagnostic:
    it includes how far the engine departs from its own CSV (the loader's air axis of bench.engine.stationary_map.N_AIR points).
    ``grid`` and ``between``: the bench run with ``engine.map_csv=<produced>`` against the bench
    run with the reference map, both held at the same speed and throttle by the same settle
    criterion: at the grid points (the throttles the mapping found or was given) and between
    them (each cell's centre: the mean speed and throttle of its four corners; and the middle of
    each edge between two neighbouring points). Torque errors are relative to max(|ref|, 10 Nm),
    air-flow errors to the reference. Returns the points and the max/mean |error| of each."""
    ref_over = list(task.overrides)
    if reference_csv is None:
        ref_csv = next((o.split("=", 1)[1] for o in ref_over if o.split("=", 1)[0].strip() == "engine.map_csv"), "")
        reference_csv = ref_csv or str(SHIPPED_MAP)
    ref_over = [o for o in ref_over if o.split("=", 1)[0].strip() != "engine.map_csv"]
    ref_task = MapTask(load="throttle", overrides=(*ref_over, f"engine.map_csv={reference_csv}"), settle=task.settle,
                       dt_s=task.dt_s)
    new_task = MapTask(load="throttle", overrides=(*ref_over, f"engine.map_csv={produced_csv}"), settle=task.settle,
                       dt_s=task.dt_s)
    done = [r for r in rows if r.get("outcome") == "completed"]
    key = LOADS[task.load]
    th_key = "throttle_set_deg" if task.load == "throttle" else "throttle_deg"
    out: dict[str, Any] = {"reference_csv": str(reference_csv), "produced_csv": str(produced_csv), "points": []}

    # table against table (a MAP grid: the reference's rows at the same speed and MAP)
    if task.load == "map":
        ref_rows = {}
        with open(reference_csv, encoding="utf-8") as fh:
            for r in csv.DictReader(line for line in fh if line.strip() and not line.startswith("#")):
                if r.get("map_kPa"):
                    ref_rows[(float(r["speed_rpm"]), float(r["map_kPa"]))] = r
        for r in done:
            ref = ref_rows.get((float(r["speed_rpm"]), float(r["map_kPa"])))
            if ref is None:
                continue
            out["points"].append({
                "kind": "table", "speed_rpm": float(r["speed_rpm"]), key: float(r[key]),
                "throttle_deg": float(r[th_key]),
                "torque_Nm": float(r["torque_Nm"]), "torque_ref_Nm": float(ref["torque_Nm"]),
                "air_flow_gps": float(r["air_flow_gps"]), "air_ref_gps": float(ref["air_flow_gps"]),
                "torque_err": rel_err(float(r["torque_Nm"]), float(ref["torque_Nm"]), TORQUE_FLOOR_NM),
                "air_err": rel_err(float(r["air_flow_gps"]), float(ref["air_flow_gps"])),
                **({"friction_Nm": float(r["friction_Nm"]), "friction_ref_Nm": float(ref["friction_Nm"]),
                    "friction_err": rel_err(float(r["friction_Nm"]), float(ref["friction_Nm"]))}
                   if r.get("friction_Nm") is not None and ref.get("friction_Nm") else {})})

    # the bench with the produced map against the bench with the reference map
    grid = {(float(r["speed_rpm"]), float(r[key])): float(r[th_key]) for r in done}
    speeds = sorted({s for s, _ in grid})
    levels = sorted({v for _, v in grid})
    probes: list[tuple[str, float, float]] = [("grid", s, th) for (s, _), th in sorted(grid.items())]
    if midpoints:
        for i, s in enumerate(speeds):
            for j, v in enumerate(levels):
                a = grid.get((s, v))
                right = grid.get((s, levels[j + 1])) if j + 1 < len(levels) else None
                up = grid.get((speeds[i + 1], v)) if i + 1 < len(speeds) else None
                diag = grid.get((speeds[i + 1], levels[j + 1])) if i + 1 < len(speeds) and j + 1 < len(levels) else None
                if a is not None and right is not None:
                    probes.append(("between", s, 0.5 * (a + right)))
                if a is not None and up is not None:
                    probes.append(("between", 0.5 * (s + speeds[i + 1]), 0.5 * (a + up)))
                if None not in (a, right, up, diag):
                    probes.append(("between", 0.5 * (s + speeds[i + 1]), 0.25 * (a + right + up + diag)))
    for kind, s, th in probes:
        rec: dict[str, Any] = {"kind": kind, "speed_rpm": s, "throttle_deg": th}
        try:
            ref = ref_task.hold(s, th)
            new = new_task.hold(s, th)
        except Exception as e:  # noqa: BLE001 - a probe that cannot be held is reported, not fatal
            rec["error"] = f"{type(e).__name__}: {e}"
            out["points"].append(rec)
            continue
        rec.update({"torque_Nm": new["torque_Nm"], "torque_ref_Nm": ref["torque_Nm"],
                    "air_flow_gps": new["air_flow_gps"], "air_ref_gps": ref["air_flow_gps"],
                    "torque_err": rel_err(new["torque_Nm"], ref["torque_Nm"], TORQUE_FLOOR_NM),
                    "air_err": rel_err(new["air_flow_gps"], ref["air_flow_gps"])})
        out["points"].append(rec)
    summary = {}
    for kind in ("table", "grid", "between"):
        pts = [p for p in out["points"] if p["kind"] == kind and "torque_err" in p]
        if not pts:
            continue
        summary[kind] = {"n": len(pts), "failed": sum(1 for p in out["points"] if p["kind"] == kind and "error" in p)}
        for q in ("torque_err", "air_err", "friction_err"):
            if not all(q in p for p in pts):
                continue
            a = np.abs([p[q] for p in pts])
            worst = pts[int(np.argmax(a))]
            summary[kind][q] = {"max": float(a.max()), "mean": float(a.mean()),
                                "worst_at": f"{worst['speed_rpm']:g} rpm, {worst['throttle_deg']:.3f} deg"}
    out["summary"] = summary
    return out


# -------------------------------------------------------------------- the whole experiment
MAP_CSV, RESULTS_CSV, MAP_PNG, MAP_JSON = "map.csv", "results.csv", "map.png", "map.json"


def map_experiment(task: MapTask, points: Sequence[Point], out: str | Path, *, jobs: int | None = 1,
                   scheduler: str | None = None, resume: bool = False, overwrite: bool = False,
                   progress: bool = False, plot: bool = True) -> dict[str, Any]:
    """Run the mapping over ``points`` and write ``out``/results.csv (every point, every measured
    column, the settle info, the outcome), map.csv (the ``engine.map_csv`` schema; when at least 2
    speeds keep 3 loads), map.png, map.json (what was asked) and rows.jsonl (the finished points,
    for ``resume``). ``out`` holding an earlier mapping is an error unless ``resume`` (go on with
    it) or ``overwrite`` (clear it first; bench.sweep.store.open_folder). Returns {"rows",
    "map_csv" (None when no map could be made), "notes"}."""
    import json

    out = Path(out)
    asked = {"task": task_json(task), "points": [{"point": p.index, **dict(p.values)} for p in points]}
    prev = out / MAP_JSON
    if resume and prev.is_file():
        old = json.loads(prev.read_text(encoding="utf-8"))
        if old != json.loads(json.dumps(asked)):
            raise ConfigError(f"--resume: {out} holds a different mapping (its {MAP_JSON} asks for another grid or "
                              "settings); use another --out or the same options")
    open_folder(out, kind="mapping", marker=MAP_JSON, resume=resume, overwrite=overwrite)
    store = RowStore(out)
    done = store.load()
    prev.write_text(json.dumps(asked, indent=1), encoding="utf-8")
    try:
        rows = run_points(task, points, jobs=jobs, scheduler=scheduler, done=done, on_row=store.append,
                          progress=progress)
    except ConfigError:  # e.g. no Dask scheduler answered: nothing ran, so nothing is left behind
        store.discard_unstarted(prev)
        raise
    p = load_params("stationary", list(task.overrides))
    s_lo, s_hi, ref_path, _ = engine_speed_range(task.overrides)
    head = [f"bench map: the engine-mapping experiment over speed x {LOADS[task.load]} ({len(points)} points; "
            f"{sum(r['outcome'] == 'completed' for r in rows)} completed)",
            f"engine: {ref_path}; --set {' '.join(task.overrides) or '(none)'}",
            f"speed held by {'the brake' if p.experiment.speed_control == 'brake' else 'an ideal dyno'}; "
            f"{task.settle.describe()}; dt {task.dt_s:g} s",
            "exhaust temperature: the model has none (no column)"]
    write_results(out / RESULTS_CSV, rows, head)
    mrows, notes = map_rows(rows, friction=task.friction == "motoring")
    map_path: Path | None = out / MAP_CSV
    speeds = sorted({r["speed_rpm"] for r in mrows})
    if len(speeds) < 2:
        notes.append(f"no map written: {len(speeds)} speed(s) with at least 3 completed loads, the map needs 2")
        map_path = None
        (out / MAP_CSV).unlink(missing_ok=True)
    else:
        write_map(map_path, mrows, [
            "MEASURED by bench map (the engine-mapping experiment) on the bench's engine model, lambda-controlled "
            "(mean lambda " + f"{np.mean([r['lambda'] for r in rows if r['outcome'] == 'completed']):.4f})",
            *head[1:3],
            "friction_Nm: motoring torque (ignition off, ideal dyno)" if task.friction == "motoring" else
            "no friction_Nm column: the loader's Barnes-Moss estimate",
            *notes])
        try:  # the map must load the way engine.map_csv loads it
            engine_map([*task.overrides, f"engine.map_csv={map_path}"])
        except MapError as e:
            notes.append(f"the map does not load: {e}")
            map_path.rename(out / "map.invalid.csv")
            map_path = None
    if plot:
        plot_maps(out / MAP_PNG, rows, task.load)
    return {"rows": rows, "map_csv": map_path, "notes": notes}
