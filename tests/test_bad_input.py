"""Bad input gets a clear error (SPEC 14): a table of cases through the real CLI, each
asserting the exit code, that no Python traceback escapes, the words of the message, and that a
refused run left nothing behind. Foreign logs and CAN have their own tables (test_review_bad_input,
test_can_*)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from bench.cli.__main__ import main

OK_MAP = Path(__file__).resolve().parents[1] / "bench" / "engine" / "data" / "b234_stationary.csv"


def _files(tmp: Path) -> dict[str, Path]:
    """The input files the cases refer to as {name}."""
    f = {}
    f["binary"] = tmp / "binary.toml"
    f["binary"].write_bytes(bytes(range(256)) * 4)
    f["latin1"] = tmp / "latin1.toml"
    f["latin1"].write_bytes("[experiment]\nkind = 'stationary'\ndescription = 'M\xfcller'\n".encode("latin-1"))
    f["nul"] = tmp / "nul.toml"
    f["nul"].write_bytes(b"[experiment]\x00\nkind = 'stationary'\n")
    f["empty"] = tmp / "empty.toml"
    f["empty"].write_text("")
    f["fitted"] = tmp / "fitted.toml"
    f["fitted"].write_text("[engine.wall_wetting]\nx = 0.25\ntau_s = 0.6\n")
    f["nokind"] = tmp / "nokind.toml"
    f["nokind"].write_text("[experiment]\nspeed_rpm = 2000.0\n")
    f["badtoml"] = tmp / "bad.toml"
    f["badtoml"].write_text("[experiment\nkind = \n")
    f["tesparams"] = tmp / "tes_params.toml"
    f["tesparams"].write_text("[tes]\nedge = 'falling'\n")
    f["dir"] = tmp / "a_folder"
    f["dir"].mkdir()
    f["afile"] = tmp / "a_file.txt"
    f["afile"].write_text("x")
    f["binmap"] = tmp / "binmap.csv"
    f["binmap"].write_bytes(b"\x00\x01\x02" * 100)
    o2 = OK_MAP.read_text().splitlines()
    head = next(i for i, line in enumerate(o2) if line.startswith("speed_rpm"))
    cols = o2[head].split(",")
    row = o2[head + 1].split(",")
    row[cols.index("o2_pct")] = "50"
    o2[head + 1] = ",".join(row)
    f["o2map"] = tmp / "o2_50.csv"
    f["o2map"].write_text("\n".join(o2) + "\n")
    run = tmp / "old_run"
    run.mkdir()
    (run / "run.json").write_text(json.dumps({"outcome": "completed"}))
    (run / "measurement.csv").write_text("time_s\n0.0\n")
    f["oldrun"] = run
    other = tmp / "not_a_run"
    other.mkdir()
    (other / "thesis.pdf").write_text("keep me")
    f["notrun"] = other
    return f


R = ["run", "step_up", "--duration", "0.2"]  # a short run, for cases that must pass
CASES = [
    # (id, argv, exit code, words of the message; {name} = a file of _files, {out} = a fresh --out)
    ("unknown experiment", ["run", "stepup"], 2, r"unknown experiment 'stepup'.*did you mean 'step_up'"),
    ("speed word", ["run", "step_up", "--speed", "warp9"], 2, r"speed: 'warp9' is not allowed"),
    ("speed zero", ["run", "step_up", "--speed", "0"], 2, r"factor > 0"),
    ("rerun garbage", ["run", "step_up", "--rerun", "garbage"], 2, r"--rerun 'garbage': use save, off or a viewer URL"),
    ("rerun http url", ["run", "step_up", "--rerun", "http://x"], 2, r"--rerun 'http://x'"),
    ("rerun bad port", ["run", "step_up", "--rerun", "rerun+http://127.0.0.1:99999/proxy"], 2, r"bad port"),
    ("can empty", ["run", "step_up", "--can", ""], 2, r"--can '': empty interface; use INTERFACE:CHANNEL"),
    ("can unknown", ["run", "step_up", "--can", "bogus:0"], 2, r"bogus"),
    ("can not multicast", ["run", "step_up", "--can", "udp_multicast:10.0.0.1"], 2, r"not a multicast group"),
    ("can bitrate", ["run", "step_up", "--can", "virtual", "--can-bitrate", "3"], 2, r"--can-bitrate 3"),
    ("duration inf", ["run", "step_up", "--duration", "inf"], 2, r"--duration inf: must be > 0 s and at most 86400"),
    ("duration huge", ["run", "step_up", "--duration", "1e9"], 2, r"at most 86400 s"),
    ("duration negative", ["run", "step_up", "--duration", "-1"], 2, r"--duration -1"),
    ("duration nan", ["run", "step_up", "--duration", "nan"], 2, r"--duration nan"),
    ("dt zero", ["run", "step_up", "--dt", "0"], 2, r"--dt 0"),
    ("dt too large", ["run", "step_up", "--dt", "0.2"], 2, r"at most 0.05 s"),
    ("rate zero", ["run", "step_up", "--rate", "0"], 2, r"--rate 0 Hz"),
    ("rate above physics", ["run", "step_up", "--rate", "5000"], 2, r"at most the physics rate 1000 Hz"),
    ("binary experiment", ["run", "{binary}"], 2, r"binary.toml: not a UTF-8 text file"),
    ("latin-1 experiment", ["run", "{latin1}"], 2, r"latin1.toml: not a UTF-8 text file"),
    ("nul in experiment", ["run", "{nul}"], 2, r"nul.toml: a binary file"),
    ("empty experiment", ["run", "{empty}"], 2, r"empty.toml: not an experiment: no \[experiment\] table \(the file is empty\)"),
    ("parameter file as experiment", ["run", "{fitted}"], 2, r"fitted.toml: not an experiment.*goes to --params"),
    ("experiment without kind", ["run", "{nokind}"], 2, r"\[experiment\] has no kind"),
    ("malformed TOML", ["run", "{badtoml}"], 2, r"bad.toml: not valid TOML"),
    ("folder as experiment", ["run", "{dir}"], 2, r"a_folder: is a directory"),
    ("binary params", ["run", "step_up", "--params", "{binary}"], 2, r"binary.toml: not a UTF-8 text file"),
    ("folder as params", ["run", "step_up", "--params", "{dir}"], 2, r"a_folder: is a directory"),
    ("missing params", ["run", "step_up", "--params", "{dir}/none.toml"], 2, r"none.toml: file not found"),
    ("out is a file", R + ["--out", "{afile}"], 2, r"--out .*a_file.txt: exists and is not a folder"),
    ("out under /proc", R + ["--out", "/proc/bench-x"], 2, r"--out /proc/bench-x: cannot create or write"),
    ("out an earlier run", R + ["--out", "{oldrun}"], 2, r"the folder exists and is not empty.*--overwrite"),
    ("overwrite a folder of other files", R + ["--out", "{notrun}", "--overwrite"], 2,
     r"--overwrite only replaces a bench run folder"),
    ("set without =", ["run", "step_up", "--set", "engine"], 2, r"--set 'engine': expected KEY=VALUE"),
    ("set unknown key", ["run", "step_up", "--set", "engine.wall_wetting.tau=0.5"], 2,
     r"unknown key; nearest valid keys: engine.wall_wetting.tau_s"),
    ("set not a number", ["run", "step_up", "--set", "engine.wall_wetting.tau_s=abc"], 2, r"expected a number, got 'abc'"),
    ("set bad choice", ["run", "step_up", "--set", "experiment.kind=bogus"], 2, r"'bogus' is not allowed; use one of"),
    ("displacement 1e6", ["run", "step_up", "--set", "engine.geometry.displacement_l=1e6"], 2,
     r"displacement_l: 1000000.0 is outside the allowed range \(0, 30\]"),
    ("negative eta_v", ["run", "step_up", "--set", "engine.pumping.eta_v_wot=[-0.5,0.8,0.84,0.87,0.895,0.915,0.9456,0.94,0.9785,0.86]"],
     2, r"eta_v_wot\[0\]: -0.5 is outside the allowed range \(0, 1.5\]"),
    ("inertia 1e-9", ["run", "step_up", "--set", "engine.geometry.inertia_kgm2=1e-9"], 2,
     r"inertia_kgm2: 1e-09 is outside the allowed range \[0.01, 100\]"),
    ("step too large for the inertia", ["run", "step_up", "--set", "engine.geometry.inertia_kgm2=0.01",
                                        "--set", "brake.inertia_kgm2=0.0", "--dt", "0.05"], 2,
     r"--dt 0.05 s is too large for the crank.*at most"),
    ("duration range text", ["run", "step_up", "--set", "experiment.duration_s=1e9"], 2,
     r"duration_s: 1000000000.0 is outside the allowed range \(0, 86400\]"),
    ("brake limit 1e-9", ["run", "step_up", "--set", "brake.torque_limit_Nm=1e-9"], 2,
     r"brake.torque_limit_Nm: 1e-09 is outside the allowed range \[1, 100000\]"),
    ("brake set speed vs experiment", ["run", "step_up", "--set", "brake.speed_setpoint_rpm=2500"], 2,
     r"brake.speed_setpoint_rpm = 2500 rpm and experiment.speed_rpm = 2000 rpm disagree"),
    ("binary map", ["run", "step_up", "--set", "engine.map_csv={binmap}"], 2, r"binmap.csv: a binary file"),
    ("folder as map", ["run", "step_up", "--set", "engine.map_csv={dir}"], 2, r"a_folder: is a directory"),
    ("map with O2 = 50 %", ["run", "step_up", "--set", "engine.map_csv={o2map}"], 2,
     r"o2_50.csv: row \d+, column o2_pct: 50 is outside \[0, 20.95\]"),
    ("below stall speed", ["run", "stationary", "--set", "engine.crank.stall_speed_rpm=500", "--set",
                           "experiment.speed_rpm=450"], 2, r"engine speed 450.0 rpm is at or below the stall speed 500.0"),
    ("motoring point", ["run", "stationary", "--set", "experiment.throttle_deg=7", "--set", "experiment.speed_rpm=4000"],
     2, r"engine makes -\d+\.\d\d Nm: it would have to be motored"),
    ("tes key on a torque step", ["run", "step_up", "--set", "tes.edge=falling"], 2,
     r"tes.edge \(--set\): this run never reads it: experiment.kind = 'torque_step' has no sampling valve"),
    ("torque demand on a TES run", ["run", "tes_rising", "--set", "experiment.torque_Nm=90"], 2,
     r"experiment.torque_Nm \(--set\): this run never reads it.*the signal generator drives the throttle"),
    ("brake gain with an ideal dyno", ["run", "step_up", "--set", "experiment.speed_control=ideal", "--set",
                                       "brake.kp_per_rpm=0.01"], 2,
     r"brake.kp_per_rpm \(--set\): this run never reads it: experiment.speed_control = 'ideal'"),
    ("moot key in a parameter file", ["run", "step_up", "--params", "{tesparams}"], 2,
     r"tes.edge \(parameter file .*tes_params.toml\): this run never reads it"),
    ("torque with a fixed throttle", ["run", "stationary", "--set", "experiment.throttle_deg=20", "--set",
                                      "experiment.torque_Nm=50"], 2, r"experiment.throttle_deg = 20 fixes the throttle"),
    ("start below stall speed", ["run", "stationary", "--set", "engine.crank.start_speed_rpm=300"], 2,
     r"engine.crank.start_speed_rpm \(300\) must exceed engine.crank.stall_speed_rpm \(350\)"),
    ("rt priority range", R + ["--rt-priority", "200"], 2, r"--rt-priority 200: SCHED_FIFO priorities are 1..99"),
    ("cpu not here", R + ["--cpu", "99"], 2, r"--cpu 99: this process may run on CPUs"),
    ("log level", R + ["--log-level", "loud"], 2, r"invalid choice: 'loud'"),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_a_clear_error(case, tmp_path, capsys, monkeypatch):
    _id, argv, rc_expected, words = case
    files = _files(tmp_path)
    logs = tmp_path / "logs"
    argv = [a.format(**files) for a in argv] + ["--logs", str(logs)] if argv[0] == "run" else argv
    monkeypatch.chdir(tmp_path)
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse
        rc = e.code
    err = capsys.readouterr().err
    assert rc == rc_expected, err
    assert "Traceback" not in err
    assert re.search(words, err, re.S), err
    assert not logs.exists() or not any(logs.iterdir()), "a refused run left a run folder behind"
    assert (files["oldrun"] / "measurement.csv").exists() and (files["notrun"] / "thesis.pdf").exists()


def test_the_idle_point_runs(tmp_path, capsys):
    """Idle at the closed plate (7 deg) and 850 rpm needs a hundredth of a Nm of motoring: it runs
    (the brake absorbs nothing and the speed settles a few rpm lower), it is not refused."""
    rc = main(["run", "stationary", "--set", "experiment.throttle_deg=7", "--set", "experiment.speed_rpm=850",
               "--duration", "2", "--out", str(tmp_path / "idle")])
    assert rc == 0, capsys.readouterr().err
    info = json.loads((tmp_path / "idle" / "run.json").read_text())
    assert info["outcome"] == "completed" and 800 < info["summary"]["speed_min_rpm"] <= 850.5


def test_overwrite_replaces_an_earlier_run_folder(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "tes_rising", "--duration", "14", "--out", str(out)]) == 0
    assert (out / "bag.json").exists()
    assert main(["run", "step_up", "--duration", "0.5", "--out", str(out), "--overwrite"]) == 0
    assert not (out / "bag.json").exists(), "an old TES run's bag.json survived in the new run's folder"
    assert json.loads((out / "run.json").read_text())["experiment"] == "step_up"


def test_an_empty_file_list_warns_in_one_line(tmp_path, capsys):
    rc = main(["run", "step_up", "--duration", "3", "--set", "daq.files=[]", "--out", str(tmp_path / "r")])
    assert rc == 0
    err = capsys.readouterr().err
    assert "bench run: warning: daq.files is empty: this run writes no measurement file" in err
    assert "UserWarning" not in err and "run_experiment(" not in err  # not Python's form with the source line


def test_a_runaway_stops_the_run_as_failed_naming_signal_time_and_cause(tmp_path, capsys):
    """Wide-open throttle with the brake's excitation off: the engine races away; beyond
    engine.crank.max_speed_rpm the run stops, outcome failed, exit 1."""
    rc = main(["run", "stationary", "--set", "experiment.throttle_deg=90", "--set", "brake.mode=excitation",
               "--set", "brake.excitation_setpoint=0.0", "--set", "experiment.speed_control=brake",
               "--duration", "30", "--out", str(tmp_path / "r")])
    out = capsys.readouterr().out
    assert rc == 1, out
    info = json.loads((tmp_path / "r" / "run.json").read_text())
    assert info["outcome"] == "failed"
    assert re.search(r"engine.speed_rpm = \d+ rpm exceeds engine.crank.max_speed_rpm = 9000 rpm: a runaway",
                     info["reason"]), info["reason"]
    assert re.search(r"t = \d+\.\d+ s", info["reason"])
