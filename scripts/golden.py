"""Golden run folders: write them before a change that must not change results, check after it.

    python scripts/golden.py write DIR [CASE ...]   # run every case (default: all) into DIR/<case>/
    python scripts/golden.py check DIR [CASE ...]   # run again into a temporary folder, compare with DIR
    python scripts/golden.py list                   # the cases

A case is a shipped experiment in fast mode with the default seed, optionally with options of
``bench run`` (the variants exercise code paths the shipped experiments leave alone: the
torque PI, the ideal dyno, the thesis's 10 ms step, the hot-wire ECU, enrichment and fuel cut,
a noisy load cell and speed counter, a second-order analyser). ``check`` compares
``measurement.csv`` (every column of the golden file present, every cell equal to ``--rtol``
relative, default 1e-12, empty cells equal; columns the new file adds, new signals, are listed) and ``bag.json`` (same keys, numbers to the same tolerance) and prints, per case,
whether the files are byte-identical, equal within the tolerance, or different (first
differences named). Exit status 0 when every case is equal.
"""

from __future__ import annotations

import argparse
import csv
import gzip
import io
import json
import math
import shutil
import sys
import tempfile
from pathlib import Path

SHIPPED = ("step_up", "step_down", "ramp_2s", "ramp_0p5s", "sine_load", "stationary", "tes_rising", "tes_falling")
# case -> (experiment, extra bench run arguments)
CASES: dict[str, tuple[str, tuple[str, ...]]] = {name: (name, ()) for name in SHIPPED}
CASES.update({
    "step_up_pi": ("step_up", ("--set", "experiment.torque_pi=true")),
    "step_down_ideal": ("step_down", ("--set", "experiment.speed_control=ideal")),
    "ramp_0p5s_dt10ms": ("ramp_0p5s", ("--dt", "0.01")),
    "step_down_ae_dfco_hotwire": ("step_down", (
        "--set", "engine.ecu.accel_enrichment.enabled=true", "--set", "engine.ecu.decel_fuel_cut.enabled=true",
        "--set", "engine.ecu.air_estimate=hot_wire", "--duration", "6")),
    "sine_load_noisy": ("sine_load", ("--set", "torque_calc.speed_noise_rpm=2.0", "--set",
                                      "torque_calc.speed_resolution_rpm=1.0", "--set", "brake.noise_Nm=2.0",
                                      "--duration", "12", "--rate", "100")),
    "tes_rising_short": ("tes_rising", ("--duration", "14")),
    "tes_falling_order2_both": ("tes_falling", ("--set", "analyzer.order=2", "--set", "tes.edge=both",
                                                "--set", "tes.stroke_s=0.02", "--set", "tes.holdoff_s=0.6",
                                                "--duration", "25")),
})


def run_case(case: str, out: Path) -> None:
    from bench.cli.__main__ import main

    exp, extra = CASES[case]
    if out.exists():
        shutil.rmtree(out)
    import contextlib

    with contextlib.redirect_stdout(io.StringIO()):
        rc = main(["run", exp, "--out", str(out), *extra])
    if rc != 0:
        raise SystemExit(f"golden: case {case}: bench run exited {rc}")


def _compact(folder: Path) -> None:
    for f in folder.iterdir():
        if f.name == "measurement.csv":
            (folder / "measurement.csv.gz").write_bytes(gzip.compress(f.read_bytes(), mtime=0))
        if f.name != "bag.json":
            f.unlink()


def _close(a: float, b: float, rtol: float) -> bool:
    if a == b or (math.isnan(a) and math.isnan(b)):
        return True
    return abs(a - b) <= rtol * max(abs(a), abs(b))


def _read_bytes(path: Path) -> bytes:
    """A file, or its gzip twin ``<name>.gz`` (the goldens kept in the repository are compressed)."""
    if path.exists():
        return path.read_bytes()
    return gzip.decompress(path.with_name(path.name + ".gz").read_bytes())


def _exists(path: Path) -> bool:
    return path.exists() or path.with_name(path.name + ".gz").exists()


def csv_differences(gold: Path, new: Path) -> dict[str, float]:
    """The golden file's columns whose cells are not all identical text, with their largest
    relative difference."""
    ra = list(csv.reader(io.StringIO(_read_bytes(gold).decode())))
    rb = list(csv.reader(io.StringIO(_read_bytes(new).decode())))
    out: dict[str, float] = {}
    if len(ra) != len(rb) or any(c not in rb[0] for c in ra[0]):
        return out
    at = [rb[0].index(c) for c in ra[0]]
    for x, y in zip(ra[1:], rb[1:]):
        for j, (name, u) in enumerate(zip(ra[0], x)):
            v = y[at[j]]
            if u != v and u and v:
                a, b = float(u), float(v)
                r = abs(a - b) / max(abs(a), abs(b)) if max(abs(a), abs(b)) > 0 else 0.0
                out[name] = max(out.get(name, 0.0), r)
    return out


def compare_csv(gold: Path, new: Path, rtol: float) -> list[str]:
    """Differences of the golden file's columns (a column the new file adds, a new signal, is not a
    difference; a column it lacks is)."""
    ra = list(csv.reader(io.StringIO(_read_bytes(gold).decode())))
    rb = list(csv.reader(io.StringIO(_read_bytes(new).decode())))
    missing = [c for c in ra[0] if c not in rb[0]]
    if missing:
        return [f"columns missing in the new file: {missing}"]
    if len(ra) != len(rb):
        return [f"{len(ra) - 1} rows in the golden file, {len(rb) - 1} now"]
    at = [rb[0].index(c) for c in ra[0]]
    out: list[str] = []
    head = ra[0]
    for i, (x, y) in enumerate(zip(ra[1:], rb[1:]), start=1):
        for j, u in enumerate(x):
            v = y[at[j]]
            if u == v:
                continue
            if u == "" or v == "" or not _close(float(u), float(v), rtol):
                out.append(f"row {i} ({head[0]}={x[0]}), {head[j]}: {u!r} vs {v!r}")
                if len(out) >= 5:
                    return out
    return out


def added_columns(gold: Path, new: Path) -> list[str]:
    ha = next(csv.reader(io.StringIO(_read_bytes(gold).decode())))
    hb = next(csv.reader(io.StringIO(_read_bytes(new).decode())))
    return [c for c in hb if c not in ha]


def compare_json(a, b, rtol: float, where: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return [f"{where or '/'}: keys {sorted(set(a) ^ set(b))} differ"]
        out = []
        for k in a:
            out += compare_json(a[k], b[k], rtol, f"{where}/{k}")
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{where}: {len(a)} items vs {len(b)}"]
        out = []
        for i, (x, y) in enumerate(zip(a, b)):
            out += compare_json(x, y, rtol, f"{where}[{i}]")
        return out
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return [] if _close(float(a), float(b), rtol) else [f"{where}: {a!r} vs {b!r}"]
    return [] if a == b else [f"{where}: {a!r} vs {b!r}"]


def check_case(case: str, gold: Path, new: Path, rtol: float) -> tuple[str, list[str]]:
    diffs: list[str] = []
    identical = True
    for name in ("measurement.csv", "bag.json"):
        g, n = gold / name, new / name
        if not _exists(g) and not _exists(n):
            continue
        if _exists(g) != _exists(n):
            diffs.append(f"{name}: present in {'golden' if _exists(g) else 'new'} run only")
            continue
        if _read_bytes(g) == _read_bytes(n):
            continue
        identical = False
        if name.endswith(".csv"):
            d = compare_csv(g, n, rtol)
        else:
            d = compare_json(json.loads(_read_bytes(g)), json.loads(_read_bytes(n)), rtol)
        diffs += [f"{name}: {x}" for x in d[:5]]
    verdict = "different" if diffs else ("byte-identical" if identical else f"equal to {rtol:g} relative")
    if verdict.startswith("equal") and _exists(gold / "measurement.csv"):
        cols = csv_differences(gold / "measurement.csv", new / "measurement.csv")
        if cols:
            worst = max(cols.values())
            verdict += f" (not byte-identical: {', '.join(sorted(cols))}; largest relative difference {worst:.1e})"
        new_cols = added_columns(gold / "measurement.csv", new / "measurement.csv")
        if new_cols:
            verdict += f" (new columns, not compared: {', '.join(new_cols)})"
    return verdict, diffs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    for name in ("write", "check"):
        p = sub.add_parser(name)
        p.add_argument("dir", type=Path)
        p.add_argument("cases", nargs="*", default=list(CASES), help=f"cases (default all): {', '.join(CASES)}")
        p.add_argument("--rtol", type=float, default=1e-12)
        if name == "write":
            p.add_argument("--compact", action="store_true",
                           help="keep only measurement.csv (gzipped) and bag.json (for goldens kept in git)")
    sub.add_parser("list")
    a = ap.parse_args(argv)
    if a.cmd == "list":
        for k, (exp, extra) in CASES.items():
            print(f"{k:28s} bench run {exp} {' '.join(extra)}")
        return 0
    unknown = [c for c in a.cases if c not in CASES]
    if unknown:
        print(f"golden: unknown case(s) {unknown}; cases: {', '.join(CASES)}", file=sys.stderr)
        return 2
    if a.cmd == "write":
        for c in a.cases:
            run_case(c, a.dir / c)
            if a.compact:
                _compact(a.dir / c)
            print(f"{c}: written to {a.dir / c}")
        return 0
    bad = 0
    with tempfile.TemporaryDirectory() as tmp:
        for c in a.cases:
            if not (a.dir / c).is_dir():
                print(f"{c}: no golden run folder in {a.dir}", file=sys.stderr)
                bad += 1
                continue
            run_case(c, Path(tmp) / c)
            verdict, diffs = check_case(c, a.dir / c, Path(tmp) / c, a.rtol)
            print(f"{c}: {verdict}")
            for d in diffs:
                print(f"    {d}")
            bad += verdict == "different"
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
