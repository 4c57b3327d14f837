"""The results page: every quantitative thesis statement the bench reproduces, in one table.

    python scripts/results_page.py                  # write docs/results.md's table from the last measurement
    python scripts/results_page.py --measure        # run every command, keep the values, write the table
    python scripts/results_page.py --measure t6_2_co fig5_5_lean    # re-measure these statements only
    python scripts/results_page.py --check          # exit 1 when docs/results.md is not what the data gives

The statements (source, quantity, thesis value, direction, the run that measures it and how its value
is read from the run's files) are in scripts/results/statements.toml; the last measurement is
scripts/results/measured.json. Only the part of docs/results.md between the two markers is written;
the rest of the page is prose.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import datetime as dt
import json
import math
import shlex
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path
from typing import Any, Iterable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
STATEMENTS = ROOT / "scripts" / "results" / "statements.toml"
MEASURED = ROOT / "scripts" / "results" / "measured.json"
PAGE = ROOT / "docs" / "results.md"
START = "<!-- results-table:start (scripts/results_page.py writes this part) -->"
END = "<!-- results-table:end -->"
# a ratio bench / thesis within these bounds counts as "within 1.5x" and "within 10 %"
WITHIN_FACTOR = 1.5
WITHIN_FRACTION = 0.10


def load_statements(path: Path = STATEMENTS) -> dict[str, Any]:
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    ids = [s["id"] for s in data["statement"]]
    if len(set(ids)) != len(ids):
        raise SystemExit(f"{path}: a statement id is repeated")
    for s in data["statement"]:
        for run in (s["run"], s.get("also")):
            if run is not None and run not in data["runs"]:
                raise SystemExit(f"{path}: statement {s['id']} names run {run!r}, which is not in [runs]")
    return data


# ------------------------------------------------------------------------------ measuring

class RunOutputs:
    """What one finished run wrote, as the names a statement's ``value`` uses."""

    def __init__(self, out: Path):
        self.out = out
        info_path = out / "run.json"
        self.info: dict[str, Any] = json.loads(info_path.read_text()) if info_path.exists() else {}
        self.summary: dict[str, Any] = self.info.get("summary", {})
        bag_path = out / "bag.json"
        self.bag: dict[str, Any] = json.loads(bag_path.read_text()) if bag_path.exists() else {}
        border_path = out / "border.csv"
        self.border = _read_csv_rows(border_path) if border_path.exists() else []
        self._columns: dict[str, np.ndarray] | None = None

    def col(self, name: str) -> np.ndarray:
        if self._columns is None:
            with open(self.out / "measurement.csv", newline="") as fh:
                rows = list(csv.reader(fh))
            header, body = rows[0], rows[1:]
            values = np.array([[float(x) if x not in ("", "nan") else math.nan for x in r] for r in body if len(r) == len(header)])
            self._columns = {h: values[:, i] for i, h in enumerate(header)}
        return self._columns[name]


def _read_csv_rows(path: Path) -> list[dict[str, Any]]:
    def num(x: str) -> Any:
        try:
            return float(x)
        except ValueError:
            return x
    with open(path, newline="") as fh:
        return [{k: num(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def t63(t: np.ndarray, y: np.ndarray, t_step_s: float) -> float:
    """Time from ``t_step_s`` until ``y`` has covered 63.2 % of its change (first-order time constant)."""
    before = y[t < t_step_s][-1]
    after = y[-1]
    target = before + (1.0 - math.exp(-1.0)) * (after - before)
    later = t >= t_step_s
    crossed = (y[later] - target) * np.sign(after - before) >= 0.0
    return float(t[later][np.argmax(crossed)] - t_step_s)


def rms_dev(lam: np.ndarray) -> float:
    """RMS of λ − 1 over the samples where the engine burns (NaN: stalled)."""
    lam = lam[np.isfinite(lam)]
    return float(np.sqrt(np.mean((lam - 1.0) ** 2)))


def command_line(argv: Iterable[str]) -> str:
    return "bench " + " ".join(shlex.quote(a) for a in argv)


def run_bench(argv: list[str], out: Path) -> None:
    """One ``bench`` command in a child process (each run gets a clean process, as a user's does)."""
    exe = Path(sys.executable).with_name("bench")
    cmd = [str(exe) if exe.exists() else sys.executable, *([] if exe.exists() else ["-m", "bench.cli"]), *argv,
           "--out", str(out), "--quiet"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{command_line(argv)} exited {done.returncode}: {done.stderr.strip()[-800:]}")


def evaluate(statement: dict[str, Any], runs: dict[str, RunOutputs]) -> float:
    main = runs[statement["run"]]
    names = {"summary": main.summary, "info": main.info, "bag": main.bag, "border": main.border, "col": main.col,
             "np": np, "t63": t63, "rms_dev": rms_dev, "math": math}
    if main.out.joinpath("measurement.csv").exists():
        names["t"] = main.col("time_s")
    if statement.get("also"):
        names["other"] = runs[statement["also"]]
    return float(eval(statement["value"], names))  # the expressions of statements.toml (this repository's file)


def _finished(out: Path) -> bool:
    if (out / "border.csv").exists():
        return True
    try:
        return json.loads((out / "run.json").read_text()).get("outcome") == "completed"
    except (OSError, ValueError):
        return False


def measure(data: dict[str, Any], ids: list[str] | None = None, workdir: Path | None = None) -> dict[str, float]:
    """Run what the statements ``ids`` (all when None) need and return their values."""
    chosen = [s for s in data["statement"] if ids is None or s["id"] in ids]
    unknown = set(ids or ()) - {s["id"] for s in chosen}
    if unknown:
        raise SystemExit(f"unknown statement ids: {', '.join(sorted(unknown))}")
    needed = sorted({r for s in chosen for r in (s["run"], s.get("also")) if r})
    with contextlib.ExitStack() as stack:
        base = workdir or Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="bench-results-")))
        runs = {}
        for name in needed:
            out = base / name
            if not (workdir and _finished(out)):  # a kept --workdir: reuse its finished runs
                print(f"  {command_line(data['runs'][name]['argv'])}", file=sys.stderr, flush=True)
                run_bench(list(data["runs"][name]["argv"]), out)
            runs[name] = RunOutputs(out)
        return {s["id"]: evaluate(s, runs) for s in chosen}


# ------------------------------------------------------------------------------ the table

def _direction_holds(direction: str, value: float) -> bool:
    op, ref = direction.split()
    return value > float(ref) if op == ">" else value < float(ref)


def _fmt(x: float | None) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return f"{x:.3g}" if abs(x) < 1000 else f"{x:.0f}"


def verdicts(s: dict[str, Any], value: float | None) -> dict[str, Any]:
    thesis = s.get("thesis")
    ratio = value / thesis if (value is not None and thesis) else None
    direction = s.get("direction")
    return {"ratio": ratio,
            "direction_right": None if (direction is None or value is None) else _direction_holds(direction, value),
            "within_1_5": None if ratio is None else (1 / WITHIN_FACTOR <= ratio <= WITHIN_FACTOR),
            "within_10pct": None if ratio is None else abs(ratio - 1.0) <= WITHIN_FRACTION}


def render(data: dict[str, Any], measured: dict[str, Any]) -> str:
    values = measured.get("values", {})
    rows, counts = [], {"direction": [0, 0], "1.5": [0, 0], "10": [0, 0]}
    for s in data["statement"]:
        value = values.get(s["id"])
        v = verdicts(s, value)
        for key, name in (("direction_right", "direction"), ("within_1_5", "1.5"), ("within_10pct", "10")):
            if v[key] is not None:
                counts[name][1] += 1
                counts[name][0] += int(v[key])
        direction = s.get("direction", "")
        dcell = "" if not direction else f"{direction}: " + ("right" if v["direction_right"] else "wrong")
        within = "" if v["ratio"] is None else ("within 10 %" if v["within_10pct"] else
                                                 ("within 1.5×" if v["within_1_5"] else "off"))
        cmd = command_line(data["runs"][s["run"]]["argv"])
        if s.get("also"):
            cmd += "; " + command_line(data["runs"][s["also"]]["argv"])
        rows.append((s["source"], s["quantity"], _fmt(s.get("thesis")), _fmt(value), _fmt(v["ratio"]), within, dcell,
                     f"`{cmd}`"))
    lines = [START, "",
             f"Measured {measured.get('measured_utc', 'never')} on bench {measured.get('bench_version', '?')} "
             f"(`python scripts/results_page.py --measure`). {len(rows)} statements: directions right "
             f"**{counts['direction'][0]} of {counts['direction'][1]}**; values within 1.5× of the thesis "
             f"**{counts['1.5'][0]} of {counts['1.5'][1]}**, within 10 % **{counts['10'][0]} of {counts['10'][1]}**.",
             "",
             "| source | statement | thesis | bench | bench / thesis | agreement | direction | command |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append("| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |")
    lines += ["", END]
    return "\n".join(lines)


def write_page(table: str, page: Path = PAGE) -> bool:
    """Put the table between the markers of ``page``; True when the page changed."""
    text = page.read_text(encoding="utf-8")
    i, j = text.index(START), text.index(END) + len(END)
    new = text[:i] + table + text[j:]
    if new == text:
        return False
    page.write_text(new, encoding="utf-8")
    return True


def page_table(page: Path = PAGE) -> str:
    text = page.read_text(encoding="utf-8")
    return text[text.index(START):text.index(END) + len(END)]


def _bench_version() -> str:
    import bench

    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                                check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = ""
    return bench.__version__ + (f" ({commit})" if commit else "")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--measure", nargs="*", metavar="ID", help="run the commands (of these statements; all when none)")
    ap.add_argument("--workdir", type=Path, help="keep the runs here (a later --measure reuses the finished ones)")
    ap.add_argument("--check", action="store_true", help="exit 1 when docs/results.md is not what the data gives")
    args = ap.parse_args(argv)
    data = load_statements()
    measured = json.loads(MEASURED.read_text()) if MEASURED.exists() else {"values": {}}
    if args.measure is not None:
        fresh = measure(data, args.measure or None, args.workdir)
        measured["values"] = {**measured.get("values", {}), **fresh}
        measured["measured_utc"] = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        measured["bench_version"] = _bench_version()
        MEASURED.write_text(json.dumps(measured, indent=1, sort_keys=True) + "\n")
        for k, v in fresh.items():
            print(f"{k}: {v:.6g}")
    table = render(data, measured)
    if args.check:
        if page_table() != table:
            print(f"{PAGE} is not what {STATEMENTS.name} and {MEASURED.name} give: run scripts/results_page.py",
                  file=sys.stderr)
            return 1
        return 0
    print(f"{PAGE}: {'written' if write_page(table) else 'unchanged'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
