"""Time of ``bench validate --fit`` on the 195 s Megasquirt log (a performance figure).

Loads ../shared/data/msqdev_vw16v/rtdata-20110624.csv through the shipped ``megasquirt``
map, then times (after one warm-up call that includes the numba compile): preparing the
inputs, one simulation of the lambda path, and the whole fit (default parameter set, first
half for training). Prints wall time, function evaluations, starts and iterations, and the
held-out RMSE of model and baseline. Target: fit under 30 s on this machine.

    python benchmarks/validate_fit.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.params import load_params  # noqa: E402
from bench.review import column_map as cm  # noqa: E402
from bench.review.logs import load_log  # noqa: E402
from bench.validate import DEFAULT_FIT, parse_options, prepare, run_validation  # noqa: E402
from bench.validate.fit import lambda_at_log  # noqa: E402
from bench.validate.validation import ecu_model, path_params  # noqa: E402

LOG = ROOT.parent / "shared" / "data" / "msqdev_vw16v" / "rtdata-20110624.csv"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    if not LOG.is_file():
        print(f"{LOG} not found (../shared/data is not present); nothing to measure")
        return 0
    print(f"machine: {platform.machine()} {platform.processor() or ''} cpus={os.cpu_count()} python {platform.python_version()}")
    m = cm.load("megasquirt")
    opt = parse_options(m.validate, m.source)
    params = load_params(None, base=opt.parameters)
    log = load_log(LOG, "megasquirt")
    print(f"log: {LOG.name}, {len(log)} samples, {log.duration_s:.1f} s")
    run_validation(log, params, opt)  # warm-up: numba compile (cached on disk after the first run)

    t0 = time.perf_counter()
    inp = prepare(log, params, opt)
    t_prep = time.perf_counter() - t0
    pp, ecu = path_params(params, inp), ecu_model(params, inp)
    n = 20
    t0 = time.perf_counter()
    for _ in range(n):
        lambda_at_log(inp, pp, ecu)
    t_sim = (time.perf_counter() - t0) / n
    print(f"prepare inputs: {t_prep * 1e3:.1f} ms; one lambda-path simulation ({inp.grid_t_s.size} steps): {t_sim * 1e3:.2f} ms")

    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        v = run_validation(log, params, opt, do_fit=True, fit_names=DEFAULT_FIT, default_fit=True)
        times.append(time.perf_counter() - t0)
        f = v.fit
        iters = f.starts
        print(f"  validate --fit: {times[-1]:.2f} s total, fit {f.seconds:.2f} s, {f.nfev} function evaluations, "
              f"{f.njev} iterations (Jacobian evaluations) over {iters} starts ({f.status})")
    mt, bt = v.metrics["model"]["test"]["rmse"], v.metrics["baseline"]["test"]["rmse"]
    print(f"median validate --fit: {statistics.median(times):.2f} s (target < 30 s); "
          f"held-out lambda RMSE model {mt:.4f} vs baseline {bt:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
