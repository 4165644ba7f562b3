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


def _flock(fd: int) -> bool:
    """Take the exclusive lock; False if a live run holds it. A :func:`check_unlocked` elsewhere holds it only for an
    instant, so a refusal waits that out before it counts."""
    import fcntl  # POSIX only: imported here, so that RunLockedError imports everywhere

    for attempt in range(10):
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            time.sleep(0.05 * (attempt < 9))
    return False


def _open_lock(path: Path, flags: int) -> int:
    """Open the lock file itself, never a file a symbolic link in its place points to (the run would write its pid
    there)."""
    try:
        return os.open(path, flags | getattr(os, "O_NOFOLLOW", 0), 0o666)
    except OSError as error:
        if os.path.islink(path):
            raise FileExistsError(
                f"{path} is a symbolic link, and a run's lock is never written through one: remove it "
                f"(rm {path}) and start again."
            ) from error
        raise


def _locked_error(folder: Path, fd: int) -> RunLockedError:
    return RunLockedError(
        f"{folder} is in use by a live run (pid {_holder_pid(fd)}): wait for it to end or stop it, or give another --output."
    )


def check_unlocked(folder: str | Path) -> None:
    """
    Refuse a run folder that a live run holds, before anything else is checked or written, so that a refused start
    names the live run and leaves the folder as it was. It takes the lock for an instant, and creates nothing.

    :param folder: The run folder.
    :raises RunLockedError: If another live process holds it, naming that process's pid.
    :raises FileExistsError: If the lock file is a symbolic link.
    """
    path = Path(folder) / LOCK_FILE
    if not os.path.lexists(path):
        return
    fd = _open_lock(path, os.O_RDONLY)
    try:
        if not _flock(fd):
            raise _locked_error(Path(folder), fd)
    finally:
        os.close(fd)  # releases the lock, if this call took it


@contextlib.contextmanager
def run_lock(folder: str | Path) -> Iterator[None]:
    """
    Hold the run folder for the ``with`` block: ``fcntl.flock`` on :data:`LOCK_FILE` in it (the folder is made if
    missing), opened without following a symbolic link. The kernel drops the lock when the process ends however it
    ends, SIGKILL included, so a killed run's folder is free at once and no lock is ever stale.

    :param folder: The run folder.
    :raises RunLockedError: If another live process holds it, naming that process's pid.
    :raises FileExistsError: If the lock file is a symbolic link.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_FILE
    fd = _open_lock(path, os.O_RDWR | os.O_CREAT)
    try:
        if not _flock(fd):
            raise _locked_error(folder, fd)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield
    finally:
        os.close(fd)  # releases the lock
