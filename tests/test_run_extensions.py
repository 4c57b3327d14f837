"""A run is a composition of extensions (bench.run_extension): an extension of the caller's own
takes part in a real run the way the shipped ones (CAN, XCP, the DAQ files, the reports) do."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

from bench.config import ConfigError
from bench.loop import Task
from bench.params import load_params
from bench.run_config import RunConfig
from bench.run_extension import Opened, Report, RunExtension
from bench.runner import run_experiment
from bench.sinks import SampleCollector

ROOT = Path(__file__).resolve().parents[1]


class Probe(RunExtension):
    """Records what the run asked of it in ``events`` (shared by the probes of one run)."""

    def __init__(self, name: str, events: list, *, fail_check: bool = False, fail_open: bool = False,
                 fail_run: str | None = None) -> None:
        self.name, self.events = name, events
        self.fail_check, self.fail_open, self.fail_run = fail_check, fail_open, fail_run
        self.samples = SampleCollector(("engine.speed_rpm",))
        self.ticks: list[float] = []

    def check(self, run) -> None:
        self.events.append(("check", self.name))
        if self.fail_check:
            raise ConfigError(f"--{self.name}: not allowed here")

    def open(self, run) -> Opened:
        self.events.append(("open", self.name, run.run_dir is not None and (run.run_dir / "run.json").is_file()))
        if self.fail_open:
            raise RuntimeError(f"{self.name} cannot open")
        return Opened(tasks=[Task(self.name, 0.1, lambda t, s: self.ticks.append(t))], sinks=[self.samples])

    def close(self, run, outcome: str) -> Report:
        self.events.append(("close", self.name, outcome))
        return Report(run_json={f"{self.name}_report": {"ticks": len(self.ticks)}}, lines=[f"  {self.name}: ok"],
                      failed=self.fail_run)


def _params():
    return load_params("step_up")


def test_extensions_check_open_and_close_in_order_and_report_into_run_json(tmp_path):
    events: list = []
    a, b = Probe("probe_a", events), Probe("probe_b", events)
    res = run_experiment(_params(), RunConfig(out=tmp_path / "run", duration_s=0.5), extensions=(a, b))
    assert res.outcome == "completed" and res.exit_code == 0
    # checked before the run folder exists, opened once run.json does, closed last-opened first
    assert events == [("check", "probe_a"), ("check", "probe_b"), ("open", "probe_a", True),
                      ("open", "probe_b", True), ("close", "probe_b", "completed"), ("close", "probe_a", "completed")]
    # its loop task ran at its period over the 0.5 s (t = 0.1 ... 0.5), its sink got the logged samples
    assert a.ticks == pytest.approx([0.1, 0.2, 0.3, 0.4, 0.5], abs=1e-9)
    t, cols = a.samples.arrays()
    assert len(t) == round(0.5 * res.bench.p.daq.rate_Hz) + 1 and t[0] == 0.0
    # step_up holds the speed (brake in speed mode) at the experiment's operating point
    assert cols["engine.speed_rpm"] == pytest.approx(_params().experiment.speed_rpm, rel=1e-3)
    doc = json.loads((tmp_path / "run" / "run.json").read_text())
    assert doc["probe_a_report"] == {"ticks": 5} and doc["probe_b_report"] == {"ticks": 5}
    assert doc["outcome"] == "completed" and "faults" in doc  # the registry's extensions still report
    assert res.lines == ["  probe_a: ok", "  probe_b: ok"]
    assert set(res.reports) >= {"probe_a", "probe_b", "daq", "faults"}


def test_a_failing_check_writes_nothing_and_closes_what_was_checked(tmp_path):
    events: list = []
    exts = (Probe("probe_a", events), Probe("probe_b", events, fail_check=True), Probe("probe_c", events))
    with pytest.raises(ConfigError, match="--probe_b: not allowed here"):
        run_experiment(_params(), RunConfig(out=tmp_path / "run", duration_s=0.5), extensions=exts)
    assert not (tmp_path / "run").exists() and list(tmp_path.iterdir()) == []
    assert events == [("check", "probe_a"), ("check", "probe_b"), ("close", "probe_b", "failed"),
                      ("close", "probe_a", "failed")]  # probe_c was never asked


def test_an_exception_in_open_closes_those_already_opened_and_run_json_says_failed(tmp_path):
    events: list = []
    exts = (Probe("probe_a", events), Probe("probe_b", events, fail_open=True))
    with pytest.raises(RuntimeError, match="probe_b cannot open"):
        run_experiment(_params(), RunConfig(out=tmp_path / "run", duration_s=0.5), extensions=exts)
    assert ("close", "probe_a", "failed") in events and events.index(("close", "probe_a", "failed")) > \
        events.index(("open", "probe_b", True))
    doc = json.loads((tmp_path / "run" / "run.json").read_text())
    assert doc["outcome"] == "failed" and "before the loop started: RuntimeError: probe_b cannot open" in doc["reason"]


def test_a_report_can_fail_the_run_and_later_closes_see_it(tmp_path):
    events: list = []
    exts = (Probe("probe_a", events), Probe("probe_b", events, fail_run="probe_b: the analysis failed"))
    res = run_experiment(_params(), RunConfig(out=tmp_path / "run", duration_s=0.5), extensions=exts)
    assert res.outcome == "failed" and res.exit_code == 1 and res.reason == "probe_b: the analysis failed"
    assert events[-2:] == [("close", "probe_b", "completed"), ("close", "probe_a", "failed")]
    assert json.loads((tmp_path / "run" / "run.json").read_text())["outcome"] == "failed"


def test_a_run_without_can_xcp_or_rerun_imports_none_of_them(tmp_path):
    code = ("import sys; from bench.params import load_params; from bench.run_config import RunConfig; "
            "from bench.runner import run_experiment; "
            "r = run_experiment(load_params('step_up'), RunConfig(write_files=False, duration_s=0.2)); "
            "print(r.outcome, sorted(m for m in sys.modules if m.split('.')[:2] in "
            "(['bench', 'can'], ['bench', 'xcp'], ['bench', 'sweep'], ['bench', 'rerun_sink']) or m == 'rerun'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split(maxsplit=1) == ["completed", "[]\n"]


def _bench_imports(path: Path) -> set[str]:
    """The bench modules a file imports (anywhere in it)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
    return {n for n in names if n == "bench" or n.startswith("bench.")}


def test_the_runner_xcp_and_sweeps_import_each_other_in_one_direction():
    core = [ROOT / "bench" / f for f in ("runner.py", "run_config.py", "run_extension.py", "extensions.py")]
    for path in core:
        bad = {m for m in _bench_imports(path) if m.startswith(("bench.xcp", "bench.sweep", "bench.can"))}
        assert not bad, f"{path.name} imports {bad}"
    for pkg in ("xcp", "can"):
        for path in (ROOT / "bench" / pkg).glob("*.py"):
            bad = {m for m in _bench_imports(path) if m.startswith(("bench.runner", "bench.sweep"))}
            assert not bad, f"bench/{pkg}/{path.name} imports {bad}"
