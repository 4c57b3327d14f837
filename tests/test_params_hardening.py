"""Parameter and experiment validation (README "--set ... nothing you set is silently dropped or
replaced"; SPEC 14, 17): a key the run never reads is an error naming what makes it moot, settings
that together ask for the impossible are errors naming the allowed range, and the messages say
what is allowed. Real files, the real CLI and real buses."""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
from pathlib import Path

import pytest

from bench.can.interfaces import open_check, parse_spec
from bench.cli.__main__ import main
from bench.config import ConfigError
from bench.experiments import shipped
from bench.hybrid.cycle import load_csv
from bench.hybrid.params import HybridParams
from bench.params import BenchParams, load_params

CYCLE_CSV = "time_s,speed_kmh\n0,0\n10,30\n20,0\n"



# ------------------------------------------------------------------ tables and values
def test_setting_one_key_of_a_table_keeps_the_benchs_defaults_for_its_other_keys(tmp_path):
    """The bench's servo stops at the closed plate (7 deg) and the series generator has its own ratings:
    a --set of another key of the table must not put the table class's own defaults back."""
    servo = load_params("stationary", ["servo.rate_limit_deg_per_s=300"]).servo
    assert servo == dataclasses.replace(BenchParams().servo, rate_limit_deg_per_s=300.0) and servo.travel_min_deg == 7
    csv = tmp_path / "my.csv"
    csv.write_text(CYCLE_CSV)
    em2 = load_params("cycle", ["hybrid.em2.max_power_W=9e4", f"cycle.csv={csv}"]).hybrid.em2
    assert em2 == dataclasses.replace(HybridParams().em2, max_power_W=9e4) and em2.gear_ratio == 1.0


def test_a_list_key_given_a_word_shows_the_list_syntax():
    with pytest.raises(ConfigError, match=re.escape("daq.files: expected a list, got 'measurement.csv'; write a list "
                                                    "in brackets, e.g. [\"measurement.csv\"] (on the command line "
                                                    "quote it: --set 'daq.files=[\"measurement.csv\"]')")):
        load_params("step_up", ["daq.files=measurement.csv"])


MOOT = [
    # (id, experiment, --set items, words of the message)
    ("EGR keys with the Diesel's EGR off", "diesel_step", ["diesel.egr.enabled=false",
                                                           "diesel.egr.max_rate=0.2"],
     r"diesel.egr.max_rate \(--set\): this run never reads it: diesel.egr.enabled = false"),
    ("siggen amplitude on a torque step", "step_up", ["signal_generator.amplitude=20"],
     r"signal_generator.amplitude \(--set\): this run never reads it: experiment.kind = 'torque_step' does not "
     r"drive the throttle from the signal generator"),
    ("siggen offset on a sine load", "sine_load", ["signal_generator.offset=30"], r"experiment.kind = 'sine_load'"),
    ("channels without select = list", "step_up", ['daq.channels=["engine.speed_rpm"]'],
     r"daq.channels \(--set\): this run never reads it: daq.select = 'all' logs every signal"),
    ("noise fraction without noise", "step_up", ["daq.noise_fraction=0.5"], r"daq.noise = false"),
    ("noise seed without noise", "step_up", ["daq.seed=3"], r"daq.seed .*daq.noise = false"),
    ("quantisation bits without quantisation", "step_up", ["daq.quantisation_bits=4"], r"daq.quantisation = false"),
    ("waveform file with shape sine", "tes_rising", ["signal_generator.csv_path=wave.csv"],
     r"signal_generator.shape = 'sine' reads no waveform file"),
    ("amplitude with shape constant", "tes_rising", ["signal_generator.shape=constant", "signal_generator.amplitude=3"],
     r"shape = 'constant' holds the offset"),
    ("air meter drift with speed density", "step_up", ["faults.air_meter_drift.enabled=true"],
     r"faults.air_meter_drift.enabled \(--set\).*air_estimate = 'speed_density': the ECU has no air meter"),
    ("MAP offset with a hot wire", "step_up", ["engine.ecu.air_estimate=hot_wire", "faults.map_sensor_offset.enabled=true"],
     r"faults.map_sensor_offset.enabled .*air_estimate = 'hot_wire'.*never reads the MAP sensor"),
    ("hot-wire lag with speed density", "step_up", ["engine.ecu.hot_wire_tau_s=0.05"], r"speed_density"),
    ("SI fault on the Diesel", "diesel_step", ["faults.air_meter_drift.enabled=true"], r"engine.kind = 'diesel'"),
    ("lambda gains with the loop open", "step_up", ["engine.ecu.lambda_control.enabled=false",
                                                   "engine.ecu.lambda_control.jump=0.1"],
     r"engine.ecu.lambda_control.jump .*lambda_control.enabled = false: the ECU's lambda loop is open"),
    ("enrichment gain without enrichment", "step_up", ["engine.ecu.accel_enrichment.gain_per_kPa_per_s=0.01"],
     r"accel_enrichment.enabled = false"),
    ("fuel cut speed without fuel cut", "step_up", ["engine.ecu.decel_fuel_cut.min_speed_rpm=1800"],
     r"decel_fuel_cut.enabled = false"),
    ("torque set point in speed mode", "step_up", ["brake.torque_setpoint_Nm=50"],
     r"brake.torque_setpoint_Nm \(--set\).*brake.mode = 'speed' does not hold a torque set point"),
    ("shift dwell on a series hybrid", "cycle", ["hybrid.shift_dwell_s=30"],
     r"hybrid.shift_dwell_s \(--set\).*hybrid.topology = 'series' has no gearbox"),
    ("gearbox efficiency on a series hybrid", "cycle", ["vehicle.gearbox_efficiency=0.6"], r"topology = 'series'"),
    ("series machine on a parallel hybrid", "cycle", ["hybrid.topology=parallel", "hybrid.em1.max_power_W=1e4"],
     r"hybrid.em1.max_power_W .*topology = 'parallel'"),
    ("cycle name beside a CSV", "cycle", ["cycle.name=US06", "cycle.csv={csv}"],
     r"cycle.name \(--set\): this run never reads it: cycle.csv = .* gives the speed trace"),
]


@pytest.mark.parametrize("case", MOOT, ids=[c[0] for c in MOOT])
def test_a_setting_the_run_never_reads_is_an_error(case, tmp_path):
    _id, experiment, sets, words = case
    csv = tmp_path / "my.csv"
    csv.write_text(CYCLE_CSV)
    with pytest.raises(ConfigError, match=words):
        load_params(experiment, [s.format(csv=csv) for s in sets])


READ = [
    # the same keys where the run reads them: accepted
    ("step_up", ["daq.select=list", 'daq.channels=["engine.speed_rpm"]']),
    ("step_up", ["daq.noise=true", "daq.noise_fraction=0.5", "daq.seed=3"]),
    ("step_up", ["daq.quantisation=true", "daq.quantisation_bits=4"]),
    ("tes_rising", ["signal_generator.amplitude=3", "signal_generator.offset=16"]),
    ("tes_rising", ["signal_generator.shape=arbitrary", "signal_generator.csv_path=wave.csv"]),
    ("tes_rising", ["signal_generator.shape=constant", "signal_generator.frequency_Hz=0"]),
    ("step_up", ["engine.ecu.air_estimate=hot_wire", "faults.air_meter_drift.enabled=true",
                 "engine.ecu.hot_wire_tau_s=0.05"]),
    ("step_up", ["faults.map_sensor_offset.enabled=true"]),
    ("step_up", ["engine.ecu.accel_enrichment.enabled=true", "engine.ecu.accel_enrichment.gain_per_kPa_per_s=0.01"]),
    # (a CSV trace: the named cycles' data may be absent; the trace does not change what is read)
    ("cycle", ["hybrid.topology=parallel", "hybrid.shift_dwell_s=30", "vehicle.gearbox_efficiency=0.9",
               "cycle.csv={csv}"]),
    ("cycle", ["hybrid.em1.max_power_W=1e4", "cycle.csv={csv}"]),
    ("stationary", ["brake.mode=torque", "brake.torque_setpoint_Nm=50"]),
    ("cycle", ["cycle.csv={csv}"]),  # the shipped file's cycle.name is not the user's: no error
]


@pytest.mark.parametrize("experiment, sets", READ)
def test_the_same_settings_where_the_run_reads_them_are_accepted(experiment, sets, tmp_path):
    csv = tmp_path / "my.csv"
    csv.write_text(CYCLE_CSV)
    load_params(experiment, [s.format(csv=csv) for s in sets])


def test_every_shipped_experiment_still_loads(tmp_path):
    csv = tmp_path / "my.csv"
    csv.write_text(CYCLE_CSV)
    for name in shipped():  # (the named drive cycles ship with the package)
        load_params(name, [])


NONSENSE = [
    ("step after the end", "step_up", ["experiment.step_time_s=5", "experiment.duration_s=0.5"],
     r"experiment.step_time_s = 5 s is not before the end of the run \(experiment.duration_s = 0.5 s\): the torque "
     r"step never happens"),
    ("ramp past the end", "ramp_2s", ["experiment.ramp_s=9"],
     r"experiment.step_time_s \+ ramp_s = 2 \+ 9 s ends after the run \(experiment.duration_s = 10 s\): the ramp "
     r"never reaches torque_to_Nm"),
    ("periodic signal at 0 Hz", "tes_rising", ["signal_generator.frequency_Hz=0"],
     r"signal_generator.frequency_Hz = 0 with shape 'sine': the throttle would never move"),
    ("throttle below the servo's travel, ideal dyno", "stationary",
     ["experiment.throttle_deg=3", "experiment.speed_control=ideal"],
     r"experiment.throttle_deg = 3 deg is outside the throttle servo's travel \[7, 90\] deg"),
    ("throttle below the servo's travel", "stationary", ["experiment.throttle_deg=3"],
     r"experiment.throttle_deg = 3 deg is outside .*\[7, 90\]"),
    ("throttle beyond a shortened travel", "stationary", ["servo.travel_max_deg=60", "experiment.throttle_deg=70"],
     r"throttle_deg = 70 deg is outside the throttle servo's travel \[7, 60\]"),
    ("signal swing below the closed stop", "tes_rising", ["signal_generator.offset=9"],
     r"offset \+/- amplitude = 9 \+/- 4 deg spans \[5, 13\] deg, which leaves the throttle servo's travel \[7, 90\]"),
]


@pytest.mark.parametrize("case", NONSENSE, ids=[c[0] for c in NONSENSE])
def test_settings_that_ask_for_the_impossible_are_errors(case):
    _id, experiment, sets, words = case
    with pytest.raises(ConfigError, match=words):
        load_params(experiment, sets)


def test_the_fixed_throttle_error_reaches_the_cli_before_any_run(tmp_path, capsys):
    logs = tmp_path / "logs"
    rc = main(["run", "stationary", "--set", "experiment.throttle_deg=3", "--set", "experiment.speed_control=ideal",
               "--logs", str(logs)])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and "throttle_deg = 3 deg is outside" in err, err
    assert not logs.exists() or not any(logs.iterdir())


# ------------------------------------------------------------------ cycle CSV: range and line numbers
def test_a_cycle_faster_than_any_vehicle_is_refused_naming_the_range(tmp_path):
    f = tmp_path / "fast.csv"
    f.write_text("time_s,speed_kmh\n0,0\n10,1e9\n20,0\n")
    with pytest.raises(ConfigError, match=r"line 3: speed 1e\+09 speed_kmh at 10 s is above 400 km/h: the allowed "
                                          r"range of a vehicle's speed is 0..400 km/h"):
        load_csv(f)
    f.write_text("time_s,speed_mph\n0,0\n10,-3\n")
    with pytest.raises(ConfigError, match=r"line 3: speed -3 speed_mph at 10 s is negative"):
        load_csv(f)


def test_cycle_csv_errors_name_the_file_line(tmp_path):
    f = tmp_path / "c.csv"
    f.write_text("# a comment\ntime_s,speed_kmh\n0,0\n2,5\n\n2,6\n")
    with pytest.raises(ConfigError, match=r"line 6: times must rise strictly \(2 s after 2 s\)"):
        load_csv(f)
    f.write_text("time_s,speed_kmh\n# c\n0,0\n1,x\n")
    with pytest.raises(ConfigError, match=r"line 4: \['1', 'x'\] is not two numbers"):
        load_csv(f)
    f.write_text("time_s,speed_kmh\n1,0\n2,0\n")
    with pytest.raises(ConfigError, match=r"line 2: the first time is 1 s"):
        load_csv(f)


# ------------------------------------------------------------------ messages
def test_an_unknown_signal_says_what_signals_there_are():
    with pytest.raises(ConfigError, match=r"daq.channels: unknown signal 'bogus.sig'; no signal is near it; a signal "
                                          r"is PART.QUANTITY with PART one of .*engine.*`bench wiring EXPERIMENT`"):
        load_params("step_up", ["daq.select=list", 'daq.channels=["bogus.sig"]'])
    with pytest.raises(ConfigError, match=r"daq.noise_std_channels: unknown signal 'nope'"):
        load_params("step_up", ["daq.noise=true", 'daq.noise_std_channels=["nope"]', "daq.noise_std_values=[1.0]"])


def test_an_experiment_file_name_that_cannot_name_a_folder_says_what_to_do(tmp_path, capsys):
    exp = tmp_path / "my test.toml"
    shutil.copy(shipped()["step_up"], exp)
    logs = tmp_path / "logs"
    rc = main(["run", str(exp), "--duration", "0.2", "--logs", str(logs)])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err, err
    assert "experiment name 'my test' cannot name a run folder" in err and "--out DIR" in err, err
    assert "--set experiment.name=NAME" in err, err
    rc = main(["run", str(exp), "--duration", "0.2", "--set", "experiment.name=my_test", "--logs", str(logs)])
    assert rc == 0, capsys.readouterr().err
    (run,) = logs.iterdir()
    assert run.name.endswith("-my_test") and json.loads((run / "run.json").read_text())["outcome"] == "completed"


# ------------------------------------------------------------------ --can
def test_an_option_the_can_bus_would_drop_is_an_error(tmp_path, capsys):
    with pytest.raises(ConfigError, match=r"virtual takes no option bogus \(its options: receive_own_messages"):
        parse_spec("virtual:x,bogus=1")
    with pytest.raises(ConfigError, match=r"socketcan takes no option bogus"):
        parse_spec("socketcan:vcan0,bogus=1")
    assert parse_spec("virtual:x,receive_own_messages=true").options == {"receive_own_messages": True}
    rc = main(["run", "step_up", "--duration", "0.2", "--can", "virtual:x,bogus=1", "--logs", str(tmp_path / "l")])
    err = capsys.readouterr().err
    assert rc == 2 and "virtual takes no option bogus" in err and "Traceback" not in err, err


def test_udp_multicast_at_an_interface_without_a_group_uses_the_default_group():
    conf = parse_spec("udp_multicast@lo")
    assert (conf.interface, conf.channel, conf.network_interface) == ("udp_multicast", "239.74.163.2", "lo")
    assert parse_spec("udp_multicast@lo,hop_limit=2").options == {"port": 43113, "hop_limit": 2}
    assert open_check("udp_multicast@lo").network_interface == "lo"  # a real bus on the loopback interface
    with pytest.raises(ConfigError, match="unknown interface 'virtual@x'"):
        parse_spec("virtual@x")
