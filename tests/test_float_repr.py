"""bench.numerics.float_repr: compiled CSV cells are exactly Python's repr(float)."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

from bench.daq.writers import Channel, CsvWriter, Layout
from bench.numerics import float_repr
from bench.numerics.float_repr import MAX_CELL_BYTES, format_rows


def _compiled(a: np.ndarray) -> bytes:
    a = np.ascontiguousarray(a, dtype=np.float64)
    buf = np.empty(a.size * MAX_CELL_BYTES + len(a), np.uint8)
    return buf[: format_rows(a.view(np.uint64), buf)].tobytes()


def _python(a: np.ndarray) -> bytes:
    return "".join(",".join("" if v != v else repr(v) for v in row) + "\n" for row in a.tolist()).encode()


SPECIAL = [0.0, -0.0, 1.0, -1.0, 0.1, 0.2, 0.3, 1 / 3, 2 / 3, 1.5, 2.675, 4.35, 100.0, 123.456,
           1e-4, 1e-5, 9.999e-5, 0.00012, 1e15, 1e16, 9999999999999998.0, 1e17, 1e22, 1e23, 123456789012345678.0,
           2.0**53, 2.0**53 + 2, 2.0**63, 2.0**64, 2.0**-1074, 5e-324, 2.2250738585072014e-308,
           2.225073858507201e-308, 1.7976931348623157e308, sys.float_info.epsilon, math.pi, math.e,
           math.inf, -math.inf, math.nan, 1e-300, 1e300, 299792458.0, 0.05, 1e-7, 5e-5, 65535.0]


def test_special_values_match_repr():
    a = np.array(SPECIAL).reshape(-1, 1)
    assert _compiled(a) == _python(a)
    assert _compiled(np.array([[math.nan, 1.0, math.nan]])) == b",1.0,\n"


@pytest.mark.parametrize("seed", [1, 2])
def test_random_bit_patterns_match_repr(seed):
    """Every kind of float64: subnormals, huge, tiny, both signs (random bits), 400k each seed."""
    rng = np.random.default_rng(seed)
    bits = rng.integers(0, 2**64 - 1, size=400_000, dtype=np.uint64, endpoint=True)
    a = bits.view(np.float64).reshape(-1, 8)
    assert _compiled(a) == _python(a)


def test_measurement_like_values_match_repr():
    """Few-digit readings, integers, powers of ten and physics-like values."""
    rng = np.random.default_rng(3)
    parts = [rng.normal(1000.0, 300.0, 50_000), np.round(rng.normal(0.0, 1e6, 50_000), 3),
             rng.integers(-10**6, 10**6, 50_000) * 10.0 ** rng.integers(-25, 25, 50_000),
             np.repeat(10.0 ** np.arange(-30, 31), 10), rng.random(50_000) * 1e-3]
    for p in parts:
        a = p.reshape(-1, 1)
        assert _compiled(a) == _python(a)


def test_csv_writer_text_is_the_same_compiled_and_in_python(tmp_path, monkeypatch):
    from datetime import datetime, timezone

    lay = Layout(logger=(Channel("a", "-", ""), Channel("b", "-", "")), analyzer=(Channel("analyzer.x", "%", ""),),
                 rate_Hz=20.0, analyzer_rate_Hz=1.0, start_time_utc=datetime(2024, 1, 1, tzinfo=timezone.utc))
    texts = []
    for compiled in (True, False):
        monkeypatch.setattr(float_repr, "COMPILED", compiled and float_repr.COMPILED)
        w = CsvWriter(tmp_path / f"{compiled}.csv")
        w.open(lay)
        for k in range(50):
            t = k / 20
            if k % 20 == 0:
                w.write_analyzer(t, [0.1 * k])
            w.write_logger(t, [t / 3, math.nan if k % 7 == 0 else -1e-7 * k])
        w.close("completed")
        texts.append((tmp_path / f"{compiled}.csv").read_text())
    assert texts[0] == texts[1]
    lines = texts[0].splitlines()
    assert lines[0] == "time_s,a,b,analyzer.x" and lines[1] == "0.0,0.0,,0.0"
    assert lines[8] == f"0.35,{0.35 / 3!r},,0.0"  # k = 7: b is NaN, an empty cell
    assert lines[21] == f"1.0,{1 / 3!r},{-1e-7 * 20!r},2.0" == "1.0,0.3333333333333333,-2e-06,2.0"
