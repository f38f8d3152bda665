"""Two guards for commands that write into a folder with several processes.

`FolderLock`: one writer per folder. Two `lego-min collect` (or two trainings, evaluations, deploys...) into one
folder would interleave or delete each other's output; the second one is refused with the other's pid and command
line. The lock is an flock on a small file, so the kernel releases it when its holder dies, however it dies: a
file a kill leaves behind is no lock, and the next run takes it over.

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
    """`with FolderLock(out, "lego-min train"):` one writer of `out` for the whole block. The lock file
    (`<out>/.lego-min-train.lock`, or `file_name` in `out`) names its holder and is removed when the block ends, so
    a finished or refused run leaves nothing behind. `FolderLock(out.parent, what, file_name=f".{out.name}.lock")`
    guards a folder that does not exist yet and is renamed into place at the end (lego_min.staging). A folder the
    lock made is removed again when the block fails with it still empty: a refused run leaves no trace."""

    def __init__(self, folder: Path, what: str, file_name: str | None = None):
        self.path = Path(folder) / (file_name or f".{what.replace(' ', '-')}.lock")
        self.what = what
        self._handle = None

    def __enter__(self):
        self._created = not self.path.parent.exists()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        while True:
            handle = open(self.path, "a+")
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                handle.seek(0)
                holder = handle.read().strip() or "another process"
                handle.close()
                raise FolderBusyError(f"{self.path.parent} is being written by {holder}; wait for it to finish or stop "
                                      f"it, then run again (two {self.what} runs into one folder would mix their output)") from None
            # the holder before us removes the file before it unlocks: if we opened that file just before it went,
            # our lock is on a file nobody else will open; take the one at the path now instead
            try:
                current = os.stat(self.path).st_ino == os.fstat(handle.fileno()).st_ino
            except FileNotFoundError:
                current = False
            if current:
                break
            handle.close()
        handle.seek(0)
        handle.truncate()
        handle.write(f"pid {os.getpid()} ({' '.join(sys.argv) or 'python'}), since {time.strftime('%H:%M:%S')}")
        handle.flush()
        self._handle = handle
        return self

    def __exit__(self, *exc):
        if self._handle is not None:
            try:  # removed while still held (see __enter__), so a waiter never keeps a removed file's lock
                self.path.unlink()
            except FileNotFoundError:  # the folder went with its contents (the holder replaced it): nothing to remove
                pass
            fcntl.flock(self._handle, fcntl.LOCK_UN)
            self._handle.close()
            self._handle = None
            if exc[0] is not None and self._created:  # refused or failed before writing anything: the folder goes too
                try:
                    self.path.parent.rmdir()  # only if empty
                except OSError:
                    pass


PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int) -> None:
    """Ask the kernel to SIGKILL this process when its parent dies. A pool initializer:
    `Pool(n, initializer=die_with_parent, initargs=(os.getpid(),))`. The worker also ignores Ctrl-C, which the
    terminal sends to the whole process group: the parent stops the pool and says so in one line, instead of every
    worker printing its own traceback."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        except OSError:
            return
        if os.getppid() != parent_pid:  # the parent died before the request took effect
            os._exit(1)
