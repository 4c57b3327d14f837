"""The results page (docs/results.md) tells the truth about the code as it is: its table is what
scripts/results_page.py renders from the statements and the committed measurement, and the cheap
statements, measured again here by running their commands, give the committed values within each
statement's stated tolerance (and so the same verdicts against the thesis)."""

from __future__ import annotations

import importlib.util
import json
import math
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("results_page", ROOT / "scripts" / "results_page.py")
results_page = importlib.util.module_from_spec(_spec)
sys.modules["results_page"] = results_page
_spec.loader.exec_module(results_page)

DATA = results_page.load_statements()
MEASURED = json.loads(results_page.MEASURED.read_text())
CHEAP = [s for s in DATA["statement"] if s.get("cheap")]


def test_the_page_is_what_the_data_gives():
    assert results_page.page_table() == results_page.render(DATA, MEASURED), (
        "docs/results.md's table is not what scripts/results/ gives: run python scripts/results_page.py")


def test_every_statement_is_complete_and_measured():
    for s in DATA["statement"]:
        assert s["source"] and s["quantity"] and s["value"], s["id"]
        assert "thesis" in s or "direction" in s, f"{s['id']}: neither a thesis value nor a direction"
        if "direction" in s:
            op, ref = s["direction"].split()
            assert op in "<>" and math.isfinite(float(ref)), s["id"]
        assert 0 < s["tolerance"] < 1, s["id"]
        assert math.isfinite(MEASURED["values"][s["id"]]), f"{s['id']} has no measured value"


def test_verdicts_follow_the_numbers():
    s = {"thesis": 2.0, "direction": "> 1"}
    assert results_page.verdicts(s, 2.1) == {"ratio": 1.05, "direction_right": True, "within_1_5": True,
                                             "within_10pct": True}
    v = results_page.verdicts(s, 0.5)
    assert v["direction_right"] is False and v["within_1_5"] is False and v["within_10pct"] is False
    assert results_page.verdicts({"thesis": 1.0}, 1.45)["within_1_5"] is True
    assert results_page.verdicts({"direction": "< 1.2"}, 1.3)["direction_right"] is False


def test_t63_of_a_first_order_step():
    import numpy as np

    t = np.arange(0.0, 3.0, 0.001)
    y = np.where(t < 1.0, 20.0, 20.0 + 60.0 * (1.0 - np.exp(-(t - 1.0) / 0.1)))
    assert results_page.t63(t, y, 1.0) == pytest.approx(0.1, abs=0.002)


@pytest.fixture(scope="module")
def remeasured(tmp_path_factory):
    return results_page.measure(DATA, [s["id"] for s in CHEAP], tmp_path_factory.mktemp("results"))


@pytest.mark.parametrize("statement", CHEAP, ids=[s["id"] for s in CHEAP])
def test_cheap_statement_measures_as_the_page_says(statement, remeasured):
    old, new = MEASURED["values"][statement["id"]], remeasured[statement["id"]]
    assert new == pytest.approx(old, rel=statement["tolerance"]), (
        f"{statement['id']}: measured {new:.6g}, the page says {old:.6g} (tolerance {statement['tolerance']:.0%}): "
        "run python scripts/results_page.py --measure")
    assert results_page.verdicts(statement, new)["direction_right"] == \
        results_page.verdicts(statement, old)["direction_right"]
