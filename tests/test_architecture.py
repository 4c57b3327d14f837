"""The bench is data: the wiring is checked by signal name, the step order follows from
it, the compiled loop is generated from it and cached by the hash of its sources, and a new part is
a folder, a registration line and its signals (docs/ARCHITECTURE.md, run here as written)."""

from __future__ import annotations

import importlib.util
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench import _jit, codegen
from bench.cli.__main__ import main as bench_main
from bench.component import Component, Input, record
from bench.assembly import Bench, build_parts
from bench.config import ConfigError
from bench.engine.shared.protocol import Engine
from bench.params import load_params
from bench.parts import PARTS, Part
from bench.wiring import WiringError, compile_wiring

ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------ small parts to wire
def _part(name, inputs=(), outputs=()):
    """A component instance with the given inputs (signal, feedthrough) and output signals."""
    out = np.dtype([(f"o{i}", "f8") for i in range(len(outputs))]) if outputs else None
    cls = type(f"P_{name}", (Component,), {
        "Outputs": out, "signals": {f"o{i}": s for i, s in enumerate(outputs)},
        "inputs": tuple(Input(f"i{k}", sig, ff) for k, (sig, ff) in enumerate(inputs)),
        "data": ("y",) if outputs else (), "step_function": staticmethod(lambda *a: 0)})
    p = cls()
    p.name = name
    if out is not None:
        p.y = record(out)
    return p


def test_an_input_nobody_produces_is_an_error_naming_part_input_and_signal():
    parts = [_part("a", outputs=("engine.speed_rpm",)), _part("b", inputs=(("engine.map_kPa", True),))]
    with pytest.raises(WiringError, match=r"input 'i0' of part 'b' reads signal 'engine.map_kPa'.*no part"):
        compile_wiring(parts)


def test_a_signal_with_two_sources_is_an_error_naming_both_parts():
    parts = [_part("a", outputs=("engine.speed_rpm",)), _part("b", outputs=("engine.speed_rpm",))]
    with pytest.raises(WiringError, match=r"'engine.speed_rpm' has two sources: parts 'a' and 'b'"):
        compile_wiring(parts)


def test_a_signal_outside_the_catalogue_is_an_error_with_the_nearest_names():
    with pytest.raises(WiringError, match=r"'engine.speed_rmp'.*not in the signal catalogue.*engine.speed_rpm"):
        compile_wiring([_part("a", outputs=("engine.speed_rmp",))])


def test_an_algebraic_loop_is_an_error_naming_the_parts():
    parts = [_part("a", inputs=(("throttle.angle_deg", True),), outputs=("engine.speed_rpm",)),
             _part("b", inputs=(("engine.speed_rpm", True),), outputs=("throttle.angle_deg",))]
    with pytest.raises(WiringError, match=r"algebraic loop among parts a, b"):
        compile_wiring(parts)


def test_the_value_of_the_step_before_breaks_the_loop_and_orders_the_reader_first():
    parts = [_part("a", inputs=(("throttle.angle_deg", True),), outputs=("engine.speed_rpm",)),
             _part("b", inputs=(("engine.speed_rpm", False),), outputs=("throttle.angle_deg",))]
    assert [p.name for p in compile_wiring(parts).order] == ["b", "a"]


def test_an_output_nobody_reads_is_fine():
    assert compile_wiring([_part("a", outputs=("engine.speed_rpm", "engine.map_kPa"))]).order[0].name == "a"


def test_the_shipped_bench_steps_in_the_order_its_wiring_implies():
    w = build_and_wire("tes_rising")
    order = [p.name for p in w.order]
    assert order == ["faults", "signal_generator", "throttle_command", "servo", "brake", "engine", "lambda_meter",
                     "torque_calc", "exhaust_temperature", "transport", "trigger", "valve", "bag", "analyzer",
                     "summary"]
    # the brake reads the speed and the eq. 6.1 torque (its feed-forward) at the start of the step,
    # the throttle command the eq. 6.1 torque before
    before = {(c.part, c.input.signal) for c in w.connections if not c.input.feedthrough}
    assert before == {("brake", "engine.speed_rpm"), ("brake", "dyno.engine_torque_calc_Nm"),
                      ("throttle_command", "dyno.engine_torque_calc_Nm")}
    assert [p.name for p in build_and_wire("step_up").order] == [
        "faults", "signal_generator", "throttle_command", "servo", "brake", "engine", "lambda_meter", "torque_calc",
        "exhaust_temperature", "analyzer", "summary"]
    # the catalyst (SPEC 20) after the exhaust temperatures; the ECU's trim after it, read by the
    # engine from the step before
    w = compile_wiring(build_parts(load_params("step_up", ["catalyst.enabled=true", "catalyst.ecu_trim.enabled=true"])))
    assert [p.name for p in w.order][7:] == ["torque_calc", "exhaust_temperature", "catalyst", "post_cat_trim",
                                             "analyzer", "summary"]
    assert ("engine", "ecu.post_cat_trim") in {(c.part, c.input.signal) for c in w.connections
                                               if not c.input.feedthrough}


def build_and_wire(experiment: str):
    return compile_wiring(build_parts(load_params(experiment)))


def test_bench_wiring_prints_every_part_input_and_output(capsys):
    assert bench_main(["wiring", "tes_rising"]) == 0
    out = capsys.readouterr().out
    assert "step order: faults -> signal_generator -> throttle_command -> servo -> brake -> engine" in out
    assert re.search(r"in\s+speed_rpm\s+<- engine.speed_rpm\s+\(engine\)\s+\[value of the step before\]", out)
    assert re.search(r"out\s+engine.port_gas\s+\(record port\) -> exhaust_temperature, transport, analyzer", out)
    assert "events: fired, full" in out


# ------------------------------------------------------------------ the generated loop
def test_the_generated_loop_calls_every_part_by_name_and_reads_inputs_by_field():
    w = build_and_wire("tes_rising")
    src = codegen.loop_source(w)
    for p in w.order:
        assert f"{p.name}__step(t_s, dt_s" in src
    assert "servo__step(t_s, dt_s, servo_state, servo_constants, servo_drive, servo_spring, servo_y, " \
           "throttle_command_y.command_deg)" in src
    assert "engine_y.speed_rpm" in src and "transport_at_valve" in src
    # no positional slots: the only subscripts take a record out of its array, a step's noise draw,
    # and the recorder's copy of the whole bus (every column alike, the logger's rows)
    subscripts = set(re.findall(r"\w+\[[^\]]*\]", src))
    recording = {"rec_i[1]", "rec_i[0]", "rec[r, c]", "bus[c]", "rec_t[r]", "shape[0]"}
    assert all(s.endswith("_a[0]") or s.endswith("_noise[j]") or s in recording for s in subscripts), subscripts


def test_the_cache_key_covers_every_module_with_compiled_code():
    compiled = {p for p in _jit.COMPILED_SOURCES}
    for path in (ROOT / "bench").rglob("*.py"):
        text = path.read_text()
        uses = "njit" in text or "bench._jit" in text or "from bench import _jit" in text
        rel = path.relative_to(ROOT / "bench")
        if rel.parts[0] in _jit.NOT_COMPILED:
            assert "njit" not in text, f"{rel} is left out of the cache key but compiles code"
        elif uses:
            assert path.resolve() in compiled, f"{rel} compiles code but is not in the cache key"


@pytest.mark.slow
def test_a_second_process_loads_everything_from_the_cache_and_the_cache_does_not_grow(tmp_path):
    """Three ``bench run step_up`` processes against a cache of their own: the first fills it, the
    next two add no file (numba's cache hits the generated loop in every process). Their cache
    starts as a copy of this session's (step_up's loop compiled here first), so the first process
    loads rather than compiles what the session has compiled already; what it lacks it adds."""
    env = dict(os.environ, BENCH_CACHE_DIR=str(tmp_path / "cache"))
    if _jit.CACHE_DIR is not None:
        Bench(load_params("step_up"))
        shutil.copytree(_jit.CACHE_DIR, tmp_path / "cache" / _jit.KEY, ignore=shutil.ignore_patterns("*.tmp*"))

    def run_and_count(k: int) -> list[str]:
        r = subprocess.run([sys.executable, "-m", "bench.cli", "run", "step_up", "--duration", "1",
                            "--out", str(tmp_path / f"run{k}")], env=env, capture_output=True, text=True, timeout=900)
        assert r.returncode == 0, r.stderr[-2000:]
        return sorted(str(p.relative_to(tmp_path)) for p in (tmp_path / "cache").rglob("*") if p.is_file())

    first = run_and_count(0)
    assert any(f.endswith(".nbc") for f in first) and any("loops" in f for f in first)
    assert run_and_count(1) == first
    assert run_and_count(2) == first


# ------------------------------------------------------------------ the engine protocol
def test_the_si_engine_implements_the_engine_protocol():
    e = Bench(load_params("step_up")).parts["engine"]
    assert isinstance(e, Engine)
    p = e.steady_point(e.throttle_for_torque(100.0, 2000.0), 2000.0)
    assert p.torque_Nm == pytest.approx(100.0, abs=0.05)


# ------------------------------------------------------------------ add a component (docs)
def _walkthrough_module(tmp_path: Path):
    """The component of docs/ARCHITECTURE.md's 'Add a component', written out and imported."""
    doc = (ROOT / "docs" / "ARCHITECTURE.md").read_text()
    m = re.search(r"<!-- walkthrough: bench/thermocouple/__init__.py -->\n```python\n(.*?)```", doc, re.S)
    assert m, "the walkthrough's code block is missing from docs/ARCHITECTURE.md"
    path = tmp_path / "walkthrough_thermocouple.py"
    path.write_text(m.group(1))
    spec = importlib.util.spec_from_file_location("walkthrough_thermocouple", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["walkthrough_thermocouple"] = mod
    spec.loader.exec_module(mod)
    doc_signal = re.search(r'_S\("exhaust.temperature_C".*?\),', doc)
    assert doc_signal, "the walkthrough's signal line is missing"
    return mod


def test_adding_a_component_is_a_folder_a_registration_line_and_its_signal(tmp_path, monkeypatch):
    from bench import signals
    from bench.run_config import RunConfig
    from bench.runner import run_experiment
    from bench.xcp.calibration import characteristics

    _walkthrough_module(tmp_path)
    monkeypatch.setattr(signals, "SIGNALS", signals.SIGNALS)  # the catalogue as it was, after the test
    monkeypatch.setattr(signals, "BY_NAME", dict(signals.BY_NAME))
    signals.register(signals.Signal("exhaust.temperature_C", "degC", -50.0, 1500.0,
                                    "exhaust gas temperature (thermocouple)"))
    registry = PARTS + (Part("thermocouple", "walkthrough_thermocouple:Thermocouple",
                             tables={"thermocouple": "walkthrough_thermocouple:ThermocoupleParams"}),)
    # its settings are keys with no edit outside its folder and the registry line; an undeclared one is refused
    params = load_params("step_up", ["thermocouple.tau_s=0.5"], registry=registry)
    assert params.thermocouple.tau_s == 0.5
    with pytest.raises(ConfigError, match=r"--set thermocouple.pressure_kPa: unknown key; nearest valid keys: "
                                          r"thermocouple\."):
        load_params("step_up", ["thermocouple.pressure_kPa=103"], registry=registry)
    b = Bench(params, registry)
    assert "thermocouple" in b.report() and "exhaust.port_temperature_C" in b.report()
    order = [p.name for p in b.order]
    assert order.index("thermocouple") > order.index("exhaust_temperature")
    assert "thermocouple.tau_s" in [c.name for c in characteristics(b)]
    # settled at the port gas temperature; then a first-order lag (tau 0.5 s) on it as the load steps
    assert b.last["exhaust.temperature_C"] == pytest.approx(b.last["exhaust.port_temperature_C"], rel=1e-12)
    t_K, a = b.last["exhaust.temperature_C"] + 273.15, 1.0 - math.exp(-1e-3 / 0.5)
    gas = []
    for k in range(4000):
        v = b.step(k * 1e-3, 1e-3)
        t_K += (v["exhaust.port_temperature_C"] + 273.15 - t_K) * a
        gas.append(v["exhaust.port_temperature_C"])
    assert max(gas) - min(gas) > 1.0  # the port gas temperature varies over the torque step
    assert b.last["exhaust.temperature_C"] + 273.15 == pytest.approx(t_K, rel=1e-12)
    res = run_experiment(params, RunConfig(out=tmp_path / "run", speed="fast", duration_s=2.0), parts=registry)
    assert res.loop.outcome == "completed"
    header = (tmp_path / "run" / "measurement.csv").read_text().splitlines()[0].split(",")
    assert "exhaust.temperature_C" in header
    assert math.isfinite(res.bench.last["exhaust.temperature_C"])
