"""The A2L as calibration tools read it: a2ltool's strict check, pya2ldb's parser and validator
without a warning, identifiers within 32 characters, only the configured bench's objects."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bench import signals as catalogue
from bench.params import load_params
from bench.xcp.a2l import MAX_IDENT, a2l_name, a2l_names, generate
from bench.xcp.calibration import bench_signals, characteristics

EXPERIMENTS = sorted(p.stem for p in (Path(__file__).parent.parent / "bench" / "experiments").glob("*.toml"))
OBJECT = re.compile(r"/begin (MEASUREMENT|CHARACTERISTIC|COMPU_METHOD|COMPU_VTAB|RECORD_LAYOUT|GROUP|MEMORY_SEGMENT)"
                    r" (\S+) \"([^\"]*)\"")


def _a2ltool() -> str | None:
    exe = Path(sys.executable).parent / "a2ltool"
    return str(exe) if exe.exists() else shutil.which("a2ltool")


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_identifiers_fit_are_unique_and_keep_the_full_name(experiment):
    params = load_params(experiment)
    text = generate(params)
    objects = OBJECT.findall(text)
    by_kind: dict[str, list[str]] = {}
    for kind, ident, _ in objects:
        assert len(ident) <= MAX_IDENT, ident
        by_kind.setdefault(kind, []).append(ident)
    for kind, idents in by_kind.items():
        assert len(idents) == len(set(idents)), kind
    longs = {ident: long for kind, ident, long in objects if kind in ("MEASUREMENT", "CHARACTERISTIC")}
    full = [*(n for n in bench_signals(params) if n in catalogue.BY_NAME), *(c.name for c in characteristics(params))]
    for name in full:  # a shortened one names its full name first
        ident = a2l_name(name)
        assert ident == name or longs[ident].startswith(name + ": ")


def test_the_shortening_rule():
    assert a2l_name("engine.speed_rpm") == "engine.speed_rpm"  # fits: unchanged
    assert a2l_name("engine.wall_wetting.tau_speed_exponent") == "eng.ww.tau_speed_exponent"
    assert a2l_name("engine.ecu.lambda_control.ramp_per_s") == "eng.ecu.lc.ramp_per_s"
    assert a2l_name("exhaust.turbine_outlet_temperature_C") == "exh.turbine_outlet_temperature_C"  # 32: enough
    long = "hybrid.fuel_soc_corrected_l_per_100km"  # the last component alone is too long: prefix + CRC-32
    import zlib

    assert a2l_name(long) == f"{long[:25]}_{zlib.crc32(long.encode()) & 0xFFFFFF:06X}" and len(a2l_name(long)) == 32
    with pytest.raises(ValueError, match="for both"):  # two names, one identifier: refused, not renamed silently
        a2l_names(["engine.wall_wetting.tau_speed_exponent", "eng.ww.tau_speed_exponent"])
    every = [s.name for s in catalogue.SIGNALS] + [c.name for e in EXPERIMENTS for c in characteristics(load_params(e))]
    assert len(set(a2l_names(sorted(set(every))).values())) == len(set(every))  # no collision in the whole build


@pytest.mark.parametrize("experiment, absent, present", [
    ("sine_load", ("turbo.", "hybrid.", "diesel."), ("engine.", "ecu.")),
    ("diesel_step", ("hybrid.", "ecu.lambda_sensor"), ("turbo.",)),
    ("cycle", ("turbo.",), ("hybrid.",)),
])
def test_only_the_configured_benchs_measurements(experiment, absent, present):
    text = generate(load_params(experiment))
    names = [i for k, i, _ in OBJECT.findall(text) if k == "MEASUREMENT"]
    assert names
    for prefix in absent:
        assert not [n for n in names if n.startswith(prefix)], prefix
    for prefix in present:
        assert [n for n in names if n.startswith(prefix)], prefix
    have = set(bench_signals(load_params(experiment)))
    assert {a2l_name(n) for n in catalogue.BY_NAME if n in have and not catalogue.BY_NAME[n].bundle} == set(names)


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_a2ltool_strict_check_finds_no_problem(experiment, tmp_path):
    exe = _a2ltool()
    if exe is None:
        pytest.skip("a2ltool is not installed (pip install a2ltool)")
    for variant, kw in (("udp", {}), ("can", {"float32": True}), ("tcp", {"tcp_port": 5556})):
        path = tmp_path / f"{variant}.a2l"
        path.write_text(generate(load_params(experiment), **kw), encoding="latin-1")
        r = subprocess.run([exe, str(path), "--strict", "--check"], capture_output=True, text=True, timeout=60)
        out = r.stdout + r.stderr
        assert r.returncode == 0 and "No problems found" in out and "arning" not in out, (variant, out)
        assert _if_data_kept(exe, path, tmp_path) == path.read_text(encoding="latin-1").count("/begin IF_DATA")
        xcp = subprocess.run([exe, str(path), "--show-xcp"], capture_output=True, text=True, timeout=60).stdout
        port = "5556" if variant == "tcp" else "5555"
        assert f"port: {port}" in xcp and "CAN id master: 0x7F0" in xcp and "address: 127.0.0.1" in xcp, xcp
        assert ("XCP on TCP" in xcp) == (variant == "tcp") and ("XCP on UDP" in xcp) == (variant != "tcp"), xcp


def _if_data_kept(exe: str, path: Path, tmp_path: Path) -> int:
    """How many IF_DATA blocks a2ltool keeps when it removes those the A2ML does not describe."""
    out = tmp_path / "cleaned.a2l"
    subprocess.run([exe, str(path), "--ifdata-cleanup", "--output", str(out)], check=True, capture_output=True,
                   timeout=60)
    return out.read_text(encoding="latin-1").count("/begin IF_DATA")


def test_a2ltool_drops_an_if_data_the_a2ml_does_not_describe(tmp_path):
    """The control for the check above: one misspelt keyword in IF_DATA XCP and a2ltool's cleanup
    removes that block (so a kept count means every IF_DATA parsed against the A2ML)."""
    exe = _a2ltool()
    if exe is None:
        pytest.skip("a2ltool is not installed (pip install a2ltool)")
    text = generate(load_params("sine_load"))
    bad = text.replace('0x0104 5555 ADDRESS "127.0.0.1"', '0x0104 5555 ADDRESZ "127.0.0.1"')
    assert bad != text
    path = tmp_path / "bad.a2l"
    path.write_text(bad, encoding="latin-1")
    assert _if_data_kept(exe, path, tmp_path) == text.count("/begin IF_DATA") - 1


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_pya2ldb_reads_the_if_data_without_a_warning(experiment, tmp_path, capfd):
    pya2l = pytest.importorskip("pya2l")
    from pya2l.api.validate import Validator

    path = tmp_path / "bench.a2l"
    path.write_text(generate(load_params(experiment)), encoding="latin-1")
    capfd.readouterr()
    s = pya2l.import_a2l(str(path), in_memory=True, progress_bar=False, loglevel="WARNING")
    out = "".join(capfd.readouterr())
    assert "Empty AML" not in out and "WARNING" not in out and "ERROR" not in out, out
    assert list(Validator(s)()) == []  # no diagnostic at all


def test_cli_writes_xcp_on_tcp_for_a_tcp_run(tmp_path):
    from bench.cli.__main__ import main

    path = tmp_path / "tcp.a2l"
    assert main(["xcp", "a2l", "sine_load", "--tcp", "--port", "6000", "-o", str(path)]) == 0
    text = path.read_text(encoding="latin-1")
    assert '/begin XCP_ON_TCP_IP\n        0x0104 6000 ADDRESS "127.0.0.1"' in text and "XCP_ON_UDP_IP" not in text.split(
        "/end A2ML")[1]


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_the_signals_from_the_parameters_are_those_of_the_built_parts(experiment):
    """bench_signals(params) (what bench xcp a2l lists, without building a bench) is the set of
    outputs of the parts the bench builds (whatever class a part's build returns)."""
    from bench.assembly import build_parts

    params = load_params(experiment)
    built = {p.signals[f] for p in build_parts(params) if p.Outputs is not None for f in p.Outputs.names}
    assert set(bench_signals(params)) == built | {"loop.jitter_us", "loop.overruns"}
