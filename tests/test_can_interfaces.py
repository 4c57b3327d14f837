"""``--can INTERFACE:CHANNEL`` takes any python-can interface, an optional bit rate, python-can's
own configuration; an interface that cannot open is a clear ConfigError before a run (SPEC 17)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from bench.can import CanBridge
from bench.can.interfaces import FROM_PYTHON_CAN_CONFIG, check_bitrate, open_check, parse_spec
from bench.config import ConfigError

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("spec, interface, channel", [
    ("socketcan:vcan0", "socketcan", "vcan0"),
    ("pcan:PCAN_USBBUS1", "pcan", "PCAN_USBBUS1"),
    ("vector:0", "vector", 0),
    ("kvaser:0", "kvaser", 0),
    ("ixxat:0", "ixxat", 0),
    ("slcan:/dev/ttyACM0", "slcan", "/dev/ttyACM0"),
    ("virtual:bench", "virtual", "bench"),
    ("virtual", "virtual", "bench"),
    ("udp_multicast", "udp_multicast", "239.74.163.2"),
    ("udp_multicast:239.74.163.9", "udp_multicast", "239.74.163.9"),
    ("udp_multicast:239.74.163.9:40000", "udp_multicast", "239.74.163.9"),
    ("udp_multicast:[ff15::1]:40000", "udp_multicast", "ff15::1"),
])
def test_any_python_can_interface_and_channel(spec, interface, channel):
    conf = parse_spec(spec)
    assert (conf.interface, conf.channel) == (interface, channel)
    kw = conf.bus_kwargs()
    assert kw["interface"] == interface and kw.get("channel") == channel


def test_options_and_bitrate():
    conf = parse_spec("socketcand:vcan0,host=127.0.0.1,port=29536", bitrate=None)
    assert conf.bus_kwargs() == {"interface": "socketcand", "channel": "vcan0", "host": "127.0.0.1", "port": 29536}
    assert parse_spec("pcan:PCAN_USBBUS1,fd=True", 500000).bus_kwargs() == {
        "interface": "pcan", "channel": "PCAN_USBBUS1", "fd": True, "bitrate": 500000}
    v = parse_spec("virtual:x", "250000")
    assert "bitrate" not in v.bus_kwargs() and "ignored" in v.describe()["bitrate"]  # no bit timing there
    assert parse_spec("udp_multicast:239.74.163.2:40001").options["port"] == 40001
    assert check_bitrate(None) is None and check_bitrate("125000") == 125000
    for bad in ("fast", 0, -500000, 2_000_000, "1e6x"):
        with pytest.raises(ConfigError, match="--can-bitrate"):
            check_bitrate(bad)


@pytest.mark.parametrize("spec, words", [
    ("", "empty interface"),
    ("   ", "empty interface"),
    ("nosuchbus:0", "unknown interface 'nosuchbus'"),
    ("udp_multicast:10.1.2.3", "not a multicast group"),
    ("udp_multicast:239.1.1.1:99999", "port '99999'"),
    ("udp_multicast:239.1.1.1,fd=True,flood=1", "no option flood"),
    ("socketcan:", "socketcan needs a network interface name"),
    ("virtual:bad name", "white space"),
    ("pcan:PCAN_USBBUS1,bitrate=500000", "--can-bitrate"),
    ("pcan:PCAN_USBBUS1,oops", "not KEY=VALUE"),
])
def test_bad_specs_are_config_errors_naming_the_forms(spec, words):
    with pytest.raises(ConfigError) as exc:
        parse_spec(spec)
    assert words in str(exc.value) and "INTERFACE:CHANNEL" in str(exc.value)


@pytest.mark.parametrize("spec, words", [
    ("socketcan:vcan0", "cannot open socketcan channel 'vcan0'"),
    ("pcan:PCAN_USBBUS1", "cannot open pcan channel 'PCAN_USBBUS1'"),
    ("vector:0", "cannot open vector channel 0"),
    ("kvaser:0", "cannot open kvaser channel 0"),
])
def test_an_interface_that_cannot_open_is_a_clear_error(spec, words):
    """No SocketCAN, PEAK, Vector or Kvaser driver here: each is one ConfigError, not a traceback."""
    with pytest.raises(ConfigError) as exc:
        open_check(spec)
    assert words in str(exc.value)


def test_open_check_opens_what_works_and_the_bridge_takes_its_config():
    conf = open_check("virtual:probe", 500000)
    assert conf.interface == "virtual"
    with CanBridge(conf) as bridge:
        assert bridge.config is conf and bridge.bus is not None
    assert open_check("udp_multicast:239.74.163.2:40002").interface == "udp_multicast"


@pytest.fixture
def no_python_can_config(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))
    for k in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setattr("can.util.CONFIG_FILES", [str(tmp_path / n) for n in ("can.conf", ".can", ".canrc")])
    return tmp_path


def test_without_a_value_python_cans_environment_configuration_is_used(no_python_can_config, monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "fromenv")
    conf = open_check(None)
    assert (conf.interface, conf.channel) == ("virtual", "fromenv") and "python-can" in conf.source
    assert parse_spec(FROM_PYTHON_CAN_CONFIG).channel == "fromenv"


def test_without_a_value_the_canrc_file_is_used(no_python_can_config):
    (no_python_can_config / ".canrc").write_text("[default]\ninterface = virtual\nchannel = fromfile\nbitrate = 250000\n")
    conf = parse_spec(FROM_PYTHON_CAN_CONFIG)
    assert (conf.interface, conf.channel, conf.bitrate) == ("virtual", "fromfile", 250000)
    (no_python_can_config / ".canrc").write_text("[default]\ninterface = udp_multicast\nchannel = 239.74.163.7\nport = 40003\n")
    conf = parse_spec(FROM_PYTHON_CAN_CONFIG, bitrate=125000)
    assert (conf.channel, conf.options["port"], conf.network_interface) == ("239.74.163.7", 40003, None)  # still lo


def test_without_any_python_can_configuration_the_error_says_what_to_set(no_python_can_config):
    with pytest.raises(ConfigError) as exc:
        open_check(None)
    assert "CAN_INTERFACE" in str(exc.value) and "~/.canrc" in str(exc.value)


def test_monitor_cli_rejects_bad_options_with_exit_2():
    for args, words in ((["--duration", "-1"], "--duration -1.0: must be > 0"),
                        (["--duration", "inf"], "--duration inf"),
                        (["--refresh-Hz", "0"], "--refresh-Hz"),
                        (["--can", "socketcan:vcan0"], "cannot open socketcan"),
                        (["--can", "virtual", "--can-bitrate", "fast"], "--can-bitrate")):
        r = subprocess.run([sys.executable, "-m", "bench.cli", "can", "monitor", "--once", *args], capture_output=True,
                           text=True, cwd=ROOT, timeout=60)
        assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)
