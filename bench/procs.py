"""Child processes that end with their parent: a sweep's workers, ``bench serve``'s viewer.

A parent killed by SIGKILL (or the out-of-memory killer) runs no clean-up, so its children must
end themselves. On Linux :func:`die_with_parent` asks the kernel for a signal when the parent
ends (``prctl(PR_SET_PDEATHSIG)``, see prctl(2)); the kernel sends it when the *thread* that
started the child ends, so a child must be started by a thread that lives as long as the child
should. Elsewhere it does nothing (False).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent(sig: int = signal.SIGKILL, parent_pid: int | None = None) -> bool:
    """In a child process: ``sig`` when the parent ends (module docstring). ``parent_pid``: the
    parent it was started by; if that one is already gone (it died before the request took
    effect), the child exits at once. False where the platform has no such request."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
            return False
    except (OSError, AttributeError):
        return False
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(1)  # (the parent died before the request: nothing will send the signal)
    return True
