"""One live run per folder: an OS lock on a file in the run folder, held for the life of the process that trains."""

import contextlib
import os
import time
from collections.abc import Iterator
from pathlib import Path

#: The lock file in a run folder; it holds the pid of the run that last locked it. It is never deleted: a process
#: that unlinked it could let a second process lock a new file of the same name while the first still runs.
LOCK_FILE = "run.lock"


class RunLockedError(RuntimeError):
    """Another live process holds the run folder."""


def _holder_pid(fd: int) -> str:
    # The holder writes its pid just after it locks: give it a moment before saying the pid is unknown.
    for _ in range(20):
        pid = os.pread(fd, 32, 0).decode(errors="replace").strip()
        if pid:
            return pid
        time.sleep(0.05)
    return "unknown"


@contextlib.contextmanager
def run_lock(folder: str | Path) -> Iterator[None]:
    """
    Hold the run folder for the ``with`` block: ``fcntl.flock`` on :data:`LOCK_FILE` in it (the folder is made if
    missing). The kernel drops the lock when the process ends however it ends, SIGKILL included, so a killed run's
    folder is free at once and no lock is ever stale.

    :param folder: The run folder.
    :raises RunLockedError: If another live process holds it, naming that process's pid.
    """
    import fcntl  # POSIX only: imported here, so that RunLockedError imports everywhere

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_FILE
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunLockedError(
                f"{folder} is in use by a live run (pid {_holder_pid(fd)}): wait for it to end or stop it, or give "
                "another --output."
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield
    finally:
        os.close(fd)  # releases the lock
