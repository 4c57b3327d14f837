"""What a HIL user sets on a Linux bench for a paced run: a real-time scheduling priority
(SCHED_FIFO), a CPU to run on (affinity) and locked memory (mlockall).

Each is applied to the loop's thread where the system permits it; where it does not, the run goes
on with a warning that names the missing permission, and the run records what was in effect
(``run.json`` -> ``loop.realtime``). :func:`restore` undoes all of it after the run.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import warnings
from dataclasses import dataclass, field

from bench.config import ConfigError

MCL_CURRENT, MCL_FUTURE = 1, 2  # <sys/mman.h>


@dataclass
class RealtimeSettings:
    rt_priority: int | None = None  # asked for
    cpu: int | None = None
    lock_memory: bool = False
    in_effect: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    _saved: dict = field(default_factory=dict, repr=False)

    def as_dict(self) -> dict:
        return {"asked": {"rt_priority": self.rt_priority, "cpu": self.cpu, "lock_memory": self.lock_memory},
                "in_effect": dict(self.in_effect), "warnings": list(self.warnings)}


def check(rt_priority: int | None, cpu: int | None) -> None:
    """Bad values are a ConfigError before the run (a permission the system lacks is not: see apply)."""
    if rt_priority is not None:
        lo, hi = (os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)) \
            if hasattr(os, "SCHED_FIFO") else (1, 99)
        if not lo <= rt_priority <= hi:
            raise ConfigError(f"--rt-priority {rt_priority}: SCHED_FIFO priorities are {lo}..{hi}")
    if cpu is not None:
        cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else list(range(os.cpu_count() or 1))
        if cpu not in cpus:
            raise ConfigError(f"--cpu {cpu}: this process may run on CPUs {', '.join(map(str, cpus))}")


def _warn(s: RealtimeSettings, text: str) -> None:
    s.warnings.append(text)
    warnings.warn(text, RuntimeWarning, stacklevel=3)


def apply(rt_priority: int | None = None, cpu: int | None = None, lock_memory: bool = False) -> RealtimeSettings:
    """Apply what is asked to the calling thread (the loop's); returns what took effect."""
    s = RealtimeSettings(rt_priority, cpu, lock_memory)
    if rt_priority is not None:
        try:
            s._saved["sched"] = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
            s.in_effect["rt_priority"] = rt_priority
        except (PermissionError, OSError) as e:
            _warn(s, f"--rt-priority {rt_priority}: SCHED_FIFO not permitted ({e.strerror or e}); it needs "
                     "CAP_SYS_NICE (root) or an rtprio limit (ulimit -r, /etc/security/limits.conf); the loop runs at "
                     "normal priority")
    if cpu is not None:
        try:
            s._saved["affinity"] = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {cpu})
            s.in_effect["cpu"] = cpu
        except OSError as e:
            _warn(s, f"--cpu {cpu}: affinity not set ({e.strerror or e})")
    if lock_memory:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            s.in_effect["memory_locked"] = True
            s._saved["mlock"] = libc
        else:
            err = ctypes.get_errno()
            _warn(s, f"--lock-memory: mlockall failed ({os.strerror(err)}); it needs CAP_IPC_LOCK or a memlock limit "
                     "large enough for the process (ulimit -l)")
    return s


def restore(s: RealtimeSettings) -> None:
    """Undo what :func:`apply` did (scheduler, affinity, locked memory)."""
    if "sched" in s._saved:
        policy, prio = s._saved["sched"]
        try:
            os.sched_setscheduler(0, policy, os.sched_param(prio))
        except OSError:
            pass
    if "affinity" in s._saved:
        try:
            os.sched_setaffinity(0, s._saved["affinity"])
        except OSError:
            pass
    if "mlock" in s._saved:
        s._saved["mlock"].munlockall()
