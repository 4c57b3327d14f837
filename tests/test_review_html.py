"""The HTML page of ``bench review`` and ``bench compare``: one self-contained file (plotly's
JavaScript inlined, no network address to load at view time) whose plots hold the log's data,
downsampled so that every peak stays, with the tables, the notes and the log's metadata. The page
is parsed here; a real browser test runs where Chromium and Playwright are installed."""

from __future__ import annotations

import base64
import json
import re
import shutil
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from bench.cli.__main__ import main as bench_main
from bench.numerics.downsample import lttb, minmax
from test_log_formats import llg_bytes

H = "time_s,engine.speed_rpm,engine.map_kPa,lambda_meter.lambda,throttle.position_pct"


def write_log(p: Path, n: int = 20000, spike_at: int = 12345) -> np.ndarray:
    t = np.arange(n) * 0.01
    lam = 1.0 + 0.02 * np.sin(t)
    lam[spike_at] = 1.45  # one lean spike a plain every-k-th decimation would miss
    tps = np.where((t // 20) % 2 == 0, 10.0, 40.0)
    rows = "\n".join(f"{a:.2f},{2000 + 100 * np.sin(a / 7):.3f},{40 + tp:.3f},{b:.5f},{tp:.1f}"
                     for a, b, tp in zip(t, lam, tps))
    p.write_text(H + "\n" + rows + "\n")
    return lam


class _Scripts(HTMLParser):
    def __init__(self):
        super().__init__()
        self.scripts: list[tuple[dict, str]] = []
        self.tables = 0
        self.links: list[str] = []  # src/href of the page's own tags (not text inside scripts)
        self._in = None

    def handle_starttag(self, tag, attrs):
        self.links += [v for k, v in attrs if k in ("src", "href") and v]
        if tag == "script":
            self._in = (dict(attrs), [])
        if tag == "table":
            self.tables += 1

    def handle_data(self, data):
        if self._in is not None:
            self._in[1].append(data)

    def handle_endtag(self, tag):
        if tag == "script" and self._in is not None:
            self.scripts.append((self._in[0], "".join(self._in[1])))
            self._in = None


def plotly_traces(html: str) -> list[dict]:
    """The traces of the page's Plotly.newPlot call (JSON after the div id)."""
    i = html.index('Plotly.newPlot(')
    j = html.index("[", i)
    traces, _ = json.JSONDecoder().raw_decode(html[j:])
    return traces


def values(y) -> np.ndarray:
    if isinstance(y, dict) and "bdata" in y:  # plotly >= 6 writes typed arrays base64-encoded
        return np.frombuffer(base64.b64decode(y["bdata"]), dtype=np.dtype(y["dtype"])).astype(float)
    return np.array([np.nan if v is None else v for v in y], dtype=float)


def test_review_html_is_self_contained_and_holds_the_data(tmp_path, capsys):
    log = tmp_path / "long.csv"
    lam = write_log(log)
    assert bench_main(["review", str(log), "--out", str(tmp_path / "r")]) == 0
    html = (tmp_path / "r" / "review.html").read_text(encoding="utf-8")
    capsys.readouterr()
    p = _Scripts()
    p.feed(html)
    assert not any("src" in a for a, _ in p.scripts)  # no script loaded from anywhere
    assert not [u for u in p.links if re.match(r"(https?:)?//", u)]  # nor any other resource
    assert "Plotly" in html and len(html) > 1_000_000  # the plotly library itself is inlined
    traces = plotly_traces(html)
    by_name = {t["name"]: t for t in traces}
    lam_trace = next(t for n, t in by_name.items() if "lambda" in n.lower())
    y = values(lam_trace["y"])
    assert len(y) <= 4002 < len(lam)  # downsampled ...
    assert np.nanmax(y) == pytest.approx(lam.max()) and np.nanmin(y) == pytest.approx(lam.min())  # ... peaks kept
    data = json.loads(next(s for a, s in p.scripts if a.get("id") == "bench-data"))
    assert data["kind"] == "review" and data["channels"]["engine.speed_rpm"]["unit"] == "rpm"
    assert len(data["transients"]) >= 5  # the throttle steps every 20 s
    assert p.tables >= 3 and "Transients" in html


def test_review_html_of_a_native_log_shows_its_metadata(tmp_path):
    f = tmp_path / "x.llg"
    f.write_bytes(llg_bytes([("Engine Speed", "RPM", [(0.0, 1000), (0.1, 1100), (0.2, 1200)]),
                             ("MAP", "Pressure", [(0.0, 40.0), (0.15, 60.0)])]))
    assert bench_main(["review", str(f), "--out", str(tmp_path / "r")]) == 0
    html = (tmp_path / "r" / "review.html").read_text(encoding="utf-8")
    assert "Link LLG" in html and "G4X Test" in html and "link" in html


def test_compare_html(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    write_log(a, 3000, 100)
    write_log(b, 3000, 200)
    assert bench_main(["compare", str(a), str(b), "--out", str(tmp_path / "c")]) == 0
    html = (tmp_path / "c" / "compare.html").read_text(encoding="utf-8")
    names = [t["name"] for t in plotly_traces(html)]
    assert any(n.startswith("A: ") for n in names) and any(n.startswith("B: ") for n in names)
    assert "Differences B - A" in html


def test_minmax_and_lttb_keep_the_extremes():
    rng = np.random.default_rng(1)
    t = np.arange(100_000) * 1e-3
    v = rng.normal(size=t.size)
    v[54321] = 25.0
    v[777] = -30.0
    tm, vm = minmax(t, v, 1000)
    assert len(tm) <= 1002 and vm.max() == 25.0 and vm.min() == -30.0 and np.all(np.diff(tm) > 0)
    tl, vl = lttb(t, v, 1000)
    assert len(tl) == 1000 and vl.max() == 25.0 and vl.min() == -30.0 and tl[0] == t[0] and tl[-1] == t[-1]


def test_review_html_in_a_browser(tmp_path):
    chromium = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
    pw = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    if chromium is None:
        pytest.skip("no Chromium at /usr/bin/chromium (apt-get install chromium)")
    log = tmp_path / "l.csv"
    write_log(log, 3000, 100)
    assert bench_main(["review", str(log), "--out", str(tmp_path / "r")]) == 0
    page_url = (tmp_path / "r" / "review.html").as_uri()
    errors: list[str] = []
    with pw.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=[
            "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync"])
        page = browser.new_page()
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.goto(page_url)
        page.wait_for_selector("#bench-plot .main-svg", timeout=120_000)
        n = page.evaluate("document.getElementById('bench-plot').data.length")
        y_max = page.evaluate("Math.max(...Array.from(document.getElementById('bench-plot').data"
                              ".find(t => t.name.toLowerCase().includes('lambda')).y).filter(v => v !== null))")
        page.screenshot(path=str(tmp_path / "review.png"))
        browser.close()
    assert n >= 4 and y_max == pytest.approx(1.45) and not errors
