"""Equivalence with the golden run folders: the architecture may change, results may not.

``scripts/golden.py check tests/golden step_up tes_rising_short`` reruns two short experiments
and compares measurement.csv and bag.json with the files kept in tests/golden (written with
``scripts/golden.py write --compact tests/golden step_up tes_rising_short`` before the bench was
rebuilt). A change that is meant to change results rewrites them in the same commit, and says why.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _golden():
    spec = importlib.util.spec_from_file_location("golden", ROOT / "scripts" / "golden.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_golden_runs_are_reproduced(capsys):
    rc = _golden().main(["check", str(ROOT / "tests" / "golden"), "step_up", "tes_rising_short"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "different" not in out


def test_the_comparison_can_fail(tmp_path):
    g = _golden()
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    a.write_text("time_s,x\n0.0,1.0\n")
    b.write_text("time_s,x\n0.0,1.0000001\n")
    assert g.compare_csv(a, b, 1e-12)
    assert not g.compare_csv(a, b, 1e-6)
    assert g.compare_json({"x": [1.0, 2.0]}, {"x": [1.0, 2.1]}, 1e-12)
