"""A part's settings are declared once, in its own table (``bench.settings``): a new part defined in
this file, added by one registry line, with two settings, is a ``--set`` key, a live setting written
while running (by a real CAN frame, cmd_set_setting, through the bridge), an XCP CHARACTERISTIC of the generated A2L and a
row of the parameter reference -- with no edit anywhere else."""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, replace

import can

import numpy as np
import pytest

from bench._jit import njit
from bench.component import Component, Input, OperatingPoint, record
from bench.config import ConfigError
from bench.assembly import Bench
from bench.can.bridge import CanBridge
from bench.can.commands import CommandSender, SetSetting
from bench.params import all_keys, load_params, unused_settings
from bench.parts import PARTS, Part, kind_is
from bench.params import reference_rows
from bench.settings import constant_fields, fill_constants, setting, unit_of


# ------------------------------------------------------------------ the part (its whole folder)
@dataclass(frozen=True)
class SpeedProbeParams:
    """A first-order speed probe: reads gain x the engine speed through a lag tau_s."""

    tau_s: float = setting(0.2, gt=0.0, hi=10.0, live=True, source="estimate", doc="speed probe lag",
                           const="tau_s")
    gain_per_rpm: float = setting(2.0, lo=0.0, hi=5.0, source="data: the probe's calibration sheet",
                                  doc="speed probe gain", const="gain_per_krpm", scale=1e3)
    shaft_speed_rpm: float = setting(0.0, derived="the experiment's speed, copied by build()")


State = np.dtype([("reading", "f8")])
Constants = np.dtype(constant_fields(SpeedProbeParams))


@njit(cache=False, _nrt=False)
def probe_step(t_s, dt_s, s, k, speed_rpm):
    # first order, exact for the input held over the step: x += (u - x)(1 - exp(-dt/tau))
    s.reading += (k.gain_per_krpm * 1e-3 * speed_rpm - s.reading) * (1.0 - math.exp(-dt_s / k.tau_s))
    return 0


class SpeedProbe(Component):
    State = State
    inputs = (Input("speed_rpm", "engine.speed_rpm", feedthrough=False),)
    data = ("state", "constants")
    step_function = staticmethod(probe_step)

    def __init__(self, params: SpeedProbeParams) -> None:
        self.params = params
        self.constants = fill_constants(record(Constants), params)
        self.state = record(State)

    @classmethod
    def build(cls, params, ctx):
        return cls(replace(params.speed_probe, shaft_speed_rpm=params.experiment.speed_rpm))

    def apply_settings(self, key: str) -> None:
        fill_constants(self.constants, self.params)

    def settle(self, point: OperatingPoint, inputs: dict) -> None:
        self.state.reading = self.constants.gain_per_krpm * 1e-3 * inputs["speed_rpm"]


# ------------------------------------------------------------------ its registry line
LINE = Part("speed_probe", f"{__name__}:SpeedProbe", tables={"speed_probe": f"{__name__}:SpeedProbeParams"})
REGISTRY = PARTS + (LINE,)


@pytest.fixture(scope="module")
def bench():
    return Bench(load_params("step_up", registry=REGISTRY), REGISTRY)


def test_its_settings_are_set_keys_with_their_declared_range():
    assert {"speed_probe.tau_s", "speed_probe.gain_per_rpm"} <= set(all_keys(REGISTRY))
    assert "speed_probe.tau_s" not in all_keys()  # (the shipped registry has no probe)
    p = load_params("step_up", ["speed_probe.tau_s=0.5", "speed_probe.gain_per_rpm=3"], registry=REGISTRY)
    assert (p.speed_probe.tau_s, p.speed_probe.gain_per_rpm) == (0.5, 3.0)
    with pytest.raises(ConfigError, match=r"speed_probe.tau_s.*outside the allowed range \(0, 10\]"):
        load_params("step_up", ["speed_probe.tau_s=0"], registry=REGISTRY)
    with pytest.raises(ConfigError, match=r"--set speed_probe.tau: unknown key; nearest valid keys: speed_probe.tau_s"):
        load_params("step_up", ["speed_probe.tau=1"], registry=REGISTRY)


def test_a_key_its_build_derives_is_refused_not_overwritten():
    with pytest.raises(ConfigError, match=r"speed_probe.shaft_speed_rpm is not a setting: the part 'speed_probe' "
                                          r"derives it when it is built \(the experiment's speed"):
        load_params("step_up", ["speed_probe.shaft_speed_rpm=2000"], registry=REGISTRY)


def test_its_keys_are_moot_where_its_line_does_not_want_it():
    line = Part("speed_probe", LINE.component, when=kind_is("tes", "has no speed probe"), tables=LINE.tables)
    registry = PARTS + (line,)
    p = load_params("step_up", registry=registry)
    assert unused_settings(p)["speed_probe"] == ("experiment.kind = 'torque_step' has no speed probe (speed_probe.* "
                                                 "is read by kind 'tes')")
    with pytest.raises(ConfigError, match=r"speed_probe.tau_s \(--set\): this run never reads it"):
        load_params("step_up", ["speed_probe.tau_s=1"], registry=registry)


def test_the_constants_record_and_its_conversion_come_from_the_declaration():
    assert Constants.names == ("tau_s", "gain_per_krpm")
    k = fill_constants(record(Constants), SpeedProbeParams(tau_s=0.3, gain_per_rpm=1.5))
    assert (k.tau_s, k.gain_per_krpm) == (0.3, 1500.0)


def _follows_with_lag(bench, probe, tau_s: float) -> None:
    """50 steps of the compiled loop: the probe's reading is the exact first-order response to the
    (sampled) speed with the lag ``tau_s``."""
    x, n = float(probe.state.reading), bench.last["engine.speed_rpm"]
    a = 1.0 - math.exp(-1e-3 / tau_s)
    for k in range(50):
        bench.step(k * 1e-3, 1e-3)
        x += (2.0 * n - x) * a
        n = bench.last["engine.speed_rpm"]
    assert probe.state.reading == pytest.approx(x, rel=1e-12)


def test_the_bench_steps_it_and_a_live_write_reaches_the_compiled_step(bench):
    probe = bench.parts["speed_probe"]
    assert probe.state.reading == pytest.approx(2.0 * bench.last["engine.speed_rpm"], rel=1e-12)
    bench.write_setting("speed_probe.tau_s", 0.05)  # what XCP and a CAN command write
    assert probe.constants.tau_s == 0.05 and bench.read_setting("speed_probe.tau_s") == 0.05
    _follows_with_lag(bench, probe, 0.05)
    with pytest.raises(ConfigError, match="speed_probe.gain_per_rpm: not a live setting of this bench"):
        bench.write_setting("speed_probe.gain_per_rpm", 1.0)  # not declared live: fixed while running
    with pytest.raises(ConfigError, match="outside the allowed range"):
        bench.write_setting("speed_probe.tau_s", 20.0)


def test_a_can_command_writes_it_through_the_same_declaration(bench):
    @dataclass(frozen=True)
    class ProbeCommand:  # a command frame decoded into the setting writes it carries
        tau_s: float

        def writes(self):
            return (("speed_probe.tau_s", self.tau_s),)

    bench.apply_command(ProbeCommand(0.125), 0.0)
    assert bench.parts["speed_probe"].constants.tau_s == 0.125


def _sent_through_the_bridge(bench, cmds, t_s: float) -> list:
    """``cmds`` sent as real frames by a python-can client on a virtual bus, received by the CAN
    bridge (E2E checks, the setting id resolved against this bench's live settings) and applied
    to the bench as a run does; the commands applied and the bridge's counts."""
    channel = f"probe-{os.getpid()}-{time.monotonic_ns()}"
    bridge = CanBridge(f"virtual:{channel}", settings=bench.live_settings).open()
    client = can.Bus(interface="virtual", channel=channel)
    try:
        msgs = [m for cmd in cmds for m in CommandSender().frames(cmd)]
        for m in msgs:
            client.send(m)
        t0 = time.monotonic()
        while bridge.stats()["polled"] + bridge.rx_pending < len(msgs):  # (the bridge's RX thread queues them)
            assert time.monotonic() - t0 < 10.0, "the bridge did not receive the client's frames"
            time.sleep(0.0002)
        applied = bridge.poll(t_s)
        for cmd in applied:
            bench.apply_command(cmd, t_s)
        return applied, bridge.stats()
    finally:
        client.shutdown()
        bridge.close()


def test_a_real_can_frame_writes_it_through_the_bridge_and_the_part_follows(bench):
    keys = [s.key for s in bench.live_settings]  # what run.json publishes (configuration.run.can.settings)
    sid = keys.index("speed_probe.tau_s")
    assert "speed_probe.gain_per_rpm" not in keys and "diesel.egr.kp" not in keys  # fixed; read by no part here
    probe = bench.parts["speed_probe"]
    applied, stats = _sent_through_the_bridge(bench, [SetSetting(sid, 0.5)], 0.0)
    assert [(c.key, c.checked) for c in applied] == [("speed_probe.tau_s", 0.5)] and stats["accepted"] == 1
    assert probe.constants.tau_s == 0.5 and bench.read_setting("speed_probe.tau_s") == 0.5
    _follows_with_lag(bench, probe, 0.5)  # the part follows the lag the frame set


def test_a_can_frame_outside_the_declaration_is_refused_and_counted(bench):
    sid = [s.key for s in bench.live_settings].index("speed_probe.tau_s")
    before = bench.parts["speed_probe"].constants.tau_s
    n = len(bench.live_settings)
    applied, stats = _sent_through_the_bridge(bench, [SetSetting(sid, 20.0), SetSetting(sid, 0.0),
                                                      SetSetting(n, 1.0)], 0.0)
    assert applied == [] and bench.parts["speed_probe"].constants.tau_s == before
    # each command's two frames (the first would only synchronise) refused before the counter: 6 refusals
    assert stats["rx_rejected_out_of_range"] == 6 and stats["accepted"] == 0


def test_a_run_with_can_publishes_the_setting_ids_in_run_json(bench, tmp_path):
    from bench.run_config import RunConfig
    from bench.runner import run_experiment

    config = RunConfig.from_options(out=tmp_path / "run", speed="fast", duration_s=0.05,
                                    can=f"virtual:ids-{os.getpid()}")
    run_experiment(load_params("step_up", registry=REGISTRY), config, parts=REGISTRY)
    doc = json.loads((tmp_path / "run" / "run.json").read_text())
    ids = doc["configuration"]["run"]["can"]["settings"]
    assert ids == [s.key for s in bench.live_settings] and "speed_probe.tau_s" in ids


def test_it_is_an_xcp_characteristic_of_the_generated_a2l(bench, tmp_path):
    from bench.xcp.a2l import generate
    from bench.xcp.calibration import characteristics

    names = [c.name for c in characteristics(bench)]
    assert "speed_probe.tau_s" in names and "speed_probe.gain_per_rpm" not in names
    assert names == [c.name for c in characteristics(bench.p)]  # the same list from the parameters alone
    text = generate(bench.p)
    path = tmp_path / "probe.a2l"
    path.write_text(text, encoding="latin-1")
    pya2l = pytest.importorskip("pya2l")
    from pya2l import model

    s = pya2l.import_a2l(str(path), in_memory=True, progress_bar=False, loglevel="ERROR")
    chars = {c.name: c for c in s.query(model.Characteristic).all()}
    c = chars["speed_probe.tau_s"]
    assert (c.type, c.upperLimit, c.deposit) == ("VALUE", 10.0, "RL_FLOAT64")
    assert 0.0 < c.lowerLimit < 1e-300  # (0, 10]: the open lower end as the next double
    assert c.longIdentifier == "speed probe lag"
    assert "speed_probe.gain_per_rpm" not in chars


def test_it_is_a_row_of_the_parameter_reference():
    rows = {r["key"]: r for r in reference_rows(REGISTRY)}
    tau = rows["speed_probe.tau_s"]
    assert (tau["unit"], tau["min"], tau["max"], tau["range"], tau["default"], tau["source"], tau["live"],
            tau["doc"], tau["part"]) == ("s", 0.0, 10.0, "(0, 10]", 0.2, "estimate", True, "speed probe lag",
                                         "speed_probe")
    gain = rows["speed_probe.gain_per_rpm"]
    assert (gain["unit"], gain["range"], gain["live"], gain["source"]) == (
        "1/rpm", "[0, 5]", False, "data: the probe's calibration sheet")
    assert "speed_probe.shaft_speed_rpm" not in rows  # derived: no key
    assert "speed_probe.tau_s" not in {r["key"] for r in reference_rows()}


def test_the_shipped_reference_has_every_set_key_with_its_declared_unit_and_range():
    rows = {r["key"]: r for r in reference_rows()}
    assert set(all_keys()) <= set(rows)
    assert set(rows) - set(all_keys()) == {r["key"] for r in rows.values() if r["live"] and r["key"] not in all_keys()}
    w = rows["engine.wall_wetting.tau_s"]
    assert (w["unit"], w["min"], w["max"], w["default"], w["live"]) == ("s", 0.0, 60.0, 1.0, True)
    assert "eq. 5.12" in w["source"]
    assert rows["brake.ki_per_rpm_s"]["unit"] == "1/(rpm s)"
    assert rows["faults.misfire.switch"]["live"] and rows["faults.misfire.switch"]["part"] == "faults"


@pytest.mark.parametrize("name,unit", [("tau_s", "s"), ("x_per_kPa", "1/kPa"), ("gain_per_kPa_per_s", "1/kPa/s"),
                                       ("ki_per_rpm_s", "1/(rpm s)"), ("kd_s_per_rpm", "s/rpm"), ("jump", "-"),
                                       ("inertia_kgm2", "kg m2"), ("flow_gps", "g/s")])
def test_a_settings_unit_is_read_from_its_name(name, unit):
    assert unit_of(name) == unit


def test_renamed_keys_name_their_new_key():
    with pytest.raises(ConfigError, match=r"engine.diesel.egr.kp was renamed: it is now diesel.egr.kp"):
        load_params("diesel_step", ["engine.diesel.egr.kp=1.0"])
