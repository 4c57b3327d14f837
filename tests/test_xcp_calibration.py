"""Live calibration over XCP (SPEC 23): a pyxcp master tunes the wall-wetting tau of a running
sine_load bench; the lambda swing follows the model, the reference page restores it, and the
recorded changes (MDF4 group, run.json) replay the run exactly."""

from __future__ import annotations

import json
import struct
import time

import numpy as np
import pytest

from bench.params import load_params

pytest.importorskip("pyxcp")

SET = ["experiment.frequency_Hz=1.0"]  # a 1 s load cycle: a few cycles per phase
PHASE_S = 5.0  # tau 1.0 s (start), 0.1 s (XCP), back on the reference page
TAU_LOW = 0.1


def _wait_sim(x, t_s: float) -> None:
    """Until the bench's clock (GET_DAQ_CLOCK, simulated time) has reached t_s."""
    while x.getDaqClock().timestamp * 1e-6 < t_s:
        time.sleep(0.02)


def _swing(t, lam, t0, t1):
    m = (t >= t0) & (t < t1)
    return float(lam[m].max() - lam[m].min())


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    """A run tuned live: tau 1.0 -> 0.1 at PHASE_S, ECU on the reference page at 2 PHASE_S."""
    from bench.xcp.calibration import by_name
    from bench.xcp.pyxcp_master import udp_master
    from bench.background import BackgroundRun

    out = tmp_path_factory.mktemp("xcp") / "tuned"
    run = BackgroundRun(load_params("sine_load", SET), out=out, speed="3", duration_s=3 * PHASE_S + 0.5,
                        rate_Hz=100.0)
    server = run.server
    address = server.slave.characteristic_address("engine.wall_wetting.tau_s")
    with udp_master(server.address[1]) as x:
        x.connect()
        assert struct.unpack("<d", x.shortUpload(8, address))[0] == 1.0
        from pyxcp.types import XcpResponseError

        with pytest.raises(XcpResponseError, match="OUT_OF_RANGE"):  # refused, not clipped
            x.shortDownload(address, 0, struct.pack("<d", 75.0))
        _wait_sim(x, PHASE_S)
        x.shortDownload(address, 0, struct.pack("<d", TAU_LOW))
        assert struct.unpack("<d", x.shortUpload(8, address))[0] == TAU_LOW
        _wait_sim(x, 2 * PHASE_S)
        x.setCalPage(0x01, 0, 1)  # the ECU on the reference page: the start values
        assert x.getCalPage(0x01, 0) == 1 and x.getCalPage(0x02, 0) == 0
        assert struct.unpack("<d", x.shortUpload(8, address))[0] == TAU_LOW  # the XCP access still on the working page
        x.disconnect()
    res = run.join()
    assert res.outcome == "completed", res.reason
    assert by_name(res.bench)["engine.wall_wetting.tau_s"].get(res.bench) == 1.0
    return out, res


def _read(run_dir):
    import csv

    with open(run_dir / "measurement.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    head = rows[0]
    data = np.array([[float(v) if v else np.nan for v in r] for r in rows[1:]])
    return {h: data[:, i] for i, h in enumerate(head)}


def test_lambda_swing_follows_tau(tuned, tmp_path):
    from bench.run_config import RunConfig
    from bench.runner import run_experiment

    out, res = tuned
    doc = json.loads((out / "run.json").read_text())
    cal = doc["calibration"]
    assert [(e["name"], e["old"], e["new"], e["how"]) for e in cal] == [
        ("engine.wall_wetting.tau_s", 1.0, TAU_LOW, "SHORT_DOWNLOAD"),
        ("engine.wall_wetting.tau_s", TAU_LOW, 1.0, "SET_CAL_PAGE 1")]
    t_low, t_ref = cal[0]["t_s"], cal[1]["t_s"]
    assert PHASE_S <= t_low < PHASE_S + 0.5 and 2 * PHASE_S <= t_ref < 2 * PHASE_S + 0.5
    assert doc["sinks"]["xcp"]["errors"] == {"OUT_OF_RANGE": 1}
    m = _read(out)
    t, lam = m["time_s"], m["engine.lambda"]
    # the model's own answer: the same experiment with tau fixed at each value from the start
    ref = {}
    for tau in (1.0, TAU_LOW):
        r = run_experiment(load_params("sine_load", SET + [f"engine.wall_wetting.tau_s={tau}"]),
                           RunConfig(out=tmp_path / f"tau{tau}", duration_s=3 * PHASE_S + 0.5, rate_Hz=100.0))
        f = _read(r.run_dir)
        ref[tau] = (f["time_s"], f["engine.lambda"])
    # the last two load cycles of each phase (the film has settled to the new tau by then)
    win = [(t_low - 2, t_low), (t_ref - 2, t_ref), (t_ref + PHASE_S - 2.5, t_ref + PHASE_S - 0.5)]
    live = [_swing(t, lam, a, b) for a, b in win]
    model = [_swing(*ref[1.0], *win[0]), _swing(*ref[TAU_LOW], *win[1]), _swing(*ref[1.0], *win[2])]
    assert live[1] < 0.7 * live[0]  # a faster film: a smaller lambda excursion under the load cycle
    assert live[0] == pytest.approx(model[0], rel=1e-9)  # before any change: the model's run itself
    assert live[1] == pytest.approx(model[1], rel=0.05)
    # back at tau 1 s the film refills and the lambda controller re-centres over several seconds:
    # whatever the load cycle's phase at the switch, the swing is within 5 % of the model's by then
    # (simulated for switch times over one cycle), checked with 8 %
    assert live[2] == pytest.approx(model[2], rel=0.08)
    assert live[2] == pytest.approx(live[0], rel=0.08)  # the reference page restored the swing


def test_calibration_group_in_the_mdf4_and_replay_reproduces_the_run(tuned, tmp_path):
    from bench.cli.__main__ import main
    from bench.xcp.record import read_mdf_group

    out, _ = tuned
    doc = json.loads((out / "run.json").read_text())
    mdf_events = read_mdf_group(out / "measurement.mf4")
    assert [(e["t_s"], e["name"], e["old"], e["new"]) for e in mdf_events] == [
        (e["t_s"], e["name"], e["old"], e["new"]) for e in doc["calibration"]]
    rep = tmp_path / "replay"
    args = ["run", "sine_load", "--quiet", "--out", str(rep), "--rate", "100", "--duration", str(3 * PHASE_S + 0.5)]
    assert main(args + ["--replay-calibration", str(out)]) == 2  # without the recorded --set: refused
    assert main(args + ["--set", SET[0], "--replay-calibration", str(out)]) == 0
    a, b = _read(out), _read(rep)
    for name in ("engine.lambda", "ecu.lambda_sensor", "engine.film_mass_mg", "engine.speed_rpm"):
        np.testing.assert_array_equal(a[name], b[name])
    assert [e["t_s"] for e in json.loads((rep / "run.json").read_text())["calibration"]] == [
        e["t_s"] for e in doc["calibration"]]


@pytest.mark.parametrize("text, says", [
    (b'{"calibration": [', "its run.json is unreadable (JSONDecodeError"),
    (b"\xff\xfe\x00", "its run.json is unreadable (UnicodeDecodeError"),
    (b'{"calibration": [{"t_s": "soon", "name": 3}]}', "calibration record is not a list of"),
    (b'{"calibration": 5}', "calibration record is not a list of"),
])
def test_replay_of_a_corrupt_run_json_is_a_clear_error(text, says, tmp_path, capsys):
    from bench.cli.__main__ import main

    rec = tmp_path / "rec"
    rec.mkdir()
    (rec / "run.json").write_bytes(text)
    assert main(["run", "sine_load", "--quiet", "--out", str(tmp_path / "rep"), "--duration", "1",
                 "--replay-calibration", str(rec)]) == 2
    err = capsys.readouterr().err
    assert f"--replay-calibration {rec}: " in err and says in err and "Traceback" not in err
    assert not (tmp_path / "rep").exists()
