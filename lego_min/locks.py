"""Two guards for commands that write into a folder with several processes.

`FolderLock`: one writer per folder. Two `lego-min collect` (or two feature builds) into one folder would
interleave their episodes; the second one is refused with the other's pid and command line. The lock is an
flock on a small file, so the kernel releases it when its holder dies, however it dies: there are no stale
locks to clean up after a kill.

`die_with_parent`: the initializer of every worker pool. A worker whose parent is killed (SIGKILL, or the
SIGTERM a preempted cluster job gets) is killed too, instead of writing on into a folder a rerun is about to
use (Linux's PR_SET_PDEATHSIG; elsewhere nothing happens).
"""

from __future__ import annotations

import ctypes
import fcntl
import os
import signal
import sys
import time
from pathlib import Path

from lego_min.errors import FolderBusyError  # raised here; callers import it from either place


class FolderLock:
    def __init__(self, folder: Path, what: str):
        self.path = Path(folder) / f".{what.replace(' ', '-')}.lock"
        self.what = what
        self._handle = None

    def __enter__(self):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        handle = open(self.path, "a+")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "another process"
            handle.close()
            raise FolderBusyError(f"{self.path.parent} is being written by {holder}; wait for it to finish or stop it, "
                                  f"then run again (two {self.what} runs into one folder would mix their output)") from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"pid {os.getpid()} ({' '.join(sys.argv) or 'python'}), since {time.strftime('%H:%M:%S')}")
        handle.flush()
        self._handle = handle
        return self

    def __exit__(self, *exc):
        if self._handle is not None:
            self._handle.seek(0)
            self._handle.truncate()
            fcntl.flock(self._handle, fcntl.LOCK_UN)
            self._handle.close()
            self._handle = None


PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int) -> None:
    """Ask the kernel to SIGKILL this process when its parent dies. A pool initializer:
    `Pool(n, initializer=die_with_parent, initargs=(os.getpid(),))`."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        except OSError:
            return
        if os.getppid() != parent_pid:  # the parent died before the request took effect
            os._exit(1)
