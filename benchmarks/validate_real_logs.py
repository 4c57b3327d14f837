"""``bench validate --fit`` on every real log in ../shared/data/ecu_logs and msqdev_vw16v: per log,
what it holds of speed, MAP (or air flow), injector pulse width (or fuel flow) and lambda, and,
where it holds them, the held-out gain over the map-only baseline: RMSE over all held-out samples
and the mean |lambda peak error| over the held-out transient windows (tip-ins and tip-outs that
start after the split).

    python benchmarks/validate_real_logs.py [--shared DIR] [--out DIR] [--from DIR]

``--from DIR`` reads the metrics.json files of earlier runs (DIR/<log file name>/metrics.json)
instead of running bench validate again (a long log's fit takes minutes).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from bench.config import ConfigError
from bench.review.logs import load_log

NEEDS = {"speed": ("engine.speed_rpm",), "MAP or air flow": ("engine.map_kPa", "engine.air_flow_gps"),
         "injector PW or fuel flow": ("ecu.pulse_width_ms", "engine.fuel_injected_gps"),
         "lambda": ("lambda_meter.lambda", "ecu.lambda_sensor", "engine.lambda")}


def holds(log) -> dict[str, bool]:
    return {k: any(s in log.channels and np.isfinite(log.channels[s]).sum() >= 2 for s in sigs)
            for k, sigs in NEEDS.items()}


def held_out_transients(m: dict) -> tuple[float | None, float | None, int]:
    """Mean |peak error| (lean and rich peaks) of model and baseline over transients after the split."""
    errs = {"model": [], "baseline": []}
    n = 0
    for tr in m.get("transients", []):
        if tr["t_start_s"] < m["split_s"]:
            continue
        n += 1
        for side in errs:
            for k in ("lean_peak_error", "rich_peak_error"):
                e = (tr.get(side) or {}).get(k)
                if e is not None:
                    errs[side].append(abs(e))
    return (float(np.mean(errs["model"])) if errs["model"] else None,
            float(np.mean(errs["baseline"])) if errs["baseline"] else None, n)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", type=Path, default=Path(__file__).resolve().parents[1].parent / "shared")
    ap.add_argument("--out", type=Path, default=Path("logs") / "validate-real-logs")
    ap.add_argument("--from", dest="reuse", type=Path, default=None)
    a = ap.parse_args()
    logs = sorted((a.shared / "data" / "ecu_logs").glob("*")) + sorted((a.shared / "data" / "msqdev_vw16v").glob("*"))
    logs = [p for p in logs if p.suffix.lower() in (".csv", ".ssv", ".mlg", ".llg", ".lg1")]
    print(f"{'log':42s} {'rows':>6s} {'Hz':>5s}  {'held-out RMSE model/base':>24s} {'gain':>6s}  "
          f"{'transients: n, mean|peak err| model/base':>40s}")
    for p in logs:
        try:
            log = load_log(p)
        except ConfigError as exc:
            print(f"{p.name:42s} not readable: {exc}")
            continue
        h = holds(log)
        missing = [k for k, ok in h.items() if not ok]
        head = f"{p.name:42s} {len(log):6d} {log.sample_rate_Hz:5.0f}"
        if missing:
            print(f"{head}  not validated: it lacks {', '.join(missing)}")
            continue
        mfile = (a.reuse or a.out) / p.name / "metrics.json"
        if a.reuse is None:
            t0 = time.perf_counter()
            r = subprocess.run([sys.executable, "-m", "bench.cli.__main__", "validate", str(p), "--fit", "--out",
                                str(a.out / p.name), "--overwrite"], capture_output=True, text=True)
            if r.returncode:
                print(f"{head}  validate failed: {r.stderr.strip().splitlines()[-1]}")
                continue
            print(f"  ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
        if not mfile.is_file():
            print(f"{head}  no metrics (validate did not finish; see its error)")
            continue
        m = json.loads(mfile.read_text())
        mo, ba = m["metrics"]["model"]["test"]["rmse"], m["metrics"]["baseline"]["test"]["rmse"]
        tm, tb, n = held_out_transients(m)
        gain = f"{100 * (1 - mo / ba):5.1f}%" if mo and ba else "–"
        tr = f"{n:3d}, {tm:.3f} / {tb:.3f}" if tm is not None and tb is not None else f"{n:3d}, –"
        print(f"{head}  {mo:11.4f} / {ba:<10.4f} {gain:>6s}  {tr:>40s}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
