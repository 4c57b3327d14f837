"""Compilation of the numeric cores with numba, and where the compiled code is cached.

``njit(...)`` is ``numba.njit``; with ``BENCH_NO_JIT=1`` (or without numba) it returns the
function itself, so every core runs as ordinary Python with the same results.

The cache. numba checks a cached function against its own source file only, not against the
files of the functions it calls or of the constants it froze in. So the bench keys its whole
cache on the sources instead: ``njit(cache=True)`` caches into
``<cache root>/<sources key>/numba/``, where the key is a hash of every source file that
holds compiled code or its constants (:data:`COMPILED_SOURCES`, plus numba's and Python's
versions). Any change in any of them gives a fresh folder, so a stale entry can never be
loaded; folders of other keys are removed, the newest few kept (another checkout may share
the root). The compiled step loop built from a bench's wiring (``bench.codegen``) is written
as source into ``<cache root>/<key>/loops/`` and cached the same way.

The cache root is ``$BENCH_CACHE_DIR``, else ``$XDG_CACHE_HOME/bench``, else ``~/.cache/bench``.
A root that cannot be written is a warning: the cores are compiled in every process instead.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import sys
import warnings
from pathlib import Path

try:
    import fcntl
except ImportError:  # pragma: no cover - not on Windows: no lock between processes there
    fcntl = None

PACKAGE = Path(__file__).resolve().parent

# folders and files of the package that hold no compiled code and none of its constants
# (tests/test_architecture.py checks that none of them imports this module)
NOT_COMPILED = ("cli", "daq", "can", "review", "sweep", "xcp", "loop.py", "runner.py", "sinks.py", "rerun_sink.py",
                "rt.py", "status.py", "api.py")
KEEP_KEYS = 3  # cache folders of other source versions kept beside the current one
# what a first run in a fresh cache takes to compile (measured: benchmarks/startup.py, cold run, 2 cores)
COMPILE_ESTIMATE = "30-60 s"


def _compiled_sources() -> list[Path]:
    out = []
    for p in sorted(PACKAGE.rglob("*.py")):
        rel = p.relative_to(PACKAGE)
        if rel.parts[0] in NOT_COMPILED or "__pycache__" in rel.parts:
            continue
        out.append(p)
    return out


COMPILED_SOURCES: tuple[Path, ...] = tuple(_compiled_sources())


def sources_key() -> str:
    """A hash of the compiled sources, numba's and Python's versions (the cache folder's name)."""
    h = hashlib.sha256()
    try:
        import numba

        h.update(numba.__version__.encode())
    except ImportError:  # pragma: no cover
        pass
    h.update(sys.version.encode())
    for p in COMPILED_SOURCES:
        h.update(str(p.relative_to(PACKAGE)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def cache_root() -> Path:
    env = os.environ.get("BENCH_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "bench"


KEY = sources_key()


def _prepare_cache() -> Path | None:
    """The current key's folder (created; older keys pruned), or None when it cannot be written."""
    root = cache_root()
    here = root / KEY
    try:
        fresh = not here.exists()
        (here / "numba").mkdir(parents=True, exist_ok=True)
        (here / "loops").mkdir(parents=True, exist_ok=True)
        probe = here / f".probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
        os.utime(here)  # last use: pruning keeps the most recently used keys
        if fresh:
            others = sorted((d for d in root.iterdir() if d.is_dir() and d.name != KEY),
                            key=lambda d: d.stat().st_mtime, reverse=True)
            for d in others[KEEP_KEYS:]:
                shutil.rmtree(d, ignore_errors=True)
        return here
    except OSError as e:
        warnings.warn(f"bench: the compile cache {here} cannot be written ({e}); compiled code is not "
                      "cached and is compiled again in every process (set BENCH_CACHE_DIR to a writable "
                      "folder)", RuntimeWarning, stacklevel=3)
        return None


try:  # pragma: no cover - exercised by whichever environment runs
    if os.environ.get("BENCH_NO_JIT") == "1":
        raise ImportError
    import numba
    from numba import njit as _numba_njit

    JIT = True
except ImportError:  # pragma: no cover
    JIT = False

CACHE_DIR: Path | None = _prepare_cache() if JIT else None
LOOPS_DIR: Path | None = CACHE_DIR / "loops" if CACHE_DIR is not None else None


if JIT:

    def njit(*args, **kwargs):
        """numba.njit; ``cache=True`` caches in this source version's folder (see module doc)."""
        cache = kwargs.pop("cache", False) and CACHE_DIR is not None
        if not cache:
            return _numba_njit(*args, **kwargs)
        func = args[0] if len(args) == 1 and callable(args[0]) else None
        sig = () if func is not None else args

        def decorate(f):
            # numba picks the cache folder when the function is decorated, from config.CACHE_DIR
            old = numba.config.CACHE_DIR
            numba.config.CACHE_DIR = str(CACHE_DIR / "numba")
            try:
                disp = _numba_njit(*sig, cache=True, **kwargs)(f)
            finally:
                numba.config.CACHE_DIR = old
            _tolerate_cache_write_errors(disp)
            _announce_compiling(disp)
            return disp

        return decorate(func) if func is not None else decorate

    _warned_save: list[str] = []
    _announced: list[str] = []

    def _announce_compiling(disp) -> None:
        """The first cache miss of the process (numba is about to compile) prints one line on
        stderr: what happens and about how long it takes (the next processes load the cache)."""
        cache = getattr(disp, "_cache", None)
        load = getattr(cache, "load_overload", None)
        if load is None:
            return

        def load_overload(sig, target_context):
            data = load(sig, target_context)
            if data is None and not _announced:
                _announced.append(disp.py_func.__qualname__)
                print(f"bench: compiling numeric code that is not in the cache yet (once per bench configuration, about "
                      f"{COMPILE_ESTIMATE}; cached in {CACHE_DIR})", file=sys.stderr, flush=True)
            return data

        cache.load_overload = load_overload

    def _tolerate_cache_write_errors(disp) -> None:
        """A cache entry that cannot be written (full disk, a file-size limit, a read-only folder)
        is a warning: the function stays compiled in this process."""
        cache = getattr(disp, "_cache", None)
        save = getattr(cache, "save_overload", None)
        if save is None:
            return

        def save_overload(sig, data):
            try:
                save(sig, data)
            except OSError as e:
                if not _warned_save:
                    warnings.warn(f"bench: could not write the compile cache in {CACHE_DIR} ({e.strerror or e}); "
                                  "compiled code is not cached (the next process compiles again)", RuntimeWarning,
                                  stacklevel=2)
                _warned_save.append(str(e))

        cache.save_overload = save_overload

else:

    def njit(*args, **kwargs):
        if len(args) == 1 and callable(args[0]) and not kwargs:
            return args[0]
        return lambda f: f


def py(f):
    """The plain-Python function behind a (possibly) compiled one."""
    return getattr(f, "py_func", f)


def entry_point(dispatcher, args: tuple):
    """The compiled function of ``dispatcher`` for the types of ``args``, to be called without
    numba's per-call type dispatch (several microseconds for many arguments). Compiles, or loads
    from the cache, on first use; without numba: the function itself.

    Processes that share the cache (test workers, a sweep's points) take turns per function:
    the first compiles and saves it, the others wait and load what it saved, instead of all
    compiling the same code at once (numba writes every cache file whole, by rename, so
    concurrent writers could not corrupt it; they would only waste the time)."""
    if not JIT:
        return dispatcher
    sig = tuple(dispatcher.typeof_pyval(a) for a in args)
    with _compile_lock(dispatcher):
        return dispatcher.compile(sig)


@contextlib.contextmanager
def _compile_lock(dispatcher):
    """An exclusive lock on ``<cache>/locks/<function>.lock`` while the function is compiled or
    loaded (none without a cache folder, or where ``fcntl`` is missing)."""
    if CACHE_DIR is None or fcntl is None:
        yield
        return
    f = dispatcher.py_func
    path = CACHE_DIR / "locks" / f"{f.__module__}.{f.__qualname__}.lock"
    try:
        path.parent.mkdir(exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)
    except OSError:  # a cache folder that stopped being writable: compile unlocked
        yield
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # (releases the lock)
