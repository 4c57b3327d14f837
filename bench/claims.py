"""Output folders claimed by one process at a time (``bench run``, ``review``, ``compare``,
``validate``, the sweeps, ``bench map``).

:func:`claim_dir` makes the folder with an exclusive create when it is new, then locks it
(``fcntl.flock`` on the folder itself, so the lock leaves no file behind) for as long as this
process writes there; a second process (or another thread of this one) asking for the same folder
while it is held gets a ConfigError naming the folder and the process holding it, before it
writes anything. A claim ends with :func:`release_dir` (a run's end in run.json, a command's end),
and always with its process: the kernel drops the lock when the process dies, SIGKILL included.
:func:`check_out_path` refuses, before anything is made, a name longer than the file system
allows, a dangling symbolic link and a folder someone else holds.

(Light on purpose: every command's parser imports it.)
"""

from __future__ import annotations

import fcntl
import os
import threading
from pathlib import Path

from bench.config import ConfigError

NAME_MAX_BYTES = 255  # the longest file or folder name Linux file systems take (NAME_MAX)
PATH_MAX_BYTES = 4095  # the longest path (PATH_MAX, less its NUL)
_CLAIMS: dict[str, tuple[int, threading.Thread]] = {}  # claimed folder -> (the locked descriptor, its thread)
_CLAIMS_LOCK = threading.Lock()


def check_out_path(path: Path | str, option: str = "--out") -> Path:
    """ConfigError for an output path that no folder can be made at: a name component longer than
    ``NAME_MAX_BYTES``, a path longer than ``PATH_MAX_BYTES``, a symbolic link to nothing, or a
    folder another process (or another thread of this one) holds (:func:`claim_dir`)."""
    path = Path(path)
    for part in path.parts:
        n = len(os.fsencode(part))
        if n > NAME_MAX_BYTES:
            raise ConfigError(f"{option} {str(path)[:80]}...: the name {part[:40]!r}... is {n} bytes long; a file or "
                              f"folder name may have at most {NAME_MAX_BYTES} bytes (the file system's limit); "
                              "give a shorter name")
    if len(os.fsencode(str(path.absolute()))) > PATH_MAX_BYTES:
        raise ConfigError(f"{option} {str(path)[:80]}...: the path is longer than {PATH_MAX_BYTES} bytes (the "
                          "system's limit); give a shorter one")
    if path.is_symlink() and not path.exists():
        raise ConfigError(f"{option} {path}: a symbolic link to {os.readlink(path)!s}, which does not exist; create "
                          "the folder it points to, remove the link, or give another folder")
    holder = claim_holder(path)
    if holder is not None:
        raise _held(option, path, holder)
    return path


def _lock_pid(fd: int) -> int | None:
    """The process holding a flock on the file open at ``fd`` (from /proc/locks), if Linux says."""
    st = os.fstat(fd)
    dev = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    try:
        with open("/proc/locks", encoding="ascii", errors="replace") as fh:
            for line in fh:
                f = line.split()
                if len(f) >= 6 and f[1] == "FLOCK" and f[5] == dev and f[4].isdigit():
                    return int(f[4])
    except OSError:
        pass
    return None


def claim_holder(path: Path | str) -> str | None:
    """Who holds ``path`` (:func:`claim_dir`) other than the calling thread: "process 1234",
    "another thread of this process", or None when no one (or no such folder)."""
    path = Path(path)
    with _CLAIMS_LOCK:
        mine = _CLAIMS.get(_key(path))
    if mine is not None:
        return None if _ours(mine) else "another thread of this process"
    try:
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return None
    try:
        who = _lock(fd)
        if who is None:
            fcntl.flock(fd, fcntl.LOCK_UN)
        return who
    finally:
        os.close(fd)


def _ours(held: tuple[int, threading.Thread]) -> bool:
    """A claim the calling thread may take on: its own, or one of a thread that has ended."""
    return held[1] is threading.current_thread() or not held[1].is_alive()


def _lock(fd: int) -> str | None:
    """Lock the folder open at ``fd`` (None), or who holds it already ("process 1234")."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        pid = _lock_pid(fd)
        return f"process {pid}" if pid is not None else "another process"
    return None


def _held(option: str, path: Path, who: str) -> ConfigError:
    return ConfigError(f"{option} {path}: {who} holds this folder (it is writing there now); wait for it to end, "
                       "or choose another folder (nothing was written)")


def _key(path: Path) -> str:
    return os.path.realpath(path)


def claim_dir(path: Path | str, option: str = "--out") -> bool:
    """Make ``path`` (exclusive create, parents as needed) unless it is a folder already, and lock
    it for this process (module docstring). Returns whether this call made it. ConfigError when
    another process or thread holds it, or it cannot be made; the calling thread may claim a
    folder it holds again (a sweep going on in its own folder)."""
    path = check_out_path(path, option)
    made = False
    try:
        path.mkdir(parents=True)  # (exclusive: FileExistsError when the folder is there)
        made = True
    except FileExistsError:
        if not path.is_dir():
            raise ConfigError(f"{option} {path}: exists and is not a folder; give a folder for the output") from None
    except OSError as e:
        raise ConfigError(f"{option} {path}: cannot create or write the folder ({e.strerror or e})") from None
    key = _key(path)
    with _CLAIMS_LOCK:
        held = _CLAIMS.get(key)
        if held is not None:
            if not _ours(held):
                raise _held(option, path, "another thread of this process")
            _CLAIMS[key] = (held[0], threading.current_thread())
            return made
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
        who = _lock(fd)
        if who is not None:
            os.close(fd)
            raise _held(option, path, who)
        _CLAIMS[key] = (fd, threading.current_thread())
    return made


def release_dir(path: Path | str) -> None:
    """End this process's claim of ``path`` (no-op when it holds none)."""
    _drop(_key(Path(path)))


def _drop(key: str) -> None:
    with _CLAIMS_LOCK:
        held = _CLAIMS.pop(key, None)
    if held is not None:
        os.close(held[0])  # (closing the descriptor drops the flock)


def release_claims() -> None:
    """End every claim the calling thread holds (a command's end: ``bench.cli.__main__.main``)."""
    me = threading.current_thread()
    with _CLAIMS_LOCK:
        mine = [k for k, (_, th) in _CLAIMS.items() if th is me]
    for k in mine:
        _drop(k)
