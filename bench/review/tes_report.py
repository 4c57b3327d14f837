"""The TES bag report (thesis 6.6, Tables 6.1/6.2, Figs 6.1-6.3; SPEC 6, 15).

The run writes ``bag.json`` at its end (``bench.daq.bag_json``). ``report`` reads a run folder
(``measurement.csv`` + ``bag.json``), returns the table (transient bag vs stationary reference),
where in the load cycle the bag's gas was made (phase histogram; phase 0 is the start of the
signal generator's period), how long before or after its opening's trigger the gas left the
cylinders, and writes the PNG plots. With ``reference="thesis"`` it also sets the run's table
beside the thesis's own (Table 6.1 for a rising-edge bag, 6.2 for a falling one): each gas's
transient/stationary ratio, the thesis's ratio, their quotient, whether the direction agrees
and whether the ratio is within a factor 1.5 (:func:`compare_with_reference`).
"""

from __future__ import annotations

import csv
import json
import math
import textwrap
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bench.config import ConfigError
from bench.daq.bag_json import PHASE_BINS
from bench.daq.run_folder import TES_REPORT_FILES, run_status
from bench.review import signal_label
from bench.review.html import tes_html
from bench.review.logs import read_csv_table

GAS_ROWS = (("co_pct", "CO", "%", 2), ("hc_ppm", "HC", "ppm", 0), ("nox_ppm", "NOx", "ppm", 0),
            ("o2_pct", "O2", "%", 2), ("co2_pct", "CO2", "%", 2))  # Table 6.1/6.2 order, CO2 added
EDGE_WORDS = {"rising": "increasing torque", "falling": "decreasing torque", "both": "increasing and decreasing torque"}


# --- reading a run folder ----------------------------------------------------------------------
def _read_text(path: Path, what: str) -> str:
    """A run folder file's text; a missing, unreadable, folder or non-UTF-8 file is a ConfigError."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found (a run folder holds {what})") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not the run's {what}") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    kind = f"not a text {path.suffix[1:].upper()} file"
    if (nul := data.find(b"\x00")) >= 0:
        raise ConfigError(f"{path}: {kind} (a NUL byte at offset {nul}); a run folder's {what} is written by bench run")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: {kind} (byte {data[exc.start:exc.start + 1]!r} at offset {exc.start} is not "
                          f"UTF-8); a run folder's {what} is written by bench run") from None


def load_measurement(path: Path) -> tuple[dict[str, np.ndarray], str | None]:
    """measurement.csv's columns and a note when its last row was cut off (a run killed while it
    wrote: SPEC 8, the complete rows stay readable; ``bench.review.logs.read_csv_table``)."""
    _read_text(path, "measurement.csv")  # (missing, a folder, binary, not UTF-8: named as the run's file)
    table = read_csv_table(path, rows_end_lines=True)
    if next(iter(table.columns), None) != "time_s":
        raise ConfigError(f"{path}: first column must be 'time_s', got {list(table.columns)[:1]}")
    return table.columns, (f"{path.name}: {table.notes[0]}" if table.notes else None)


def load_bag(path: Path) -> dict[str, Any]:
    try:
        bag = json.loads(_read_text(path, "bag.json"))
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not valid JSON: {exc}") from None
    if not isinstance(bag, dict):
        raise ConfigError(f"{path}: not a bag report (a JSON object, as a TES run writes it)")
    for key in ("edge", "openings", "transient"):
        if key not in bag:
            raise ConfigError(f"{path}: missing key {key!r}")
    return bag


def bag_empty(bag: Mapping[str, Any]) -> str | None:
    """Why the bag holds no gas (None when it holds some): there is no transient column then."""
    if not bag.get("openings"):
        return "the valve never opened in this run (openings: 0)"
    if not (bag.get("bag") or {}).get("dry_mol"):
        return "the bag holds no gas"
    return None


def _fmt(v: Any, digits: int) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


#: what phase 0 of the load cycle is (bench.servo.signal_generator.phase_of)
PHASE_ZERO = ("phase 0 = the start of the signal generator's period: for a sine, the throttle set point rising "
              "through its offset; 0.25 = its maximum, 0.75 = its minimum")


def _before_after(lag_s: float) -> str:
    """A trigger - made_s lag in words: "0.120 s before" / "0.350 s after" (the trigger)."""
    if abs(lag_s) < 5e-4:
        return "0.000 s before"
    return f"{abs(lag_s):.3f} s {'before' if lag_s > 0 else 'after'}"


_POSITION = {"pre_cat": "before catalyst", "post_cat": "after catalyst"}  # as the thesis's Table 6.1/6.2 titles


def format_report(bag: Mapping[str, Any], title: str = "") -> str:
    """The report text; ``title`` (e.g. "TES bag, tes_rising") is a line of its own above it."""
    edge = bag["edge"]
    tr, st = bag["transient"], bag.get("stationary") or {}
    lines = ([title, ""] if title else []) + [
        f"TES measurement: {_POSITION.get(bag.get('sample_point', 'pre_cat'), 'before catalyst')}, "
        f"{EDGE_WORDS.get(edge, edge)} (edge: {edge})", ""]
    lines.append(f"{'Emission':<12}{'Transient operation':>22}{'Stationary operation':>22}")
    for key, name, unit, digits in GAS_ROWS:
        lines.append(f"{name + ' [' + unit + ']':<12}{_fmt(tr.get(key), digits):>22}{_fmt(st.get(key), digits):>22}")
    b = bag.get("bag", {})
    lines.append("")
    lines.append(f"openings: {len(bag['openings'])}; bag {_fmt(b.get('volume_l'), 1)} l dry at standard state "
                 f"({_fmt(100 * b['fill'] if b.get('fill') is not None else None, 0)} % of {_fmt(b.get('capacity_l'), 0)} l)"
                 + ("  ** OVERFILLED **" if b.get("overfill") else ""))
    if (empty := bag_empty(bag)) is not None:
        lines.append(f"the bag is empty: {empty}, so there are no transient values")
    if st and all(tr.get(k) is not None and st.get(k) is not None for k in ("co_pct", "o2_pct")):
        if tr["co_pct"] > st["co_pct"] and tr["o2_pct"] > st["o2_pct"]:
            lines.append("note: the bag holds CO and O2 above the stationary values at once: "
                         "it mixes rich and lean parcels (see lambda below)")
    prov = bag.get("provenance", {})
    hist = prov.get("phase_histogram")
    if hist and sum(hist) > 0:
        lines += [""] + textwrap.wrap("where in the load cycle the bag's gas left the cylinders (share of the bag's "
                                      f"moles per phase bin; {PHASE_ZERO}):", 100)
        nb = len(hist)
        i = 0
        while i < nb:  # a run of empty bins is one line (the bag's gas is often made in a few of them)
            j = i + 1
            if hist[i] == 0:
                while j < nb and hist[j] == 0:
                    j += 1
            lines.append(f"  {i / nb:4.2f}-{j / nb:4.2f} {100 * hist[i]:5.1f} % " + "#" * round(40 * hist[i]))
            i = j
    lag = prov.get("lag_trigger_to_made_s")
    if lag:  # trigger - made_s: > 0 the gas was made before the trigger
        lines.append(f"the bag's gas left the cylinders {_before_after(lag['mean'])} its opening's trigger on average "
                     f"(earliest {_before_after(lag['max'])}, latest {_before_after(lag['min'])} the trigger)")
    for key, label, unit in (("residence_s", "time from the exhaust port to the bag", " s"),
                             ("lambda", "lambda of the bag's gas", "")):
        s = prov.get(key)
        if s:
            lines.append(f"{label}: mean {s['mean']:.3f}{unit} (min {s['min']:.3f}{unit}, max {s['max']:.3f}{unit})")
    if "rich_mole_fraction" in prov:
        lines.append(f"rich (lambda < 1) share of the bag: {100 * prov['rich_mole_fraction']:.0f} %")
    return "\n".join(lines)


# --- the thesis's tables beside the run's ------------------------------------------------------
#: P. Strandh (Lund 2002), section 6.6: the TES bag ("transient operation") and the stationary
#: point, before the catalyst, per edge: (transient, stationary) per gas, in the table's order
THESIS_TABLES: dict[str, dict[str, Any]] = {
    "rising": {"table": "6.1", "caption": "TES measurement: before catalyst, increasing torque",
               "values": {"co_pct": (2.25, 0.4), "hc_ppm": (1200.0, 1880.0), "nox_ppm": (2200.0, 3500.0),
                          "o2_pct": (2.0, 0.88)}},
    "falling": {"table": "6.2", "caption": "TES measurement: before the catalyst, decreasing load",
                "values": {"co_pct": (3.3, 0.8), "hc_ppm": (1000.0, 720.0), "nox_ppm": (1400.0, 2500.0),
                           "o2_pct": (1.0, 0.72)}},
}
REFERENCES = ("thesis",)
RATIO_FACTOR = 1.5  # the criterion: the bench's ratio within this factor of the thesis's


def ratio(transient: float | None, stationary: float | None) -> float:
    """transient / stationary; inf when only the stationary value is 0, NaN when either is missing
    (or both are 0)."""
    if transient is None or stationary is None or not (math.isfinite(transient) and math.isfinite(stationary)):
        return math.nan
    if stationary == 0.0:
        return math.inf if transient > 0.0 else math.nan
    return transient / stationary


def direction(transient: float | None, stationary: float | None) -> str:
    """"up" (transient above the stationary value), "down", "same", or "?" when a value is missing."""
    if transient is None or stationary is None or not (math.isfinite(transient) and math.isfinite(stationary)):
        return "?"
    return "up" if transient > stationary else "down" if transient < stationary else "same"


@dataclass(frozen=True)
class ReferenceRow:
    """One gas of a run's table beside a reference table."""

    gas: str  # analyser key, e.g. "co_pct"
    label: str  # "CO [%]"
    digits: int
    transient: float | None  # the run's bag
    stationary: float | None  # the run's stationary reference
    ref_transient: float
    ref_stationary: float
    factor: float = RATIO_FACTOR

    @property
    def ratio(self) -> float:
        return ratio(self.transient, self.stationary)

    @property
    def ref_ratio(self) -> float:
        return ratio(self.ref_transient, self.ref_stationary)

    @property
    def quotient(self) -> float:
        """The run's ratio over the reference's (1: the same relative change)."""
        r, q = self.ratio, self.ref_ratio
        if not (math.isfinite(q) and q > 0) or math.isnan(r):
            return math.nan
        return r / q

    @property
    def direction(self) -> str:
        return direction(self.transient, self.stationary)

    @property
    def ref_direction(self) -> str:
        return direction(self.ref_transient, self.ref_stationary)

    @property
    def direction_agrees(self) -> bool:
        return self.direction != "?" and self.direction == self.ref_direction

    @property
    def within(self) -> bool:
        """The run's ratio within ``factor`` of the reference's (both finite)."""
        q = self.quotient
        return math.isfinite(q) and 1.0 / self.factor <= q <= self.factor


def reference_table(edge: str, reference: str = "thesis") -> dict[str, Any]:
    """The reference table for a bag filled on ``edge`` (a ConfigError names what there is)."""
    if reference not in REFERENCES:
        raise ConfigError(f"--reference {reference!r}: unknown; choose {', '.join(REFERENCES)}")
    if edge not in THESIS_TABLES:
        raise ConfigError(f"--reference thesis: the thesis has Table 6.1 for a bag filled on rising torque (edge "
                          f"'rising') and Table 6.2 for falling torque ('falling'); this run's bag was filled on "
                          f"edge {edge!r}, which no thesis table matches")
    return THESIS_TABLES[edge]


def compare_with_reference(bag: Mapping[str, Any], reference: str = "thesis",
                           factor: float = RATIO_FACTOR) -> tuple[dict[str, Any], list[ReferenceRow]]:
    """The run's bag table (``bag.json``'s transient and stationary columns) beside the reference
    table for its edge: (the table, one :class:`ReferenceRow` per gas of the table, in its order)."""
    if bag.get("sample_point", "pre_cat") != "pre_cat":
        raise ConfigError(f"--reference {reference}: the thesis's Tables 6.1/6.2 were sampled before the catalyst, "
                          f"this bag after it (tes.sample_point = {bag['sample_point']!r}); rerun with "
                          "tes.sample_point = 'pre_cat' to compare")
    table = reference_table(bag["edge"], reference)
    tr, st = bag["transient"], bag.get("stationary")
    if not st:
        raise ConfigError("bag.json has no stationary reference, so there are no transient/stationary ratios to "
                          "compare; a TES run that completes writes one (experiment.stationary_reference_s)")
    rows = []
    for key, name, unit, digits in GAS_ROWS:
        if key not in table["values"]:
            continue
        rt, rs = table["values"][key]
        rows.append(ReferenceRow(key, f"{name} [{unit}]", digits, tr.get(key), st.get(key), rt, rs, factor))
    return table, rows


def _fmt_ratio(v: float) -> str:
    if math.isnan(v):
        return "-"
    if math.isinf(v):
        return "inf"
    return f"{v:.2f}" if v >= 0.095 else f"{v:.3f}"


def format_reference(table: Mapping[str, Any], rows: list[ReferenceRow], experiment: str | None = None) -> str:
    """The comparison as text: the run's and the thesis's columns, the ratios, their quotient,
    direction and factor checks, and a count."""
    factor = rows[0].factor if rows else RATIO_FACTOR
    head = f"Compared with thesis Table {table['table']} ({table['caption']})"
    lines = [head + (f", run {experiment}:" if experiment else ":"),
             "ratio = transient / stationary; the bench's stationary point is not the SAAB's, so ratios are compared",
             "",
             f"{'':<12}{' bench ':-^28} {' thesis ':-^28}",
             f"{'Emission':<11}{'transient':>10}{'stationary':>11}{'ratio':>8}{'transient':>10}{'stationary':>11}"
             f"{'ratio':>8}{'bench/thesis':>14}  {'direction':<18}{'within x' + format(factor, 'g'):>11}"]
    for r in rows:
        if r.direction_agrees:
            d = f"{r.direction}: right"
        else:
            d = f"{r.direction} (thesis {r.ref_direction})"
        ours = f"{_fmt(r.transient, r.digits):>10}{_fmt(r.stationary, r.digits):>11}{_fmt_ratio(r.ratio):>8}"
        ref = f"{_fmt(r.ref_transient, r.digits):>10}{_fmt(r.ref_stationary, r.digits):>11}{_fmt_ratio(r.ref_ratio):>8}"
        checks = f"{_fmt_ratio(r.quotient):>14}  {d:<18}{'yes' if r.within else 'no':>11}"
        lines.append(f"{r.label:<11}{ours}{ref}{checks}")
    n = len(rows)
    lines += ["", f"direction right for {sum(r.direction_agrees for r in rows)} of {n}; ratio within a factor "
                  f"{factor:g} of the thesis's for {sum(r.within for r in rows)} of {n}"]
    return "\n".join(lines)


PLOT_FILES = TES_REPORT_FILES  # Fig. 6.1, Figs 6.2/6.3, provenance, the HTML page
HTML_FILE = PLOT_FILES[3]
REFERENCE_HEADER = ["Emission", "bench transient", "bench stationary", "bench ratio", "thesis transient",
                    "thesis stationary", "thesis ratio", "bench/thesis", "direction", "thesis direction", "within"]


def reference_cells(rows: list[ReferenceRow]) -> list[list]:
    """The comparison's rows as table cells (numbers, the directions, "yes"/"no")."""
    return [[r.label, r.transient, r.stationary, r.ratio, r.ref_transient, r.ref_stationary, r.ref_ratio, r.quotient,
             r.direction, r.ref_direction, "yes" if r.within else "no"] for r in rows]


def run_metadata(run: Path, bag: Mapping[str, Any], rows: int) -> list[list]:
    """What the report page says of the run: run.json's experiment, start, outcome, seed and
    versions (where the folder has one), the bag's edge, sample point and fill, the rows read."""
    try:
        info = json.loads((run / "run.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        info = {}
    info = info if isinstance(info, dict) else {}
    meta = [["run folder", str(run)], ["experiment", bag.get("experiment") or info.get("experiment")]]
    meta += [[k.replace("_", " "), info[k]] for k in ("start_time_utc", "outcome", "seed") if k in info]
    meta += [[f"version {k}", v] for k, v in (info.get("versions") or {}).items() if not isinstance(v, (dict, list))]
    b = bag.get("bag") or {}
    meta += [["edge", bag["edge"]], ["sample point", bag.get("sample_point", "pre_cat")],
             ["openings", len(bag["openings"])], ["bag volume (dry, standard state)", f"{_fmt(b.get('volume_l'), 1)} l"],
             ["bag fill", f"{_fmt(100 * b['fill'] if b.get('fill') is not None else None, 0)} %"],
             ["measurement rows", rows]]
    meta += [[k.replace("_", " "), bag[k]] for k in ("speed_rpm", "stationary_throttle_deg") if k in bag]
    return meta


def plot_run(cols: Mapping[str, np.ndarray], bag: Mapping[str, Any], out_dir: Path) -> list[Path]:
    """Figs 6.1-6.3 style PNGs: speed-torque loop, valve against torque and MAP, provenance."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    t = cols["time_s"]
    files: list[Path] = []
    torque = cols.get("dyno.engine_torque_calc_Nm")
    speed = cols.get("engine.speed_rpm")
    pos = cols.get("valve.position")
    cmd = cols.get("valve.command")
    parcels = bag.get("provenance", {}).get("parcels", [])
    made = np.array([p["made_s"] for p in parcels], dtype=float)

    if torque is not None and speed is not None:  # Fig. 6.1
        fig, ax = plt.subplots(figsize=(6, 5))
        ax.plot(speed, torque, color="0.6", lw=0.8, label="load cycle")
        i = int(np.argmax(torque))  # direction of travel
        j = min(i + max(len(t) // 200, 1), len(t) - 1)
        ax.annotate("", xy=(speed[j], torque[j]), xytext=(speed[i], torque[i]),
                    arrowprops={"arrowstyle": "->", "color": "0.3"})
        if made.size:
            ax.plot(np.interp(made, t, speed), np.interp(made, t, torque), "o", ms=7, alpha=0.35,
                    color="tab:blue", label="bag's gas made here")
        if pos is not None:
            m = pos > 0.5
            ax.plot(speed[m], torque[m], ".", ms=3, color="tab:red", label="valve open")
        ax.set(xlabel=signal_label("engine.speed_rpm"), ylabel=signal_label("dyno.engine_torque_calc_Nm"),
               title="Speed and load change with the TES setup")
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize=8, frameon=False)
        ax.grid(alpha=0.3)
        files.append(out_dir / PLOT_FILES[0])
        fig.savefig(files[-1], dpi=100, bbox_inches="tight")
        plt.close(fig)

    if pos is not None or cmd is not None:  # Figs 6.2/6.3
        ops = bag.get("openings", [])
        t0, t1 = t[0], t[-1]
        if ops:
            t0 = max(t0, ops[max(0, len(ops) - 3)]["open_s"] - 3.0)
            t1 = min(t1, ops[-1]["close_s"] + 3.0)
        w = (t >= t0) & (t <= t1)
        rows = [k for k in ("dyno.engine_torque_calc_Nm", "engine.map_kPa") if k in cols]
        fig, axes = plt.subplots(max(len(rows), 1), 1, figsize=(8, 2.6 * max(len(rows), 1)), sharex=True,
                                 squeeze=False)
        for ax, key in zip(axes[:, 0], rows or ["valve.position"]):
            if key in cols:
                ax.plot(t[w], cols[key][w], color="tab:blue", label=signal_label(key, short=True))
            if key == "engine.map_kPa" and "valve.trigger_level_kPa" in cols:
                ax.plot(t[w], cols["valve.trigger_level_kPa"][w], "--", color="tab:green",
                        label=signal_label("valve.trigger_level_kPa"))
            ax.set_ylabel({"dyno.engine_torque_calc_Nm": "engine torque M_ICE [Nm]",
                           "engine.map_kPa": "manifold pressure [kPa]"}.get(key) or signal_label(key, short=True))
            ax.grid(alpha=0.3)
            ax2 = ax.twinx()
            if cmd is not None:
                ax2.step(t[w], cmd[w], where="post", color="tab:orange", lw=1.0, ls="--",
                         label=signal_label("valve.command"))
            if pos is not None:
                ax2.plot(t[w], pos[w], color="tab:red", lw=1.2, label=signal_label("valve.position"))
            ax2.set_ylim(-0.05, 1.15)
            ax2.set_ylabel("valve (0 closed .. 1 open)", fontsize=8)
            # one legend for both y axes, right of the plot where it hides no data
            h1, l1 = ax.get_legend_handles_labels()
            h2, l2 = ax2.get_legend_handles_labels()
            ax.legend(h1 + h2, l1 + l2, loc="upper left", bbox_to_anchor=(1.1, 1.0), borderaxespad=0.0, fontsize=8,
                      frameon=False)
        axes[-1, 0].set_xlabel("time [s]")
        axes[0, 0].set_title(f"Valve opening at {EDGE_WORDS.get(bag['edge'], bag['edge'])}")
        files.append(out_dir / PLOT_FILES[1])
        fig.savefig(files[-1], dpi=100, bbox_inches="tight")
        plt.close(fig)

    if parcels:  # provenance
        ph = np.array([np.nan if p.get("phase") is None else p["phase"] for p in parcels], dtype=float)
        n = np.array([p["moles"] for p in parcels], dtype=float)
        lam = np.array([p["lambda"] for p in parcels], dtype=float)
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(6, 5), sharex=True)
        ok = np.isfinite(ph)
        a1.hist(ph[ok], bins=PHASE_BINS, range=(0, 1), weights=n[ok] / max(n.sum(), 1e-30), color="tab:blue")
        a1.set(ylabel="share of bag moles", title="Where in the load cycle the bag's gas was made")
        a2.scatter(ph[ok], lam[ok], s=6, c="tab:red")
        a2.axhline(1.0, color="0.4", lw=0.8)
        a2.set(xlabel="load-cycle phase when the gas left the cylinders [-]", ylabel="lambda of the gas [-]", xlim=(0, 1))
        a2.text(0.0, -0.32, PHASE_ZERO.replace(": for", ":\nfor"), transform=a2.transAxes, fontsize=7, va="top",
                color="0.3")
        for a in (a1, a2):
            a.grid(alpha=0.3)
        files.append(out_dir / PLOT_FILES[2])
        fig.savefig(files[-1], dpi=100, bbox_inches="tight")
        plt.close(fig)
    return files


def report(run_dir: str | Path, out_dir: str | Path | None = None, plots: bool = True,
           reference: str | None = None) -> tuple[str, list[Path]]:
    """Text report and PNG files for a TES run folder; ``reference="thesis"``: the thesis's table
    for the run's edge beside it (:func:`compare_with_reference`)."""
    if reference is not None and reference not in REFERENCES:
        raise ConfigError(f"--reference {reference!r}: unknown; choose {', '.join(REFERENCES)}")
    run = Path(run_dir)
    if not run.is_dir():
        raise ConfigError(f"{run}: not a run folder")
    if (run / "run.json").is_file() and not (run / "bag.json").is_file():
        outcome, reason = run_status(run)
        if outcome != "completed":  # the bag is analysed when a run completes
            raise ConfigError(f"{run}: the run did not complete ({outcome}" + (f": {reason}" if reason else "")
                              + "), so it has no bag.json to report; the measurement files hold what it logged")
        try:
            info = json.loads((run / "run.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            info = {}
        kind = (info.get("configuration") or {}).get("experiment", {}).get("kind") if isinstance(info, dict) else None
        if kind is not None and kind != "tes":
            raise ConfigError(f"{run}: a {kind!r} run (experiment {info.get('experiment')!r}) has no sampling valve or "
                              "bag, so there is no bag table to report; bench tes report reads the bag.json of a TES "
                              "run (kind 'tes', e.g. bench run tes_rising); bench review reads any run folder")
    bag = load_bag(run / "bag.json")
    cols, note = load_measurement(run / "measurement.csv")
    text = format_report(bag) + (f"\nnote: {note}" if note else "")
    ref_page = None
    if reference is not None:
        if (empty := bag_empty(bag)) is not None:
            reference_table(bag["edge"], reference)  # (an edge no table matches is still the error it is)
            text += f"\n\nnot compared with the {reference}'s table: the bag is empty; {empty}"
        else:
            table, rows = compare_with_reference(bag, reference)
            text += "\n\n" + format_reference(table, rows, bag.get("experiment"))
            ref_page = {"title": f"Compared with thesis Table {table['table']} ({table['caption']})",
                        "header": REFERENCE_HEADER, "rows": reference_cells(rows)}
    if not plots:
        return text, []
    out = Path(out_dir) if out_dir else run
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot create the folder: {exc.strerror or exc}") from None
    tr, st = bag["transient"], bag.get("stationary") or {}
    table = [[f"{name} [{unit}]", tr.get(key), st.get(key)] for key, name, unit, _ in GAS_ROWS]
    page = tes_html(cols, bag, text, table, ref_page, run_metadata(run, bag, len(cols["time_s"])), out / HTML_FILE)
    return text, [*plot_run(cols, bag, out), page]
