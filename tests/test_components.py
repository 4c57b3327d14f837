"""The shared checks every part of the bench passes, each part driven alone through its
compiled step (tests/component_harness.py):

* settled at an operating point and stepped with its inputs held there, a part holds still;
* 1 ms and 10 ms steps give the same outputs within a stated tolerance;
* compiled and plain-Python (``BENCH_NO_JIT=1``) steps give the same outputs;
* every part declares what the protocol asks and its records are named.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import component_harness as h
from bench.component import Component
from bench.parts import PARTS

NAMES = h.part_names()


def _close(a: float, b: float, rel: float, abs_: float) -> bool:
    if math.isnan(a) and math.isnan(b):
        return True
    return abs(a - b) <= abs_ + rel * max(abs(a), abs(b))


CYCLE_ONLY = {"hybrid"}  # the drive cycle's own part (tests/test_hybrid.py drives it alone)


def test_the_tes_bench_holds_every_registered_part():
    assert set(NAMES) == {p.name for p in PARTS} - CYCLE_ONLY


def _step_slack(sig: str, dt_s: float) -> float:
    """Gas ages count from the start of the step the gas left the port in (``made_s``) to the end
    of the step, so a stepped age is one step more than a settled one (no step yet)."""
    from bench.signals import BY_NAME

    return dt_s if BY_NAME[sig].unit == "s" else 0.0


@pytest.mark.parametrize("name", NAMES)
def test_a_settled_part_holds_still(name):
    """Inputs held at the settled values for 2 s: the outputs stay where they were after 1 s
    (to 1e-9) and where the part settled (to 1e-6, ages to one step; outputs that are not defined
    before the first step, such as the trigger's learned level, start at zero and are left out)."""
    d = h.drive(name, 1e-3, 2.0, excite=False)
    t = d["t"]
    i1 = t.index(1.0)
    for sig, v in d.items():
        if sig in ("t", "settled"):
            continue
        assert _close(v[i1], v[-1], 1e-9, 1e-12), f"{name}: {sig} moved from {v[i1]!r} (1 s) to {v[-1]!r} (2 s)"
        s0 = d["settled"].get(sig)
        if s0 is not None and s0 != 0.0:
            assert _close(s0, v[-1], 1e-6, 1e-9 + _step_slack(sig, 1e-3)), \
                f"{name}: {sig} settled at {s0!r}, {v[-1]!r} after 2 s"


# outputs that switch (0/1 flags, counters, modes) are not compared across step sizes
def _continuous(sig: str) -> bool:
    return not h.is_flag(sig) and sig not in ("valve.openings",)


@pytest.mark.parametrize("name", NAMES)
def test_1ms_and_10ms_steps_agree(name):
    """Inputs moved by 5 % sines at 0.5 Hz for 3 s: at every 0.1 s after the first 0.3 s, each
    continuous output at 10 ms lies within 3 % of its excursion (plus 0.2 % of its value, plus the
    lambda meter's display digit) of the 1 ms one."""
    a = h.drive(name, 1e-3, 3.0, excite=True)
    b = h.drive(name, 1e-2, 3.0, excite=True)
    assert a["t"] == b["t"]
    keep = [k for k, t in enumerate(a["t"]) if t > 0.3]
    for sig in a:
        if sig in ("t", "settled") or not _continuous(sig):
            continue
        va, vb = np.array(a[sig]), np.array(b[sig])
        if np.all(np.isnan(va)) and np.all(np.isnan(vb)):
            continue
        span = float(np.nanmax(va) - np.nanmin(va))
        tol = (0.03 * span + 2e-3 * np.abs(va[keep]) + (1e-3 if sig == "lambda_meter.lambda" else 1e-12)
               + _step_slack(sig, 1e-2))
        err = np.abs(va[keep] - vb[keep])
        assert np.all(err <= tol), f"{name}: {sig} differs by up to {err.max():.3g} (tolerance {np.min(tol):.3g})"


def test_compiled_and_plain_python_steps_agree():
    """Every part, 1 s of excited inputs at 1 ms, once through numba and once as plain Python in a
    BENCH_NO_JIT=1 process: the same outputs to 1e-9 relative."""
    env = dict(os.environ, BENCH_NO_JIT="1")
    r = subprocess.run([sys.executable, str(Path(h.__file__)), "1e-3", "1.0", "excite"], env=env,
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    plain = json.loads(r.stdout)
    for name in NAMES:
        comp = h.drive(name, 1e-3, 1.0, excite=True)
        assert plain[name]["t"] == comp["t"]
        for sig, v in comp.items():
            if sig in ("t", "settled"):
                continue
            for x, y in zip(v, plain[name][sig]):
                assert _close(x, y, 1e-9, 1e-12), f"{name}: {sig}: compiled {x!r}, plain Python {y!r}"


@pytest.mark.parametrize("name", NAMES)
def test_a_part_declares_the_protocol(name):
    part = h.bench().parts[name]
    cls = type(part)
    assert issubclass(cls, Component)
    assert callable(cls.step_callable())
    for d in part.data:
        assert hasattr(part, d), f"{cls.__name__}: data {d!r} is not an attribute"
    if part.signals:
        assert "y" in part.data and set(part.signals) == set(cls.Outputs.names)
    for attr in part.bundles:
        assert attr in part.data
    # named records: numpy attributes of a record (fill, copy, ...) would hide a field of that name
    reserved = set(dir(np.zeros(1, np.dtype([("a", "f8")])).view(np.recarray)[0]))

    def walk(dt, where):
        for f in dt.names or ():
            assert f not in reserved, f"{where}.{f}: a record field may not be named like a numpy attribute"
            if dt[f].names:
                walk(dt[f], f"{where}.{f}")

    for d in part.data:
        v = getattr(part, d)
        if isinstance(v, np.void):
            walk(v.dtype, f"{cls.__name__}.{d}")
