"""bench sweep border: the switch counting and its classification on signals
with known answers, the scan + bisection on a synthetic classifier with a known border, and the
real bench: the border frequency rises when the wall-wetting tau falls (thesis app. E), files,
--resume, bad input."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

import bench.sweep
from bench.cli.__main__ import main as cli_main
from bench.config import ConfigError
from bench.sweep import Point
from bench.sweep import border as bd

# ------------------------------------------------------------------ the definition, synthetic


def _signal(f_load: float, periods: int, fn, dt: float = 1e-3):
    t = np.arange(0.0, periods / f_load + dt / 2, dt)
    return t, fn(t)


def test_classify_boundaries():
    k = 6
    assert bd.classify(2 * k + 2, k) == bd.LIMIT_CYCLE
    assert bd.classify(2 * k + 1, k) == bd.LOCKED
    assert bd.classify(2 * k, k) == bd.LOCKED
    assert bd.classify(2 * k - 1, k) == bd.LOCKED
    assert bd.classify(2 * k - 2, k) == bd.STUCK
    assert bd.classify(0, k) == bd.STUCK
    with pytest.raises(ValueError):
        bd.classify(3, 0)


def test_switch_times_known():
    t = np.arange(10) * 0.1
    lam = np.array([1.1, 1.1, 0.9, 0.9, 0.9, 1.05, 1.05, 0.99, 1.0, 1.2])  # 1.0 itself reads rich
    lean0, ts = bd.switch_times(t, lam, 1.0)
    assert lean0 is True
    np.testing.assert_allclose(ts, [0.2, 0.5, 0.7, 0.9])


def test_limit_cycle_counted():
    """A sensor switching on its own at 5 Hz under a 1 Hz load: 10 switches per period."""
    f, k = 1.0, 4
    t, lam = _signal(f, k + 1, lambda t: 1.0 + 0.02 * np.sin(2 * np.pi * 5.0 * t + 0.3))
    a = bd.analyse_switching(t, lam, 1.0, 1.0, 1.0 / f, k)
    assert a["counts"] == [10] * k
    assert a["switches"] == 10 * k
    assert a["state"] == bd.LIMIT_CYCLE
    assert a["lean_fraction"] == pytest.approx(0.5, abs=0.01)


def test_locked_counted():
    """A sensor that follows the load: one lean and one rich sector per period (2K switches)."""
    f, k = 0.25, 6
    t, lam = _signal(f, k + 2, lambda t: 1.0 + 0.05 * np.sin(2 * np.pi * f * t - 1.0))
    a = bd.analyse_switching(t, lam, 1.0, 2.0 / f, 1.0 / f, k)
    assert a["counts"] == [2] * k
    assert a["state"] == bd.LOCKED
    assert a["lean_fraction"] == pytest.approx(0.5, abs=0.01)
    # the lean sector of a period starts at the load phase 1/(2 pi) (sin(2 pi x - 1) = 0)
    lean0, ph = bd.parse_pattern(bd.pattern_string(t, lam, 1.0, 2.0 / f, 1.0 / f, 2))
    assert lean0 is False
    np.testing.assert_allclose(ph, [1 / (2 * np.pi), 0.5 + 1 / (2 * np.pi), 1 + 1 / (2 * np.pi),
                                    1.5 + 1 / (2 * np.pi)], atol=2e-3)


def test_locked_but_biased_is_still_locked():
    """Lean 80 % of each period (a load-driven excursion, not a limit cycle): still 2 a period."""
    f, k = 0.5, 5
    t, lam = _signal(f, k + 1, lambda t: 1.0 + 0.05 * (np.sin(2 * np.pi * f * t + 0.2) + 0.81))
    a = bd.analyse_switching(t, lam, 1.0, 2.0, 2.0, k)
    assert a["switches"] == 2 * k and a["state"] == bd.LOCKED
    assert 0.75 < a["lean_fraction"] < 0.85


def test_stuck_counted():
    f, k = 0.5, 4
    t, lam = _signal(f, k + 1, lambda t: np.full_like(t, 1.04))
    a = bd.analyse_switching(t, lam, 1.0, 2.0, 2.0, k)
    assert a["switches"] == 0 and a["state"] == bd.STUCK
    assert a["lean_fraction"] == pytest.approx(1.0)
    assert a["lean_at_start"] is True
    assert bd.pattern_string(t, lam, 1.0, 2.0, 2.0, 2) == "L"


def test_window_must_be_covered():
    t, lam = _signal(1.0, 2, lambda t: np.ones_like(t))
    with pytest.raises(ValueError, match="do not cover"):
        bd.analyse_switching(t, lam, 1.0, 1.0, 1.0, 3)


def test_parse_pattern_rejects_garbage():
    with pytest.raises(ValueError):
        bd.parse_pattern("X 0.1")


# ------------------------------------------------------------------ the search, synthetic


def _fake(border_of_tau, fail_at=None):
    """A runner whose points are a limit cycle below a known border (monotone in frequency)."""
    asked: list[list[Point]] = []

    def run(points):
        asked.append(list(points))
        rows = []
        for p in points:
            f, tau = p.values["frequency_Hz"], p.values["tau_s"]
            row = {"point": p.index, **p.values}
            if fail_at is not None and math.isclose(f, fail_at(tau)):
                row.update(outcome="failed", reason="RuntimeError: boom")
            else:
                row.update(state=bd.LIMIT_CYCLE if f < border_of_tau(tau) else bd.LOCKED, outcome="completed",
                           reason=None)
            rows.append(row)
        return rows

    return run, asked


def test_bisection_finds_a_known_border():
    true = {1.0: 0.1234, 0.5: 0.2871}
    run, asked = _fake(true.get)
    tol = 0.001
    results, rows = bd.find_borders(run, [1.0, 0.5], [0.05, 0.1, 0.2, 0.4], tol)
    assert [r.tau_s for r in results] == [1.0, 0.5]
    for r in results:
        assert r.lo_Hz < true[r.tau_s] <= r.hi_Hz
        assert r.hi_Hz - r.lo_Hz <= tol * (1 + 1e-9)
        assert abs(r.border_Hz - true[r.tau_s]) <= tol / 2 + 1e-12
        assert r.note == ""
        assert r.points == len([x for x in rows if x["set"] == r.set])
    # the scan is one batch with every set; then one point per unfinished set a round
    assert len(asked[0]) == 8 and {p.values["stage"] for p in asked[0]} == {"scan"}
    assert all(len(b) <= 2 and {p.values["stage"] for p in b} == {"bisect"} for b in asked[1:])
    # the same results ask the same points (what --resume relies on)
    run2, asked2 = _fake(true.get)
    bd.find_borders(run2, [1.0, 0.5], [0.4, 0.2, 0.1, 0.05], tol)
    assert [[(p.index, p.values["frequency_Hz"]) for p in b] for b in asked2] == \
        [[(p.index, p.values["frequency_Hz"]) for p in b] for b in asked]


def test_border_outside_the_scan_is_reported_not_invented():
    run, _ = _fake({1.0: 10.0, 0.5: 0.001}.get)
    results, _ = bd.find_borders(run, [1.0, 0.5], [0.05, 0.1, 0.2], 0.01)
    above, below = results
    assert above.border_Hz is None and above.lo_Hz == 0.2 and above.hi_Hz is None
    assert "border is above" in above.note
    assert below.border_Hz is None and below.lo_Hz is None and below.hi_Hz == 0.05
    assert "at or below" in below.note


def test_failed_point_stops_that_sets_bisection_only():
    run, _ = _fake({1.0: 0.13, 0.5: 0.13}.get, fail_at=lambda tau: 0.15 if tau == 1.0 else -1.0)
    results, rows = bd.find_borders(run, [1.0, 0.5], [0.1, 0.2], 0.001)
    a, b = results
    assert "bisection stopped" in a.note and "0.15 Hz failed" in a.note and a.failed
    assert (a.lo_Hz, a.hi_Hz) == (0.1, 0.2)
    assert b.hi_Hz - b.lo_Hz <= 0.001 * (1 + 1e-9) and not b.failed


@pytest.mark.parametrize("taus, freqs, tol, what", [
    ([-1.0], [0.1, 0.2], 0.01, "> 0 and <= 60 s"),
    ([0.0], [0.1, 0.2], 0.01, "> 0 and <= 60 s"),
    ([], [0.1, 0.2], 0.01, "at least one"),
    ([1.0, 1.0], [0.1, 0.2], 0.01, "twice"),
    ([1.0], [], 0.01, "at least two load frequencies"),
    ([1.0], [0.1], 0.01, "at least two load frequencies"),
    ([1.0], [0.1, -0.2], 0.01, "> 0 Hz"),
    ([1.0], [0.1, 0.2], 0.0, "the bisection tolerance is at least 0.0001 Hz"),
    ([1.0], [0.1, 0.2], -0.01, "the bisection tolerance is at least 0.0001 Hz"),
    ([1.0], [0.1, 0.2], math.nan, "the bisection tolerance is at least 0.0001 Hz"),
])
def test_bad_request(taus, freqs, tol, what):
    with pytest.raises(ConfigError, match=what):
        bd.check_request(taus, freqs, tol)


def test_task_rejects_keys_it_sets_itself():
    with pytest.raises(ConfigError, match="use --tau-s"):
        bd.BorderTask(overrides=("engine.wall_wetting.tau_s=0.3",))
    with pytest.raises(ConfigError, match="use --freq-Hz"):
        bd.BorderTask(overrides=("experiment.frequency_Hz=0.3",))
    with pytest.raises(ConfigError, match=r"load periods counted per point are 2 \.\. 100"):
        bd.BorderTask(periods=1)


def test_task_rejects_a_non_sine_experiment_and_no_controller():
    with pytest.raises(ConfigError, match="sine load"):
        bd.BorderTask(experiment="step_up").check(1.0, 0.1)
    with pytest.raises(ConfigError, match="no limit cycle"):
        bd.BorderTask(overrides=("engine.ecu.lambda_control.enabled=false",)).check(1.0, 0.1)


# ------------------------------------------------------------------ the real bench, the CLI

COARSE = ["--freq-Hz", "0.1", "0.15", "0.2", "0.3", "--tol-Hz", "0.05", "--periods", "3", "--settle-s", "5"]


def _read(path):
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def test_border_rises_when_tau_falls(tmp_path, capsys):
    out = tmp_path / "b"
    rc = cli_main(["sweep", "border", "--tau-s", "1.0", "0.5", *COARSE, "--jobs", "1", "--quiet", "--out", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "border_Hz" in printed and "ratio" in printed and "thesis_Hz" in printed
    table = {float(r["tau_s"]): r for r in _read(out / "border.csv")}
    b1, b05 = float(table[1.0]["border_Hz"]), float(table[0.5]["border_Hz"])
    assert b05 > b1  # thesis app. E: less wall wetting, a higher border frequency
    for tau, r in table.items():
        lo, hi = float(r["bracket_lo_Hz"]), float(r["bracket_hi_Hz"])
        assert hi - lo <= 0.05 + 1e-9 and lo < float(r["border_Hz"]) < hi
        assert float(r["thesis_Hz"]) == bd.THESIS_BORDER_HZ[tau]
        assert float(r["ratio"]) == pytest.approx(float(r["border_Hz"]) / bd.THESIS_BORDER_HZ[tau])
    pts = _read(out / "points.csv")
    assert all(p["outcome"] == "completed" for p in pts)
    state = {(float(p["tau_s"]), float(p["frequency_Hz"])): p["state"] for p in pts}
    # the same load frequency: the limit cycle survives with the smaller film, not with the larger
    assert state[(0.5, 0.2)] == bd.LIMIT_CYCLE and state[(1.0, 0.2)] != bd.LIMIT_CYCLE
    assert state[(1.0, 0.1)] == bd.LIMIT_CYCLE and state[(0.5, 0.3)] != bd.LIMIT_CYCLE
    assert (out / "border.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["request"]["tau_s"] == [1.0, 0.5] and len(meta["results"]) == 2 and "definition" in meta

    # --resume: every (tau, f) already evaluated is kept, none runs again; the same table
    n_rows = len((out / "rows.jsonl").read_text().splitlines())
    assert n_rows == len(pts)
    rc = cli_main(["sweep", "border", "--tau-s", "1.0", "0.5", *COARSE, "--jobs", "1", "--quiet", "--out", str(out),
                   "--resume"])
    assert rc == 0
    assert len((out / "rows.jsonl").read_text().splitlines()) == n_rows
    assert _read(out / "border.csv") == list(table.values())

    # a partly finished sweep: drop the last rows, resume runs exactly those again
    lines = (out / "rows.jsonl").read_text().splitlines()
    (out / "rows.jsonl").write_text("\n".join(lines[:-2]) + "\n")
    rc = cli_main(["sweep", "border", "--tau-s", "1.0", "0.5", *COARSE, "--jobs", "1", "--quiet", "--out", str(out),
                   "--resume"])
    assert rc == 0
    assert len((out / "rows.jsonl").read_text().splitlines()) == n_rows
    assert _read(out / "border.csv") == list(table.values())

    # --resume into a folder of another sweep is refused
    rc = cli_main(["sweep", "border", "--tau-s", "0.7", *COARSE, "--jobs", "1", "--quiet", "--out", str(out),
                   "--resume"])
    assert rc == 2
    assert "different border sweep" in capsys.readouterr().err


@pytest.mark.skipif(not hasattr(bench.sweep, "workers"), reason="this build runs sweeps with --jobs 1 only")
def test_two_jobs_give_the_same_rows(tmp_path):
    args = ["sweep", "border", "--tau-s", "0.5", "--freq-Hz", "0.15", "0.3", "--tol-Hz", "0.1", "--periods", "2",
            "--settle-s", "2", "--quiet"]
    assert cli_main([*args, "--jobs", "1", "--out", str(tmp_path / "one")]) == 0
    assert cli_main([*args, "--jobs", "2", "--out", str(tmp_path / "two")]) == 0
    assert _read(tmp_path / "one" / "points.csv") == _read(tmp_path / "two" / "points.csv")


@pytest.mark.parametrize("argv, what", [
    (["--tau-s", "-1"], "> 0 and <= 60 s"),
    (["--tol-Hz", "0"], "the bisection tolerance is at least 0.0001 Hz"),
    (["--freq-Hz", "0.1"], "at least two load frequencies"),
    (["--freq-Hz", "0.2:0.1:3"], "HI > LO"),
    (["--freq-Hz", "fast"], "not a frequency"),
    (["--set", "engine.wall_wetting.tau_s=0.3"], "use --tau-s"),
    (["--params", "no_such_file"], "shipped parameter files"),
])
def test_cli_bad_input_exits_2(tmp_path, capsys, argv, what):
    rc = cli_main(["sweep", "border", *argv, "--jobs", "1", "--quiet", "--out", str(tmp_path / "x")])
    assert rc == 2
    assert what in capsys.readouterr().err


def test_parse_freqs_range():
    from bench.cli.sweep_border import parse_freqs

    assert parse_freqs(["0.1:0.3:3", "0.5"]) == pytest.approx([0.1, 0.2, 0.3, 0.5])
    assert parse_freqs(None) == list(bd.DEFAULT_FREQS_HZ)


def test_shipped_thesis_controller_file():
    """The thesis's controller as far as its text gives it: a pure ramp (no jump), switch at 1."""
    path = bd.resolve_params_file("thesis_controller")
    assert path == bd.PARAMS_DIR / "thesis_controller.toml"
    task = bd.BorderTask(params_files=(str(path),), dt_s=0.01)
    task.check(1.0, 0.3)
    p = task.params(1.0, 0.1)
    assert p.engine.ecu.lambda_control.jump == 0.0
    assert p.engine.lambda_path.sensor_switch_lambda == 1.0
    assert p.engine.wall_wetting.tau_s == 1.0 and p.experiment.frequency_Hz == 0.1


def test_ctrl_c_keeps_finished_points_and_resume_finishes(tmp_path, capsys, monkeypatch):
    """An interrupt during the bisection: exit 130, the scan's rows kept; --resume runs only the
    rest and gives the uninterrupted sweep's table."""
    import bench.cli.sweep_border as sb

    args = ["sweep", "border", "--tau-s", "0.5", "--freq-Hz", "0.15", "0.3", "--tol-Hz", "0.05", "--periods", "2",
            "--settle-s", "2", "--jobs", "1", "--quiet"]
    assert cli_main([*args, "--out", str(tmp_path / "whole")]) == 0
    real = sb.open_workers

    class Interrupting:
        def __init__(self, inner):
            self.inner, self.calls = inner, 0

        def run(self, points, **kw):
            self.calls += 1
            if self.calls == 2:  # the first bisection round: Ctrl-C before its point finishes
                raise KeyboardInterrupt
            return self.inner.run(points, **kw)

        def __enter__(self):
            self.inner.__enter__()
            return self

        def __exit__(self, *exc):
            return self.inner.__exit__(*exc)

    monkeypatch.setattr(sb, "open_workers", lambda *a: Interrupting(real(*a)))
    out = tmp_path / "cut"
    assert cli_main([*args, "--out", str(out)]) == 130
    assert "--resume" in capsys.readouterr().err
    assert len((out / "rows.jsonl").read_text().splitlines()) == 2  # the scan
    assert not (out / "border.csv").exists()
    monkeypatch.setattr(sb, "open_workers", real)
    assert cli_main([*args, "--out", str(out), "--resume"]) == 0
    assert _read(out / "border.csv") == _read(tmp_path / "whole" / "border.csv")
    assert _read(out / "points.csv") == _read(tmp_path / "whole" / "points.csv")
