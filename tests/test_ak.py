"""The analyser and sampler over AK: framing (in process) and a plain socket client in another
process against a real ``bench run --ak`` (zero, span, valve, bag, garbage, error telegrams, counts)."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bench.ak.device import COMMANDS, VERDICTS
from bench.ak.server import parse_spec
from bench.ak.telegram import ETX, MAX_TELEGRAM, STX, Deframer, answer, parse, request
from bench.config import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def test_deframer_drops_garbage_and_bounds_a_telegram():
    d = Deframer()
    good = request("ASTZ", 0)
    out = d.feed(b"hello" + good[:5])  # garbage, then half a telegram
    assert out == [] and d.garbage_bytes == 5
    out = d.feed(good[5:] + b"\x02 AKON" + good)  # an unfinished telegram cut by a new STX
    assert out == [good[1:-1], good[1:-1]]
    assert d.garbage_bytes == 5 + len(b"\x02 AKON")
    out = d.feed(bytes((STX,)) + b"A" * (MAX_TELEGRAM + 50) + bytes((ETX,)) + good)
    assert out == [good[1:-1]] and d.overlong == 1


def test_parse_and_answer_format():
    r = parse(request("EVAL", 0, "0.4", "falling")[1:-1])
    assert (r.code, r.channel, r.data) == ("EVAL", 0, ("0.4", "falling"))
    assert parse(b" AKON K3").channel == 3
    assert parse(b" AKON").code == "????"  # shorter than 10 bytes with STX/ETX
    assert parse(b" akon K0").code == "????"  # not four capitals
    assert parse(b" AKON X0").channel is None
    assert answer("ASTZ", 0, "SREM", "STBY") == b"\x02 ASTZ 0 SREM STBY\x03"
    assert answer("SREM", 12) == b"\x02 SREM 9\x03"  # the status is one digit


def test_spec_is_loopback_unless_named():
    assert parse_spec("tcp") == ("127.0.0.1", 7072)
    assert parse_spec("tcp:0") == ("127.0.0.1", 0)
    assert parse_spec("tcp:0.0.0.0:9000") == ("0.0.0.0", 9000)
    for bad in ("udp:1", "tcp:x", "tcp:70000", "tcp:a:b:c"):
        with pytest.raises(ConfigError, match="--ak"):
            parse_spec(bad)


def test_every_function_code_is_documented():
    page = (ROOT / "docs" / "ak.md").read_text()
    for c in COMMANDS:
        assert f"`{c.code}`" in page, c.code


# ----------------------------------------------------------------------------- a real run
CLIENT = r'''
import json, socket, sys, time
STX, ETX = b"\x02", b"\x03"
s = socket.create_connection(("127.0.0.1", int(sys.argv[1])), timeout=20)
buf = b""
sent = 0
def read():
    global buf
    while ETX not in buf:
        chunk = s.recv(4096)
        if not chunk:
            raise SystemExit("closed")
        buf += chunk
    i = buf.index(ETX)
    body, buf = buf[buf.index(STX) + 1:i], buf[i + 1:]
    return body.decode().split()
def ask(text, raw=None):
    global sent
    s.sendall(raw if raw is not None else STX + b" " + text.encode() + ETX)
    sent += 1
    return read()
def wait_idle():
    while ask("ASTZ K0")[3] in ("SNGA", "SEGA"):
        time.sleep(0.05)
out = {}
out["manual_refused"] = ask("SVOP K0")
out["srem"] = ask("SREM K0")
out["strg_off"] = ask("STRG K0 0")
out["sbrs"] = ask("SBRS K0")
out["bag_empty"] = ask("ABAG K0")
out["svop"] = ask("SVOP K0")
time.sleep(0.3)
while float(ask("AVAL K0")[3]) != 0.0 or float(ask("ABAG K0")[2]) == 0.0:  # until the opening is over
    time.sleep(0.05)
out["bag_full"] = ask("ABAG K0")
out["zero"] = ask("SNGA K0")
out["busy"] = ask("SVOP K0")
out["akon_busy"] = ask("AKON K0")
wait_idle()
out["sega"] = ask("SEGA K0")
wait_idle()
out["akal"] = ask("AKAL K0")
out["bag_after_span"] = ask("ABAG K0")
out["akon"] = ask("AKON K0")
out["akon_k2"] = ask("AKON K2")
out["bad_channel"] = ask("AKON K7")
out["no_channel"] = ask("ASTZ XX")
out["unknown"] = ask("ZZZZ K0")
out["eval_bad"] = ask("EVAL K0 99 rising")
out["eval_edge"] = ask("EVAL K0 0.4 sideways")
out["eval"] = ask("EVAL K0 0.4 falling")
out["aval"] = ask("AVAL K0")
out["stby"] = ask("STBY K0")
out["akon_stby"] = ask("AKON K0")
s.sendall(b"\xff\x00garbage\r\n")  # garbage alone: no answer
s.sendall(STX + b"x" * 400 + ETX)  # an overlong telegram: dropped, no answer
out["short"] = ask(None, STX + b" AK" + ETX)
out["after_garbage"] = ask("ASTZ K0")
out["sent"] = sent
print(json.dumps(out))
'''


@pytest.fixture(scope="module")
def ak_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("ak") / "run"
    cmd = [sys.executable, "-m", "bench.cli", "run", "tes_rising", "--ak", "tcp:0", "--out", str(run_dir),
           "--speed", "10", "--dt", "0.01", "--rate", "10", "--duration", "600",
           "--set", "faults.analyzer_span.enabled=true", "--set", "faults.analyzer_span.start_s=0",
           "--set", "faults.analyzer_span.duration_s=10000", "--set", "faults.analyzer_span.error=0.05"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    port = None
    lines = []
    for line in proc.stderr:  # (the compile of a first run may take a minute)
        lines.append(line)
        m = re.search(r"AK server on tcp 127\.0\.0\.1:(\d+)", line)
        if m:
            port = int(m.group(1))
            break
    assert port, "".join(lines)
    client = subprocess.run([sys.executable, "-c", CLIENT, str(port)], capture_output=True, text=True, timeout=300)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert client.returncode == 0, client.stderr + err
    doc = json.loads((run_dir / "run.json").read_text())
    return json.loads(client.stdout), doc, proc.returncode


def test_ak_client_in_another_process(ak_run):
    a, doc, rc = ak_run
    assert rc == 130 and doc["outcome"] == "interrupted"  # stopped by SIGINT after the client was done
    assert a["manual_refused"] == ["SVOP", "0", "SMAN"]  # control commands need SREM
    assert a["srem"] == ["SREM", "0"] and a["strg_off"] == ["STRG", "0"] and a["sbrs"] == ["SBRS", "0"]
    assert a["bag_empty"][:6] == ["ABAG", "0", "0", "0", "0", "0"] and a["bag_empty"][6:] == ["-"] * 5
    # one opening of 0.5 s filled the bag with exhaust (CO2 of a stoichiometric SI engine: 12-15 % dry)
    vol, fill, over, openings, co, co2, hc, nox, o2 = map(float, a["bag_full"][2:])
    assert vol > 0 and openings == 1 and over == 0
    assert 12.0 * 1.05 < co2 < 15.5 * 1.05 and co >= 0 and 0 <= o2 < 5
    # zero: acknowledged, then busy until it is done
    assert a["zero"] == ["SNGA", "0"] and a["busy"] == ["SVOP", "0", "BS"] and a["akon_busy"] == ["AKON", "0", "BS"]
    # span with the 5 % span fault on: deviation 5 %, accepted, the AK readings corrected by 1/1.05
    z, d = a["akal"][2:7], a["akal"][7:]
    assert [float(x) for x in z] == [0.0] * 5 and [float(x) for x in d] == pytest.approx([5.0] * 5, abs=1e-6)
    before, after = (list(map(float, a[k][6:])) for k in ("bag_full", "bag_after_span"))
    assert after == pytest.approx([b / 1.05 for b in before], rel=1e-5)
    assert a["akon"][:2] == ["AKON", "0"] and len(a["akon"]) == 7 and a["akon_k2"][:2] == ["AKON", "0"]
    assert 10.0 < float(a["akon_k2"][2]) < 16.0 and len(a["akon_k2"]) == 3  # K2: CO2 %
    assert a["bad_channel"] == ["AKON", "0", "NA"] and a["no_channel"] == ["ASTZ", "0", "NA"]
    assert a["unknown"] == ["????", "0"] and a["short"] == ["????", "0"]
    assert a["eval_bad"] == ["EVAL", "0", "DF", "open_duration_s"] and a["eval_edge"] == ["EVAL", "0", "DF", "edge"]
    assert a["eval"] == ["EVAL", "0"] and a["aval"][5:] == ["0", "0.4", "falling"]
    assert a["stby"] == ["STBY", "0"] and a["akon_stby"] == ["AKON", "0", "STBY"]
    assert a["after_garbage"] == ["ASTZ", "0", "SREM", "STBY"]  # garbage did not stop the server


def test_ak_counts_add_up_in_run_json(ak_run):
    a, doc, _ = ak_run
    ak = doc["sinks"]["ak"]
    assert doc["configuration"]["run"]["ak"] == "tcp:0"
    assert ak["telegrams"] == ak["answers"] == a["sent"] == sum(ak["verdicts"].values())
    assert set(ak["verdicts"]) == set(VERDICTS) and sum(ak["codes"].values()) == a["sent"]
    assert ak["verdicts"]["unknown"] == 2 and ak["verdicts"]["bad_channel"] == 2 and ak["verdicts"]["bad_data"] == 2
    assert ak["verdicts"]["manual"] == 1 and ak["verdicts"]["busy"] == 2 and ak["verdicts"]["standby"] == 1
    assert ak["garbage_bytes"] == len(b"\xff\x00garbage\r\n") and ak["overlong"] == 1
    assert ak["connections"] == 1 and ak["error_status"] == 0
    kinds = [c["kind"] for c in ak["calibrations"]]
    assert kinds == ["zero", "span"] and ak["calibrations"][1]["accepted"] is True
    assert ak["span_correction"] == pytest.approx(1 / 1.05)
