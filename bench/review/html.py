"""One self-contained HTML page per review or compare: interactive plots (plotly, its JavaScript
inlined: no server, no network when the page is viewed), the summary tables, what the loader
left out and the notes, and the log's own metadata.

Each line is downsampled to at most ``MAX_POINTS`` points by min/max buckets
(:func:`bench.numerics.downsample.minmax`), so a 2-million-row log stays a page a browser opens
and every peak is still drawn. The page also holds its plotted data as JSON
(``<script type="application/json" id="bench-data">``) for tools and tests.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

from bench.review import LAMBDA_SIGNALS, present_panels, signal_label
from bench.numerics.downsample import minmax, minmax_indices
from bench.review.logs import Log

#: points per plotted line at most
MAX_POINTS = 4000

CSS = """body{font-family:system-ui,sans-serif;margin:1.5em;color:#222}table{border-collapse:collapse;margin:.5em 0 1.5em}
td,th{border:1px solid #ccc;padding:2px 8px;font-size:13px;text-align:left}th{background:#f3f3f3}
.warn{color:#a40}h1{font-size:20px}h2{font-size:16px;margin-top:1.5em}"""


def _num(x) -> str:
    if x is None:
        return "–"
    if isinstance(x, float):
        return f"{x:.5g}"
    return html.escape(str(x))


def _table(header: list[str], rows: list[list]) -> str:
    h = "".join(f"<th>{html.escape(c)}</th>" for c in header)
    b = "".join("<tr>" + "".join(f"<td>{_num(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{b}</table>"


def _lines(log: Log, prefix: str = "", dash: str | None = None) -> list[dict]:
    """Per view of the bench panels: (view name, [(signal, t, v)]) downsampled."""
    out = []
    for _title, views in present_panels(log.channels):
        for view, sigs in views:
            for s in sigs:
                t, v = minmax(log.time_s, log.channels[s], MAX_POINTS)
                out.append({"view": view, "signal": s, "name": prefix + signal_label(s, log.units.get(s) or None, True),
                            "t_s": t.tolist(), "v": [None if not np.isfinite(x) else float(x) for x in v],
                            "rows": len(log), "dash": dash})
    return out


def _figure(lines: list[dict], title: str):
    import plotly.graph_objects as go  # noqa: PLC0415 - plotly takes ~1 s to import; only the HTML page needs it
    from plotly.subplots import make_subplots  # noqa: PLC0415

    views = list(dict.fromkeys(ln["view"] for ln in lines))
    fig = make_subplots(rows=max(1, len(views)), cols=1, shared_xaxes=True, subplot_titles=views,
                        vertical_spacing=min(0.08, 0.5 / max(1, len(views))))
    for ln in lines:
        r = views.index(ln["view"]) + 1
        fig.add_trace(go.Scattergl(x=ln["t_s"], y=ln["v"], name=ln["name"], mode="lines",
                                   line={"dash": ln["dash"]} if ln["dash"] else None, legendgroup=ln["view"]),
                      row=r, col=1)
        if ln["signal"] in LAMBDA_SIGNALS:
            fig.add_hline(y=1.0, line={"color": "#999", "width": 1, "dash": "dot"}, row=r, col=1)
    fig.update_layout(title=title, height=max(300, 230 * len(views) + 80), hovermode="x unified",
                      margin={"l": 60, "r": 20, "t": 60, "b": 40})
    fig.update_xaxes(title_text="time [s]", row=len(views), col=1)
    return fig


def _page(title: str, body: list[str], fig, data: dict) -> str:
    import plotly.io as pio  # noqa: PLC0415 - see _figure

    plot = pio.to_html(fig, full_html=False, include_plotlyjs=True, div_id="bench-plot",
                       config={"displaylogo": False, "responsive": True}) if fig is not None else ""
    blob = json.dumps(data, allow_nan=False).replace("</", "<\\/")
    return ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>" + html.escape(title) + "</title><style>" + CSS
            + "</style></head><body><h1>" + html.escape(title) + "</h1>" + "".join(body[:1]) + plot + "".join(body[1:])
            + f"<script type='application/json' id='bench-data'>{blob}</script></body></html>")


def _left_out(log: Log) -> list[list]:
    return [[k, n, why] for k, r in log.rejected.items() for why, n in r.items()]


def _meta_rows(log: Log) -> list[list]:
    rows = [["file", log.source], ["rows", len(log)], ["duration", f"{log.duration_s:.6g} s"],
            ["sample rate", f"{log.sample_rate_Hz:.4g} Hz"]]
    return rows + [[k, v] for k, v in log.metadata.items()]


def review_html(log: Log, summary: dict, path: Path) -> Path:
    """Write the review page of ``log`` (``summary``: bench.review.summary.summarize) to ``path``."""
    lines = _lines(log)
    fig = _figure(lines, f"{log.name}") if lines else None
    ch_rows = [[k, c["unit"], c["min"], c["max"], c["mean"], c["missing"], c.get("left_out", 0)]
               for k, c in summary["channels"].items()]
    tr_rows = [[d["kind"], d["signal"], d["t_start_s"], d["t_end_s"], d["from"], d["to"], d["unit"],
                (d.get("lambda") or {}).get("lean_peak"), (d.get("lambda") or {}).get("rich_peak")]
               for d in summary["transients"]]
    body = [_table(["", ""], _meta_rows(log))]
    warn = [f"<li class='warn'>{html.escape(n)}</li>" for n in log.notes]
    if log.rejected:
        body.append("<h2>Left out (cannot be readings)</h2>" + _table(["channel", "count", "why"], _left_out(log)))
    if warn:
        body.append("<h2>Warnings and notes</h2><ul>" + "".join(warn) + "</ul>")
    body.append("<h2>Channels</h2>" + _table(["channel", "unit", "min", "max", "mean", "missing", "left out"], ch_rows))
    body.append(f"<h2>Transients ({len(tr_rows)})</h2>" + _table(
        ["kind", "signal", "start s", "end s", "from", "to", "unit", "lambda lean peak", "lambda rich peak"], tr_rows))
    data = {"kind": "review", "log": log.name, "format": log.format, "metadata": log.metadata, "lines": lines,
            "channels": summary["channels"], "transients": summary["transients"], "notes": log.notes,
            "left_out": log.rejected}
    path = Path(path)
    path.write_text(_page(f"bench review: {log.name}", body, fig, _clean(data)), encoding="utf-8")
    return path


def compare_html(a: Log, b: Log, comparison: dict, path: Path) -> Path:
    """Write the compare page (A solid, B dashed; ``comparison``: bench.review.summary.compare_logs)."""
    common = set(a.channels) & set(b.channels)
    la = [ln for ln in _lines(a, "A: ") if ln["signal"] in common]
    lb = [ln for ln in _lines(b, "B: ", dash="dash") if ln["signal"] in common]
    fig = _figure(la + lb, f"{a.name} vs {b.name}") if la else None
    rows = [[k, d.get("unit", ""), d.get("rmse"), d.get("bias"), d.get("max_abs")]
            for k, d in comparison.get("signals", {}).items()]
    body = [_table(["", "A", "B"], [["file", a.source, b.source], ["rows", len(a), len(b)],
                                    ["format", a.format or "bench", b.format or "bench"]])]
    notes = [f"A: {n}" for n in a.notes] + [f"B: {n}" for n in b.notes]
    if notes:
        body.append("<h2>Warnings and notes</h2><ul>" + "".join(f"<li class='warn'>{html.escape(n)}</li>" for n in notes)
                    + "</ul>")
    body.append("<h2>Differences B - A</h2>" + _table(["signal", "unit", "RMSE", "bias", "max |B - A|"], rows))
    data = {"kind": "compare", "a": a.name, "b": b.name, "lines": la + lb, "comparison": comparison}
    path = Path(path)
    path.write_text(_page(f"bench compare: {a.name} vs {b.name}", body, fig, _clean(data)), encoding="utf-8")
    return path


def _clean(x):
    """JSON-safe: NaN/inf -> None, numpy scalars -> Python."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


# --- the TES report of a run folder ------------------------------------------------------------
LOOP_X, LOOP_Y = "dyno.engine_torque_calc_Nm", "engine.map_kPa"  # the loop: manifold pressure against torque


def loop_indices(cols: dict[str, np.ndarray], max_points: int = MAX_POINTS) -> np.ndarray:
    """Row indices of the loop plot: every row up to ``max_points``, else the min/max buckets of
    torque and of manifold pressure together (both curves' peaks kept; :func:`minmax`)."""
    keep = [minmax_indices(cols[k], max_points // 2) for k in (LOOP_X, LOOP_Y) if k in cols]
    return np.unique(np.concatenate(keep)) if keep else np.arange(0)


def _loop_figure(loop: dict, openings: list[dict], title: str):
    import plotly.graph_objects as go  # noqa: PLC0415 - see _figure

    fig = go.Figure()
    fig.add_trace(go.Scattergl(x=loop["torque_Nm"], y=loop["map_kPa"], mode="lines", name="load cycle",
                               line={"color": "#999", "width": 1}, customdata=loop["t_s"],
                               hovertemplate="t %{customdata:.3f} s<br>%{x:.1f} Nm, %{y:.1f} kPa"))
    if loop.get("valve_open"):
        m = [k for k, o in enumerate(loop["valve_open"]) if o]
        fig.add_trace(go.Scattergl(x=[loop["torque_Nm"][k] for k in m], y=[loop["map_kPa"][k] for k in m],
                                   mode="markers", name="valve open", marker={"color": "#d62728", "size": 4}))
    if openings:
        fig.add_trace(go.Scatter(x=[o["torque_Nm"] for o in openings], y=[o["map_kPa"] for o in openings],
                                 mode="markers+text", name="valve opens (trigger)", text=[str(k + 1) for k in
                                                                                          range(len(openings))],
                                 textposition="top center", marker={"symbol": "triangle-up", "size": 11,
                                                                    "color": "#1f77b4"}))
    fig.update_layout(title=title, height=520, xaxis_title="engine torque M_ICE [Nm]",
                      yaxis_title="manifold pressure [kPa]", margin={"l": 60, "r": 20, "t": 60, "b": 50})
    return fig


def tes_html(cols: dict[str, np.ndarray], bag: dict, text: str, table: list[list], reference: dict | None,
             metadata: list[list], path: Path) -> Path:
    """Write the TES report page of a run folder to ``path``: the bag table (``table``: rows of
    [gas, transient, stationary]), the reference comparison (``reference``: {"title", "header",
    "rows"} or None), the loop (manifold pressure against torque, the valve's openings marked) and
    the run's ``metadata`` rows; ``text`` is the report as ``bench tes report`` prints it."""
    t = cols["time_s"]
    idx = loop_indices(cols)
    have_loop = LOOP_X in cols and LOOP_Y in cols and idx.size > 0
    loop, openings = None, []
    if have_loop:
        loop = {"t_s": t[idx].tolist(), "torque_Nm": cols[LOOP_X][idx].tolist(), "map_kPa": cols[LOOP_Y][idx].tolist(),
                "rows": int(len(t))}
        if "valve.position" in cols:
            loop["valve_open"] = [bool(p > 0.5) for p in cols["valve.position"][idx]]
        # each opening where its trigger fired: the loop's point at open_s (linear between the rows)
        openings = [{"open_s": o["open_s"], "close_s": o["close_s"],
                     "torque_Nm": float(np.interp(o["open_s"], t, cols[LOOP_X])),
                     "map_kPa": float(np.interp(o["open_s"], t, cols[LOOP_Y]))} for o in bag.get("openings", [])]
    fig = _loop_figure(_clean(loop), openings, "Manifold pressure against torque") if have_loop else None
    name = str(bag.get("experiment") or Path(path).parent.name)
    top = "<h2>Bag</h2>" + _table(["Emission", "Transient operation", "Stationary operation"], table)
    if reference is not None:
        top += f"<h2>{html.escape(reference['title'])}</h2>" + _table(reference["header"], reference["rows"])
    if not have_loop:
        top += f"<p class='warn'>no loop plot: the measurement has no {LOOP_X} and {LOOP_Y} columns</p>"
    body = [top, "<h2>Run</h2>" + _table(["", ""], metadata), "<h2>Report</h2><pre>" + html.escape(text) + "</pre>"]
    data = {"kind": "tes_report", "experiment": name, "metadata": {str(k): v for k, v in metadata}, "bag": bag,
            "table": table, "reference": reference, "loop": loop, "openings": openings}
    path = Path(path)
    path.write_text(_page(f"bench tes report: {name}", body, fig, _clean(data)), encoding="utf-8")
    return path
