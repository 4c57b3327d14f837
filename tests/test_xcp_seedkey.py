"""Seed & key of the XCP slave (SPEC 23, 14): calibration locked until UNLOCK, a plug-in algorithm."""

from __future__ import annotations

import struct

import pytest

from bench.config import ConfigError
from bench.assembly import Bench
from bench.params import load_params
from bench.xcp.protocol import Cmd, Err, Resource
from bench.xcp.seedkey import HmacSha256Key, load_plugin
from bench.xcp.slave import XcpSlave


@pytest.fixture(scope="module")
def bench():
    return Bench(load_params("sine_load"))


def _one(s, *b):
    out = s.handle(bytes(b))
    assert len(out) == 1
    return out[0]


@pytest.mark.parametrize("max_cto", [255, 8])  # UDP; CAN: the 16-byte key in three UNLOCKs
def test_download_refused_while_locked_and_allowed_after_unlock(bench, max_cto):
    plugin = HmacSha256Key("s3cret")
    s = XcpSlave(bench, dt_s=1e-3, max_cto=max_cto, max_dto=max_cto, seed_key=plugin)
    _one(s, Cmd.CONNECT, 0)
    assert _one(s, Cmd.GET_STATUS)[2] == Resource.CAL_PAG  # protected
    a = s.characteristic_address("brake.kp_per_rpm")
    write = (Cmd.SET_MTA, 0, 0, 0, *struct.pack("<I", a))
    assert _one(s, *write) == b"\xff"
    assert _one(s, Cmd.DOWNLOAD, 4, 1, 2, 3, 4) == bytes([0xFE, Err.ACCESS_LOCKED])
    assert _one(s, Cmd.SET_CAL_PAGE, 0x03, 0, 1) == bytes([0xFE, Err.ACCESS_LOCKED])
    r = _one(s, Cmd.GET_SEED, 0, Resource.CAL_PAG)
    seed = r[2:2 + r[1]]
    assert len(seed) == r[1] > 0
    key = plugin.key(Resource.CAL_PAG, seed)
    room = max_cto - 2
    remaining = len(key)
    while key:
        part, key = key[:room], key[room:]
        r = _one(s, Cmd.UNLOCK, remaining, *part)
        remaining -= len(part)
    assert r == bytes([0xFF, 0])  # nothing protected any more
    assert _one(s, Cmd.GET_SEED, 0, Resource.CAL_PAG) == bytes([0xFF, 0])  # unprotected: seed length 0
    assert _one(s, *write) == b"\xff"
    kp = 0.002 + max_cto * 1e-6  # (the module's bench is shared: a value it does not have yet)
    assert _one(s, Cmd.DOWNLOAD, 4, *struct.pack("<d", kp)[:4]) == b"\xff"  # (staged: half a FLOAT64)
    assert _one(s, Cmd.DOWNLOAD, 4, *struct.pack("<d", kp)[4:]) == b"\xff"
    s.on_step(0.001)
    assert s.calibration_log[-1]["name"] == "brake.kp_per_rpm" and s.calibration_log[-1]["new"] == kp
    assert float(bench.parts["brake"].constants.kp_per_rpm) == kp
    # a new session is locked again
    _one(s, Cmd.DISCONNECT)
    _one(s, Cmd.CONNECT, 0)
    assert _one(s, Cmd.GET_STATUS)[2] == Resource.CAL_PAG


def test_a_wrong_key_ends_the_session(bench):
    s = XcpSlave(bench, dt_s=1e-3, seed_key=HmacSha256Key("s3cret"))
    _one(s, Cmd.CONNECT, 0)
    _one(s, Cmd.GET_SEED, 0, Resource.CAL_PAG)
    assert _one(s, Cmd.UNLOCK, 16, *bytes(16)) == bytes([0xFE, Err.ACCESS_LOCKED])
    assert not s.connected and s.handle(bytes([Cmd.GET_STATUS])) == []
    assert s.errors["ACCESS_LOCKED"] == 1


def test_plugins_by_name(tmp_path, monkeypatch):
    assert isinstance(load_plugin("hmac:abc"), HmacSha256Key)
    (tmp_path / "my_lab_key.py").write_text(
        "def key_plus_one(resource, seed):\n    return bytes((b + 1) & 0xFF for b in seed)\n\n"
        "class Xor:\n    def key(self, resource, seed):\n        return bytes(b ^ 0x5A for b in seed)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    p = load_plugin("my_lab_key:key_plus_one")  # a function
    assert p.key(1, b"\x01\xff") == b"\x02\x00" and p(1, b"\x01") == b"\x02"
    assert load_plugin("my_lab_key:Xor").key(1, b"\x00") == b"\x5a"  # a class, instantiated
    for bad in ("hmac:", "nothing", "no_such_module_x:f", "bench.xcp.seedkey:nope"):
        with pytest.raises(ConfigError):
            load_plugin(bad)


def test_pyxcp_cond_unlock_with_the_plugin(bench):
    pytest.importorskip("pyxcp")
    from pyxcp.types import XcpResponseError

    from bench.xcp.pyxcp_master import udp_master
    from bench.background import BackgroundRun

    plugin = HmacSha256Key("s3cret")
    run = BackgroundRun(load_params("sine_load"), speed="realtime", duration_s=600.0, write_files=False,
                        xcp_seed_key=plugin)
    try:
        a = run.server.slave.characteristic_address("engine.wall_wetting.tau_s")
        with udp_master(run.port, seed_key=plugin) as x:
            x.connect()
            assert x.getCurrentProtectionStatus()["calpag"]
            with pytest.raises(XcpResponseError, match="ACCESS_LOCKED"):
                x.shortDownload(a, 0, struct.pack("<d", 0.5))
            x.cond_unlock("calpag")
            assert not x.getCurrentProtectionStatus()["calpag"]
            x.shortDownload(a, 0, struct.pack("<d", 0.5))
            x.disconnect()
    finally:
        run.stop()
        run.join()
