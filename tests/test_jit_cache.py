"""The compile cache shared by processes (test workers, sweep points): one compiles, the others
wait for it and load what it saved; the first cache miss of a process says so on stderr."""

from __future__ import annotations

import fcntl
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from bench import _jit

pytestmark = pytest.mark.skipif(not _jit.JIT, reason="numba is off (BENCH_NO_JIT=1)")

MODULE = textwrap.dedent('''
    from bench._jit import njit


    @njit(cache=True)
    def cube(x):
        return x * x * x
''')

CHILD = textwrap.dedent('''
    import sys
    sys.path.insert(0, sys.argv[1])
    import shared_cube
    from bench import _jit
    print("ready", flush=True)
    entry = _jit.entry_point(shared_cube.cube, (2.0,))
    d = shared_cube.cube
    print(entry(3.0), d.stats.cache_hits.get(next(iter(d.overloads)), 0), flush=True)
''')


def _env(tmp_path: Path) -> dict[str, str]:
    return dict(os.environ, BENCH_CACHE_DIR=str(tmp_path / "cache"))


def test_a_second_process_waits_for_the_first_compile_and_loads_it(tmp_path):
    (tmp_path / "shared_cube.py").write_text(MODULE)
    env = _env(tmp_path)
    holder = subprocess.run([sys.executable, "-c", "from bench import _jit; print(_jit.CACHE_DIR)"], env=env,
                            capture_output=True, text=True, check=True)
    cache = Path(holder.stdout.strip())
    lock = cache / "locks" / "shared_cube.cube.lock"
    lock.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(lock, os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)  # this test is the process that compiles first
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(tmp_path)], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
        first = subprocess.run([sys.executable, "-c", CHILD.replace("_jit.entry_point", "(lambda d, a: d.compile("
                                "tuple(map(d.typeof_pyval, a))))"), str(tmp_path)], env=env,
                               capture_output=True, text=True, timeout=600)
        assert first.returncode == 0, first.stderr
        assert first.stdout.split()[1:] == ["27.0", "0"]  # compiled (no cache hit), saved
        assert "bench: compiling numeric code that is not in the cache yet" in first.stderr
    finally:
        os.close(fd)  # the lock goes: the waiting process loads what was saved
    out, err = child.communicate(timeout=600)
    assert child.returncode == 0, err
    assert out.split() == ["27.0", "1"]  # a cache hit: it did not compile again
    assert "compiling" not in err
