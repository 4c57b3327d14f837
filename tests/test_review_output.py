"""Output wording of review, compare, validate and the TES report: numbers rounded to
the digits that carry information, plot labels from the signal catalogue (description and
unit, not raw names), legends that do not cover data."""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib
import matplotlib.figure
import numpy as np
import pytest

from bench.cli.__main__ import main as bench_main
from bench.review import signal_label
from bench.review.summary import num
from bench.signals import BY_NAME

matplotlib.use("Agg")


def write_log(path: Path, n: int = 400) -> Path:
    """A bench CSV whose statistics have long decimals (2049.874372 rpm and the like)."""
    t = np.arange(n) / 20.0
    ph = 2 * np.pi * t / 5.0
    cols = {
        "engine.speed_rpm": 2000.0 + 99.7491 * np.sin(ph + 0.3) + 0.0123 * t,
        "engine.map_kPa": 55.0 + 25.0 * np.sin(ph) + 0.001234 * t,
        "throttle.angle_deg": 20.0 + 8.0 * np.sin(ph),
        "dyno.engine_torque_calc_Nm": 100.0 + 60.0 * np.sin(ph - 0.2),
        "lambda_meter.lambda": 1.0 + 0.0612345 * np.sin(3 * ph + 0.1),
        "engine.lambda": 1.0 + 0.0523456 * np.sin(3 * ph),
    }
    lines = ["time_s," + ",".join(cols)]
    lines += [",".join(f"{x:.17g}" for x in (t[i], *(v[i] for v in cols.values()))) for i in range(n)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_num_keeps_the_digits_that_carry_information():
    assert num(2049.874372, "rpm") == "2050"
    assert num(50.12345, "kPa") == "50.12"
    assert num(668.0, "rpm") == "668"
    assert num(-0.1, "%") == "-0.1"
    assert num(0.983519, "-") == "0.984"
    assert num(1e12, "rpm") == "1.000e+12"
    assert num(None) == "n/a" and num(float("nan")) == "n/a" and num(0.0) == "0"


def test_review_and_compare_print_no_six_digit_numbers(tmp_path, capsys):
    log = write_log(tmp_path / "long.csv")
    assert bench_main(["review", str(log), "--out", str(tmp_path / "r")]) == 0
    out = capsys.readouterr().out
    body = out.split("\nwrote ")[0].split("\n", 1)[1]  # the first line names the file (its path has digits)
    assert "mean 2000" in body and "lambda" in body
    assert not re.findall(r"\d\.\d{4,}", body), body  # no 4+ decimals anywhere
    assert not re.findall(r"\d{5,}\.\d", body), body
    assert bench_main(["compare", str(log), str(log), "--out", str(tmp_path / "c")]) == 0
    out = capsys.readouterr().out
    assert not re.findall(r"\d\.\d{4,}", out.split("\nwrote ")[0]), out


# ------------------------------------------------------------------ the PNGs


@pytest.fixture
def figures(monkeypatch):
    """Every figure saved during the test, with the texts of its labels and legends and
    whether a legend covers an axes' plotting area."""
    seen: list[dict] = []
    original = matplotlib.figure.Figure.savefig

    def spy(self, fname, *args, **kwargs):
        self.canvas.draw()
        renderer = self.canvas.get_renderer()
        texts, covers = [], []
        for ax in self.axes:
            texts += [ax.get_xlabel(), ax.get_ylabel(), ax.get_title()]
            leg = ax.get_legend()
            if leg is None:
                continue
            texts += [t.get_text() for t in leg.get_texts()]
            box = leg.get_window_extent(renderer)
            covers += [ax.get_ylabel() or ax.get_title() for other in self.axes
                       if other.get_visible() and other.bbox.overlaps(box)]
        seen.append({"name": Path(str(fname)).name, "texts": [t for t in texts if t], "covers": covers})
        return original(self, fname, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    return seen


def raw_names(texts: list[str]) -> list[str]:
    return [t for t in texts for name in re.findall(r"[a-z_]+\.[a-z0-9_]+", t) if name in BY_NAME]


def check(figs: list[dict], names: set[str]) -> None:
    assert {f["name"] for f in figs} >= names, [f["name"] for f in figs]
    for f in figs:
        assert not raw_names(f["texts"]), (f["name"], raw_names(f["texts"]))
        assert not f["covers"], (f["name"], "legend over the data of", f["covers"])


def test_review_and_compare_plots_use_descriptions_and_keep_legends_off_the_data(tmp_path, figures):
    log = write_log(tmp_path / "long.csv")
    assert bench_main(["review", str(log), "--out", str(tmp_path / "r")]) == 0
    assert bench_main(["compare", str(log), str(log), "--out", str(tmp_path / "c")]) == 0
    check(figures, {"overview.png", "speed_torque_loop.png", "compare.png"})
    texts = [t for f in figures for t in f["texts"]]
    assert signal_label("engine.speed_rpm") == "crank speed [rpm]" and "crank speed [rpm]" in texts
    assert "broadband lambda meter" in texts and "A: broadband lambda meter" in texts


def test_tes_report_plots_use_descriptions_and_keep_legends_off_the_data(tmp_path, figures):
    from test_tes_report import make_run

    from bench.review.tes_report import report

    make_run(tmp_path / "run", cycles=4.0)
    figures.clear()
    report(tmp_path / "run")
    check(figures, {"tes_loop.png", "tes_valve.png", "tes_provenance.png"})
    texts = [t for f in figures for t in f["texts"]]
    assert "valve position (0 closed .. 1 open)" in texts and not any("made_s" in t for t in texts)


def test_validate_overlay_keeps_its_legend_off_the_data(tmp_path, figures):
    log = write_log(tmp_path / "long.csv", n=600)
    assert bench_main(["validate", str(log), "--out", str(tmp_path / "v")]) == 0
    check(figures, {"lambda_overlay.png"})
    assert "logged: broadband lambda meter" in [t for f in figures for t in f["texts"]]
