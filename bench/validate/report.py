"""The validation report (SPEC 12, appendix F Fig. 10): ``metrics.md``, ``metrics.json``,
``lambda_overlay.png``, ``validate.rrd`` and, after a fit, ``fitted.toml`` (a parameter file
for ``bench run --params``)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bench.review import signal_label  # noqa: E402
from bench.review.logs import Log  # noqa: E402
from bench.review.plots import _gapped  # noqa: E402
from bench.validate.fit import FITTABLE  # noqa: E402
from bench.validate.validation import Validation, exhaust_volume_l  # noqa: E402

LAMBDA = "lambda_meter.lambda"


def _f(x, nd=6):
    return None if x is None or not math.isfinite(float(x)) else round(float(x), nd)


def to_json(v: Validation, extra: dict | None = None) -> dict:
    inp = v.inputs
    d = {
        "log": inp.log_name, "source": v.log.source, "samples": len(inp.t_s),
        "duration_s": _f(inp.t_s[-1] - inp.t_s[0], 3), "sources": inp.sources,
        "split_s": _f(v.split_s, 3), "usable_samples": {"train": int(v.train.sum()), "test": int(v.test.sum())},
        "excluded_samples": inp.excluded, "exclusion_options": inp.exclusion_hints,
        "log_values_left_out": v.log.rejected, "log_notes": list(v.log.notes), "holes": [{"t_s": _f(a, 3), "length_s": _f(b, 3)} for a, b in inp.gaps],
        "reference_exhaust_flow_gps": _f(inp.m_ref_kgps * 1e3, 4),
        "parameters": {"initial": v.initial.as_dict(), "used": v.used.as_dict()},
        "baseline": {"description": "quasi-stationary: lambda = m_air / (AFs m_fuel), no film, no delays, no sensor",
                     "fuel_scale": _f(v.baseline_fuel_scale)},
        "metrics": v.metrics, "transients": v.transients, "transient_summary": v.transient_summary,
    }
    d["model"] = {"delay_model": v.used.delay_model, "meter_range": [v.used.meter_min, v.used.meter_max],
                  "meter_clips": v.used.meter_clips, "simulation_step_s": _f(_sim_step(inp), 6)}
    if v.fit:
        f = v.fit
        d["fit"] = {
            "parameters": {n: _param_json(f, n) for n in f.names},
            "correlation": {"names": list(f.names), "matrix": f.correlation},
            "rmse_train": _f(f.rmse_train), "samples": f.samples, "function_evaluations": f.nfev,
            "jacobian_evaluations": f.njev, "starts": f.starts, "status": f.status, "seconds": _f(f.seconds, 3),
            "residual_autocorrelation_lag1": _f(f.autocorr_lag1, 4), "sigma_inflation": _f(f.inflation, 3),
            "exhaust_volume_l": _f(exhaust_volume_l(v.params, inp, f.params.transport_delay_s), 4),
            "delay_model": f.params.delay_model, "aic": _f(f.aic, 3),
            "samples_saturated": int((f.saturated & v.train).sum()) if f.saturated is not None else 0,
        }
        if f.other:
            o = f.other
            d["fit"]["other_delay_model"] = {
                "delay_model": o["delay_model"], "rmse_train": _f(o["rmse_train"]), "rmse_test": _f(o.get("rmse_test")),
                "aic": _f(o["aic"], 3), "delta_aic": _f(o["aic"] - f.aic, 3), "status": o["status"],
                "parameters": {n: _f(getattr(o["params"], n)) for n in f.names}}
    if extra:
        d.update(extra)
    return d


def _sim_step(inp) -> float:
    g = np.diff(inp.grid_t_s)
    return float(np.median(g)) if g.size else float("nan")


def _param_json(f, n: str) -> dict:
    iv = f.interval(n)
    d = {"value": _f(getattr(f.params, n)), "sigma": _f(f.sigma[n]), "unit": FITTABLE[n][3],
         "at_bound": f.at_bound[n], "bound": f.bound.get(n, ""), "bounds": list(FITTABLE[n][:2]),
         "identifiable": f.identifiable.get(n, True), "interval_1sigma": None if iv is None else [_f(iv[0]), _f(iv[1])],
         "note": f.note(n)}
    pr = f.profile.get(n)
    if pr is not None:
        d["profile"] = {"lower": _f(pr["lower"]), "upper": _f(pr["upper"]), "threshold_ssr": _f(pr["threshold"], 9),
                        "points": [[_f(a), _f(b, 9)] for a, b in pr["points"]],
                        "lower_cost_found": pr["lower_cost_found"]}
    return d


def _sig(x: float) -> str:
    return f"{x:.2g}" if math.isfinite(x) else "–"


def param_text(f, n: str) -> str:
    """"0.3 +- 0.002" or "0 (at lower bound; 1-sigma profile interval 0 .. 0.0002)" or "... not identifiable"."""
    v = getattr(f.params, n)
    note = f.note(n)
    pr = f.profile.get(n)
    if pr is None:
        return f"{v:.4g} +- {_sig(f.sigma[n])}" + (f" ({note})" if note else "")
    lo, hi = f.interval(n)
    if not pr["identifiable"]:
        return (f"{v:.4g} ({note}: the cost rises by less than the 1-sigma threshold over {lo:.4g} .. {hi:.4g})")
    return f"{v:.4g} ({note + '; ' if note else ''}1-sigma profile interval {lo:.4g} .. {hi:.4g})"


def delay_model_text(f) -> str | None:
    """Both delay models' fit quality, and which the training part supports."""
    o = f.other
    if not o:
        return None
    da = o["aic"] - f.aic
    verdict = (f"the chosen {f.params.delay_model} fits better" if da > 10 else
               f"the other model ({o['delay_model']}) fits better: consider --set validate.delay_model={o['delay_model']}"
               if da < -10 else "the training part hardly tells them apart")
    return (f"delay model {f.params.delay_model}: RMSE train {f.rmse_train:.4f}; {o['delay_model']}: RMSE train "
            f"{o['rmse_train']:.4f}" + (f", held-out {o['rmse_test']:.4f}" if o.get("rmse_test") is not None else "")
            + f"; AIC({o['delay_model']}) - AIC({f.params.delay_model}) = {da:+.0f}: {verdict}")


def _fmt(x, nd=4) -> str:
    return "–" if x is None else f"{x:.{nd}f}"


def to_markdown(v: Validation) -> str:
    inp = v.inputs
    L = [f"# Validation of the lambda path against `{inp.log_name}`", ""]
    L.append(f"- log: `{v.log.source}` ({len(inp.t_s)} samples, {inp.t_s[-1] - inp.t_s[0]:.1f} s); "
             f"compared signal `{inp.sources['lambda']}`")
    L.append(f"- air: {inp.sources['air']}")
    L.append(f"- fuel: {inp.sources['fuel']}")
    L.append(f"- model: transport {v.used.delay_model.replace('_', ' ')}; meter range {v.used.meter_min:g} .. "
             f"{v.used.meter_max:g} clipping its {v.used.meter_clips}; simulation step {_sim_step(inp) * 1e3:.3g} ms "
             "(the delays are interpolated: the step does not shift them)")
    L.append(f"- training part: t < {v.split_s:.2f} s ({int(v.train.sum())} usable samples); held-out: "
             f"{int(v.test.sum())} usable samples")
    ex = [(k, n) for k, n in inp.excluded.items() if n]
    L.append("- samples left out of the comparison: " + ("none" if not ex else
             "(each counted under the first rule that removes it)"))
    for k, n in ex:
        L.append(f"  - {k}: {n}" + (f" — change with {inp.exclusion_hints[k]}" if k in inp.exclusion_hints else ""))
    left = [(k, r) for k, r in v.log.rejected.items() if r]
    if left:
        L.append("- values the log check left out (cannot be readings; see `bench review`):")
        for k, r in left:
            L.append(f"  - {k}: " + ", ".join(f"{c} {why}" for why, c in r.items()))
    for note in v.log.notes:
        L.append(f"- note: {note}")
    L.append(f"- baseline: quasi-stationary map-only prediction (no film, no delays, no sensor), "
             f"fuel scale {v.baseline_fuel_scale:.4f}" + (" (fitted on the training part)" if v.fit else ""))
    L += ["", "## Lambda agreement", "",
          "| curve | part | samples | RMSE | bias | correlation | best lag [s] | max abs error |",
          "|---|---|---:|---:|---:|---:|---:|---:|"]
    for name in ("model", "baseline"):
        for part in ("train", "test", "all"):
            m = v.metrics[name][part]
            L.append(f"| {name} | {part} | {m['samples']} | {_fmt(m['rmse'])} | {_fmt(m['bias'])} | "
                     f"{_fmt(m['correlation'], 3)} | {_fmt(m['best_lag_s'], 3)} | {_fmt(m['max_abs_error'])} |")
    L += ["", "bias = mean(simulated - logged); best lag > 0: the simulation runs ahead of the log.", ""]
    if v.fit:
        f = v.fit
        L += ["## Fitted parameters", "",
              f"`scipy.optimize.least_squares` (trf), {f.starts} starts, {f.nfev} function evaluations, "
              f"{f.seconds:.1f} s; status: {f.status.rstrip('.')}. 1-sigma from the Jacobian, inflated x{f.inflation:.1f} "
              f"for the residuals' lag-1 autocorrelation {f.autocorr_lag1:.2f}. A parameter on a bound, or one the "
              "lambda does not depend on, has no Jacobian sigma: its interval is the profile likelihood's (the other "
              "parameters fitted again at fixed values of it; the 1-sigma ends lie where the sum of squares has "
              "risen by the chi-square 1-dof threshold 1.0 times the residual variance and the same inflation), "
              "and \"not identifiable\" where the sum of squares does not rise that much before the bounds.", "",
              "| parameter | initial | fitted | 1 sigma | 1-sigma interval | unit | note |",
              "|---|---:|---:|---:|---|---|---|"]
        for n in f.names:
            iv = f.interval(n)
            ivs = "–" if iv is None else f"{iv[0]:.4g} .. {iv[1]:.4g}" + (" (profile)" if n in f.profile else "")
            L.append(f"| {n} | {getattr(v.initial, n):.4g} | {getattr(f.params, n):.4g} | {_sig(f.sigma[n])} | "
                     f"{ivs} | {FITTABLE[n][3]} | {f.note(n)} |")
        n_sat = int((f.saturated & v.train).sum()) if f.saturated is not None else 0
        L += ["", f"Left out of the fit: {n_sat} training samples where the model meter saturated (its reading "
              f"depends on its range {f.params.meter_min:g} .. {f.params.meter_max:g}, clipping its "
              f"{f.params.meter_clips}: there model and log agree only if the two meters saturate alike)"
              + ("; to compare them, declare the range of the meter that made the log (--set "
                 "lambda_meter.lambda_min=... / lambda_max=..., or [validate.parameters.lambda_meter] in the "
                 "column map)." if n_sat else ".")]
        if f.params.delay_model == "constant":
            L += ["", f"Transport delay is a constant time from the exhaust port to the sensor (delay_model = "
                  f"constant). The bench's own lambda path is plug flow: the exhaust volume that gives this delay at "
                  f"the log's median exhaust flow {inp.m_ref_kgps * 1e3:.2f} g/s is "
                  f"{exhaust_volume_l(v.params, inp, f.params.transport_delay_s):.3f} l.", ""]
        else:
            L += ["", f"Transport delay is the plug-flow delay at the reference exhaust flow "
                  f"{inp.m_ref_kgps * 1e3:.2f} g/s (the log's median); it scales as 1/flow. As an exhaust volume: "
                  f"{exhaust_volume_l(v.params, inp, f.params.transport_delay_s):.3f} l.", ""]
        dm = delay_model_text(f)
        if dm:
            L += ["## Delay model", "", f"Both transport models fitted to the same samples: {dm}.",
                  "(AIC with the sample count divided by the autocorrelation inflation; a difference above 10 is "
                  "strong support for the lower.)", "",
                  "| delay model | RMSE train | RMSE held-out | AIC |", "|---|---:|---:|---:|",
                  f"| {f.params.delay_model} (used) | {f.rmse_train:.4f} | {_fmt(v.metrics['model']['test']['rmse'])} | "
                  f"{f.aic:.1f} |",
                  f"| {f.other['delay_model']} | {f.other['rmse_train']:.4f} | {_fmt(f.other.get('rmse_test'))} | "
                  f"{f.other['aic']:.1f} |", ""]
    else:
        L += ["## Parameters used", "", "| parameter | value |", "|---|---:|"]
        for n in FITTABLE:
            L.append(f"| {n} | {getattr(v.used, n):.4g} |")
        L.append("")
    L += ["## Transients", ""]
    ts = v.transient_summary
    L.append(f"Mean absolute peak error (lean peak for tip-ins, rich peak for tip-outs): model "
             f"{_fmt(ts['model']['mean_abs_peak_error'])}, baseline {_fmt(ts['baseline']['mean_abs_peak_error'])} "
             f"over {ts['model']['transients']} transients.")
    if v.transients:
        L += ["", "| t [s] | kind | logged lean / rich | model lean / rich (dt s) | baseline lean / rich |",
              "|---:|---|---|---|---|"]
        for r in v.transients:
            lg, m, b = r["log"], r["model"], r["baseline"]
            L.append(f"| {r['t_start_s']:.2f} | {r['kind']} | {_fmt(lg['lean_peak'], 3)} / {_fmt(lg['rich_peak'], 3)} | "
                     f"{_fmt(m['lean_peak'], 3)} ({_fmt(m['lean_peak_dt_s'], 2)}) / {_fmt(m['rich_peak'], 3)} "
                     f"({_fmt(m['rich_peak_dt_s'], 2)}) | {_fmt(b['lean_peak'], 3)} / {_fmt(b['rich_peak'], 3)} |")
    L.append("")
    return "\n".join(L)


def fitted_toml(v: Validation) -> str:
    """The fitted values as a bench parameter file (``bench run --params FILE``)."""
    f = v.fit
    assert f is not None
    p = f.params
    inp = v.inputs
    L = [f"# Written by bench validate --fit on {v.log.source}, trained on t < {v.split_s:.2f} s.",
         "# Load with: bench run EXPERIMENT --params THIS_FILE", ""]
    def u(n):  # the uncertainty, as text for a comment
        return param_text(f, n).split(" ", 1)[1] if n in f.names else ""

    def c(n):
        return "  # " + u(n) if n in f.names else ""
    ww = [f"x = {p.x:.6g}{c('x')}" if "x" in f.names else None,
          f"tau_s = {p.tau_s:.6g}{c('tau_s')}" if "tau_s" in f.names else None,
          f"x_per_kPa = {p.x_per_kPa:.6g}" if "x_per_kPa" in f.names else None,
          f"tau_map_exponent = {p.tau_map_exponent:.6g}" if "tau_map_exponent" in f.names else None]
    ww = [s for s in ww if s]
    if ww:
        L += ["[engine.wall_wetting]", *ww, f"p_ref_kPa = {p.p_ref_kPa:.6g}", ""]
    if "transport_delay_s" in f.names:
        vol = exhaust_volume_l(v.params, inp, p.transport_delay_s)
        what = ("a constant transport delay (delay_model = constant); the bench's lambda path is plug flow, and this "
                "volume gives that delay" if p.delay_model == "constant" else "transport delay")
        L += ["[engine.lambda_path]",
              f"# {what} {p.transport_delay_s:.4g} s ({u('transport_delay_s')}) at {inp.m_ref_kgps * 1e3:.3g} g/s exhaust flow",
              f"exhaust_volume_l = {max(vol, 1e-6):.6g}", ""]
    lm = []
    if "sensor_tau_s" in f.names:
        lm.append(f"tau_s = {p.sensor_tau_s:.6g}{c('sensor_tau_s')}")
    if "dead_time_s" in f.names:
        lm.append(f"dead_time_s = {p.dead_time_s:.6g}")
    if lm:
        L += ["[lambda_meter]", *lm, ""]
    if "fuel_scale" in f.names:
        if inp.fuel_kgps is None and 0.5 <= p.fuel_scale <= 1.5:  # the model's ECU metered: its error
            L += ["[engine.ecu]", "# the bench ECU's injector flow error that matches the log",
                  f"fuel_scale = {p.fuel_scale:.6g}{c('fuel_scale')}", ""]
        else:
            L += [f"# fuel_scale = {param_text(f, 'fuel_scale')} corrects the log's own fuel "
                  f"({inp.sources['fuel']});",
                  "# it is a calibration of that log, not an error of the bench ECU, so it is not applied here.", ""]
    if "injector_dead_time_ms" in f.names:
        L += [f"# injector dead time {param_text(f, 'injector_dead_time_ms')} ms: "
              "for the column map's [validate.injector] dead_time_ms", ""]
    return "\n".join(L)


def plot_overlay(v: Validation, path: Path, n_zoom: int = 4) -> Path:
    """Logged, simulated and baseline lambda over the whole log (train/held-out marked,
    transients shaded, unusable samples greyed) and zooms on the largest transients."""
    inp = v.inputs
    t = inp.t_s
    rows = 3 if v.transients else 2
    fig = plt.figure(figsize=(14, 4.0 * rows))
    gs = fig.add_gridspec(rows, max(1, min(n_zoom, len(v.transients))) if v.transients else 1)
    ax = fig.add_subplot(gs[0, :])

    lam_shown = np.where(inp.valid, inp.lambda_log, np.nan)
    ax.plot(*_gapped(t, inp.lambda_log), color="0.75", lw=0.8, label="logged (not used)")
    ax.plot(*_gapped(t, lam_shown), color="k", lw=1.0, label=f"logged: {signal_label(inp.lambda_signal)}")
    ax.plot(*_gapped(t, v.lambda_model), color="tab:red", lw=1.0, label="model" + (" (fitted)" if v.fit else ""))
    ax.plot(*_gapped(t, v.lambda_baseline), color="tab:blue", lw=0.8, alpha=0.7, label="quasi-stationary baseline")
    ax.axvline(v.split_s, color="tab:green", ls="--", lw=1.2)
    ax.text(v.split_s, 1.0, "  train | held-out", transform=ax.get_xaxis_transform(), va="top", color="tab:green")
    for r in v.transients:
        ax.axvspan(r["t_start_s"], r["t_end_s"] + 0.3, color="tab:orange" if r["kind"] == "tip-in" else "tab:purple",
                   alpha=0.15, lw=0)
    lo = np.nanpercentile(lam_shown, 0.5) if np.isfinite(lam_shown).any() else 0.6
    hi = np.nanpercentile(lam_shown, 99.5) if np.isfinite(lam_shown).any() else 1.4
    ax.set_ylim(max(lo - 0.1, 0.0), hi + 0.1)
    ax.axhline(1.0, color="0.5", lw=0.6)
    mt, bt = v.metrics["model"]["test"], v.metrics["baseline"]["test"]
    ax.set_title(f"{inp.log_name}: lambda, held-out RMSE model {_fmt(mt['rmse'])} vs baseline {_fmt(bt['rmse'])}"
                 " (orange: tip-in, purple: tip-out)")
    ax.set_ylabel("lambda [-]")
    ax.legend(loc="upper left", bbox_to_anchor=(1.06, 1.0), borderaxespad=0.0, fontsize=8, frameon=False)
    ax2 = fig.add_subplot(gs[1, :], sharex=ax)
    ax2.plot(*_gapped(t, np.interp(t, inp.grid_t_s, inp.map_kPa)), color="tab:brown", lw=0.8)
    ax2.set_ylabel("manifold pressure [kPa]", color="tab:brown")
    ax3 = ax2.twinx()
    ax3.plot(*_gapped(t, np.interp(t, inp.grid_t_s, inp.omega_radps) * 30.0 / math.pi), color="tab:gray", lw=0.8)
    ax3.set_ylabel("crank speed [rpm]", color="tab:gray")
    ax2.set_xlabel("time [s]")
    if v.transients:
        def size(r):
            lg = r["log"]
            b = lg["before"] or 1.0
            pk = lg["lean_peak"] if r["kind"] == "tip-in" else lg["rich_peak"]
            return abs((pk or b) - b)
        chosen = sorted(sorted(v.transients, key=size, reverse=True)[:n_zoom], key=lambda r: r["t_start_s"])
        for i, r in enumerate(chosen):
            az = fig.add_subplot(gs[2, i])
            w = (t >= r["t_start_s"] - 1.0) & (t <= r["t_end_s"] + 3.0)
            az.plot(t[w], lam_shown[w], "k", lw=1.0)
            az.plot(t[w], v.lambda_model[w], color="tab:red", lw=1.0)
            az.plot(t[w], v.lambda_baseline[w], color="tab:blue", lw=0.8, alpha=0.7)
            az.axvspan(r["t_start_s"], r["t_end_s"], color="tab:orange" if r["kind"] == "tip-in" else "tab:purple",
                       alpha=0.15, lw=0)
            az.set_title(f"{r['kind']} at {r['t_start_s']:.1f} s", fontsize=9)
            az.set_xlabel("time [s]")
            if i == 0:
                az.set_ylabel("lambda [-]")
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")  # the legend sits right of the plot, off the data
    plt.close(fig)
    return path


def write_rrd_overlay(v: Validation, path: Path) -> Path:
    """log/…, model/lambda_meter/lambda and baseline/lambda_meter/lambda on one time line."""
    from bench.rerun_sink import write_rrd  # (Rerun: only for the overlay recording, not for the report)

    inp = v.inputs
    logged = Log(v.log.name, inp.t_s, {k: a for k, a in v.log.channels.items()})
    model = Log("model", inp.t_s, {LAMBDA: v.lambda_model})
    base = Log("baseline", inp.t_s, {LAMBDA: v.lambda_baseline})
    if inp.lambda_signal != LAMBDA:  # overlay on the same entity name
        logged.channels[LAMBDA] = logged.channels.pop(inp.lambda_signal)
    events = [(r["t_start_s"], f"{r['kind']} {r['signal']} {r['from']} -> {r['to']} {r['unit']}") for r in v.transients]
    events.append((v.split_s, "train | held-out split"))
    events.sort()
    return write_rrd(path, {"log": logged, "model": model, "baseline": base}, application_id="bench-validate",
                     events={"log": events})


def write_report(v: Validation, out: Path, extra: dict | None = None) -> dict[str, str]:
    out.mkdir(parents=True, exist_ok=True)
    files = {"markdown": "metrics.md", "json": "metrics.json", "png": "lambda_overlay.png", "rrd": "validate.rrd"}
    if v.fit:
        files["parameters"] = "fitted.toml"
        (out / files["parameters"]).write_text(fitted_toml(v) + "\n", encoding="utf-8")
    plot_overlay(v, out / files["png"])
    write_rrd_overlay(v, out / files["rrd"])
    (out / files["markdown"]).write_text(to_markdown(v), encoding="utf-8")
    d = to_json(v, extra)
    d["files"] = files
    (out / files["json"]).write_text(json.dumps(d, indent=2) + "\n", encoding="utf-8")
    return files
