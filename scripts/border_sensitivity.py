"""How the border frequency moves with one parameter: ``bench sweep border`` (the default scan
and tolerance) at each value of a key, for tau 1.0 and 0.5 s, as a table.

    python scripts/border_sensitivity.py engine.ecu.lambda_control.ramp_per_s=0.05,0.1,0.2,0.4
    python scripts/border_sensitivity.py engine.lambda_path.sensor_tau_s=0.05,0.1,0.2 --jobs 1
    python scripts/border_sensitivity.py default                       # the shipped values only
    python scripts/border_sensitivity.py default --params thesis_controller

Each value is one sweep (its folder under --out); extra options after the key are passed to
``bench sweep border`` unchanged (--tau-s, --freq-Hz, --tol-Hz, --params, --set, --jobs ...)."""

from __future__ import annotations

import argparse
import csv
import io
import platform
import sys
import tempfile
import time
from contextlib import redirect_stdout
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("key", help="KEY=v1,v2,... (a --set key and its values), or 'default'")
    ap.add_argument("--out", default=None, help="folder for the sweeps (default: a temporary one)")
    ns, rest = ap.parse_known_args(argv)
    if ns.key == "default":
        key, values = None, [None]
    else:
        key, _, text = ns.key.partition("=")
        values = [v.strip() for v in text.split(",") if v.strip()]
        if not key or not values:
            ap.error("give KEY=v1,v2,...")
    if ns.out is None:  # a temporary folder, removed at the end
        with tempfile.TemporaryDirectory(prefix="border-sens-") as tmp:
            return _sweeps(key, values, Path(tmp), rest, keep=False)
    return _sweeps(key, values, Path(ns.out), rest, keep=True)


def _sweeps(key, values, root: Path, rest: list[str], keep: bool) -> int:
    from bench.cli.__main__ import main as bench_main

    print(f"# border frequency over {key or 'the shipped parameters'}; bench sweep border {' '.join(rest)}")
    print(f"# machine: {platform.node()} {platform.machine()} python {platform.python_version()}")
    print(f"{'value':>10}  {'tau_s':>5}  {'border_Hz':>9}  {'bracket_Hz':>17}  {'ratio':>5}  {'s':>5}  note")
    for v in values:
        out = root / (f"{key}={v}" if key else "default")
        argv_b = ["sweep", "border", "--quiet", "--out", str(out), *rest]
        if key:
            argv_b += ["--set", f"{key}={v}"]
        t0 = time.perf_counter()
        buf = io.StringIO()
        with redirect_stdout(buf):
            rc = bench_main(argv_b)
        dt = time.perf_counter() - t0
        if rc != 0:
            print(f"{v!s:>10}  bench sweep border exited {rc}", file=sys.stderr)
            return rc
        with open(out / "border.csv", newline="", encoding="utf-8") as fh:
            for r in csv.DictReader(fh):
                b = f"{float(r['border_Hz']):.4f}" if r["border_Hz"] else "-"
                br = " .. ".join(f"{float(x):.4f}" if x else "?" for x in (r["bracket_lo_Hz"], r["bracket_hi_Hz"]))
                ra = f"{float(r['ratio']):.2f}" if r["ratio"] else "-"
                print(f"{v or 'shipped'!s:>10}  {float(r['tau_s']):>5g}  {b:>9}  {br:>17}  {ra:>5}  {dt:>5.1f}  "
                      f"{r['note']}")
    print(f"# sweeps in {root}" if keep else "# (the sweep folders were temporary; --out DIR keeps them)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
