"""Recovery table of ``bench validate --fit`` on logs with KNOWN parameters.

The logs come from ``tests/validate_generator.py``, an implementation of the lambda path written
from the thesis's equations and not from the code the fit uses (numpy on a 0.2 ms grid, logged at
100 Hz or 50 Hz with white noise 0.004 and a 0.001 display resolution). Each scenario is one of the
biases measured on main (``validate_generator.SCENARIOS``); every scenario is fitted on ``--seeds``
noise/phase seeds, training on the first 80 % of the log. Printed per parameter: the truth, the
median fitted value and its error, the largest error, the median 1 sigma (Jacobian; "profile" where
the fit gave a profile-likelihood interval instead), |error| / sigma (median and largest), and in
how many seeds the 1-sigma interval (value +- sigma, or the profile's) covers the truth. Then, per
scenario: parameters reported on a bound / not identifiable, and the AIC difference of the other
delay model.

    python scripts/validate_recovery.py [--seeds 10] [--scenarios a,b] [--short]

Runs against whichever ``bench`` is imported, so ``PYTHONPATH=/path/to/other/checkout`` measures
another version (options it does not have are skipped and said so).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
if not os.environ.get("PYTHONPATH"):
    sys.path.insert(0, str(ROOT))

from validate_generator import SCENARIOS, as_log, scenario  # noqa: E402

PARAMS = ("x", "tau_s", "sensor_tau_s", "transport_delay_s", "fuel_scale")


def interval(f, n):
    if hasattr(f, "interval"):
        return f.interval(n)
    v, s = getattr(f.params, n), f.sigma[n]
    return (v - s, v + s) if s > 0 and math.isfinite(s) else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--short", action="store_true", help="the tests' 16 s logs instead of 24 s")
    args = ap.parse_args()

    import bench
    from bench.engine.model import SIEngine
    from bench.params import load_params
    from bench.validate import DEFAULT_FIT, ValidateOptions, run_validation
    from bench.validate.fit import FITTABLE

    opt_fields = {f.name for f in dataclasses.fields(ValidateOptions)}
    afs = SIEngine(load_params().engine).afs
    print(f"machine: {platform.machine()} cpus={os.cpu_count()} python {platform.python_version()}; "
          f"bench from {Path(bench.__file__).resolve().parent}")
    print(f"seeds 0..{args.seeds - 1}; logs {'16' if args.short else '24'} s; fit on the first 80 %; "
          f"fitted: {', '.join(DEFAULT_FIT)}")
    for name in args.scenarios.split(","):
        spec_kw, opt_kw, sets, what = SCENARIOS[name]
        missing = [k for k in opt_kw if k not in opt_fields]
        print(f"\n## {name}: {what}")
        if missing:
            print(f"   skipped: this bench's ValidateOptions has no {', '.join(missing)}")
            continue
        rows = {n: [] for n in PARAMS}
        notes, daic, times = [], [], []
        truth = None
        for seed in range(args.seeds):
            log, truth, opt, sets_ = scenario(name, seed, short=args.short, afs=afs)
            t0 = time.perf_counter()
            v = run_validation(as_log(log, f"{name}-{seed}"), load_params(None, sets_), ValidateOptions(**opt),
                               do_fit=True, fit_names=DEFAULT_FIT, train_until_s=0.8 * float(log["time_s"][-1]))
            times.append(time.perf_counter() - t0)
            f = v.fit
            for n in PARAMS:
                iv = interval(f, n)
                rows[n].append((getattr(f.params, n), f.sigma[n], iv, n in getattr(f, "profile", {})))
                note = f.note(n) if hasattr(f, "note") else ("at a bound" if f.at_bound[n] else "")
                if note and "profile interval" != note:
                    notes.append(f"{n}: {note}")
            if getattr(f, "other", None):
                daic.append(f.other["aic"] - f.aic)
        print("| parameter | truth | fitted (median) | error of the median | max abs error | sigma (median) | "
              "abs error/sigma (median, max) | 1-sigma covers truth |")
        print("|---|---:|---:|---:|---:|---:|---:|---:|")
        for n in PARAMS:
            tv = truth[n]
            vals = [r[0] for r in rows[n]]
            med = statistics.median(vals)
            sig = [r[1] for r in rows[n] if math.isfinite(r[1]) and not r[3]]
            z = [abs(r[0] - tv) / r[1] for r in rows[n] if math.isfinite(r[1]) and r[1] > 0 and not r[3]]
            cov = sum(1 for r in rows[n] if r[2] is not None and r[2][0] <= tv <= r[2][1])
            err = max(abs(x - tv) for x in vals)

            def rel(e):
                return f"{e / tv * 100:+.1f} %" if tv else f"{e:+.2g}"
            prof = sum(1 for r in rows[n] if r[3])
            sig_s = (f"{statistics.median(sig):.3g}" if sig else "–") + (f" ({prof} profile)" if prof else "")
            z_s = f"{statistics.median(z):.1f}, {max(z):.1f}" if z else "–"
            print(f"| {n} | {tv:.4g} | {med:.4g} | {rel(med - tv)} | {rel(err).lstrip('+')} | {sig_s} | {z_s} | "
                  f"{cov}/{len(vals)} |")
        # tau means nothing without a film; a truth outside the fit's bounds cannot be reached
        judged = [n for n in PARAMS[:4] if not (n == "tau_s" and truth["x"] == 0)
                  and FITTABLE[n][0] <= truth[n] <= FITTABLE[n][1]]
        gross = sum(1 for i in range(len(rows["x"]))
                    if any(truth[n] and abs(rows[n][i][0] - truth[n]) > 0.5 * truth[n] for n in judged))
        if gross:
            print(f"gross failures ({', '.join(judged)} off by more than 50 %): {gross}/{len(rows['x'])}")
        if notes:
            counts = {}
            for s in notes:
                counts[s] = counts.get(s, 0) + 1
            print("reported: " + "; ".join(f"{k} ({c}/{args.seeds})" for k, c in sorted(counts.items())))
        if daic:
            print(f"other delay model: AIC(other) - AIC(used) median {statistics.median(daic):+.0f} "
                  f"(range {min(daic):+.0f} .. {max(daic):+.0f}; > 10: the used one fits better)")
        print(f"fit time per log: median {statistics.median(times):.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
