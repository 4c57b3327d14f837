"""Optional compilation of the numeric cores with numba.

The cores are written as plain loops over floats and arrays so that numba can
compile them; with ``BENCH_NO_JIT=1`` (or without numba) they run as ordinary
Python, with the same results.
"""

from __future__ import annotations

import os

try:  # pragma: no cover - exercised by whichever environment runs
    if os.environ.get("BENCH_NO_JIT") == "1":
        raise ImportError
    from numba import njit as _numba_njit

    def njit(*args, **kwargs):
        return _numba_njit(*args, **kwargs)

    JIT = True
except ImportError:  # pragma: no cover

    def njit(*args, **kwargs):
        if len(args) == 1 and callable(args[0]) and not kwargs:
            return args[0]
        return lambda f: f

    JIT = False
