"""The border frequency of the closed-loop lambda control (SPEC 3, 19; thesis app. E, Fig. 12).

Under a sinusoidal torque demand (the ``sine_load`` experiment: 75 +/- 50 Nm at 2000 rpm) the
switching lambda controller keeps its own limit cycle -- many rich/lean switches per load period --
while the load is slow; above a *border frequency* the load drives lambda and the controller no
longer has any effect: the ECU's switching sensor switches only with the load.

Definition (objective, used by ``bench sweep border``)
------------------------------------------------------
A *switch* is a crossing of the ECU's switching-sensor reading ``ecu.lambda_sensor`` over its
switch level ``engine.lambda_path.sensor_switch_lambda`` (the ECU's own decision: lean while the
reading is above the level), taken at every physics step. At a load frequency ``f`` the bench
runs ``n_settle`` whole load periods (at least ``settle_periods`` and at least ``settle_s``
seconds) and then counts the switches ``S`` over the next ``K = periods`` whole load periods
(a window of exactly ``K / f`` seconds starting at a rising zero of the load sine).

* **limit cycle**: ``S > 2K + 1`` -- the controller adds switches of its own;
* **locked**: ``2K - 1 <= S <= 2K + 1`` -- one lean and one rich sector per load period (a
  T-periodic switching signal has exactly 2K switches in any window of K periods; the +/- 1
  allows for a switch that jitters across the window's edge);
* **stuck**: ``S < 2K - 1`` -- the sensor stays on one side for whole periods.

The *border frequency* is the lowest load frequency at which the switching is no longer a limit
cycle (locked or stuck). It is found per parameter set by a coarse scan over the given
frequencies (the lowest scanned frequency that is not a limit cycle and the scanned frequency
below it bracket it), then by bisection of that bracket until it is at most ``tol_Hz`` wide.
The reported value is the bracket's midpoint (so within ``tol_Hz / 2`` of the border as the
definition places it); the bracket's ends are the highest frequency evaluated with a limit
cycle below the border and the lowest evaluated without one.

The thesis reports 0.5 rad/s (0.08 Hz) at tau = 1 s and 2 rad/s (0.31 Hz) at tau = 0.5 s
(:data:`THESIS_BORDER_HZ`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from bench.assembly import Bench, Recorder
from bench.config import ConfigError
from bench.params import load_params
from bench.sweep.points import Point, finite_or_none
from bench.sweep.grid import fixed_keys

# app. E "Finding the border frequency": tau_puddle -> border frequency (stated as 0.5 rad/s "or
# 0.08 Hz" and 2 rad/s "or 0.31 Hz")
THESIS_BORDER_HZ = {1.0: 0.08, 0.5: 0.31}
THESIS_BORDER_RAD_S = {1.0: 0.5, 0.5: 2.0}

# the default coarse scan (Hz): roughly geometric, 0.02 .. 0.6
DEFAULT_FREQS_HZ = (0.02, 0.025, 0.03, 0.04, 0.05, 0.06, 0.08, 0.1, 0.12, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6)
DEFAULT_TAUS_S = (1.0, 0.5)
DEFAULT_TOL_HZ = 0.002
# bounds of a request: the bisection's tolerance (finer than 1e-4 Hz separates load periods that differ
# by less than a physics step over the counted periods, so the border cannot be located better), the
# settling time and the periods counted (each point's run is (settle + periods) load periods long)
MIN_TOL_HZ = 1e-4
MAX_SETTLE_S = 600.0
MAX_PERIODS = 100

LIMIT_CYCLE, LOCKED, STUCK = "limit cycle", "locked", "stuck"

DEFINITION = ("border frequency: the lowest load frequency at which the switches of the ECU's switching sensor "
              "(ecu.lambda_sensor crossing engine.lambda_path.sensor_switch_lambda, every physics step), counted "
              "over K whole load periods after settling, number at most 2K + 1 (locked to the load: one lean and "
              "one rich sector per period, or fewer); above 2K + 1 the controller's own limit cycle survives. "
              "Coarse scan, then bisection of the bracket to tol_Hz; reported: the bracket's midpoint.")

PARAMS_DIR = Path(__file__).resolve().parent.parent / "experiments" / "params"

# the keys a border sweep sets itself, per point
OWN_KEYS = ("engine.wall_wetting.tau_s", "experiment.frequency_Hz")


# ---------------------------------------------------------------------- the definition
def switch_times(t: np.ndarray, lam: np.ndarray, switch_lambda: float) -> tuple[bool, np.ndarray]:
    """The side of the first sample (True: lean, the reading above ``switch_lambda``) and the
    times of the samples at which the side changes (each switch's first sample on the new side)."""
    t = np.asarray(t, dtype=float)
    lam = np.asarray(lam, dtype=float)
    if t.shape != lam.shape or t.ndim != 1 or len(t) == 0:
        raise ValueError("switch_times: t and lambda must be 1-d arrays of the same, non-zero length")
    lean = lam > switch_lambda
    idx = np.nonzero(lean[1:] != lean[:-1])[0] + 1
    return bool(lean[0]), t[idx]


def classify(switches: int, periods: int) -> str:
    """limit cycle / locked / stuck for ``switches`` counted over ``periods`` load periods."""
    if periods < 1:
        raise ValueError("classify: periods must be at least 1")
    if switches > 2 * periods + 1:
        return LIMIT_CYCLE
    if switches >= 2 * periods - 1:
        return LOCKED
    return STUCK


def analyse_switching(t: np.ndarray, lam: np.ndarray, switch_lambda: float, t0_s: float, period_s: float,
                      periods: int) -> dict[str, Any]:
    """Switches of a sensor reading over ``periods`` load periods from ``t0_s``: the count per
    period, the total, the state (:func:`classify`) and the fraction of the time it read lean.
    ``t`` must cover the window; the sample at or before ``t0_s`` gives the side at its start."""
    t = np.asarray(t, dtype=float)
    lam = np.asarray(lam, dtype=float)
    t1 = t0_s + periods * period_s
    if len(t) == 0 or t[0] > t0_s + 1e-12 or t[-1] < t1 - period_s * 1e-6 - 1e-12:
        raise ValueError(f"analyse_switching: the samples ({t[0] if len(t) else 'none'} .. "
                         f"{t[-1] if len(t) else 'none'} s) do not cover the window {t0_s:g} .. {t1:g} s")
    i0 = max(int(np.searchsorted(t, t0_s, side="right")) - 1, 0)
    i1 = int(np.searchsorted(t, t1, side="left"))
    tw, lw = t[i0:i1], lam[i0:i1]
    lean0, ts = switch_times(tw, lw, switch_lambda)
    k = np.floor((ts - t0_s) / period_s).astype(int)
    k = k[(k >= 0) & (k < periods)]
    counts = np.bincount(k, minlength=periods)[:periods]
    lean = lw > switch_lambda
    dt = np.diff(np.clip(tw, t0_s, t1), append=t1)
    total = int(counts.sum())
    return {"switches": total, "counts": [int(c) for c in counts], "switches_per_period": total / periods,
            "state": classify(total, periods), "lean_fraction": float(np.sum(dt * lean) / (t1 - t0_s)),
            "lean_at_start": lean0}


def pattern_string(t: np.ndarray, lam: np.ndarray, switch_lambda: float, t0_s: float, period_s: float,
                   periods: int) -> str:
    """The lean/rich sectors of ``periods`` load periods from ``t0_s`` as text: ``L`` or ``R``
    (the side at the start), then the load phase of each switch in cycles (0 .. periods)."""
    t = np.asarray(t, dtype=float)
    i0 = max(int(np.searchsorted(t, t0_s, side="right")) - 1, 0)
    i1 = int(np.searchsorted(t, t0_s + periods * period_s, side="left"))
    lean0, ts = switch_times(t[i0:i1], np.asarray(lam, dtype=float)[i0:i1], switch_lambda)
    ph = (ts - t0_s) / period_s
    ph = ph[(ph > 0.0) & (ph < periods)]
    return ("L" if lean0 else "R") + "".join(f" {x:.4f}" for x in ph)


def parse_pattern(text: str) -> tuple[bool, np.ndarray]:
    """:func:`pattern_string` back: (lean at the start, switch phases in cycles)."""
    parts = str(text).split()
    if not parts or parts[0] not in ("L", "R"):
        raise ValueError(f"not a switching pattern: {text!r}")
    return parts[0] == "L", np.array([float(x) for x in parts[1:]])


# ---------------------------------------------------------------------- one point
@dataclass(frozen=True)
class BorderTask:
    """A point of a border sweep: ``{"tau_s", "frequency_Hz"}`` -> the switching of the ECU's
    sensor over ``periods`` load periods after settling (see the module docstring). Picklable;
    a new bench per point (the compiled loop is shared: building one costs ~11 ms)."""

    experiment: str = "sine_load"
    overrides: tuple[str, ...] = ()
    params_files: tuple[str, ...] = ()
    dt_s: float = 1e-3
    settle_s: float = 10.0
    settle_periods: int = 2
    periods: int = 6
    pattern_periods: int = 2
    chunk_steps: int = 20000

    def __post_init__(self) -> None:
        if not (self.dt_s > 0.0 and math.isfinite(self.dt_s)):
            raise ConfigError(f"--dt must be a positive number of seconds, not {self.dt_s!r}")
        if not (0.0 <= self.settle_s <= MAX_SETTLE_S):
            raise ConfigError(f"--settle-s {self.settle_s:g}: the settling time is 0 .. {MAX_SETTLE_S:g} s of "
                              "simulated time (the lambda loop settles in seconds; longer would only make each point "
                              "a long run)")
        if int(self.settle_periods) < 1:
            raise ConfigError(f"settle_periods must be at least 1, not {self.settle_periods!r}")
        if not 2 <= int(self.periods) <= MAX_PERIODS:
            raise ConfigError(f"--periods {self.periods!r}: the load periods counted per point are 2 .. {MAX_PERIODS}")
        if not 1 <= int(self.pattern_periods) <= int(self.periods):
            raise ConfigError(f"pattern_periods must be 1 .. --periods ({self.periods}), not {self.pattern_periods!r}")

        for key, where in fixed_keys(self.overrides, self.params_files).items():
            if key in OWN_KEYS:
                raise ConfigError(f"{where}: sets {key}, which a border sweep sets per point; use "
                                  f"{'--tau-s' if key.startswith('engine') else '--freq-Hz'}")

    def params(self, tau_s: float, frequency_Hz: float):
        return load_params(self.experiment, [*self.overrides, f"engine.wall_wetting.tau_s={float(tau_s)!r}",
                                             f"experiment.frequency_Hz={float(frequency_Hz)!r}"],
                           [Path(f) for f in self.params_files])

    def check(self, tau_s: float, frequency_Hz: float) -> None:
        """A ConfigError now (not a failed row per point) when the parameters are wrong or the
        experiment is not a sine load."""
        kind = load_params(self.experiment, list(self.overrides), [Path(f) for f in self.params_files]).experiment.kind
        if kind != "sine_load":
            raise ConfigError(f"bench sweep border: experiment {self.experiment!r} is kind {kind!r}; "
                              "the border frequency needs a sine load (kind = 'sine_load', e.g. the shipped "
                              "sine_load)")
        p = self.params(tau_s, frequency_Hz)
        if not p.engine.ecu.lambda_control.enabled:
            raise ConfigError("bench sweep border: engine.ecu.lambda_control.enabled is false: without the "
                              "closed-loop controller there is no limit cycle and no border frequency")
        if self.dt_s * 20.0 > 1.0 / frequency_Hz:
            raise ConfigError(f"--dt {self.dt_s:g} s is too coarse for {frequency_Hz:g} Hz (fewer than 20 steps a "
                              "load period)")

    def setup(self) -> None:
        """Compile (or load) the bench's loop once per worker."""
        Bench(self.params(1.0, 0.1))

    def windows(self, frequency_Hz: float) -> tuple[int, float, float]:
        """(settling periods, window start s, window end s) at a load frequency."""
        period = 1.0 / frequency_Hz
        n_settle = max(int(self.settle_periods), int(math.ceil(self.settle_s * frequency_Hz - 1e-9)))
        return n_settle, n_settle * period, (n_settle + int(self.periods)) * period

    def simulate(self, tau_s: float, frequency_Hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, Any]:
        """The bench over the settling and the counted periods: times, sensor reading, engine
        lambda over the counted window (every step) and the parameters."""
        p = self.params(tau_s, frequency_Hz)
        b = Bench(p)
        dt = float(self.dt_s)
        _, t0, t1 = self.windows(frequency_Hz)
        k0 = max(int(math.floor(t0 / dt)) - 1, 0)  # a sample at or before the window's start
        k1 = int(math.ceil(t1 / dt)) + 1
        b.advance(0, k0, dt)
        chunk = int(self.chunk_steps)
        rec = Recorder(b, 1, chunk)
        i_sens, i_lam = rec.names.index("ecu.lambda_sensor"), rec.names.index("engine.lambda")
        ts, sens, lam = [], [], []
        k = k0
        while k < k1:
            ke = min(k + chunk, k1)
            b.advance(k, ke, dt, record=rec)
            t, rows = rec.take()
            ts.append(t)
            sens.append(rows[:, i_sens])
            lam.append(rows[:, i_lam])
            k = ke
        if b.summary.get("stalled"):
            raise RuntimeError(f"the engine stalled at {frequency_Hz:g} Hz")
        return np.concatenate(ts), np.concatenate(sens), np.concatenate(lam), p

    def run(self, point: Point) -> dict[str, Any]:
        tau_s, f = float(point.values["tau_s"]), float(point.values["frequency_Hz"])
        t, sens, lam, p = self.simulate(tau_s, f)
        switch = float(p.engine.lambda_path.sensor_switch_lambda)
        n_settle, t0, _ = self.windows(f)
        period = 1.0 / f
        a = analyse_switching(t, sens, switch, t0, period, int(self.periods))
        if not np.all(np.isfinite(sens)):
            raise RuntimeError("the switching sensor's reading is not finite")
        m = (t >= t0) & np.isfinite(lam)
        dev = lam[m] - 1.0
        tp = t0 + (int(self.periods) - int(self.pattern_periods)) * period
        return {
            "switches": a["switches"], "switches_per_period": a["switches_per_period"], "state": a["state"],
            "limit_cycle": a["state"] == LIMIT_CYCLE, "counts": " ".join(map(str, a["counts"])),
            "lean_fraction": a["lean_fraction"],
            "lambda_min": finite_or_none(float(np.min(lam[m]))) if m.any() else None,
            "lambda_max": finite_or_none(float(np.max(lam[m]))) if m.any() else None,
            "lambda_rms_dev": finite_or_none(float(np.sqrt(np.mean(dev * dev)))) if m.any() else None,
            "settle_periods": n_settle, "simulated_s": (n_settle + int(self.periods)) * period,
            "pattern": pattern_string(t, sens, switch, tp, period, int(self.pattern_periods)),
        }


# ---------------------------------------------------------------------- the search
@dataclass
class BorderResult:
    """The border frequency of one parameter set (``border_Hz`` None when it is outside the scan)."""

    set: int
    tau_s: float
    border_Hz: float | None
    lo_Hz: float | None  # highest evaluated frequency with a limit cycle below the border
    hi_Hz: float | None  # lowest evaluated frequency without one
    note: str = ""
    points: int = 0
    failed: list[str] = field(default_factory=list)

    @property
    def thesis_Hz(self) -> float | None:
        return THESIS_BORDER_HZ.get(self.tau_s)

    @property
    def ratio(self) -> float | None:
        """bench / thesis (None without a thesis value or a border)."""
        th = self.thesis_Hz
        return self.border_Hz / th if th and self.border_Hz is not None else None

    def as_row(self, tol_Hz: float) -> dict[str, Any]:
        return {"set": self.set, "tau_s": self.tau_s, "border_Hz": self.border_Hz, "bracket_lo_Hz": self.lo_Hz,
                "bracket_hi_Hz": self.hi_Hz, "tol_Hz": tol_Hz, "thesis_Hz": self.thesis_Hz, "ratio": self.ratio,
                "points": self.points, "note": self.note}


def bracket(rows: Iterable[Mapping[str, Any]]) -> tuple[float | None, float | None, str]:
    """(lo, hi, note) from a set's evaluated rows: hi the lowest frequency without a limit cycle,
    lo the highest frequency below it with one (None where there is none); failed rows left out."""
    ok = sorted(((float(r["frequency_Hz"]), r["state"]) for r in rows if r.get("outcome") == "completed"),
                key=lambda x: x[0])
    if not ok:
        return None, None, "no point completed"
    hi = next((f for f, s in ok if s != LIMIT_CYCLE), None)
    if hi is None:
        return ok[-1][0], None, f"a limit cycle at every frequency up to {ok[-1][0]:g} Hz: the border is above"
    below = [f for f, s in ok if f < hi]
    lo = below[-1] if below else None
    note = f"no limit cycle at the lowest frequency, {hi:g} Hz: the border is at or below it" if lo is None else ""
    again = [f for f, s in ok if f > hi and s == LIMIT_CYCLE]
    if again:
        note = (note + "; " if note else "") + f"a limit cycle again at {', '.join(f'{f:g}' for f in again)} Hz"
    return lo, hi, note


Runner = Callable[[Sequence[Point]], list[dict[str, Any]]]


def find_borders(run: Runner, taus_s: Sequence[float], freqs_Hz: Sequence[float], tol_Hz: float,
                 max_rounds: int = 60) -> tuple[list[BorderResult], list[dict[str, Any]]]:
    """The border frequency of each tau: a coarse scan over ``freqs_Hz`` (one batch of points for
    every set), then bisection rounds (one point per unfinished set a round) until every bracket
    is at most ``tol_Hz`` wide. ``run`` runs a batch of points and returns their rows (e.g.
    ``bench.sweep.run_points`` with the task bound). Point numbers and coordinates depend only
    on the results, so a resumed sweep asks for the same points. Returns the results per set and
    every row."""
    taus = [float(x) for x in taus_s]
    freqs = sorted({float(x) for x in freqs_Hz})
    check_request(taus, freqs, tol_Hz)
    points = [Point(i * len(freqs) + j, {"set": i, "tau_s": tau, "frequency_Hz": f, "stage": "scan"})
              for i, tau in enumerate(taus) for j, f in enumerate(freqs)]
    rows = list(run(points))
    nxt = len(points)
    stopped: dict[int, str] = {}
    for _ in range(max_rounds):
        todo = []
        for i, tau in enumerate(taus):
            if i in stopped:
                continue
            mine = [r for r in rows if r["set"] == i]
            lo, hi, _ = bracket(mine)
            if lo is None or hi is None or hi - lo <= tol_Hz * (1 + 1e-9):
                continue
            todo.append(Point(nxt, {"set": i, "tau_s": tau, "frequency_Hz": 0.5 * (lo + hi), "stage": "bisect"}))
            nxt += 1
        if not todo:
            break
        new = list(run(todo))
        for r in new:
            if r.get("outcome") != "completed":
                stopped[int(r["set"])] = f"bisection stopped: the point at {r['frequency_Hz']:g} Hz failed ({r.get('reason')})"
        rows.extend(new)
    results = []
    for i, tau in enumerate(taus):
        mine = [r for r in rows if r["set"] == i]
        lo, hi, note = bracket(mine)
        if i in stopped:
            note = (note + "; " if note else "") + stopped[i]
        border = 0.5 * (lo + hi) if lo is not None and hi is not None else None
        failed = [f"{r['frequency_Hz']:g} Hz: {r.get('reason')}" for r in mine if r.get("outcome") != "completed"]
        if failed and i not in stopped:
            note = (note + "; " if note else "") + f"{len(failed)} point(s) failed"
        results.append(BorderResult(i, tau, border, lo, hi, note, len(mine), failed))
    return results, rows


def check_request(taus: Sequence[float], freqs: Sequence[float], tol_Hz: float) -> None:
    if not taus:
        raise ConfigError("--tau-s: give at least one wall-wetting time constant (s)")
    for x in taus:
        if not (math.isfinite(x) and 0.0 < x <= 60.0):
            raise ConfigError(f"--tau-s {x:g}: a wall-wetting time constant is > 0 and <= 60 s")
    if len(set(taus)) != len(taus):
        raise ConfigError("--tau-s: a value is given twice")
    if len(freqs) < 2:
        raise ConfigError("--freq-Hz: the coarse scan needs at least two load frequencies")
    for f in freqs:
        if not (math.isfinite(f) and f > 0.0):
            raise ConfigError(f"--freq-Hz {f:g}: a load frequency is > 0 Hz")
    if not (math.isfinite(tol_Hz) and tol_Hz >= MIN_TOL_HZ):
        raise ConfigError(f"--tol-Hz {tol_Hz:g}: the bisection tolerance is at least {MIN_TOL_HZ:g} Hz (finer cannot "
                          "be resolved by runs of whole load periods at the physics step)")


def resolve_params_file(name: str) -> Path:
    """A parameter file: a path, or the name of one shipped in ``bench/experiments/params``."""
    p = Path(name)
    if p.is_file():
        return p
    shipped = PARAMS_DIR / (name if name.endswith(".toml") else name + ".toml")
    if p.suffix == "" or p.parent == Path("."):
        if shipped.is_file():
            return shipped
    known = sorted(q.stem for q in PARAMS_DIR.glob("*.toml")) if PARAMS_DIR.is_dir() else []
    raise ConfigError(f"--params {name}: no such file (shipped parameter files: {', '.join(known) or 'none'})")


# ---------------------------------------------------------------------- the figure
def plot_fig12(rows: Sequence[Mapping[str, Any]], results: Sequence[BorderResult], path: Path,
               title: str = "", demand: tuple[float, float] = (75.0, 50.0)) -> Path:
    """A PNG like the thesis's Fig. 12: per parameter set a panel of the lean (dark) and rich
    (light) sectors of the switching sensor over two load cycles (x, load phase) at each evaluated
    load frequency (y), the border and the thesis's value marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection
    from matplotlib.ticker import FormatStrFormatter

    n = len(results)
    fig, axes = plt.subplots(2, n, figsize=(4.6 * n, 6.4), squeeze=False,
                             gridspec_kw={"height_ratios": [1, 5], "hspace": 0.08})
    for res, ax_top, ax in zip(results, axes[0], axes[1]):
        mine = sorted((r for r in rows if r["set"] == res.set and r.get("outcome") == "completed"),
                      key=lambda r: float(r["frequency_Hz"]))
        freqs = np.array([float(r["frequency_Hz"]) for r in mine])
        cycles = 2
        if len(freqs):
            logf = np.log(freqs)
            mid = 0.5 * (logf[1:] + logf[:-1])
            half = (np.diff(logf).min() if len(freqs) > 1 else 0.1) * 0.5
            edges = np.exp(np.concatenate([[logf[0] - max(half, 0.05)], mid, [logf[-1] + max(half, 0.05)]]))
            polys = []
            for j, r in enumerate(mine):
                lean, ph = parse_pattern(r["pattern"])
                cycles = max(cycles, int(math.ceil(ph.max()))) if len(ph) else cycles
                bounds = np.concatenate([[0.0], ph, [float(cycles)]])
                y0, y1 = edges[j], edges[j + 1]
                for a, b in zip(bounds[:-1], bounds[1:]):
                    if lean:
                        polys.append([(a, y0), (b, y0), (b, y1), (a, y1)])
                    lean = not lean
            ax.add_collection(PolyCollection(polys, facecolors="0.15", edgecolors="none"))
            ax.set_ylim(edges[0], edges[-1])
        ax.set_facecolor("0.88")
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))
        ax.yaxis.set_minor_formatter(FormatStrFormatter("%g"))
        ax.set_xlim(0, cycles)
        ax.set_xlabel("load phase (cycles; 0 = rising zero of the torque sine)")
        if res.set == 0:
            ax.set_ylabel("load frequency (Hz)")
        if res.border_Hz is not None:
            ax.axhline(res.border_Hz, color="tab:red", lw=1.5, ls="--", label=f"bench {res.border_Hz:.3f} Hz")
        if res.thesis_Hz is not None:
            ax.axhline(res.thesis_Hz, color="tab:blue", lw=1.5, ls=":", label=f"thesis {res.thesis_Hz:g} Hz")
        ax.legend(loc="lower right", fontsize=8, framealpha=0.9)
        x = np.linspace(0, cycles, 400)
        ax_top.plot(x, demand[0] + demand[1] * np.sin(2 * np.pi * x), color="k", lw=1)
        ax_top.set_xlim(0, cycles)
        ax_top.set_xticks([])
        if res.set == 0:
            ax_top.set_ylabel("demand\n(Nm)", fontsize=8)
        ax_top.set_title(f"tau = {res.tau_s:g} s  (dark: lean, light: rich)", fontsize=10)
    if title:
        fig.suptitle(title, fontsize=10)
    path = Path(path)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
