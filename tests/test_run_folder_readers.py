"""Readers of a run folder ask run_status: a run left "running" by a process that is
gone is reported killed by review and the TES report; run.json is strict JSON."""

from __future__ import annotations

import json

import pytest

from bench.cli.__main__ import main
from bench.config import ConfigError


def _killed(run):
    doc = json.loads((run / "run.json").read_text())
    doc["outcome"] = "running"
    doc["process"]["pid"] = 2**22 + 12345  # no such process (above the default pid_max)
    (run / "run.json").write_text(json.dumps(doc))
    (run / "bag.json").unlink(missing_ok=True)


def test_review_and_tes_report_say_a_killed_run_is_killed(tmp_path, capsys):
    run = tmp_path / "r"
    assert main(["run", "tes_rising", "--duration", "2", "--out", str(run), "--quiet"]) == 0
    _killed(run)
    from bench.review.logs import load_log

    log = load_log(run)
    assert log.notes and log.notes[0].startswith("the run did not complete: killed (the process (pid")
    assert main(["review", str(run), "--out", str(tmp_path / "rev")]) == 0
    assert "the run did not complete: killed" in capsys.readouterr().out
    from bench.review.tes_report import report

    with pytest.raises(ConfigError, match="did not complete \\(killed.*no bag.json"):
        report(run)


def test_run_json_is_strict_json_with_non_finite_numbers_as_text(tmp_path):
    run = tmp_path / "r"
    assert main(["run", "stationary", "--duration", "0.5", "--out", str(run), "--quiet"]) == 0
    text = (run / "run.json").read_text()
    doc = json.loads(text, parse_constant=lambda c: pytest.fail(f"run.json holds the non-JSON constant {c}"))
    assert doc["configuration"]["faults"]["misfire"]["duration_s"] == "inf"  # (unlimited: to the end)
    assert doc["configuration"]["run"]["duration_s"] == pytest.approx(0.5)


def test_review_reads_a_run_whose_last_row_was_cut_off_up_to_it(tmp_path, capsys):
    """SPEC 8: a measurement.csv cut off mid-row (the run killed while writing) is read up to its
    last complete row and the summary says the last was cut, also where every cell is there but
    the last number is cut short (a bench row ends its line); a foreign CSV's complete last line
    without a line end is kept."""
    from bench.review.logs import load_log

    run = tmp_path / "run"
    assert main(["run", "step_up", "--duration", "1", "--out", str(run), "--quiet", "--rerun", "off"]) == 0
    whole = (run / "measurement.csv").read_text()
    n = whole.count("\n") - 1
    for cut in (whole[:-9], whole[:-2]):
        (run / "measurement.csv").write_text(cut)
        log = load_log(run)
        assert len(log) == n - 1 and log.notes[0].startswith("its last row was cut off while it was written")
    capsys.readouterr()
    assert main(["review", str(run), "--out", str(tmp_path / "rv")]) == 0
    assert "note: its last row was cut off while it was written" in capsys.readouterr().out
    foreign = tmp_path / "f.csv"
    foreign.write_text(whole.rstrip("\n"))  # no run folder: a complete last line stays
    assert len(load_log(foreign)) == n
